"""What every operator (scripted oracle, a person through a LeRobot teleoperator) is and hands the recorder."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:
    from lerobot_lhi.scene.world import SceneState


@dataclass(frozen=True)
class OperatorCommand:
    """One control tick of an operator.

    velocity: the operator's tip-velocity command v_t in mm/s, shape (3,), float32 (the master robot's output).
    intervention: the master robot's button b_t (Algorithm 2); ignored in manual mode.
    """

    velocity: np.ndarray
    intervention: bool = False


@runtime_checkable
class Operator(Protocol):
    """What drives a recording: ``reset(seed)`` at each episode's start, ``act`` once per control tick, ``close()``
    once when the recording ends, however it ends (normally, on an error, on Ctrl-C / SIGTERM).

    The project's operators subclass it for the defaults below; any object with these methods is one. The hooks
    after ``close`` are a person's (a teleoperator to connect, a preview, a wall clock): no-ops for the others.
    """

    def reset(self, seed: int | None = None) -> None:
        """Start an episode; ``seed`` draws whatever the operator randomises (a person ignores it)."""

    def act(self, observation: dict | None, state: SceneState | None = None) -> OperatorCommand:
        """The command for one tick. ``observation``: the env's (or robot's) observation; ``state``: the scene's
        privileged state where there is one (the sim), which only a scripted operator may read."""
        ...

    def episode_info(self) -> dict:
        """What the operator adds to the episode's summary (``--summary_path``), read after the episode."""
        return {}

    def close(self) -> None:
        """Release what the operator holds (a teleoperator it connected, a preview window)."""

    def connect(self) -> None:
        """Connect what the operator drives through (a teleoperator); called when the recording starts."""

    def attach_env(self, env) -> None:
        """The env being recorded (a person's preview shows its render-size crops)."""

    def paced(self) -> bool:
        """Whether ``act`` keeps the control rate against the wall clock (a person's loop runs at wall-clock
        speed): the recorder then keeps the episode's frames until it ends, its writing off the clock."""
        return False

    def pacing_report(self) -> dict | None:
        """How well the operator held the control rate against the wall clock, when it paced itself."""
        return None
