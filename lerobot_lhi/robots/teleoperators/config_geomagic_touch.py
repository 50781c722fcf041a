"""``--teleop.type=geomagic_touch``: the 3D Systems Touch (Phantom Omni) haptic master (the paper's operator)."""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.teleoperators.config import TeleoperatorConfig

from lerobot_lhi.contract import V_MAX_MM_S


@TeleoperatorConfig.register_subclass("geomagic_touch")
@dataclass(kw_only=True)
class GeomagicTouchConfig(TeleoperatorConfig):
    # OpenHaptics device name (Touch Setup's name; "Default Device" is the first one).
    device_name: str = "Default Device"
    # Robot tip velocity per stylus velocity (mm/s per mm/s).
    scale: float = 1.0
    # Which stylus axis drives each robot base axis, e.g. "-z,x,y" (the Touch frame: x right, y up, z towards
    # the user; see recording's --teleop_axes).
    axes: str = "-z,x,y"
    # Stylus speeds below this (mm/s) command zero: the hand's tremor does not move the robot.
    deadband_mm_s: float = 2.0
    # Clamp of the command, mm/s per axis (the robot enforces its own limit too).
    max_speed_mm_s: float = V_MAX_MM_S
    # The stylus button that is the intervention switch: 1 (front, dark grey) or 2 (rear, light grey).
    intervention_button: int = 1
    # A button that ends the episode as a success (TeleopEvents.SUCCESS: the operator saw the wire go in); unset:
    # episodes end by position or time and count as not successful.
    success_button: int | None = None
    # The device's servo loop must have updated the state within this many seconds, else get_action raises.
    stale_s: float = 0.2

    def __post_init__(self) -> None:
        if self.intervention_button not in (1, 2) or self.success_button not in (None, 1, 2):
            raise ValueError(
                f"geomagic_touch buttons are 1 or 2, got intervention_button={self.intervention_button}, "
                f"success_button={self.success_button}"
            )
        if self.success_button == self.intervention_button:
            raise ValueError("geomagic_touch success_button and intervention_button must differ")
