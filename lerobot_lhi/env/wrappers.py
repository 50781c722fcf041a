"""Wrappers of the scene's gymnasium env. Nothing here loads MuJoCo: ``gym.make`` applies them by name."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
from gymnasium.envs.registration import WrapperSpec

from lerobot_lhi.contract import Failure


class EpisodeOutcome(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """How each episode ended: the failure breakdown evaluations report, which lerobot-eval's ``eval_info.json``
    does not keep.

    - A truncation the env did not explain (the ``TimeLimit`` ran out) gets ``info["failure"] = "timeout"``.
    - With ``log_path``, every finished episode appends one JSON line to that file: ``{"seed", "success",
      "failure", "pullbacks", "steps", "lighting", "condition", "ever_outside_hole", "ever_wire_bent"}``, and with a
      perturbation ``"perturbation"``: its factor, level and the values drawn for the episode (with ``randomize``,
      ``"randomized"``: one such record per factor).

    ``gym.make("lerobot_lhi/WireInsertion-v0")`` applies it, without a log, right after the ``TimeLimit``;
    :func:`outcome_wrapper_spec` makes one that logs (``--env.outcome_log`` of lerobot-eval).
    """

    def __init__(self, env: gym.Env, log_path: str | None = None):
        gym.utils.RecordConstructorArgs.__init__(self, log_path=log_path)
        gym.Wrapper.__init__(self, env)
        self.log_path = log_path
        self._seed: int | None = None
        self._steps = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        self._seed, self._steps = seed, 0
        return self.env.reset(seed=seed, options=options)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._steps += 1
        if truncated and not terminated and info.get("failure") is None:
            info = {**info, "failure": Failure.TIMEOUT}
        if (terminated or truncated) and self.log_path:
            record = {
                "seed": self._seed,
                "success": bool(info["is_success"]),
                "failure": info["failure"],
                "pullbacks": info["pullbacks"],
                "steps": self._steps,
                "lighting": info["lighting"],
                "condition": self.get_wrapper_attr("condition"),
                "ever_outside_hole": bool(info["ever_outside_hole"]),
                "ever_wire_bent": bool(info["ever_wire_bent"]),
            }
            params = getattr(getattr(self.unwrapped, "world", None), "params", None)
            if getattr(params, "perturbation", None) is not None:
                record["perturbation"] = params.perturbation.summary()
            if getattr(params, "randomized", ()):
                record["randomized"] = [p.summary() for p in params.randomized]
            with open(self.log_path, "a") as f:
                f.write(json.dumps(record) + "\n")
        return obs, reward, terminated, truncated, info


def outcome_wrapper_spec(log_path: str | None = None) -> WrapperSpec:
    """:class:`EpisodeOutcome` as ``gym.register`` / ``EnvSpec.additional_wrappers`` name it."""
    return WrapperSpec("EpisodeOutcome", f"{__name__}:EpisodeOutcome", {"log_path": log_path})


class StepLog(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Where along the approach things happen, for diagnosing a closed loop (``lerobot_lhi.experiments.diagnose``):
    one JSON line per state to ``log_path``, the reset's (t = 0) and each step's (t = steps taken): ``{"seed", "t",
    "action" (the command that led there, mm/s), "gripper_mm", "tip_mm" (world), "tip_block_mm" (the tip in the
    block frame: x into the hole, z up, origin at the hole centre), "bend_deg", "face_force_n", "inserted"}``.
    ``--env.step_log`` of lerobot-eval."""

    def __init__(self, env: gym.Env, log_path: str):
        gym.utils.RecordConstructorArgs.__init__(self, log_path=log_path)
        gym.Wrapper.__init__(self, env)
        self.log_path = log_path
        self._seed: int | None = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        out = self.env.reset(seed=seed, options=options)
        self._seed = seed
        self._write(None)
        return out

    def step(self, action):
        out = self.env.step(action)
        self._write(np.asarray(action, dtype=float))
        return out

    def _write(self, action: np.ndarray | None) -> None:
        s = self.unwrapped.world.state()
        record = {
            "seed": self._seed,
            "t": s.step,
            "action": None if action is None else np.round(action, 4).tolist(),
            "gripper_mm": np.round(s.gripper_pos, 4).tolist(),
            "tip_mm": np.round(s.tip_pos, 4).tolist(),
            "tip_block_mm": np.round(s.tip_in_block, 4).tolist(),
            "bend_deg": round(float(s.bend_deg), 3),
            "face_force_n": round(float(s.face_force), 4),
            "inserted": s.inserted,
        }
        with open(self.log_path, "a") as f:
            f.write(json.dumps(record) + "\n")


def step_log_wrapper_spec(log_path: str) -> WrapperSpec:
    """:class:`StepLog` as ``EnvSpec.additional_wrappers`` names it."""
    return WrapperSpec("StepLog", f"{__name__}:StepLog", {"log_path": log_path})
