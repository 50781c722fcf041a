"""LHI policy: the paper's model as a LeRobot policy (``--policy.type=lhi``), cut as LeRobot's ACT is.

:class:`LHIModel` (``policy.model``) is the network: the extractor and the heads, computing from tensors only.
:class:`LHIPolicy` around it holds what is not the network: the batch's keys and scales, and the steps it calls in
their own modules: the two training stages' losses (:mod:`~lerobot_lhi.policy.losses`; ``forward``), the stage-2
feature table of the frozen features (:mod:`~lerobot_lhi.policy.feature_table`, built from the training dataset
when the policy is made, never inside ``forward``) and Algorithm 3's state machine
(:mod:`~lerobot_lhi.policy.algorithm3`; ``select_action``).

The per-step classifier probability and k are exposed for Fig. 13-style plots: ``policy.last_info`` (the latest
step, tensors of shape (B,)), ``policy.step_history`` (one dict of python lists per step since ``reset()``) and
step hooks (``register_step_hook``; ``--policy.trace_path`` attaches :class:`~lerobot_lhi.policy.trace.StepTrace`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import torch
from lerobot.policies.pretrained import PreTrainedPolicy
from torch import Tensor, nn

from lerobot_lhi.errors import UserError, check_checkpoint
from lerobot_lhi.lerobot_compat.hooks import ChecksSafetensors

from .algorithm3 import Algorithm3
from .configuration_lhi import ACTION, INTERVENTION, LHIConfig
from .extractors import CNN2, BaselineCNN
from .feature_table import FeatureTable, build_feature_table, check_table, image_window_mask
from .heads import LSTMClassifier, MLPHead
from .losses import (
    check_recovery_labels,
    combine_loss_terms,
    insertion_terms,
    per_sample_loss,
    pos_weight,
    recovery_terms,
)
from .parallel import sum_over_ranks
from .trace import StepTrace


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
    """:class:`LHIModel` as a LeRobot policy: the batch's keys and scales, the two stages' losses (:mod:`.losses`),
    the stage-2 feature table (:mod:`.feature_table`) and Algorithm 3's state (:mod:`.algorithm3`)."""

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
        # (C, H, W) of every camera, checked at each call
        self._input_shape = tuple(int(d) for d in self._image_shape())
        self.model = LHIModel(config, self._input_shape)
        self.pos_weight = pos_weight(config, dataset_stats)
        self._table: FeatureTable | None = None
        self._cache_checked = False
        self.algorithm3 = Algorithm3(config)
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
        built once the weights are in, not by ``__init__``.

        A local checkpoint is checked first (:func:`~lerobot_lhi.errors.check_checkpoint`): this is the load path of
        lerobot-eval and lerobot-train, which parsed its config.json already and filled a missing field with its
        default; the check names the file and the field instead of a size mismatch deep in the weights."""
        if Path(pretrained_name_or_path).is_dir():
            check_checkpoint(pretrained_name_or_path)
        policy = super().from_pretrained(pretrained_name_or_path, **kwargs)
        if dataset_meta is not None:
            policy.config.validate_features(dataset_meta.features)
            policy._dataset_meta = dataset_meta
            if policy.config.uses_feature_table:
                policy.build_feature_cache()
        return policy

    def _image_shape(self) -> tuple[int, int, int]:
        key, feats = self.config.image_keys[0], self.config.image_features
        if key in feats:
            return tuple(feats[key].shape)
        meta = self._dataset_meta
        if meta is not None and key in meta.features:
            h, w, c = meta.features[key]["shape"]
            return (c, h, w)
        raise ValueError(f"LHI policy: required feature '{key}' is missing from the input features.")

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
        self.algorithm3.reset()
        self.last_info: dict[str, Tensor] = {}
        self.step_history: list[dict[str, list]] = []

    def register_step_hook(self, hook: Callable[[int, dict[str, list]], None]) -> None:
        """Call ``hook(t, info)`` after every ``select_action`` step: t counts steps since ``reset()``, info is
        ``last_info`` as python lists (one entry per env)."""
        self._step_hooks.append(hook)

    # ------------------------------------------------------------------ the batch as the network takes it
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

    @torch.no_grad()
    def build_feature_cache(self, dataset=None, batches=None) -> None:
        """Fill the stage-2 feature table (:func:`~.feature_table.build_feature_table`) with the frozen extractor's
        feature of every frame of ``batches`` (single-frame batches with ``index``, ``episode_index``, the labels and
        the cameras), else of ``dataset``, else of the training dataset (``dataset_meta``: the policy does it itself
        when it is made with it, as lerobot-train makes it)."""
        extractor = self.model.extractor
        was_training = extractor.training
        extractor.eval()
        dev = next(self.parameters()).device

        def encode(b: dict[str, Tensor]) -> Tensor:
            with torch.autocast(device_type=dev.type, enabled=False):
                return self.features({k: b[k].to(dev) for k in self.config.image_keys})

        try:
            table = build_feature_table(encode, self.config, self._dataset_meta, dataset, batches)
        finally:
            extractor.train(was_training)
        self._table = table.to(dev)
        self._cache_checked = False

    # ------------------------------------------------------------------ training
    def forward(self, batch: dict[str, Tensor], reduction: str = "mean") -> tuple[Tensor, dict]:
        terms = self.loss_terms(batch)
        if reduction == "none":  # per-sample (squared-error) losses, for lerobot's sample weighting
            return per_sample_loss(terms, self.config), {}
        # data-parallel training: the global batch's loss on every process (see parallel.py)
        return self.combine_loss_terms(terms, total=sum_over_ranks if self.training else None)

    def loss_terms(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        """Per-sample loss ingredients of this stage, shape (B,) each (:mod:`.losses`)."""
        if self.config.stage == "insertion":
            return insertion_terms(self.model.insertion(self.features(batch)), batch, self.config)
        with _fp32(batch[ACTION]):  # stage 2: frozen extractor + tiny heads, no gain from bf16
            check_recovery_labels(batch)
            with torch.no_grad():
                f, seq, valid = self._stage2_features(batch)
                v_ins = self.model.insertion(f)
            out = {
                "logit": self.model.recovery_logit(seq, valid),
                "o_rec": self.model.recovery(f),
                "o_step": self.model.step_predictor(f)[:, 0],
                "o_ins": v_ins,
            }
            return recovery_terms(out, batch, self.config, self.pos_weight)

    def combine_loss_terms(
        self, t: dict[str, Tensor], total: Callable[[Tensor], Tensor] | None = None
    ) -> tuple[Tensor, dict]:
        """The loss and logged metrics from :meth:`loss_terms` (:func:`~.losses.combine_loss_terms`)."""
        return combine_loss_terms(t, self.config, total)

    def _stage2_features(self, batch: dict[str, Tensor]) -> tuple[Tensor, Tensor, Tensor]:
        """The current frame's features f (B, D) and the classifier's window (B, T, D) with its valid mask (B, T):
        from the feature table by ``index`` (every classifier variant, whenever it can), from T-frame image windows,
        or (one-frame classifier) from the frame alone."""
        cfg, left = self.config, self.config.image_keys[0]
        # no cameras: lerobot-train left them out for the table
        windowed = left in batch and batch[left].ndim == 5
        table_needed = cfg.classifier == "lstm" or left not in batch
        if cfg.stage2_feature_cache and not windowed and self._table is None and table_needed:
            raise RuntimeError(
                "LHI stage 2 reads its features from the feature table, which is not built: make the policy with "
                "the training dataset's dataset_meta (as lerobot-train does), call policy.build_feature_cache(...) "
                "first, or set stage2_feature_cache=false (observation_delta_indices windows)."
            )
        if cfg.stage2_feature_cache and not windowed and "index" in batch and self._table is not None:
            if self._table.feats.device != batch["index"].device:  # the table follows the batches' device
                self._table = self._table.to(batch["index"].device)
            seq, valid = self._table.window(batch["index"], cfg.lstm_window)
            if not self._cache_checked and left in batch:  # the table must describe this very dataset
                check_table(self.features(batch), seq[:, -1])
                self._cache_checked = True
            return seq[:, -1], seq, valid
        if cfg.classifier == "lstm" and not windowed:
            raise RuntimeError(
                "LHI stage 2 with the LSTM classifier needs T-frame windows: the batch has no 'index' to look "
                "them up in the feature table, or set stage2_feature_cache=false (observation_delta_indices "
                "windows)."
            )
        if windowed:
            b, t = batch[left].shape[:2]
            seq = self.features(batch).view(b, t, -1)
            return seq[:, -1], seq, image_window_mask(batch, left, INTERVENTION, b, t)
        f = self.features(batch)
        return f, f.unsqueeze(1), torch.ones(f.shape[0], 1, dtype=torch.bool, device=f.device)

    # ------------------------------------------------------------------ inference (Algorithm 3)
    @torch.no_grad()
    def heads(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        """All four outputs for the current frame, without touching the loop state (one-frame classifier only;
        the LSTM probability needs the history kept by select_action)."""
        with self._fp32(batch):
            out = self.model(self._images(batch))
            return {k: out[k] for k in ("feature", "o_ins", "o_rec")} | {
                "p_frame": torch.sigmoid(out["frame_logit"]),
                "o_step": out["o_step"] * self.config.recovery_steps_scale,
            }

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """Stateless: the insertion module's action as a chunk of length 1, (B, 1, 3), in mm/s."""
        with self._fp32(batch):
            v_max = self.config.v_max
            return (self.heads(batch)["o_ins"] * v_max).clamp(-v_max, v_max)[:, None]

    @torch.no_grad()
    def recovery_probability(self, batch: dict[str, Tensor]) -> Tensor:
        """The recovery classifier's p_t (B,) for this frame, pushing it into the classifier history but taking no
        action and never re-initialising the LSTM (for scoring the classifier on recorded frames in order, Table 2 /
        Fig. 13). Call ``reset()`` at each episode start."""
        with self._fp32(batch):
            f = self.features(batch)
            self.algorithm3.ensure_state(f)
            return self.algorithm3.classifier_prob(self.model, f)

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """Algorithm 3 (one control step, :class:`~.algorithm3.Algorithm3`): returns the action (B, 3) in mm/s."""
        with self._fp32(batch):
            o, self.last_info = self.algorithm3.step(self.model, self.features(batch))
            rec_info = {key: val.tolist() for key, val in self.last_info.items()}
            self.step_history.append(rec_info)
            for hook in self._step_hooks:
                hook(len(self.step_history) - 1, rec_info)
            return (o * self.config.v_max).clamp(-self.config.v_max, self.config.v_max)
