"""The one episode loop: an operator drives a WireInsertionEnv (``gym.make`` or bare) from reset to the end.

Every rollout of an env goes through :func:`rollout`: the oracle's summaries (:func:`run_episode`), the recordings of
Algorithms 1 and 2 on the env (``recording/sources.py``; its robot source yields the same :class:`Step` s from a
LeRobot robot) and ``lerobot-lhi render`` (``experiments/render.py``). What differs between them is only what moves
the robot (``drive``) and what they keep of each :class:`Step`.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from lerobot_lhi.operators.base import OperatorCommand


@dataclass
class Step:
    """One control step: ``obs`` (what the operator saw), its ``command``, the executed ``action`` and what the
    env returned for it. ``extra`` is whatever ``drive`` returned beside the action."""

    t: int
    obs: dict
    command: OperatorCommand
    action: np.ndarray
    next_obs: dict
    reward: float
    terminated: bool
    truncated: bool
    info: dict
    extra: Any = None

    @property
    def done(self) -> bool:
        return bool(self.terminated or self.truncated)


def rollout(
    env,
    operator,
    seed: int | None = None,
    options: dict | None = None,
    drive: Callable[[dict, OperatorCommand], tuple[np.ndarray, Any]] | None = None,
) -> Iterator[Step]:
    """Reset ``env`` and ``operator`` with ``seed`` and yield every step until the episode terminates or truncates.

    ``drive(obs, command) -> (action, extra)`` decides what the robot executes (default: the operator's velocity).
    """
    obs, _ = env.reset(seed=seed, options=options)
    operator.reset(seed)
    base = env.unwrapped
    t = 0
    while True:
        cmd = operator.act(obs, base.scene_state())
        action, extra = (cmd.velocity, None) if drive is None else drive(obs, cmd)
        next_obs, reward, terminated, truncated, info = env.step(action)
        yield Step(
            t, obs, cmd, action, next_obs, float(reward), bool(terminated), bool(truncated), info, extra
        )
        if terminated or truncated:
            return
        obs, t = next_obs, t + 1


def run_episode(env, operator, seed: int | None = None, options: dict | None = None, on_step=None) -> dict:
    """Roll out one episode of ``operator``; returns its summary (outcome, failure, steps, interventions, ...).

    ``on_step(step)`` is called with every :class:`Step` (e.g. to collect video frames).
    """
    steps = interventions = 0
    info: dict = {}
    for step in rollout(env, operator, seed, options):
        steps += 1
        interventions += int(step.command.intervention)
        info = step.info
        if on_step is not None:
            on_step(step)
    base = env.unwrapped
    return {
        "seed": seed,
        "success": bool(info["is_success"]),
        "failure": info["failure"],
        "steps": steps,
        "intervention_steps": interventions,
        "ever_outside_hole": info["ever_outside_hole"],
        "ever_wire_bent": info["ever_wire_bent"],
        "max_bend_deg": base.world.monitor.max_bend_deg,
        "theta_deg": float(np.degrees(base.scene_state().theta)),
        "lighting": info["lighting"],
    }
