"""UFactory xArm6 driven by tool-tip velocity (``xarm-python-sdk``, ``pip install 'lerobot_policy_lhi[xarm]'``).

Connect: refuse a controller in error (or clear it with ``clear_errors``), enable the motors, select the SDK's
Cartesian velocity mode (mode 5) and the motion state. Each :meth:`send_action` is one
``vc_set_cartesian_velocity([vx, vy, vz, 0, 0, 0], is_tool_coord=False, duration=T)`` in mm/s in the base frame:
``T`` = ``watchdog_periods`` control periods, after which the controller itself sets the speed to zero — if
this process dies or stalls, the arm stops within ``T``. Before sending, the robot class enforces (and reports
through its return value, what LeRobot records as executed):

- the speed limit: a command faster than ``max_speed_mm_s`` is scaled down to it, direction kept;
- the workspace box: any component that would carry the tip out of ``[workspace_min_mm, workspace_max_mm]``
  within one period is zeroed (the arm halts at the wall and can still move back in).

A non-zero SDK return code stops the arm (zero velocity, stop state) and raises :class:`XArmError`.
:meth:`disconnect` sends zero velocity, puts the arm in its stop state, logs any controller error it finds and
closes the connection. :meth:`new_episode` moves to ``home_mm`` plus the episode's p_noise in position mode and
returns to velocity mode. Only this module imports the SDK, and only in :meth:`connect`.
"""

from __future__ import annotations

import logging

import numpy as np
from lerobot.robots.robot import Robot

from lerobot_lhi.contract import CAMERAS
from lerobot_lhi.robots.cartesian import (
    POS_KEYS,
    VEL_KEYS,
    NoCalibration,
    action_to_velocity,
    cartesian_action_features,
    cartesian_state_features,
)
from lerobot_lhi.robots.config_xarm6 import LHIXArm6Config

logger = logging.getLogger(__name__)

MODE_POSITION, MODE_CARTESIAN_VELOCITY = 0, 5
STATE_MOTION, STATE_STOP = 0, 4


class XArmError(RuntimeError):
    """The xArm SDK returned an error code; the arm was stopped."""


def limit_velocity(v, tip_mm, lo, hi, max_speed: float, period_s: float) -> tuple[np.ndarray, list[str]]:
    """The command the arm may execute: speed-limited, then workspace-limited (module docstring).

    Returns the velocity and the names of the limits that tripped (``"speed"``, ``"workspace"``)."""
    v = np.asarray(v, dtype=np.float64).copy()
    tripped = []
    speed = float(np.linalg.norm(v))
    if speed > max_speed:
        v *= max_speed / speed
        tripped.append("speed")
    nxt = np.asarray(tip_mm, dtype=np.float64) + v * period_s
    out = ((nxt < np.asarray(lo)) & (v < 0)) | ((nxt > np.asarray(hi)) & (v > 0))
    if out.any():
        v[out] = 0.0
        tripped.append("workspace")
    return v, tripped


