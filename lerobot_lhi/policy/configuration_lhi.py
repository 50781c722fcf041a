"""Configuration of the LHI policy (``--policy.type=lhi``).

The paper's model ("Parallax-based Imitation Learning with Human Intervention", §3.2, Fig. 2-4, 16): a shared
feature extractor (baseline 6-layer CNN or CNN²) on the stereo pair (optionally concatenated with no-wire reference
images), an insertion module, and three sub-modules (recovery module, recovery classifier - one-frame or LSTM over
the last 5/10 frames - and recovery-step predictor). It is trained in two stages (``stage``):

* ``stage="insertion"`` (paper §4.3): extractor + insertion module, RMSE on ``action`` over the c=0 frames.
* ``stage="recovery"`` (paper §4.4): start from a stage-1 checkpoint (``--policy.path=...``); extractor and
  insertion module are frozen; the sub-modules are trained with
  ``w_r RMSE(v_rec)|c=1 + w_c BCE(p, c) (pos_weight = N_neg/N_pos) + w_k RMSE(k/k_scale)|c=1``.

Inference is Algorithm 3 (see ``LHIPolicy.select_action``).

Normalisation is done inside the model with fixed constants, never with dataset statistics: pixels enter in [0, 1]
and actions are divided by ``v_max``. The stage-1 (manual) and stage-2 (LHI) sets have different action statistics,
and lerobot-train replaces the normaliser's stats with the new dataset's on ``--policy.path``; with dataset-stat
normalisation the frozen insertion module's outputs would be unnormalised with the wrong stats after stage 2.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs import NormalizationMode, PreTrainedConfig
from lerobot.optim import AdamConfig

from lerobot_lhi.contract import ACTION, CAMERAS, IMAGE_PREFIX, LABEL_KEYS, RECOVERY_STEPS, REF_CAMERAS, V_MAX_MM_S
from lerobot_lhi.contract import INTERVENTION_LABEL as INTERVENTION  # the policy's one intervention key: c_t, float
from lerobot_lhi.policy.schedule import CosineToZeroSchedulerConfig

# the policy's image inputs, in the order the extractor stacks them
LEFT, RIGHT = (IMAGE_PREFIX + c for c in CAMERAS)
LEFT_REF, RIGHT_REF = (IMAGE_PREFIX + c for c in REF_CAMERAS)

STAGES = ("insertion", "recovery")


def fast_cpu_bf16() -> bool:
    """True where the CPU has bf16 instructions (AVX512-BF16 or AMX). Elsewhere bf16 is emulated and slower than
    fp32: ~6x for a CNN² training step on an AVX2-only EPYC, 2.6x on an AVX-512 Xeon without AVX512-BF16 (128², one
    thread). oneDNN's own check (``torch.ops.mkldnn._is_mkldnn_bf16_supported``) also says yes for plain AVX-512, so
    it cannot be the test."""
    try:
        import torch

        return bool(torch.cpu._is_avx512_bf16_supported() or torch.cpu._is_amx_tile_supported())
    except Exception:  # noqa: BLE001  (a torch without these private checks: fp32, the safe side)
        return False


EXTRACTORS = ("cnn", "cnn2")
CLASSIFIERS = ("frame", "lstm")
LR_SCHEDULES = ("cosine", "constant")


@PreTrainedConfig.register_subclass("lhi")
@dataclass
class LHIConfig(PreTrainedConfig):
    """Configuration for :class:`~lerobot_lhi.policy.modeling_lhi.LHIPolicy`.

    Args:
        stage: "insertion" (stage 1) or "recovery" (stage 2: freeze extractor + insertion module, train sub-modules).
        extractor: "cnn" (baseline 6-layer CNN on channel-concatenated stereo) or "cnn2" (CNN²).
        classifier: "frame" (baseline one-frame classifier) or "lstm" (proposed, over the last ``lstm_window``).
        lstm_window: T, the number of frames the LSTM classifier sees (paper: 5 in §4.4, 10 in §4.6).
        use_reference_images: concatenate the no-wire reference images (L^-1, R^-1) to the current ones (§4.6).
        use_submodules: run Algorithm 3 with the sub-modules at inference. None = auto (True iff stage="recovery"),
            so a stage-1 checkpoint is evaluated "without sub-modules" (Tables 1 and 4 first rows).
        recovery_threshold: c_th of Algorithm 3 (``--policy.recovery_threshold=0.7`` in lerobot-eval).
        min_recovery_steps: [OURS] when the classifier fires, k = max(min_recovery_steps, round(k_hat)).
        trigger_min_frames: [OURS] fire only after this many consecutive frames with p > c_th (counted outside
            recoveries); default 1 = the paper's rule, one frame above the threshold.
        trigger_refractory_steps: [OURS] no trigger during the first N steps after a recovery ends (the retry's
            approach); default 0 = the paper's rule.
        lstm_require_full_window: [OURS] if True the LSTM classifier cannot fire until T frames are in its
            history; default False = partial windows, exactly as trained.
        v_max: action scale in mm/s (actions are regressed as action / v_max); the env's velocity limit is 20 mm/s.
        recovery_steps_scale: the step predictor regresses k / recovery_steps_scale.
        stage2_feature_cache: stage 2 only. The extractor is frozen, so its features are computed once for every
            frame of the training dataset (at the first forward) and the LSTM windows are gathered from that cache by
            the batch's ``index``: the data loader then reads single frames instead of T-frame windows (which are
            data-bound at ~60-100 items/s, measured). False = classic ``observation_delta_indices`` windows.
    """

    # --- the paper's switches
    stage: str = "insertion"
    extractor: str = "cnn2"
    classifier: str = "lstm"
    lstm_window: int = 5
    use_reference_images: bool = False
    # [OURS] what is concatenated to each current image when use_reference_images: "difference" (L - L^-1, where
    # only the wire survives) or "image" (L^-1 itself). CNN² max-pools before its first conv, so it cannot form the
    # pixel difference itself; measured in the quick reproduction: see README.
    reference_mode: str = "difference"
    use_submodules: bool | None = None
    # [OURS] the parallax ablation: false feeds the left eye to both pathways (and both halves of the baseline's
    # channel stack), same architecture and parameter count, no stereo disparity
    stereo: bool = True

    # --- Algorithm 3
    recovery_threshold: float = 0.5
    min_recovery_steps: int = 1
    lstm_require_full_window: bool = False
    trigger_min_frames: int = 1
    trigger_refractory_steps: int = 0

    # [OURS] append one JSON line per select_action step ({"episode", "t", "p", "k", "k_left", "o_step",
    # "triggered", "recovery"}, one list entry per env) to this file: Fig. 13-style traces from lerobot-eval
    # (``--policy.trace_path=out/trace.jsonl``); None = off. In-process callers can read policy.step_history.
    trace_path: str | None = None

    n_obs_steps: int = 1
    # lerobot's AMP switch: lerobot-train then trains under bf16 autocast (CPU). "auto" (the default) resolves when
    # the config is built, on the machine that runs it: on where the CPU has native bf16, measured ~1.4x (CNN2) /
    # ~2x (CNN) faster stage-1 steps at equal held-out RMSE (0.82 vs 0.83 mm/s, CNN2, 150 steps). A saved config
    # keeps "auto", so a checkpoint trained on one machine does not carry that machine's answer to another.
    # Inference (select_action), the frozen extractor's feature cache and the stage-2 loss always run in float32
    # (faster at batch 1 and deterministic), whatever the caller's autocast.
    use_amp: bool | str = "auto"

    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.IDENTITY,
            "STATE": NormalizationMode.IDENTITY,
            "ACTION": NormalizationMode.IDENTITY,
        }
    )

    # --- architecture (docs/MODEL.md §2-3)
    feature_dim: int = 256
    cnn2_channels: tuple[int, ...] = (12, 24, 40)
    cnn2_kernel: int = 5
    cnn2_strides: tuple[int, ...] = (2, 2, 1)
    cnn2_head_channels: tuple[int, ...] = (128, 64, 16)
    cnn2_scales: tuple[int, ...] = (1, 3, 5)
    cnn2_diff_every_layer: bool = True
    cnn2_merge: str = "concat"
    cnn2_batchnorm: bool = False
    cnn_channels: tuple[int, ...] = (32, 32, 64, 64, 128, 128)
    cnn_kernels: tuple[int, ...] = (5, 3, 3, 3, 3, 3)
    cnn_strides: tuple[int, ...] = (2, 1, 2, 1, 2, 1)
    cnn_pool: str = "flatten"
    action_hidden_dim: int = 128
    classifier_hidden_dim: int = 64
    lstm_hidden_dim: int = 128
    step_hidden_dim: int = 64
    image_offset: float = 0.5  # pixels enter as x - image_offset
    channels_last: bool = True  # NHWC activations in the extractors (same values, faster on a CPU)

    # --- scales / losses
    v_max: float = V_MAX_MM_S
    recovery_steps_scale: float = 20.0
    recovery_loss_weight: float = 1.0
    classifier_loss_weight: float = 1.0
    step_loss_weight: float = 1.0
    pos_weight: float | None = None  # None: N_neg / N_pos from the dataset stats of observation.intervention
    max_pos_weight: float = 50.0

    # --- stage-2 data path
    stage2_feature_cache: bool = True
    cache_video_backend: str = "pyav"
    cache_batch_size: int = 128

    # --- training presets: Adam and batch 32 as in the paper. The paper's lrs (1e-6 stage 1, 1e-5 / 1e-4 stage 2)
    # are for ~60k steps on its real data; with this project's budget (hundreds to a few thousand steps) they do not
    # converge. Measured (lower is better; single seed):
    #  * bundled scene, 40 manual + 40 LHI oracle episodes at 64 px, lerobot-train + lerobot-lhi validate on
    #    the last 4 episodes: stage 1 CNN2, 300 steps: val RMSE 0.0937 (lr 3e-4) / 0.0847 (1e-3);
    #    stage 2 CNN2 + LSTM5, 300 steps: val loss 1.264 / 1.136 / 0.856 / 0.964 (acc 0.47 / 0.49 / 0.87 / 0.51) at
    #    lr 3e-4 / 1e-3 / 3e-3 / 1e-2
    #  * synthetic stereo scene (benchmarks/bench_policy.py --only lr): stage 1, 150 steps: val RMSE 6.39 / 1.27 /
    #    0.82 / 0.87 / 1.20 mm/s at lr 1e-5 / 1e-4 / 3e-4 / 1e-3 / 3e-3; stage 2 (frame clf), 300 steps: val loss
    #    1.44 / 0.52 / 0.28 / 0.17 / 0.10 at the same lrs
    optimizer_lr: float = 1e-3
    optimizer_lr_recovery: float = 3e-3
    optimizer_weight_decay: float = 0.0
    optimizer_grad_clip_norm: float = 10.0
    # the learning-rate schedule: "cosine" (linear warm-up over lr_warmup_steps, then cosine decay to zero at
    # lr_decay_steps, None = the run's --steps; a checkpoint keeps lr_decay_steps, so pass it again when a
    # fine-tuning run has other --steps) or "constant"
    lr_schedule: str = "cosine"
    lr_warmup_steps: int = 0
    lr_decay_steps: int | None = None

    def __post_init__(self):
        self._use_amp_setting = self.use_amp
        if self.use_amp == "auto":
            self.use_amp = fast_cpu_bf16()
        elif not isinstance(self.use_amp, bool):
            raise ValueError(f"use_amp must be true, false or 'auto', got {self.use_amp!r}")
        super().__post_init__()
        if self.stage not in STAGES:
            raise ValueError(f"stage must be one of {STAGES}, got {self.stage!r}")
        if self.extractor not in EXTRACTORS:
            raise ValueError(f"extractor must be one of {EXTRACTORS}, got {self.extractor!r}")
        if self.classifier not in CLASSIFIERS:
            raise ValueError(f"classifier must be one of {CLASSIFIERS}, got {self.classifier!r}")
        if self.reference_mode not in ("difference", "image"):
            raise ValueError(f"reference_mode must be 'difference' or 'image', got {self.reference_mode!r}")
        if self.lstm_window < 1:
            raise ValueError(f"lstm_window must be >= 1, got {self.lstm_window}")
        if self.lr_schedule not in LR_SCHEDULES:
            raise ValueError(f"lr_schedule must be one of {LR_SCHEDULES}, got {self.lr_schedule!r}")
        if self.lr_warmup_steps < 0 or (self.lr_decay_steps is not None and self.lr_decay_steps <= self.lr_warmup_steps):
            raise ValueError(f"need 0 <= lr_warmup_steps < lr_decay_steps, got {self.lr_warmup_steps} and "
                             f"{self.lr_decay_steps}")
        if self.trigger_min_frames < 1:
            raise ValueError(f"trigger_min_frames must be >= 1, got {self.trigger_min_frames}")
        if self.trigger_refractory_steps < 0:
            raise ValueError(f"trigger_refractory_steps must be >= 0, got {self.trigger_refractory_steps}")
        if self.n_obs_steps != 1:
            raise ValueError("LHI keeps its own frame history: n_obs_steps must be 1 (use lstm_window)")

    def _save_pretrained(self, save_directory) -> None:
        resolved, self.use_amp = self.use_amp, self._use_amp_setting  # save "auto", not this machine's answer
        try:
            super()._save_pretrained(save_directory)
        finally:
            self.use_amp = resolved

    @property
    def submodules_enabled(self) -> bool:
        return self.stage == "recovery" if self.use_submodules is None else bool(self.use_submodules)

    @property
    def image_keys(self) -> tuple[str, ...]:
        return (LEFT, RIGHT, LEFT_REF, RIGHT_REF) if self.use_reference_images else (LEFT, RIGHT)

    @property
    def uses_delta_window(self) -> bool:
        return self.stage == "recovery" and self.classifier == "lstm" and not self.stage2_feature_cache

    @property
    def unread_training_cameras(self) -> tuple[str, ...]:
        """Cameras that training batches need not carry: stage 2 with the feature table reads every frame's
        feature by its ``index`` (the table encodes the frames itself), so decoding them per sample is wasted.
        ``lerobot_compat.unread_training_images`` drops them from lerobot-train's datasets."""
        return self.image_keys if self.stage == "recovery" and self.stage2_feature_cache else ()

    def get_optimizer_preset(self) -> AdamConfig:
        lr = self.optimizer_lr if self.stage == "insertion" else self.optimizer_lr_recovery
        return AdamConfig(lr=lr, weight_decay=self.optimizer_weight_decay, grad_clip_norm=self.optimizer_grad_clip_norm)

    def get_scheduler_preset(self) -> CosineToZeroSchedulerConfig | None:
        if self.lr_schedule == "constant":
            return None
        return CosineToZeroSchedulerConfig(num_warmup_steps=self.lr_warmup_steps, num_decay_steps=self.lr_decay_steps)

    def validate_features(self, dataset_features: dict | None = None) -> None:
        """Fail early, naming the missing key. Called by the policy's ``__init__`` (lerobot does not call it).

        ``dataset_features`` (the training dataset's ``meta.features``) when training: the cameras must be in the
        dataset and, in stage 2, the labels too. Without it (lerobot-eval) the cameras must be in input_features.
        Label columns and unused reference cameras are removed from ``input_features`` (they are not inputs).
        """
        feats = self.input_features or {}
        for key in self.image_keys:
            present = key in dataset_features if dataset_features is not None else key in feats
            if not present:
                hint = " (use_reference_images=True needs the no-wire reference images)" if "ref" in key else ""
                raise ValueError(f"LHI policy: required feature '{key}' is missing from the "
                                 f"{'dataset' if dataset_features is not None else 'input features'}{hint}.")
        shapes = {key: tuple(feats[key].shape) for key in self.image_keys if key in feats}
        if len(set(shapes.values())) > 1:
            raise ValueError(f"LHI policy: every camera must have the same (C, H, W) shape, got {shapes}.")
        if self.stage == "recovery" and dataset_features is not None:
            for key in (INTERVENTION, RECOVERY_STEPS, ACTION):
                if key not in dataset_features:
                    raise ValueError(f"LHI policy stage='recovery' needs the label column '{key}' in the dataset "
                                     "(record it in LHI mode).")
        if self.stage == "insertion" and dataset_features is not None and ACTION not in dataset_features:
            raise ValueError(f"LHI policy stage='insertion' needs '{ACTION}' in the dataset.")
        if self.input_features:
            for key in LABEL_KEYS:
                self.input_features.pop(key, None)
            if not self.use_reference_images:
                for key in (LEFT_REF, RIGHT_REF):
                    self.input_features.pop(key, None)

    @property
    def observation_delta_indices(self) -> list[int] | None:
        return list(range(1 - self.lstm_window, 1)) if self.uses_delta_window else None

    @property
    def action_delta_indices(self) -> None:
        return None

    @property
    def reward_delta_indices(self) -> None:
        return None
