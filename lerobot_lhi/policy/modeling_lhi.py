"""LHI policy: the paper's model as a LeRobot policy (``--policy.type=lhi``).

Training (``forward``) follows the paper's two stages (see :mod:`configuration_lhi`); inference
(``select_action``) is the paper's Algorithm 3:

    o_ins, o_rec, o_label, o_step <- pi(L_t, R_t)
    o <- o_ins
    if o_label > c_th and k = 0:  k <- o_step
    if k > 0:  Initialize LSTM;  o <- o_rec;  k <- k - 1

with two optional [OURS] restrictions of the trigger (both off by default, i.e. the paper's rule): o_label > c_th
on ``trigger_min_frames`` consecutive frames, and none during the ``trigger_refractory_steps`` steps after a
recovery ends.

The per-step classifier probability and k are exposed for Fig. 13-style plots: ``policy.last_info`` (the latest
step, tensors of shape (B,)), ``policy.step_history`` (one dict of python lists per step since ``reset()``) and
step hooks (``register_step_hook``; ``--policy.trace_path`` attaches :class:`~lerobot_lhi.policy.trace.StepTrace`).
The network itself is :class:`LHIModel` (``policy.model``): the extractor and the heads, computing from tensors only.
The policy around it holds what is not the network: the batch's keys and scales, the losses, the stage-2 feature
table (a :class:`~lerobot_lhi.policy.feature_table.FeatureTable` of the frozen features, built from the training
dataset when the policy is made, never inside ``forward``) and Algorithm 3's state.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from typing import Any

import torch
import torch.nn.functional as F  # noqa: N812
from lerobot.policies.pretrained import PreTrainedPolicy
from torch import Tensor, nn

from lerobot_lhi.errors import UserError
from lerobot_lhi.lerobot_compat import ChecksSafetensors

from .configuration_lhi import ACTION, INTERVENTION, RECOVERY_STEPS, LHIConfig
from .extractors import CNN2, BaselineCNN
from .feature_table import FeatureTable, frame_batches, open_dataset
from .heads import LSTMClassifier, MLPHead, window_valid_mask
from .parallel import sum_over_ranks, world
from .trace import StepTrace

logger = logging.getLogger(__name__)


def _totals(total: Callable[[Tensor], Tensor] | None, **parts: Tensor) -> dict[str, Tensor]:
    """Each part summed over its rows, then through ``total`` (one all-reduce for all of them) when given."""
    v = torch.stack([p.float().sum() for p in parts.values()])
    return dict(zip(parts, (total(v) if total is not None else v).unbind(), strict=True))


def _rmse(se: Tensor, n: Tensor) -> Tensor:
    """sqrt(se / n) from a sum of squared errors over n values (0 if there is none)."""
    if n.item() == 0:
        return se * 0.0
    return torch.sqrt(se / n + 1e-8)


def _fp32(x: Tensor):
    """A context disabling autocast on x's device (the frozen / inference paths run in float32)."""
    return torch.autocast(device_type=x.device.type, enabled=False)


