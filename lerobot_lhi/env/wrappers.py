"""Wrappers of the scene's gymnasium env. Nothing here loads MuJoCo: ``gym.make`` applies them by name."""

from __future__ import annotations

import json

import gymnasium as gym
from gymnasium.envs.registration import WrapperSpec

from lerobot_lhi.contract import Failure


class EpisodeOutcome(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """How each episode ended: the failure breakdown evaluations report, which lerobot-eval's ``eval_info.json``
    does not keep.

    - A truncation the env did not explain (the ``TimeLimit`` ran out) gets ``info["failure"] = "timeout"``.
    - With ``log_path``, every finished episode appends one JSON line to that file: ``{"seed", "success",
      "failure", "pullbacks", "steps", "lighting", "condition", "ever_outside_hole", "ever_wire_bent"}``.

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
            record = {"seed": self._seed, "success": bool(info["is_success"]), "failure": info["failure"],
                      "pullbacks": info["pullbacks"], "steps": self._steps, "lighting": info["lighting"],
                      "condition": self.get_wrapper_attr("condition"),
                      "ever_outside_hole": bool(info["ever_outside_hole"]),
                      "ever_wire_bent": bool(info["ever_wire_bent"])}
            with open(self.log_path, "a") as f:
                f.write(json.dumps(record) + "\n")
        return obs, reward, terminated, truncated, info


def outcome_wrapper_spec(log_path: str | None = None) -> WrapperSpec:
    """:class:`EpisodeOutcome` as ``gym.register`` / ``EnvSpec.additional_wrappers`` name it."""
    return WrapperSpec("EpisodeOutcome", f"{__name__}:EpisodeOutcome", {"log_path": log_path})
