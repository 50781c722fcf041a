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

import math
import re
from dataclasses import dataclass, field

from lerobot.configs import NormalizationMode, PreTrainedConfig
from lerobot.optim import AdamConfig

from lerobot_lhi.contract import (
    ACTION,
    CAMERAS,
    IMAGE_PREFIX,
    INTERVENTION_LABEL as INTERVENTION,  # the policy's one intervention key: c_t, float
    LABEL_KEYS,
    RECOVERY_STEPS,
    REF_CAMERAS,
    REF_SUFFIX,
    V_MAX_MM_S,
)
from lerobot_lhi.errors import CHECKPOINT_CONFIG_FIX, CheckpointError, UserError, in_range, one_of
from lerobot_lhi.lerobot_compat.hooks import (  # noqa: F401  (fast_cpu_bf16: re-exported)
    SavesSettings,
    config_being_loaded,
    fast_cpu_bf16,
)
from lerobot_lhi.policy.schedule import CosineToZeroSchedulerConfig

# the recorder's cameras: the policy's image inputs where the features name no others
LEFT, RIGHT = (IMAGE_PREFIX + c for c in CAMERAS)
LEFT_REF, RIGHT_REF = (IMAGE_PREFIX + c for c in REF_CAMERAS)

STAGES = ("insertion", "recovery")
EXTRACTORS = ("cnn", "cnn2")
CLASSIFIERS = ("frame", "lstm")
LR_SCHEDULES = ("cosine", "constant")
REFERENCE_MODES = ("difference", "image")
CNN2_MERGES = ("concat", "add")
CNN_POOLS = ("flatten", "gap")
VIDEO_BACKENDS = ("pyav", "torchcodec")


def stereo_cameras(cameras: tuple[str, ...]) -> tuple[str, ...]:
    """The eyes among ``cameras`` (image feature keys, in feature order): every camera that is not another one's
    no-wire reference (``<camera>_ref``); the recorder's left and right where they are there, whatever else is."""
    eyes = tuple(k for k in cameras if not (k.endswith(REF_SUFFIX) and k.removesuffix(REF_SUFFIX) in cameras))
    return (LEFT, RIGHT) if LEFT in eyes and RIGHT in eyes else eyes


def uses_submodules(stage: str, use_submodules: bool | None) -> bool:
    """Algorithm 3 runs the sub-modules: as ``use_submodules`` says, or (None) iff the checkpoint is stage 2's;
    ``LHIConfig.submodules_enabled``, for a caller holding a config.json's fields."""
    return stage == "recovery" if use_submodules is None else bool(use_submodules)