class LHIModel(nn.Module):
    """The paper's network (docs/MODEL.md §2-3): feature extractor (CNN or CNN²) + insertion module + sub-modules
    (recovery module, the two recovery classifiers, step predictor). Tensors in, tensors out, in the network's units
    (images as :class:`LHIPolicy` prepares them, velocities / v_max, k / k_scale); no I/O, no state between calls."""

    def __init__(self, config: LHIConfig, image_shape: tuple[int, int, int]):
        super().__init__()
        self.config = config
        in_ch = image_shape[0] * (2 if config.use_reference_images else 1)
        size = tuple(image_shape[1:])
        try:  # the extractors size their heads with a dummy forward: too small an image fails inside torch
            common = dict(
                in_channels=in_ch,
                image_size=size,
                batchnorm=config.batchnorm,
                dropout=config.dropout,
                feature_dim=config.feature_dim,
                channels_last=config.channels_last,
            )
            if config.extractor == "cnn2":
                self.extractor = CNN2(
                    channels=config.cnn2_channels,
                    kernel=config.cnn2_kernel,
                    strides=config.cnn2_strides,
                    head_channels=config.cnn2_head_channels,
                    scales=config.cnn2_scales,
                    diff_every_layer=config.cnn2_diff_every_layer,
                    merge=config.cnn2_merge,
                    **common,
                )
            else:
                self.extractor = BaselineCNN(
                    channels=config.cnn_channels,
                    kernels=config.cnn_kernels,
                    strides=config.cnn_strides,
                    pool=config.cnn_pool,
                    **common,
                )
        except (RuntimeError, ValueError) as e:
            raise UserError(
                f"LHI policy: {size[0]}x{size[1]} images are too small for the {config.extractor!r} "
                f"extractor ({e})",
                fix="record and train on larger images (64 px, as in the "
                "reproduction), or use --policy.extractor=cnn",
            ) from None
        d = config.feature_dim
        self.insertion = MLPHead(d, config.action_hidden_dim, 3)
        self.recovery = MLPHead(d, config.action_hidden_dim, 3)
        # both classifiers always exist (tiny), so stage-2 may pick either from any stage-1 checkpoint
        self.frame_classifier = MLPHead(d, config.classifier_hidden_dim, 1)
        self.lstm_classifier = LSTMClassifier(d, config.lstm_hidden_dim)
        self.step_predictor = MLPHead(d, config.step_hidden_dim, 1, out_act="softplus")

    def eye_inputs(self, images: Sequence[Tensor]) -> tuple[Tensor, Tensor]:
        """The left and right pathways' inputs (B, C', H, W) from ``images`` in ``config.image_keys`` order (the
        stereo pair, then its no-wire references), each (B, C, H, W)."""
        cfg = self.config
        # stereo=False (the parallax ablation): both pathways see the left eye, so there is no disparity to use
        x_l, x_r, *refs = images
        if not cfg.stereo:
            x_r = x_l
        if refs:
            ref_l = refs[0]
            ref_r = refs[1] if cfg.stereo else ref_l
            if cfg.reference_mode == "difference":
                ref_l, ref_r = x_l - ref_l, x_r - ref_r
            x_l = torch.cat([x_l, ref_l], 1)
            x_r = torch.cat([x_r, ref_r], 1)
        return x_l, x_r

    def features(self, images: Sequence[Tensor]) -> Tensor:
        """f_t (B, feature_dim)."""
        return self.extractor(*self.eye_inputs(images))

    def recovery_logit(self, seq: Tensor, valid: Tensor) -> Tensor:
        """The configured classifier's logit (B,) of P(recovery) from the features of the last frames ``seq`` (B, T, D)
        (oldest first; which of them the LSTM may see: ``valid`` (B, T)); the one-frame classifier reads the last."""
        if self.config.classifier == "lstm":
            return self.lstm_classifier(seq, valid)
        return self.frame_classifier(seq[:, -1])[:, 0]

    def forward(self, images: Sequence[Tensor]) -> dict[str, Tensor]:
        """Every head on the current frame: the feature, ``o_ins`` / ``o_rec`` (B, 3), the one-frame classifier's
        logit and ``o_step`` (B,), in the network's units."""
        f = self.features(images)
        return {
            "feature": f,
            "o_ins": self.insertion(f),
            "o_rec": self.recovery(f),
            "frame_logit": self.frame_classifier(f)[:, 0],
            "o_step": self.step_predictor(f)[:, 0],
        }


