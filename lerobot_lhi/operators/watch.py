"""Operators that watch a driver and press the intervention button (Algorithm 2's operator, scripted).

:class:`WatchOracle` is LHI recording's oracle (``lerobot-lhi record --mode=lhi``): the weak policy drives and the
oracle presses when a failure happened or is imminent. :class:`WatchedStandIn` is ``lerobot-lhi render
--operator=lhi``: a stand-in for the weak policy drives too, so the episode needs no checkpoint.
"""

from __future__ import annotations

import numpy as np

from lerobot_lhi.errors import one_of
from lerobot_lhi.operators.base import Operator, OperatorCommand
from lerobot_lhi.operators.oracle import OracleOperator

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
        one_of("--lhi_trigger", trigger, LHI_TRIGGERS)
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


class WatchedStandIn(Operator):
    """A weak stand-in policy drives (the oracle misjudging the tip by ~1 mm) while the oracle watches; while the
    watcher presses, its recovery command moves the robot, and after each release the stand-in re-aims (a fresh
    misjudgement), as a weak policy would try again."""

    def __init__(self):
        self.driver = OracleOperator(aim_error_mm=1.0)
        self.watch = OracleOperator(watch=True)

    def reset(self, seed: int | None = None) -> None:
        self._seed, self._tries, self._was_pressed = seed or 0, 0, False
        self.driver.reset(seed)
        self.watch.reset(seed)

    def act(self, observation, state=None) -> OperatorCommand:
        cmd = self.driver.act(observation, state)
        w = self.watch.act(observation, state)
        if self._was_pressed and not w.intervention:  # released: the weak policy tries again
            self._tries += 1
            self.driver.reset(self._seed + 1000 * self._tries)
            cmd = self.driver.act(observation, state)
        self._was_pressed = w.intervention
        return w if w.intervention else cmd