def _real(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _as_checkpoints(e: UserError) -> UserError | CheckpointError:
    """A bad field named as the checkpoint's when its value came from a checkpoint's config.json (LeRobot's loader
    is parsing one: lerobot-eval, ``--policy.path``), with the file's path; as the flag the user passed otherwise."""
    source = config_being_loaded()
    fields = re.findall(r"--policy\.(\w+)", e.what)
    if source is None or not fields or any(name in source[1] for name in fields):
        return e
    config_json = f"{source[0].rstrip('/')}/config.json"
    what = f"{config_json}: {e.what.replace('--policy.', '')}"
    return CheckpointError(what, e.value, e.allowed, CHECKPOINT_CONFIG_FIX)


@PreTrainedConfig.register_subclass("lhi")
@dataclass
class LHIConfig(SavesSettings, PreTrainedConfig):
    """Configuration for :class:`~lerobot_lhi.policy.modeling_lhi.LHIPolicy` (docs/MODEL.md describes the model).

    Each field is a ``--policy.<field>`` flag; [OURS] marks a choice the paper does not make. A bad value is a
    :class:`~lerobot_lhi.errors.UserError` naming the flag, raised when the config is built; one read from a
    checkpoint's config.json is a :class:`~lerobot_lhi.errors.CheckpointError` naming that file and the field.

    Args:
        stage: "insertion" (stage 1: extractor + insertion module) or "recovery" (stage 2: extractor and insertion
            module frozen, the sub-modules trained).
        extractor: "cnn" (baseline 6-layer CNN on the channel-concatenated stereo pair) or "cnn2" (CNN²).
        classifier: "frame" (baseline one-frame classifier) or "lstm" (proposed, over the last ``lstm_window``).
        lstm_window: T >= 1, the frames the LSTM classifier sees (paper: 5 in §4.4, 10 in §4.6).
        use_reference_images: concatenate the no-wire reference images (L^-1, R^-1) to the current ones (§4.6).
        reference_mode: [OURS] what is concatenated with ``use_reference_images``: "difference" (L - L^-1, where only
            the wire survives; CNN² max-pools before its first conv, so it cannot form the pixel difference itself)
            or "image" (L^-1 itself).
        use_submodules: run Algorithm 3 with the sub-modules at inference. None = auto (True iff stage="recovery"),
            so a stage-1 checkpoint is evaluated "without sub-modules" (Tables 1 and 4 first rows).
        stereo: [OURS] the parallax ablation: False feeds the left eye to both pathways (and both halves of the
            baseline's channel stack): same architecture and parameter count, no stereo disparity.
        recovery_threshold: c_th of Algorithm 3, in (0, 1) (``--policy.recovery_threshold=0.7`` in lerobot-eval).
        min_recovery_steps: [OURS] >= 0; when the classifier fires, k = max(min_recovery_steps, round(k_hat)).
        trigger_min_frames: [OURS] fire only after this many consecutive frames with p > c_th (counted outside
            recoveries); 1 (default) = the paper's rule, one frame above the threshold.
        trigger_refractory_steps: [OURS] no trigger during the first N steps after a recovery ends (the retry's
            approach); 0 (default) = the paper's rule.
        lstm_require_full_window: [OURS] True: the LSTM classifier cannot fire until T frames are in its history;
            False (default): partial windows, exactly as trained.
        trace_path: [OURS] append one JSON line per ``select_action`` step ({"episode", "t", "p", "k", "k_left",
            "o_step", "triggered", "recovery"}, one list entry per env) to this file: Fig. 13-style traces from
            lerobot-eval. None = off; in-process callers can read ``policy.step_history``.
        n_obs_steps: LeRobot's observation history; must be 1 (the policy keeps its own, ``lstm_window``).
        use_amp: LeRobot's AMP switch (lerobot-train then trains under bf16 autocast): true, false or "auto" (the
            default), which resolves when the config is built, on the machine that runs it: on where the CPU has
            native bf16. A saved config keeps "auto". Inference, the frozen extractor's feature table and the
            stage-2 loss always run in float32, whatever the caller's autocast.
        normalization_mapping: LeRobot's normaliser, IDENTITY for every feature: pixels enter in [0, 1] and
            actions are divided by ``v_max`` inside the model (see the module docstring).
        feature_dim: width of the feature f_t the extractor gives every head (>= 1).
        batchnorm: [OURS] BatchNorm after every convolution of the extractor, the baseline's and CNN²'s alike (the
            paper names no normalisation for either; the CNN² authors' code has none): one setting for both networks,
            chosen on validation loss (docs/MODEL.md §2.3).
        dropout: [OURS] dropout probability on the extractor's dense-layer input, in [0, 1), both networks alike
            (the CNN² authors' code uses 0.5 there); 0 = none.
        cnn2_channels: CNN² block widths, one per block (positive integers).
        cnn2_kernel: CNN² convolution size (>= 1).
        cnn2_strides: CNN² CM-pooling strides, one per block (as many as ``cnn2_channels``).
        cnn2_head_channels: widths of CNN²'s merged head: a 3x3 valid conv, then 1x1 convs (positive integers).
        cnn2_scales: CNN² concentric pooling scales (odd integers >= 1).
        cnn2_diff_every_layer: CNN²'s parallax difference before every block (the paper) or only at the input
            (the official code).
        cnn2_merge: how CNN²'s pathways merge: "concat" (the official code) or "add" (the paper's figure).
        cnn_channels: baseline CNN widths, one per layer (positive integers).
        cnn_kernels: baseline CNN kernel sizes, one per layer (as many as ``cnn_channels``).
        cnn_strides: baseline CNN strides, one per layer (as many as ``cnn_channels``).
        cnn_pool: the baseline's last feature map to the FC layer: "flatten" or "gap" (global average pool).
        action_hidden_dim: hidden width of the insertion and recovery MLPs (>= 1).
        classifier_hidden_dim: hidden width of the one-frame classifier MLP (>= 1).
        lstm_hidden_dim: hidden size of the LSTM classifier (>= 1).
        step_hidden_dim: hidden width of the recovery-step predictor MLP (>= 1).
        image_offset: pixels enter the network as x - image_offset (x in [0, 1]).
        channels_last: NHWC activations in the extractors (the same values, faster on a CPU).
        v_max: action scale in mm/s (> 0): actions are regressed as action / v_max (the env's velocity limit).
        recovery_steps_scale: the step predictor regresses k / recovery_steps_scale (> 0).
        recovery_loss_weight: w_r of the stage-2 loss (>= 0).
        classifier_loss_weight: w_c of the stage-2 loss (>= 0).
        step_loss_weight: w_k of the stage-2 loss (>= 0).
        pos_weight: the BCE's positive weight (> 0); None: N_neg / N_pos from the dataset statistics of
            ``observation.intervention``, capped at ``max_pos_weight``.
        max_pos_weight: the cap of the derived ``pos_weight`` (>= 1).
        stage2_feature_cache: stage 2 only. The extractor is frozen, so its features are computed once for every
            frame of the training dataset (when the policy is made with it) and the LSTM windows are gathered from
            that table by the batch's ``index``: the data loader then reads single frames instead of T-frame windows
            (which are data-bound at ~60-100 items/s, measured). False: LeRobot's ``observation_delta_indices``
            windows.
        cache_video_backend: the video decoder that builds the feature table: "pyav" or "torchcodec".
        cache_batch_size: frames per extractor batch while the feature table is built (>= 1).
        optimizer_lr: Adam's learning rate in stage 1 (docs/MODEL.md §4: measured, not the paper's).
        optimizer_lr_recovery: Adam's learning rate in stage 2.
        optimizer_weight_decay: Adam's weight decay.
        optimizer_grad_clip_norm: the gradient-norm clip of lerobot-train.
        lr_schedule: "cosine" (linear warm-up over ``lr_warmup_steps``, then cosine decay to zero at
            ``lr_decay_steps``: LeRobot's ``cosine_annealing_with_warmup`` with its horizon pinned) or "constant".
        lr_warmup_steps: steps of linear warm-up of the cosine schedule.
        lr_decay_steps: the step at which the cosine schedule reaches zero; None = the run's ``--steps``. A
            checkpoint keeps it: pass it again when fine-tuning with other ``--steps``.
    """

    # --- the paper's switches
    stage: str = "insertion"
    extractor: str = "cnn2"
    classifier: str = "lstm"
    lstm_window: int = 5
    use_reference_images: bool = False
    reference_mode: str = "difference"
    use_submodules: bool | None = None
    stereo: bool = True

    # --- Algorithm 3
    recovery_threshold: float = 0.5
    min_recovery_steps: int = 1
    lstm_require_full_window: bool = False
    trigger_min_frames: int = 1
    trigger_refractory_steps: int = 0
    trace_path: str | None = None

    n_obs_steps: int = 1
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
    batchnorm: bool = True
    dropout: float = 0.0
    cnn2_channels: tuple[int, ...] = (12, 24, 40)
    cnn2_kernel: int = 5
    cnn2_strides: tuple[int, ...] = (2, 2, 1)
    cnn2_head_channels: tuple[int, ...] = (128, 64, 16)
    cnn2_scales: tuple[int, ...] = (1, 3, 5)
    cnn2_diff_every_layer: bool = True
    cnn2_merge: str = "concat"
    cnn_channels: tuple[int, ...] = (32, 32, 64, 64, 128, 128)
    cnn_kernels: tuple[int, ...] = (5, 3, 3, 3, 3, 3)
    cnn_strides: tuple[int, ...] = (2, 1, 2, 1, 2, 1)
    cnn_pool: str = "flatten"
    action_hidden_dim: int = 128
    classifier_hidden_dim: int = 64
    lstm_hidden_dim: int = 128
    step_hidden_dim: int = 64
    image_offset: float = 0.5
    channels_last: bool = True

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

    # --- training presets: Adam and batch 32 as in the paper; the learning rates as measured: docs/MODEL.md §4
    optimizer_lr: float = 1e-3
    optimizer_lr_recovery: float = 3e-3
    optimizer_weight_decay: float = 0.0
    optimizer_grad_clip_norm: float = 10.0
    lr_schedule: str = "cosine"
    lr_warmup_steps: int = 0
    lr_decay_steps: int | None = None

    def __post_init__(self):
        self._settings = {"use_amp": self.use_amp}  # saved as given: "auto", not this machine's answer
        try:
            if self.use_amp == "auto":
                self.use_amp = fast_cpu_bf16()
            elif not isinstance(self.use_amp, bool):
                raise UserError("--policy.use_amp", self.use_amp, "true, false or auto")
            super().__post_init__()
            self._validate()
        except UserError as e:
            raise _as_checkpoints(e) from None

    def _validate(self) -> None:
        """Every choice and range of the fields above, so that a bad value fails here, naming its flag, and not
        when the network is built or deep in a training step."""

        def flag(name: str) -> str:
            return f"--policy.{name}"

        for name, choices in (
            ("stage", STAGES),
            ("extractor", EXTRACTORS),
            ("classifier", CLASSIFIERS),
            ("reference_mode", REFERENCE_MODES),
            ("cnn2_merge", CNN2_MERGES),
            ("cnn_pool", CNN_POOLS),
            ("cache_video_backend", VIDEO_BACKENDS),
        ):
            one_of(flag(name), getattr(self, name), choices)
        for name in (
            "lstm_window",
            "feature_dim",
            "cnn2_kernel",
            "action_hidden_dim",
            "classifier_hidden_dim",
            "lstm_hidden_dim",
            "step_hidden_dim",
            "cache_batch_size",
        ):
            in_range(flag(name), getattr(self, name), 1, integer=True)
        in_range(flag("min_recovery_steps"), self.min_recovery_steps, 0, integer=True)
        in_range(flag("trigger_min_frames"), self.trigger_min_frames, 1, integer=True)
        in_range(flag("trigger_refractory_steps"), self.trigger_refractory_steps, 0, integer=True)
        if not (_real(self.recovery_threshold) and 0 < self.recovery_threshold < 1):
            raise UserError(
                flag("recovery_threshold"), self.recovery_threshold, "a probability strictly between 0 and 1"
            )
        # they divide or weigh: zero is no answer
        for name in ("v_max", "recovery_steps_scale", "pos_weight"):
            value = getattr(self, name)
            if not (value is None and name == "pos_weight" or _real(value) and value > 0):
                raise UserError(
                    flag(name), value, "a finite number > 0" + ", or null" * (name == "pos_weight")
                )
        for name in ("recovery_loss_weight", "classifier_loss_weight", "step_loss_weight"):
            in_range(flag(name), getattr(self, name), 0.0)
        in_range(flag("image_offset"), self.image_offset)
        if not (_real(self.dropout) and 0 <= self.dropout < 1):
            raise UserError(flag("dropout"), self.dropout, "a probability in [0, 1)")
        in_range(flag("max_pos_weight"), self.max_pos_weight, 1.0)
        for name in (
            "cnn2_channels",
            "cnn2_strides",
            "cnn2_head_channels",
            "cnn2_scales",
            "cnn_channels",
            "cnn_kernels",
            "cnn_strides",
        ):
            value = getattr(self, name)
            if not (
                isinstance(value, (tuple, list))
                and value
                and all(isinstance(v, int) and not isinstance(v, bool) and v >= 1 for v in value)
            ):
                raise UserError(flag(name), value, "a non-empty list of integers >= 1")
        if any(v % 2 == 0 for v in self.cnn2_scales):
            raise UserError(
                flag("cnn2_scales"), self.cnn2_scales, "odd integers (concentric windows share a centre)"
            )
        for group in (("cnn2_channels", "cnn2_strides"), ("cnn_channels", "cnn_kernels", "cnn_strides")):
            lengths = [len(getattr(self, name)) for name in group]
            if len(set(lengths)) > 1:
                raise UserError(
                    " / ".join(map(flag, group)) + " lengths", lengths, "one entry per layer in each"
                )
        one_of(flag("lr_schedule"), self.lr_schedule, LR_SCHEDULES)
        in_range(flag("lr_warmup_steps"), self.lr_warmup_steps, 0, integer=True)
        if self.lr_decay_steps is not None:
            in_range(flag("lr_decay_steps"), self.lr_decay_steps, self.lr_warmup_steps + 1, integer=True)
        if self.n_obs_steps != 1:
            raise UserError(
                flag("n_obs_steps"),
                self.n_obs_steps,
                "1",
                "the LHI policy keeps its own frame history: use --policy.lstm_window",
            )

    @property
    def submodules_enabled(self) -> bool:
        return uses_submodules(self.stage, self.use_submodules)

    @property
    def image_keys(self) -> tuple[str, ...]:
        """The cameras the model reads, in the order the extractor stacks them, from ``image_features`` (the input
        features LeRobot sets from the dataset or the env): the stereo pair (:func:`stereo_cameras`, the left eye
        first), then with ``use_reference_images`` their no-wire references (``<camera>_ref``). Before the features
        are set (lerobot-train asks while it builds its datasets), the recorder's cameras. ``validate_features``
        checks them."""
        pair = stereo_cameras(tuple(self.image_features) or (LEFT, RIGHT))[:2]
        return pair + tuple(k + REF_SUFFIX for k in pair) if self.use_reference_images else pair

    @property
    def uses_feature_table(self) -> bool:
        """Stage 2 reads its frozen features from the table the policy builds from the training dataset."""
        return self.stage == "recovery" and self.stage2_feature_cache

    @property
    def uses_delta_window(self) -> bool:
        return self.stage == "recovery" and self.classifier == "lstm" and not self.stage2_feature_cache

    @property
    def unread_training_cameras(self) -> tuple[str, ...]:
        """Cameras that training batches need not carry: stage 2 with the feature table reads every frame's
        feature by its ``index`` (the table encodes the frames itself), so decoding them per sample is wasted.
        ``lerobot_compat.unread_training_images`` (opt-in) drops them from lerobot-train's datasets."""
        return self.image_keys if self.uses_feature_table else ()

    def get_optimizer_preset(self) -> AdamConfig:
        lr = self.optimizer_lr if self.stage == "insertion" else self.optimizer_lr_recovery
        return AdamConfig(
            lr=lr, weight_decay=self.optimizer_weight_decay, grad_clip_norm=self.optimizer_grad_clip_norm
        )

    def get_scheduler_preset(self) -> CosineToZeroSchedulerConfig | None:
        if self.lr_schedule == "constant":
            return None
        return CosineToZeroSchedulerConfig(
            num_warmup_steps=self.lr_warmup_steps, num_decay_steps=self.lr_decay_steps
        )

    def validate_features(self, dataset_features: dict | None = None) -> None:
        """Fail early, naming the missing key. Called by the policy's ``__init__`` (lerobot does not call it).

        ``dataset_features`` (the training dataset's ``meta.features``) when training: the cameras must be in the
        dataset and, in stage 2, the labels too. Without it (lerobot-eval) the cameras must be in input_features.
        Label columns and unused reference cameras are removed from ``input_features`` (they are not inputs).
        """
        feats = self.input_features or {}
        eyes = stereo_cameras(tuple(self.image_features))
        if self.image_features and len(eyes) != 2:
            raise ValueError(
                f"LHI policy: the input features must have one stereo pair, two cameras besides their no-wire "
                f"references (<camera>{REF_SUFFIX}); they have {len(eyes)}: {', '.join(eyes) or 'none'}."
            )
        keys = self.image_keys
        for key in keys:
            present = key in dataset_features if dataset_features is not None else key in feats
            if not present:
                hint = (
                    " (use_reference_images=True needs the no-wire reference images)"
                    if key in keys[2:]
                    else ""
                )
                raise ValueError(
                    f"LHI policy: required feature '{key}' is missing from the "
                    f"{'dataset' if dataset_features is not None else 'input features'}{hint}."
                )
        shapes = {key: tuple(feats[key].shape) for key in keys if key in feats}
        if len(set(shapes.values())) > 1:
            raise ValueError(f"LHI policy: every camera must have the same (C, H, W) shape, got {shapes}.")
        if self.stage == "recovery" and dataset_features is not None:
            for key in (INTERVENTION, RECOVERY_STEPS, ACTION):
                if key not in dataset_features:
                    raise ValueError(
                        f"LHI policy stage='recovery' needs the label column '{key}' in the dataset "
                        "(record it in LHI mode)."
                    )
        if self.stage == "insertion" and dataset_features is not None and ACTION not in dataset_features:
            raise ValueError(f"LHI policy stage='insertion' needs '{ACTION}' in the dataset.")
        if self.input_features:
            for key in LABEL_KEYS:
                self.input_features.pop(key, None)
            if not self.use_reference_images:
                for key in keys:
                    self.input_features.pop(key + REF_SUFFIX, None)

    @property
    def observation_delta_indices(self) -> list[int] | None:
        return list(range(1 - self.lstm_window, 1)) if self.uses_delta_window else None

    @property
    def action_delta_indices(self) -> None:
        return None

    @property
    def reward_delta_indices(self) -> None:
        return None