class LHIPolicy(ChecksSafetensors, PreTrainedPolicy):
    """:class:`LHIModel` as a LeRobot policy: the batch's keys and scales, the two stages' losses, the stage-2 feature
    table and Algorithm 3's state (k, the trigger counters, the LSTM's frame history)."""

    config_class = LHIConfig
    name = "lhi"

    def __init__(
        self,
        config: LHIConfig,
        dataset_stats: dict[str, dict[str, Tensor]] | None = None,
        dataset_meta: Any | None = None,
        **kwargs,
    ):
        super().__init__(config)
        config.validate_features(dataset_meta.features if dataset_meta is not None else None)
        self.config = config
        self._dataset_meta = dataset_meta

        shape = self._image_shape()
        self._input_shape = tuple(int(d) for d in shape)  # (C, H, W) of every camera, checked at each call
        self.model = LHIModel(config, self._input_shape)

        self.pos_weight = self._resolve_pos_weight(dataset_stats)
        self._table: FeatureTable | None = None
        self._cache_checked = False
        self._step_hooks: list[Callable[[int, dict[str, list]], None]] = []
        if config.trace_path:
            self.register_step_hook(StepTrace(config.trace_path))
        if config.stage == "recovery":
            self._freeze_stage1()
        self.reset()
        if dataset_meta is not None and config.uses_feature_table:
            self.build_feature_cache()

    @classmethod
    def from_pretrained(cls, pretrained_name_or_path, *, dataset_meta: Any | None = None, **kwargs):
        """LeRobot's loading, then what the training dataset (``dataset_meta``, from ``make_policy``) adds: its
        feature checks and stage 2's feature table, which encodes every frame with the loaded extractor and so is
        built once the weights are in, not by ``__init__``."""
        policy = super().from_pretrained(pretrained_name_or_path, **kwargs)
        if dataset_meta is not None:
            policy.config.validate_features(dataset_meta.features)
            policy._dataset_meta = dataset_meta
            if policy.config.uses_feature_table:
                policy.build_feature_cache()
        return policy

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # checkpoints written before the network moved into LHIModel name its parts without "model.": renamed here,
        # before torch hands each child its keys
        parts = {name for name, _ in self.model.named_children()}
        for key in [k for k in state_dict if k.startswith(prefix)]:
            if key[len(prefix) :].split(".", 1)[0] in parts:
                state_dict[prefix + "model." + key[len(prefix) :]] = state_dict.pop(key)
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    # ------------------------------------------------------------------ setup helpers
    def _image_shape(self) -> tuple[int, int, int]:
        key, feats = self.config.image_keys[0], self.config.image_features
        if key in feats:
            return tuple(feats[key].shape)
        meta = self._dataset_meta
        if meta is not None and key in meta.features:
            h, w, c = meta.features[key]["shape"]
            return (c, h, w)
        raise ValueError(f"LHI policy: required feature '{key}' is missing from the input features.")

    def _resolve_pos_weight(self, stats: dict | None) -> float:
        if self.config.pos_weight is not None:
            return float(self.config.pos_weight)
        p = None
        if stats and INTERVENTION in stats and "mean" in stats[INTERVENTION]:
            p = float(torch.as_tensor(stats[INTERVENTION]["mean"]).flatten()[0])
        if p is None or p <= 0:
            return 1.0
        return float(min(max((1 - p) / p, 1.0), self.config.max_pos_weight))

    def _freeze_stage1(self) -> None:
        for mod in (self.model.extractor, self.model.insertion):
            for prm in mod.parameters():
                prm.requires_grad_(False)
            mod.eval()

    def train(self, mode: bool = True):
        super().train(mode)
        if self.config.stage == "recovery":  # frozen modules stay in eval mode (BatchNorm statistics)
            self.model.extractor.eval()
            self.model.insertion.eval()
        return self

    def get_optim_params(self):
        return (
            [p for p in self.parameters() if p.requires_grad]
            if self.config.stage == "recovery"
            else [*self.model.extractor.parameters(), *self.model.insertion.parameters()]
        )

    def reset(self) -> None:
        """Clear Algorithm 3's state (k, the LSTM history) and the per-step info history."""
        self._k: Tensor | None = None
        self._run: Tensor | None = None  # consecutive frames with p > c_th outside recoveries
        self._cool: Tensor | None = None  # steps left in which no trigger may fire (after a recovery)
        self._hist: Tensor | None = None
        self._hist_valid: Tensor | None = None
        self.last_info: dict[str, Tensor] = {}
        self.step_history: list[dict[str, list]] = []

    # ------------------------------------------------------------------ features
    def _images(self, batch: dict[str, Tensor], t: int | None = None) -> list[Tensor]:
        """The cameras of ``config.image_keys`` as the network takes them: float, ``x - image_offset`` with x in
        [0, 1], (B', C, H, W). Windowed (B,T,C,H,W) images are flattened to B*T (t=None) or indexed at position t."""

        def get(key: str) -> Tensor:
            if key not in batch:
                raise KeyError(f"LHI policy: required feature '{key}' is missing from the batch.")
            x = batch[key]
            if tuple(x.shape[-3:]) != self._input_shape:
                c, h, w = self._input_shape
                raise UserError(
                    f"LHI policy: the shape of input '{key}'",
                    tuple(x.shape),
                    f"(..., {c}, {h}, {w}): this policy was built for {h}x{w} images",
                    f"evaluate with --env.image_size={h} (this checkpoint's size), or train a policy "
                    f"on {x.shape[-2]}x{x.shape[-1]} images",
                )
            if x.dtype == torch.uint8:
                x = x.float() / 255.0
            if x.ndim == 5:
                x = x[:, t] if t is not None else x.flatten(0, 1)
            return x - self.config.image_offset

        return [get(key) for key in self.config.image_keys]

    def features(self, batch: dict[str, Tensor], t: int | None = None) -> Tensor:
        return self.model.features(self._images(batch, t))

    def _fp32(self, batch: dict[str, Tensor]):
        """:func:`_fp32` on the device of the batch's first camera."""
        return _fp32(batch[self.config.image_keys[0]])

    def register_step_hook(self, hook: Callable[[int, dict[str, list]], None]) -> None:
        """Call ``hook(t, info)`` after every ``select_action`` step: t counts steps since ``reset()``, info is
        ``last_info`` as python lists (one entry per env)."""
        self._step_hooks.append(hook)

    # ------------------------------------------------------------------ stage-2 feature table
    @torch.no_grad()
    def build_feature_cache(self, dataset=None, batches=None) -> None:
        """Fill the stage-2 feature table with the frozen extractor's feature of every frame (the policy does it
        itself when it is made with the training dataset's ``dataset_meta``, as lerobot-train makes it).

        ``batches``: an iterable of single-frame batches (with ``index``, ``episode_index``, the labels and the
        cameras); else the frames of ``dataset``; else of the training dataset (``dataset_meta``)."""
        cfg = self.config
        if batches is None and dataset is None and self._dataset_meta is None:
            raise ValueError(
                "LHI policy: build_feature_cache needs batches, a dataset, or the policy's dataset_meta"
            )
        # data-parallel training: each process encodes its share of the dataset's frames and they swap rows (a
        # collective: every process builds its table at the same point); batches given by the caller are encoded
        # here in full
        shared = batches is None and world()[1] > 1
        if batches is None:
            dataset = (
                dataset if dataset is not None else open_dataset(self._dataset_meta, cfg.cache_video_backend)
            )
            batches = frame_batches(
                dataset,
                cfg.image_keys,
                INTERVENTION,
                cfg.cache_batch_size,
                shard=world() if shared else (0, 1),
            )
        extractor = self.model.extractor
        was_training = extractor.training
        extractor.eval()
        dev = next(self.parameters()).device

        def encode(b: dict[str, Tensor]) -> Tensor:
            with torch.autocast(device_type=dev.type, enabled=False):
                return self.features({k: b[k].to(dev) for k in cfg.image_keys})

        # a video dataset's frames come through a DataLoader, which draws a seed from the global generator: the
        # table leaves the training run's random stream as it found it
        with torch.random.fork_rng(devices=[]):
            self._table = FeatureTable.build(encode, batches, INTERVENTION, gather=shared).to(dev)
        extractor.train(was_training)
        self._cache_checked = False

    # ------------------------------------------------------------------ training
    def forward(self, batch: dict[str, Tensor], reduction: str = "mean") -> tuple[Tensor, dict]:
        terms = self.loss_terms(batch)
        if reduction == "none":  # per-sample (squared-error) losses, for lerobot's sample weighting
            return self.per_sample_loss(terms), {}
        # data-parallel training: the global batch's loss on every process (see parallel.py)
        return self.combine_loss_terms(terms, total=sum_over_ranks if self.training else None)

    def loss_terms(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        """Per-sample loss ingredients of this stage, shape (B,) each. Concatenating them over batches and calling
        :meth:`combine_loss_terms` gives the loss over the union exactly (the RMSEs are global, not batch means):
        that is how ``validate`` scores a checkpoint on a whole held-out split."""
        if self.config.stage == "insertion":
            return self._terms_insertion(batch)
        with _fp32(batch[ACTION]):  # stage 2: frozen extractor + tiny heads, no gain from bf16
            return self._terms_recovery(batch)

    def combine_loss_terms(
        self, t: dict[str, Tensor], total: Callable[[Tensor], Tensor] | None = None
    ) -> tuple[Tensor, dict]:
        """The loss and logged metrics from :meth:`loss_terms`, through sums of the terms: ``total`` (a sum over
        the data-parallel processes, from ``forward``) makes them the global batch's."""
        cfg = self.config
        if cfg.stage == "insertion":
            s = _totals(total, se=t["se_ins"] * t["mask_ins"], n=t["mask_ins"] * 3)
            loss = _rmse(s["se"], s["n"])
            return loss, {"rmse_ins": loss.item(), "rmse_ins_mm_s": loss.item() * cfg.v_max}
        pos, neg = t["pos"], 1 - t["pos"]
        s = _totals(
            total,
            se_rec=t["se_rec"] * pos,
            se_k=t["se_k"] * pos,
            se_ins=t["se_ins"] * neg,
            n_pos=pos,
            n_neg=neg,
            bce=t["bce"],
            correct=t["correct"],
            n=torch.ones_like(pos),
        )
        rmse_rec, rmse_k = _rmse(s["se_rec"], s["n_pos"] * 3), _rmse(s["se_k"], s["n_pos"])
        bce = s["bce"] / s["n"]
        loss = (
            cfg.recovery_loss_weight * rmse_rec
            + cfg.classifier_loss_weight * bce
            + cfg.step_loss_weight * rmse_k
        )
        return loss, {
            "bce": bce.item(),
            "rmse_rec": rmse_rec.item(),
            "rmse_k": rmse_k.item(),
            "acc": (s["correct"] / s["n"]).item(),
            "frac_rec": (s["n_pos"] / s["n"]).item(),
            "rmse_ins": _rmse(s["se_ins"], s["n_neg"] * 3).item(),
            "labels_seen": 1.0,
        }

    def per_sample_loss(self, t: dict[str, Tensor]) -> Tensor:
        cfg = self.config
        if cfg.stage == "insertion":
            return t["se_ins"] / 3 * t["mask_ins"]
        return (
            cfg.recovery_loss_weight * t["se_rec"] / 3 * t["pos"]
            + cfg.classifier_loss_weight * t["bce"]
            + cfg.step_loss_weight * t["se_k"] * t["pos"]
        )

    @staticmethod
    def _last(x: Tensor) -> Tensor:
        """Label of the current frame: (B,), (B,1) or windowed (B,T,1) -> (B,)."""
        if x.ndim == 3:
            x = x[:, -1]
        return x.reshape(x.shape[0], -1)[:, 0].float()

    def _action_target(self, batch) -> Tensor:
        a = batch[ACTION]
        if a.ndim == 3:
            a = a[:, 0]
        return a.float() / self.config.v_max

    def _terms_insertion(self, batch):
        v = self.model.insertion(self.features(batch)).float()
        target = self._action_target(batch)
        if INTERVENTION in batch:
            mask = (self._last(batch[INTERVENTION]) < 0.5).float()
        else:
            mask = torch.ones(v.shape[0], device=v.device)
        return {"se_ins": ((v - target) ** 2).sum(-1), "mask_ins": mask}

    def _terms_recovery(self, batch):
        cfg = self.config
        for key in (INTERVENTION, RECOVERY_STEPS):
            if key not in batch:
                raise KeyError(
                    f"LHI policy stage='recovery': label '{key}' did not reach forward() "
                    "(is the dataset recorded in LHI mode?)"
                )
        y = self._last(batch[INTERVENTION])
        k = self._last(batch[RECOVERY_STEPS])
        left = cfg.image_keys[0]
        # no cameras: lerobot-train left them out for the table
        windowed = left in batch and batch[left].ndim == 5
        # stage 2 reads features from the frozen-extractor cache whenever it can (every classifier variant): no
        # extractor forward per step, and T-frame LSTM windows gathered by index instead of loaded by the dataset
        if (
            cfg.stage2_feature_cache
            and not windowed
            and self._table is None
            and (cfg.classifier == "lstm" or left not in batch)
        ):
            raise RuntimeError(
                "LHI stage 2 reads its features from the feature table, which is not built: make the policy with "
                "the training dataset's dataset_meta (as lerobot-train does), call policy.build_feature_cache(...) "
                "first, or set stage2_feature_cache=false (observation_delta_indices windows)."
            )
        use_cache = cfg.stage2_feature_cache and not windowed and "index" in batch and self._table is not None
        if cfg.classifier == "lstm" and not windowed and not use_cache:
            raise RuntimeError(
                "LHI stage 2 with the LSTM classifier needs T-frame windows: the batch has no 'index' to look "
                "them up in the feature table, or set stage2_feature_cache=false (observation_delta_indices "
                "windows)."
            )
        with torch.no_grad():
            if use_cache:
                if self._table.feats.device != batch["index"].device:  # the table follows the batches' device
                    self._table = self._table.to(batch["index"].device)
                seq, valid = self._table.window(batch["index"], cfg.lstm_window)
                f = seq[:, -1]
                if not self._cache_checked and left in batch:  # the cache must describe this very dataset
                    live = self.features(batch)
                    if not torch.allclose(live, f, atol=1e-4, rtol=1e-3):
                        raise RuntimeError(
                            "LHI feature cache does not match the batch images (different dataset, "
                            "or image transforms on?): set --policy.stage2_feature_cache=false"
                        )
                    self._cache_checked = True
            elif windowed:
                b, t = batch[left].shape[:2]
                seq = self.features(batch).view(b, t, -1)
                f = seq[:, -1]
                pad = batch.get(left + "_is_pad")
                not_pad = (
                    ~pad.bool() if pad is not None else torch.ones(b, t, dtype=torch.bool, device=f.device)
                )
                lab = batch[INTERVENTION]
                valid = window_valid_mask(
                    not_pad, lab.reshape(b, t, -1)[..., 0] if lab.ndim >= 2 and lab.shape[1] == t else None
                )
            else:
                f = self.features(batch)
                seq, valid = f.unsqueeze(1), torch.ones(f.shape[0], 1, dtype=torch.bool, device=f.device)
            v_ins = self.model.insertion(f)
        logit = self.model.recovery_logit(seq, valid)
        v_rec = self.model.recovery(f)
        k_hat = self.model.step_predictor(f)[:, 0]
        target = self._action_target(batch)
        pos = (y > 0.5).float()
        pw = torch.tensor(self.pos_weight, device=logit.device)
        bce_each = F.binary_cross_entropy_with_logits(logit, pos, pos_weight=pw, reduction="none")
        k_t = k / cfg.recovery_steps_scale
        thr_logit = math.log(cfg.recovery_threshold / (1 - cfg.recovery_threshold))
        return {
            "se_rec": ((v_rec - target) ** 2).sum(-1),
            "se_k": (k_hat - k_t) ** 2,
            "bce": bce_each,
            "pos": pos,
            "se_ins": ((v_ins - target) ** 2).sum(-1).detach(),
            "correct": ((logit > thr_logit).float() == pos).detach(),
        }

    # ------------------------------------------------------------------ inference (Algorithm 3)
    @torch.no_grad()
    def heads(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        """All four outputs for the current frame, without touching the loop state (one-frame classifier only;
        the LSTM probability needs the history kept by select_action)."""
        with self._fp32(batch):
            out = self.model(self._images(batch))
            return {
                "feature": out["feature"],
                "o_ins": out["o_ins"],
                "o_rec": out["o_rec"],
                "p_frame": torch.sigmoid(out["frame_logit"]),
                "o_step": out["o_step"] * self.config.recovery_steps_scale,
            }

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """Stateless: the insertion module's action as a chunk of length 1, (B, 1, 3), in mm/s."""
        with self._fp32(batch):
            return (self.heads(batch)["o_ins"] * self.config.v_max).clamp(
                -self.config.v_max, self.config.v_max
            )[:, None]

    def _classifier_prob(self, f: Tensor) -> Tensor:
        cfg = self.config
        if cfg.classifier == "frame":
            return torch.sigmoid(self.model.recovery_logit(f[:, None], None))
        self._hist = torch.roll(self._hist, -1, 1)
        self._hist[:, -1] = f
        self._hist_valid = torch.roll(self._hist_valid, -1, 1)
        self._hist_valid[:, -1] = True
        p = torch.sigmoid(self.model.recovery_logit(self._hist, self._hist_valid))
        if cfg.lstm_require_full_window:
            p = torch.where(self._hist_valid.all(1), p, torch.zeros_like(p))
        return p

    def _ensure_state(self, f: Tensor) -> None:
        b = f.shape[0]
        if self._k is None or self._k.shape[0] != b:
            self._k = torch.zeros(b, dtype=torch.long, device=f.device)
            self._run = torch.zeros_like(self._k)
            self._cool = torch.zeros_like(self._k)
            self._hist = f.new_zeros(b, self.config.lstm_window, f.shape[1])
            self._hist_valid = torch.zeros(b, self.config.lstm_window, dtype=torch.bool, device=f.device)

    @torch.no_grad()
    def recovery_probability(self, batch: dict[str, Tensor]) -> Tensor:
        """The recovery classifier's p_t (B,) for this frame, pushing it into the classifier history but taking no
        action and never re-initialising the LSTM (for scoring the classifier on recorded frames in order, Table 2 /
        Fig. 13). Call ``reset()`` at each episode start."""
        with self._fp32(batch):
            f = self.features(batch)
            self._ensure_state(f)
            return self._classifier_prob(f)

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """Algorithm 3 (one control step): returns the action (B, 3) in mm/s."""
        with self._fp32(batch):
            return self._select_action(batch)

    def _select_action(self, batch: dict[str, Tensor]) -> Tensor:
        cfg = self.config
        f = self.features(batch)
        b = f.shape[0]
        self._ensure_state(f)
        o = self.model.insertion(f)  # o^t <- o^t_ins
        if cfg.submodules_enabled:
            p = self._classifier_prob(f)
            o_step = self.model.step_predictor(f)[:, 0] * cfg.recovery_steps_scale
            self._run = torch.where(p > cfg.recovery_threshold, self._run + 1, 0)
            # if o_label > c_th and k = 0 (with the defaults: run >= 1 iff p > c_th, and no cool-down)
            trigger = (self._run >= cfg.trigger_min_frames) & (self._k == 0) & (self._cool == 0)
            k_new = torch.clamp(torch.round(o_step), min=cfg.min_recovery_steps).long()
            self._k = torch.where(trigger, k_new, self._k)  # k <- o_step
            k_at_decision = self._k.clone()
            rec = self._k > 0  # if k > 0
            self._hist_valid[rec] = False  # Initialize LSTM (zero state, empty window)
            o = torch.where(rec.unsqueeze(-1), self.model.recovery(f), o)  # o^t <- o^t_rec
            self._k = self._k - rec.long()  # k <- k - 1
            self._run = torch.where(rec, 0, self._run)  # a run of frames above c_th starts after the recovery
            ended = rec & (self._k == 0)
            self._cool = torch.where(
                ended, cfg.trigger_refractory_steps, (self._cool - (~rec).long()).clamp(min=0)
            )
        else:
            p = torch.zeros(b, device=f.device)
            o_step = torch.zeros(b, device=f.device)
            trigger = rec = torch.zeros(b, dtype=torch.bool, device=f.device)
            k_at_decision = torch.zeros(b, dtype=torch.long, device=f.device)
        self.last_info = {
            "p": p,
            "k": k_at_decision,
            "k_left": self._k.clone(),
            "o_step": o_step,
            "triggered": trigger,
            "recovery": rec,
        }
        rec_info = {key: val.tolist() for key, val in self.last_info.items()}
        self.step_history.append(rec_info)
        for hook in self._step_hooks:
            hook(len(self.step_history) - 1, rec_info)
        return (o * cfg.v_max).clamp(-cfg.v_max, cfg.v_max)