class LHIXArm6(NoCalibration, Robot):
    config_class = LHIXArm6Config
    name = "lhi_xarm6"

    def __init__(self, config: LHIXArm6Config):
        super().__init__(config)
        self.config = config
        self.arm = None
        self.stereo = None
        if config.stereo is not None:
            from lerobot_lhi.robots.cameras.zed_mini import ZedMiniCamera

            self.stereo = ZedMiniCamera(config.stereo)
        self._tip = np.zeros(3)
        self.tripped: dict[str, int] = {"speed": 0, "workspace": 0}  # commands limited since connect

    @property
    def cameras(self) -> dict:
        """The eyes by name, both read from the one ZED (LeRobot's commands size their image writers by
        ``len(robot.cameras)``)."""
        return dict.fromkeys(CAMERAS, self.stereo) if self.stereo is not None else {}

    @property
    def observation_features(self) -> dict:
        feats = cartesian_state_features()
        if self.stereo is not None:
            feats.update(dict.fromkeys(CAMERAS, self.stereo.eye_shape))
        return feats

    @property
    def action_features(self) -> dict:
        return cartesian_action_features()

    @property
    def control_hz(self) -> float:
        return self.config.control_hz

    @property
    def is_connected(self) -> bool:
        return self.arm is not None

    def _call(self, what: str, code, *, stop: bool = True):
        """Check an SDK return (``code`` or ``(code, value)``); on an error stop the arm and raise."""
        value = None
        if isinstance(code, tuple):
            code, value = code
        if code != 0:
            err = self.arm.get_err_warn_code() if self.arm is not None else None
            if stop:
                self._stop()
            raise XArmError(
                f"xArm {self.config.ip}: {what} returned code {code} (controller error/warning "
                f"{err}); the arm was stopped"
            )
        return value

    def connect(self, calibrate: bool = True) -> None:
        if self.is_connected:
            raise RuntimeError(f"{self} is already connected")
        try:
            from xarm.wrapper import XArmAPI
        except ImportError as e:
            raise ImportError(
                "lhi_xarm6 needs the xArm SDK: pip install 'lerobot_policy_lhi[xarm]' (xarm-python-sdk)"
            ) from e
        arm = XArmAPI(self.config.ip, is_radian=False)
        if not arm.connected:
            raise ConnectionError(f"xArm {self.config.ip}: no connection (controller on, same subnet?)")
        self.arm = arm
        try:
            if arm.error_code != 0:
                if not self.config.clear_errors:
                    raise XArmError(
                        f"xArm {self.config.ip} is in error {arm.error_code}: clear it on the controller "
                        "(or pass --robot.clear_errors=true)"
                    )
                self._call("clean_error", arm.clean_error(), stop=False)
            self._call("motion_enable", arm.motion_enable(enable=True))
            self._velocity_mode()
            self._tip = self._read_tip()
            if self.stereo is not None:
                self.stereo.connect()
        except BaseException:
            self.disconnect()
            raise
        logger.info("%s connected at %s, tip %s mm", self, self.config.ip, self._tip.round(1).tolist())

    def _velocity_mode(self) -> None:
        self._call("set_mode(5)", self.arm.set_mode(MODE_CARTESIAN_VELOCITY))
        self._call("set_state(0)", self.arm.set_state(STATE_MOTION))

    def _read_tip(self) -> np.ndarray:
        pose = self._call("get_position", self.arm.get_position(is_radian=False))
        return np.asarray(pose[:3], dtype=np.float64)

    def new_episode(self, seed: int | None = None) -> None:
        """Go to p_home + p_noise (position mode, blocking), then back to velocity mode; no-op without home_mm."""
        self._require_connected()
        cfg = self.config
        if cfg.home_mm is None:
            return
        rng = np.random.default_rng(seed)
        target = np.asarray(cfg.home_mm) + rng.uniform(-1.0, 1.0, 3) * cfg.home_noise_mm
        self._call("set_mode(0)", self.arm.set_mode(MODE_POSITION))
        self._call("set_state(0)", self.arm.set_state(STATE_MOTION))
        roll, pitch, yaw = cfg.home_rpy_deg
        self._call(
            "set_position",
            self.arm.set_position(
                *target.tolist(), roll, pitch, yaw, speed=cfg.home_speed_mm_s, is_radian=False, wait=True
            ),
        )
        self._velocity_mode()
        self._tip = self._read_tip()

    def get_observation(self) -> dict:
        self._require_connected()
        self._tip = self._read_tip()
        obs = dict(zip(POS_KEYS, (float(x) for x in self._tip), strict=True))
        if self.stereo is not None:
            obs.update(zip(CAMERAS, self.stereo.read_pair(), strict=True))
        return obs

    def send_action(self, action: dict) -> dict:
        self._require_connected()
        cfg = self.config
        period = 1.0 / cfg.control_hz
        v = action_to_velocity(action, self._tip, cfg.control_hz)
        v, tripped = limit_velocity(
            v, self._tip, cfg.workspace_min_mm, cfg.workspace_max_mm, cfg.max_speed_mm_s, period
        )
        for name in tripped:
            if self.tripped[name] == 0:
                logger.warning("%s: %s limit tripped (command limited; counted in robot.tripped)", self, name)
            self.tripped[name] += 1
        self._call(
            "vc_set_cartesian_velocity",
            self.arm.vc_set_cartesian_velocity(
                [*v.tolist(), 0.0, 0.0, 0.0],
                is_radian=False,
                is_tool_coord=False,
                duration=period * cfg.watchdog_periods,
            ),
        )
        return dict(zip(VEL_KEYS, (float(x) for x in v), strict=True))

    def _stop(self) -> None:
        """Zero velocity and the stop state, whatever the arm answers (used on errors and at disconnect)."""
        for call in (
            lambda: self.arm.vc_set_cartesian_velocity(
                [0.0] * 6, is_radian=False, is_tool_coord=False, duration=0
            ),
            lambda: self.arm.set_state(STATE_STOP),
        ):
            try:
                call()
            except Exception as e:  # noqa: BLE001  (stopping must go on)
                logger.error("%s: stopping the arm: %s", self, e)

    def disconnect(self) -> None:
        if self.stereo is not None and self.stereo.is_connected:
            self.stereo.disconnect()
        if self.arm is None:
            return
        arm = self.arm
        self._stop()
        try:
            code, (err, warn) = arm.get_err_warn_code()
            if code == 0 and (err or warn):
                logger.error("%s: controller error %s / warning %s at disconnect", self, err, warn)
        finally:
            arm.disconnect()
            self.arm = None

    def _require_connected(self) -> None:
        if self.arm is None:
            raise RuntimeError(f"{self} is not connected; call connect() first")
