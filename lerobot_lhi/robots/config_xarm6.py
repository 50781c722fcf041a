"""``--robot.type=lhi_xarm6``: UFactory xArm6 in Cartesian velocity mode with a ZED mini (the paper's robot)."""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.robots.config import RobotConfig

from lerobot_lhi.contract import CONTROL_HZ, V_MAX_MM_S
from lerobot_lhi.robots.cameras.config_zed_mini import ZedMiniCameraConfig


@RobotConfig.register_subclass("lhi_xarm6")
@dataclass(kw_only=True)
class LHIXArm6Config(RobotConfig):
    # The controller's IP address.
    ip: str = "192.168.1.200"
    # The stereo camera giving observation 'left' / 'right' (unset: no cameras, e.g. for teleoperation checks).
    stereo: ZedMiniCameraConfig | None = None
    # Control rate in Hz; each velocity command expires after watchdog_periods control periods (the SDK's
    # per-command duration), so a killed process stops the arm within that time.
    control_hz: float = float(CONTROL_HZ)
    watchdog_periods: float = 1.0
    # Speed limit, mm/s: a faster command is scaled down to it (direction kept).
    max_speed_mm_s: float = V_MAX_MM_S
    # Workspace box of the tool tip, base frame, mm: a command component that would leave it is zeroed
    # (the arm stops at the wall and can still move back in).
    workspace_min_mm: list[float] = field(default_factory=lambda: [200.0, -150.0, 100.0])
    workspace_max_mm: list[float] = field(default_factory=lambda: [500.0, 150.0, 400.0])
    # p_home (x, y, z in mm) the arm goes to (position mode) at each episode start; unset: stays where it is.
    home_mm: list[float] | None = None
    # p_noise: a uniform offset of up to this many mm per axis added to p_home, drawn from the episode seed.
    home_noise_mm: float = 0.0
    # Tool orientation (roll, pitch, yaw in degrees) held at p_home; the velocity mode never rotates.
    home_rpy_deg: list[float] = field(default_factory=lambda: [180.0, 0.0, 0.0])
    # Speed of the move to p_home, mm/s.
    home_speed_mm_s: float = 30.0
    # Clear a controller error found at connect instead of refusing to start.
    clear_errors: bool = False

    def __post_init__(self) -> None:
        super().__post_init__()
        lo, hi = self.workspace_min_mm, self.workspace_max_mm
        if len(lo) != 3 or len(hi) != 3 or any(a >= b for a, b in zip(lo, hi, strict=True)):
            raise ValueError(f"lhi_xarm6 workspace must be 3 mins below 3 maxes (mm), got {lo} / {hi}")
        if self.max_speed_mm_s <= 0 or self.control_hz <= 0 or self.watchdog_periods <= 0:
            raise ValueError("lhi_xarm6 max_speed_mm_s, control_hz and watchdog_periods must be > 0")
        if self.home_mm is not None and (
            len(self.home_mm) != 3
            or not all(
                a + self.home_noise_mm <= h <= b - self.home_noise_mm
                for a, h, b in zip(lo, self.home_mm, hi, strict=True)
            )
        ):
            raise ValueError(
                f"lhi_xarm6 home_mm {self.home_mm} ± {self.home_noise_mm} mm must lie in the workspace"
            )
