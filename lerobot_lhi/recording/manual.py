"""Algorithm 1 (manual mode): the operator inserts; a rotation ``M_t`` from triangular noise deflects the command.

Per control step t (paper Alg. 1 lines 7-14): get the stereo pair (the env's observation), the operator's command
``v_t``, the noise angles (α_t, β_t) → ``M_t``; execute ``ṽ_t = M_t v_t`` (clipped to the action box); store the
frame with the clean label ``action = v_t``, plus ``observation.executed_action = ṽ_t`` and
``observation.noise_angles = (α_t, β_t)``. The start ``p_home + p_noise`` is drawn by the env's ``reset(seed)``;
the episode ends when the env terminates (gripper x ≥ p_end) or truncates (timeout).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from lerobot_lhi.operators.noise import RotationNoise
from lerobot_lhi.operators.rollout import rollout
from lerobot_lhi.recording import features as F


@dataclass
class EpisodeResult:
    """What one recorded episode did (for the end summary and tests)."""

    seed: int
    frames: int = 0
    success: bool = False
    failure: str | None = None
    outside_hole: bool = False  # failure pattern 1 seen at any step
    wire_bent: bool = False  # failure pattern 2 seen at any step
    interventions: int = 0  # intervention segments (LHI)
    intervention_frames: int = 0
    noise_events: int = 0  # triangular events started (α + β, manual)
    noisy: bool = False
    extra: dict = field(default_factory=dict)


def derive_seed(seed: int, stream: int) -> np.random.Generator:
    """Independent generator per consumer (env/operator/noise) from one episode seed."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(stream)]))


def make_frame(
    obs: dict,
    *,
    action,
    executed,
    policy_action,
    angles,
    c: bool,
    reward: float,
    done: bool,
    success: bool,
    camera_names: tuple[str, ...],
) -> dict:
    """One dataset frame in the contract's schema (``observation.recovery_steps`` is filled at episode end)."""
    frame = {F.IMAGE_PREFIX + cam: obs["pixels"][cam] for cam in camera_names}
    frame.update(
        {
            F.STATE: np.asarray(obs["agent_pos"], dtype=np.float32).reshape(3),
            F.ACTION: np.asarray(action, dtype=np.float32).reshape(3),
            F.EXECUTED_ACTION: np.asarray(executed, dtype=np.float32).reshape(3),
            F.POLICY_ACTION: np.asarray(policy_action, dtype=np.float32).reshape(3),
            F.NOISE_ANGLES: np.asarray(angles, dtype=np.float32).reshape(2),
            F.INTERVENTION_LABEL: np.array([1.0 if c else 0.0], dtype=np.float32),
            F.RECOVERY_STEPS: np.zeros(1, dtype=np.float32),
            F.INTERVENTION: np.array([bool(c)]),
            F.REWARD: np.array([reward], dtype=np.float32),
            F.DONE: np.array([bool(done)]),
            F.SUCCESS: np.array([bool(success)]),
        }
    )
    return frame


def _clip(env, v: np.ndarray) -> np.ndarray:
    space = env.action_space
    return np.clip(v, space.low, space.high).astype(np.float32)


def track_patterns(result: EpisodeResult, info: dict) -> None:
    """Note in ``result`` the failure patterns a step's ``info`` reports (the env's, or the sim robot's)."""
    result.outside_hole |= bool(info.get("outside_hole", False) or info.get("ever_outside_hole", False))
    result.wire_bent |= bool(info.get("wire_bent", False) or info.get("ever_wire_bent", False))


def record_episode(
    env, operator, recorder, seed: int, command, camera_names: tuple[str, ...], on_step=None
) -> tuple[EpisodeResult, list[bool]]:
    """What Algorithms 1 and 2 share, on the project's one episode loop (:func:`~lerobot_lhi.operators.rollout.
    rollout`): the operator's command ``v_t`` (clipped to the action box) goes to ``command(obs, v_t, button)``,
    which decides what moves the robot and returns ``(executed, policy_action, angles, c_t)``; each step is stored
    as a frame. Returns the episode's result and its labels ``c_t``; saving the episode is the caller's (LHI adds
    labels first)."""
    result = EpisodeResult(seed=int(seed))
    labels: list[bool] = []

    def drive(obs, cmd):
        v = _clip(env, np.asarray(cmd.velocity, dtype=np.float32).reshape(3))
        v_exec, policy_action, angles, c = command(obs, v, bool(cmd.intervention))
        return v_exec, (v, policy_action, angles, c)

    info: dict = {}
    for step in rollout(env, operator, int(seed), drive=drive):
        v, policy_action, angles, c = step.extra
        info = step.info
        success = bool(info.get("is_success", False)) and step.done
        track_patterns(result, info)
        if recorder is not None:
            recorder.add_frame(
                make_frame(
                    step.obs,
                    action=v,
                    executed=step.action,
                    policy_action=policy_action,
                    angles=angles,
                    c=c,
                    reward=1.0 if success else 0.0,
                    done=step.done,
                    success=success,
                    camera_names=camera_names,
                )
            )
        labels.append(c)
        result.frames += 1
        if on_step is not None:
            on_step()
    result.success = bool(info.get("is_success", False))
    result.failure = info.get("failure")
    result.extra.update(operator.episode_info())
    return result, labels


def record_manual_episode(
    env,
    operator,
    noise: RotationNoise,
    recorder,
    seed: int,
    camera_names: tuple[str, ...] = F.CAMERAS + F.REF_CAMERAS,
    on_step=None,
) -> EpisodeResult:
    """Record one Algorithm-1 episode into ``recorder`` (a :class:`~lerobot_lhi.recording.writer.DatasetRecorder`,
    or ``None`` to only run it) and commit it. Same ``seed`` → same episode (env, operator and noise are seeded
    from it)."""
    noise.reset(derive_seed(seed, 1))

    def rotated(obs, v, button):  # ṽ_t = M_t v_t; the button means nothing in manual mode
        v_rot, angles = noise.apply(v)
        return _clip(env, v_rot), np.zeros(3), angles, False

    result, _ = record_episode(env, operator, recorder, seed, rotated, camera_names, on_step)
    result.noisy = noise.noisy_episode
    result.noise_events = noise.alpha.events + noise.beta.events
    if recorder is not None:
        recorder.save_episode()  # recovery_steps stay 0: no interventions in manual mode
    return result
