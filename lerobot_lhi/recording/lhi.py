"""Algorithm 2 (LHI, semi-autonomous mode): a weak policy drives; the operator's button takes over and labels.

Per control step t (paper Alg. 2 lines 7-19): the stereo pair; the operator's command ``v_t`` and button ``b_t``;
the weak model's insertion action ``o_ins = π_weak(L_t, R_t)`` (computed at every step); if ``b_t`` the robot
executes ``v_t`` and the frame is labelled ``c_t = 1`` (recovery), otherwise it executes ``o_ins`` with
``c_t = 0``. Stored: ``action = v_t`` (the operator's command: its recovery action while pressed, its insertion
command otherwise), ``observation.executed_action``, ``observation.policy_action = o_ins``,
``observation.intervention = c_t`` / ``intervention`` and, at the end of the episode (line 23),
``observation.recovery_steps`` (labels.py: steps remaining in each intervention segment).

The weak model is any LeRobot policy checkpoint (``--policy.path``): loaded with lerobot's ``make_policy`` and
``make_pre_post_processors`` exactly as ``lerobot-eval`` does, and fed observations converted by
``lerobot.envs.utils.preprocess_observation`` (pixels.<cam> → observation.images.<cam>, agent_pos →
observation.state, HWC uint8 → CHW float in [0, 1], batch of 1).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lerobot_lhi.errors import check_checkpoint
from lerobot_lhi.recording import features as F
from lerobot_lhi.recording.labels import intervention_segments, recovery_steps
from lerobot_lhi.recording.root import RecordingError

logger = logging.getLogger(__name__)


@dataclass
class _EnvFeatures:
    """The two attributes of an EnvConfig that ``lerobot.envs.utils.env_to_policy_features`` reads."""

    features: dict
    features_map: dict


def env_policy_features(image_size: int, camera_names: tuple[str, ...]) -> _EnvFeatures:
    """What the scene gives a policy, in LeRobot's env-feature form (visual shapes HWC, as EnvConfigs declare)."""
    from lerobot.configs.types import FeatureType, PolicyFeature

    feats = {
        F.IMAGE_PREFIX + c: PolicyFeature(type=FeatureType.VISUAL, shape=(image_size, image_size, 3))
        for c in camera_names
    }
    feats[F.STATE] = PolicyFeature(type=FeatureType.STATE, shape=(3,))
    feats[F.ACTION] = PolicyFeature(type=FeatureType.ACTION, shape=(3,))
    return _EnvFeatures(features=feats, features_map={k: k for k in feats})


def _scene_env_config(image_size: int, camera_names: tuple[str, ...]):
    """The scene's own EnvConfig (what ``lerobot-eval --env.type=wire_insertion`` uses), else an equivalent."""
    try:
        from lerobot_lhi.env.lerobot_env import WireInsertionEnvConfig
    except ImportError:  # pragma: no cover
        return env_policy_features(image_size, camera_names)
    cfg = WireInsertionEnvConfig(image_size=image_size, reference_images=F.REF_CAMERAS[0] in camera_names)
    if set(cfg.features_map.values()) != set(env_policy_features(image_size, camera_names).features):
        return env_policy_features(image_size, camera_names)
    return cfg


def check_policy_inputs(
    input_features: dict, output_features: dict, image_size: int, camera_names: tuple[str, ...], path: str
) -> None:
    """Raise :class:`RecordingError` naming every policy input the scene cannot provide (or with a wrong shape)."""
    provided = {F.IMAGE_PREFIX + c: (3, image_size, image_size) for c in camera_names}
    provided[F.STATE] = (3,)
    problems = []
    for key, ft in input_features.items():
        if key in F.LABEL_KEYS:
            continue  # label columns a policy may have kept in its config; never fed at inference
        shape = tuple(ft.shape)
        if key not in provided:
            problems.append(
                f"{key} {shape} is not produced by the scene (it gives: {', '.join(sorted(provided))})"
            )
        elif shape != provided[key]:
            problems.append(f"{key} expects shape {shape}, the scene gives {provided[key]}")
    for key, ft in output_features.items():
        if key == F.ACTION and tuple(ft.shape) != (3,):
            problems.append(f"{key} has shape {tuple(ft.shape)}, the scene takes a 3-D tip velocity (mm/s)")
    if problems:
        raise RecordingError(
            f"--policy.path={path}: the weak policy's inputs do not match the scene "
            f"(--image_size={image_size}, cameras {list(camera_names)}): " + "; ".join(problems)
        )


