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

from lerobot_lhi.operators.base import Operator, OperatorCommand
from lerobot_lhi.recording import features as F
from lerobot_lhi.recording.labels import intervention_segments, recovery_steps
from lerobot_lhi.recording.manual import EpisodeResult, _clip, record_episode
from lerobot_lhi.recording.writer import RecordingError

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

    def __init__(self, path: str | Path, image_size: int, camera_names: tuple[str, ...], device: str = "cpu"):
        from lerobot.configs.policies import PreTrainedConfig
        from lerobot.policies import make_policy, make_pre_post_processors
        from lerobot.utils.import_utils import register_third_party_plugins

        register_third_party_plugins()  # as lerobot-eval does: --policy.type=lhi and other plugins' policies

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
        self.path = path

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


LHI_TRIGGERS = ("failure", "imminent", "mixed")
# OracleOperator overrides that make it press only once a failure pattern has happened (paper §3.4: "if the weak
# model falls into errors like Fig. 5, the operator intervenes"): no early warning by distance, bend or force.
_FAILURE_ONLY = {"warn_distance": -1e9, "warn_bend_deg": 90.0, "warn_force": 1e9}


class WatchOracle(Operator):
    """The scene's oracle in watch mode with a choice of *when* it presses the intervention button.

    ``failure``: when a failure pattern has happened (wire outside the hole, or bent on the face); ``imminent``:
    the oracle's own early warning (near the face and off the hole's line, or early bending / face force);
    ``mixed``: one of the two per episode, drawn from the episode seed. ``trigger_used`` tells which one the
    current episode uses (the episode's summary has it as ``trigger``).
    """

    def __init__(self, trigger: str = "failure", **oracle_kwargs):
        from lerobot_lhi.operators.oracle import OracleOperator

        if trigger not in LHI_TRIGGERS:
            raise RecordingError(f"--lhi_trigger must be one of {LHI_TRIGGERS}, got {trigger!r}")
        self.trigger = trigger
        self._ops = {
            "failure": OracleOperator(watch=True, **{**_FAILURE_ONLY, **oracle_kwargs}),
            "imminent": OracleOperator(watch=True, **oracle_kwargs),
        }
        self.trigger_used = "failure" if trigger == "mixed" else trigger

    def reset(self, seed: int | None = None) -> None:
        if self.trigger == "mixed":
            rng = np.random.default_rng(np.random.SeedSequence([int(seed or 0), 2]))
            self.trigger_used = "failure" if rng.random() < 0.5 else "imminent"
        self._ops[self.trigger_used].reset(seed)

    def act(self, observation, state=None) -> OperatorCommand:
        return self._ops[self.trigger_used].act(observation, state)

    def episode_info(self) -> dict:
        return {"trigger": self.trigger_used}


def record_lhi_episode(
    env,
    operator,
    weak_policy,
    recorder,
    seed: int,
    camera_names: tuple[str, ...] = F.CAMERAS + F.REF_CAMERAS,
    on_step=None,
) -> EpisodeResult:
    """Record one Algorithm-2 episode (``recorder=None`` only runs it) and commit it; same seed → same episode."""
    weak_policy.reset()

    def switched(obs, v, button):  # Alg. 2 lines 10-17: the button hands the robot to the operator
        o_ins = _clip(env, weak_policy(obs))
        return (v if button else o_ins), o_ins, (0.0, 0.0), button

    result, labels = record_episode(env, operator, recorder, seed, switched, camera_names, on_step)
    result.interventions = len(intervention_segments(labels))
    result.intervention_frames = int(sum(labels))
    if recorder is not None:
        recorder.set_episode_column(F.RECOVERY_STEPS, recovery_steps(labels).reshape(-1, 1))
        recorder.save_episode()
    return result
