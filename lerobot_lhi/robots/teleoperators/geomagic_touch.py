"""The Geomagic / 3D Systems Touch as a LeRobot teleoperator (``pyopenhaptics`` + the vendor's OpenHaptics runtime).

The command is the stylus *velocity* (the driver's filtered ``HD_CURRENT_VELOCITY``, mm/s), mapped to the robot
base axes (``axes``), scaled, dead-banded and clamped: ``{x,y,z}.vel`` in mm/s. The chosen stylus button is the
intervention switch (Algorithm 2's b_t): ``TeleopEvents.IS_INTERVENTION`` while held, also in the action as
``button`` (for ``--robot_loop.intervention_key=button``); ``success_button``, when set, reports
``TeleopEvents.SUCCESS`` (the operator ends the episode as a success).

OpenHaptics reads the device in its own servo thread (about 1 kHz, :meth:`_servo`); it writes the latest state
under a lock and :meth:`get_action` reads a consistent copy from the control thread, refusing a state older
than ``stale_s`` (a stalled device must not keep the robot moving). ``pyopenhaptics`` loads ``libHD.so`` at
import; a missing runtime is reported by :func:`load_openhaptics` with what to install.
"""

from __future__ import annotations

import threading
import time

import numpy as np
from lerobot.teleoperators.teleoperator import Teleoperator
from lerobot.teleoperators.utils import TeleopEvents

from lerobot_lhi.operators.teleop import parse_axes
from lerobot_lhi.robots.cartesian import VEL_KEYS, NoCalibration
from lerobot_lhi.robots.teleoperators.config_geomagic_touch import GeomagicTouchConfig


class OpenHapticsMissing(ImportError):
    """pyopenhaptics or the OpenHaptics runtime (libHD) is not installed."""


def load_openhaptics():
    """``(hd, hd_callback, HapticDevice, HD_CURRENT_VELOCITY, hduVector3Dd)`` from pyOpenHaptics, or a clear error."""
    try:
        from pyOpenHaptics import hd
        from pyOpenHaptics.hd_callback import hd_callback
        from pyOpenHaptics.hd_define import HD_CURRENT_VELOCITY
        from pyOpenHaptics.hd_device import HapticDevice
        from pyOpenHaptics.hdu_matrix import hduVector3Dd
    except ImportError as e:
        raise OpenHapticsMissing(
            "geomagic_touch needs pyopenhaptics: pip install 'lerobot_policy_lhi[touch]'"
        ) from e
    except OSError as e:  # pyOpenHaptics loads libHD.so / HD.dll when imported
        raise OpenHapticsMissing(
            f"geomagic_touch: the OpenHaptics runtime is missing ({e}). Install 3D Systems' OpenHaptics (Linux: the "
            "openhaptics and Touch device driver packages, then make libHD.so findable, e.g. via LD_LIBRARY_PATH) "
            "and check the stylus with Touch_Setup / Touch_Diagnostic"
        ) from e
    return hd, hd_callback, HapticDevice, HD_CURRENT_VELOCITY, hduVector3Dd


class GeomagicTouch(NoCalibration, Teleoperator):
    config_class = GeomagicTouchConfig
    name = "geomagic_touch"

    def __init__(self, config: GeomagicTouchConfig):
        super().__init__(config)
        self.config = config
        self.axes = parse_axes(config.axes)
        self.device = None
        self._lock = threading.Lock()
        self._velocity = np.zeros(3)
        self._buttons = 0
        self._stamp = 0.0

    @property
    def action_features(self) -> dict:
        return {**dict.fromkeys(VEL_KEYS, float), "button": float}

    @property
    def feedback_features(self) -> dict:
        return {}

    @property
    def is_connected(self) -> bool:
        return self.device is not None

    def connect(self, calibrate: bool = True) -> None:
        if self.is_connected:
            raise RuntimeError(f"{self} is already connected")
        hd, hd_callback, HapticDevice, vel_code, vec3 = load_openhaptics()

        @hd_callback
        def servo():  # the device's servo thread, inside an OpenHaptics frame
            v = hd._get_doublev(vel_code, vec3)
            self._servo([v[0], v[1], v[2]], hd.get_buttons())

        self._servo_callback = servo  # keep the ctypes callback alive as long as the scheduler may call it
        device = HapticDevice(callback=servo, device_name=self.config.device_name, scheduler_type="async")
        if device.id is None:  # pyOpenHaptics prints and returns None when hdInitDevice fails
            device.close()
            raise ConnectionError(
                f"geomagic_touch: OpenHaptics could not open {self.config.device_name!r} "
                "(plugged in, configured in Touch_Setup?)"
            )
        self.device = device
        deadline = time.monotonic() + 1.0
        while self._stamp == 0.0 and time.monotonic() < deadline:
            time.sleep(0.005)
        if self._stamp == 0.0:
            self.disconnect()
            raise ConnectionError("geomagic_touch: the servo loop gave no state within 1 s")

    def _servo(self, velocity, buttons: int) -> None:
        with self._lock:
            self._velocity = np.asarray(velocity, dtype=np.float64)
            self._buttons = int(buttons)
            self._stamp = time.monotonic()

    def _state(self) -> tuple[np.ndarray, int]:
        if self.device is None:
            raise RuntimeError(f"{self} is not connected")
        with self._lock:
            velocity, buttons, stamp = self._velocity.copy(), self._buttons, self._stamp
        age = time.monotonic() - stamp
        if age > self.config.stale_s:
            raise RuntimeError(f"geomagic_touch: the device state is {age:.2f} s old (servo loop stalled)")
        return velocity, buttons

    def pressed(self, buttons: int, button: int | None = None) -> bool:
        """Whether ``button`` (default: the intervention button) is held in the ``buttons`` bit mask."""
        button = self.config.intervention_button if button is None else button
        return bool(buttons & (1 << (button - 1)))

    def get_action(self) -> dict:
        stylus, buttons = self._state()
        cfg = self.config
        v = np.array([sign * stylus[i] for i, sign in self.axes]) * cfg.scale
        if np.linalg.norm(v) < cfg.deadband_mm_s:
            v[:] = 0.0
        v = np.clip(v, -cfg.max_speed_mm_s, cfg.max_speed_mm_s)
        return {
            **dict(zip(VEL_KEYS, (float(x) for x in v), strict=True)),
            "button": float(self.pressed(buttons)),
        }

    def get_teleop_events(self) -> dict:
        _, buttons = self._state()
        success = self.config.success_button is not None and self.pressed(buttons, self.config.success_button)
        return {
            TeleopEvents.IS_INTERVENTION: self.pressed(buttons),
            TeleopEvents.TERMINATE_EPISODE: False,
            TeleopEvents.SUCCESS: success,
            TeleopEvents.RERECORD_EPISODE: False,
        }

    def send_feedback(self, feedback: dict) -> None:
        pass

    def disconnect(self) -> None:
        if self.device is not None:
            device, self.device = self.device, None
            device.close()