class WeakPolicy:
    """``o_ins = π_weak(obs)`` for one env: a LeRobot checkpoint plus its pre/post-processors."""

    def __init__(
        self,
        path: str | Path,
        image_size: int,
        camera_names: tuple[str, ...],
        device: str = "cpu",
        threads: int | None = None,
    ):
        """``threads``: torch's intra-op threads for this process (None: torch's default)."""
        import torch
        from lerobot.configs.policies import PreTrainedConfig
        from lerobot.policies import make_policy, make_pre_post_processors
        from lerobot.utils.import_utils import register_third_party_plugins

        register_third_party_plugins()  # as lerobot-eval does: --policy.type=lhi and other plugins' policies
        if threads is not None:
            torch.set_num_threads(threads)

        path = str(path)
        if not (Path(path) / "config.json").exists():
            raise RecordingError(
                f"--policy.path={path}: no config.json there (expected a LeRobot policy checkpoint)"
            )
        cfg = PreTrainedConfig.from_pretrained(path)
        cfg.pretrained_path = Path(path)
        cfg.device = device
        check_policy_inputs(cfg.input_features, cfg.output_features, image_size, camera_names, path)
        env_cfg = _scene_env_config(image_size, camera_names)
        try:
            self.policy = make_policy(cfg, env_cfg=env_cfg)
        # a download it cannot make (URLError is an OSError: an ACT config.json beside other weights fetches its
        # backbone), weights of another shape than config.json says (load_state_dict's RuntimeError)
        except (OSError, RuntimeError) as e:
            first = (str(e).strip().splitlines() or [type(e).__name__])[0][:300]
            raise RecordingError(
                f"--policy.path={path}: the {cfg.type!r} policy its config.json describes cannot be built from "
                f"this checkpoint ({type(e).__name__}: {first})",
                fix="config.json and model.safetensors must come from the same lerobot-train run: copy the "
                "checkpoint folder again, or use another",
            ) from None
        self.policy.eval()
        self.preprocessor, self.postprocessor = make_pre_post_processors(
            policy_cfg=cfg,
            pretrained_path=path,
            preprocessor_overrides={"device_processor": {"device": device}},
        )
        self.env_preprocessor = self.env_postprocessor = None
        if hasattr(env_cfg, "get_env_processors"):  # the scene's EnvConfig: exactly lerobot-eval's pipeline
            from lerobot.envs.factory import make_env_pre_post_processors

            self.env_preprocessor, self.env_postprocessor = make_env_pre_post_processors(env_cfg, cfg)
        self.input_keys = set(cfg.input_features)
        self.path, self.device = path, device
        self._warm_up(image_size, camera_names)

    def _warm_up(self, image_size: int, camera_names: tuple[str, ...]) -> None:
        """One forward on a blank observation before any episode: a process's first forward costs more than the
        others (torch's allocations and kernel choices), and a person's loop must not pay it on its clock. Torch's
        random state is kept and the policy reset, so the episodes' actions are those without it."""
        import torch

        blank = np.zeros((image_size, image_size, 3), np.uint8)
        obs = {"pixels": {c: blank for c in camera_names}, "agent_pos": np.zeros(3, np.float32)}
        kind = torch.device(self.device).type
        # the CPU's generator, and the accelerator's where the policy runs on one
        fork = {"devices": []} if kind == "cpu" else {"device_type": kind}
        with torch.random.fork_rng(**fork):
            self(obs)
        self.reset()

    def reset(self) -> None:
        self.policy.reset()

    def __call__(self, obs: dict) -> np.ndarray:
        import torch
        from lerobot.envs.utils import preprocess_observation

        batch = preprocess_observation(obs)
        batch = {k: v for k, v in batch.items() if k in self.input_keys}
        batch["task"] = [F.TASK]
        if self.env_preprocessor is not None:
            batch = self.env_preprocessor(batch)
        batch = self.preprocessor(batch)
        with torch.inference_mode():
            action = self.policy.select_action(batch)
        action = self.postprocessor(action)
        if self.env_postprocessor is not None:
            action = self.env_postprocessor({F.ACTION: action})[F.ACTION]
        return action.to("cpu").numpy().reshape(-1)[:3].astype(np.float32)


class LHI:
    """Algorithm 2's tick (:func:`~lerobot_lhi.recording.episode.record_episode` runs it): the weak model's
    ``o_ins`` drives unless the button is held; then the operator's ``v_t`` does and the frame is labelled
    ``c_t = 1``; at the episode's end the recovery steps (line 23)."""

    button = True

    def __init__(self, cfg):
        """``cfg``: a :class:`~lerobot_lhi.recording.record.RecordConfig`; its ``--policy.path`` is checked here,
        before anything is built, and loaded by :meth:`load`."""
        if not cfg.policy.path:
            raise RecordingError(
                "--mode=lhi needs the weak model: --policy.path=<LeRobot policy checkpoint folder>"
            )
        check_checkpoint(cfg.policy.path, error=RecordingError)
        self.options = cfg.policy
        self.weak: WeakPolicy | None = None

    @staticmethod
    def oracle(cfg):
        """The scripted operator of this mode: the oracle watching, pressing on ``--lhi_trigger``."""
        from lerobot_lhi.operators.watch import WatchOracle

        return WatchOracle(cfg.lhi_trigger)

    def load(self, source) -> None:
        """The weak model, for what ``source`` gives (its image size and cameras)."""
        self.weak = WeakPolicy(
            self.options.path,
            source.image_size,
            source.cams,
            device=self.options.device,
            threads=self.options.threads,
        )

    def reset(self, seed: int) -> None:
        self.weak.reset()

    def drive(self, clip, obs, v: np.ndarray, button: bool):  # Alg. 2 lines 10-17
        o_ins = clip(self.weak(obs))
        return (v if button else o_ins), o_ins, (0.0, 0.0), button

    def finish(self, result, labels, recorder) -> None:
        result.interventions = len(intervention_segments(labels))
        result.intervention_frames = int(sum(labels))
        if recorder is not None:
            recorder.set_episode_column(F.RECOVERY_STEPS, recovery_steps(labels).reshape(-1, 1))
