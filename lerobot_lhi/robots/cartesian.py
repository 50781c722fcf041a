"""The Cartesian interface every robot and teleoperator of this package shares (LeRobot feature names).

Robots observe the tool tip ``x.pos, y.pos, z.pos`` in mm (base frame) and take a tip velocity ``x.vel, y.vel,
z.vel`` in mm/s; LeRobot's rollout keeps exactly the ``.pos`` / ``.vel`` scalar features. A robot also accepts
a position target ``{x,y,z}.pos`` (LeRobot's smooth-move and return-to-initial helpers send those), executed as
the velocity that reaches it in one control period. :class:`NoCalibration` gives LeRobot's calibrate /
configure methods to the devices that need neither.
"""

from __future__ import annotations

import numpy as np

from lerobot_lhi.contract import POS_KEYS, VEL_KEYS


def cartesian_state_features() -> dict:
    return dict.fromkeys(POS_KEYS, float)


def cartesian_action_features() -> dict:
    return dict.fromkeys(VEL_KEYS, float)


def action_to_velocity(action: dict, tip_mm, control_hz: float) -> np.ndarray:
    """(3,) velocity in mm/s from a ``{x,y,z}.vel`` action, or from a ``{x,y,z}.pos`` target (see module doc).

    Raises ``ValueError`` on anything else (missing axes, NaN / inf): a robot must never guess a motion.
    """
    if all(k in action for k in VEL_KEYS):
        v = np.array([float(action[k]) for k in VEL_KEYS])
    elif all(k in action for k in POS_KEYS):
        target = np.array([float(action[k]) for k in POS_KEYS])
        v = (target - np.asarray(tip_mm, dtype=np.float64).reshape(3)) * float(control_hz)
    else:
        raise ValueError(
            f"action needs {list(VEL_KEYS)} (mm/s) or {list(POS_KEYS)} (mm), got {sorted(action)}"
        )
    if not np.all(np.isfinite(v)):
        raise ValueError(f"action is not finite: {action}")
    return v


class NoCalibration:
    """LeRobot device methods for devices with nothing to calibrate or configure (mix in before the base class)."""

    @property
    def is_calibrated(self) -> bool:
        return True

    def calibrate(self) -> None:
        pass

    def configure(self) -> None:
        pass
