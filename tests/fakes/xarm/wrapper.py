"""A fake ``xarm.wrapper.XArmAPI`` (xarm-python-sdk 1.18): a point tool tip that integrates Cartesian velocity
commands until their ``duration`` expires, as the controller's velocity mode does.

Checks what the SDK documents: velocity commands only in mode 5 and state 0 with the motors enabled (else code
9, "not ready to move"), speeds ``[x, y, z, rx, ry, rz]`` in mm/s in the base frame (``is_tool_coord=False``),
angles in degrees; ``calls`` records every call with its time; ``fail`` makes the next call of a name return
that code.
"""

from __future__ import annotations

import time

import numpy as np

NOT_READY = 9
instances: list = []


class XArmAPI:
    def __init__(self, port=None, is_radian=False, do_not_open=False, **kwargs):
        self.port = port
        self.default_is_radian = is_radian
        self.connected = port != "10.0.0.0"  # a fake unreachable address
        self.error_code, self.warn_code = 0, 0
        self.mode, self.state, self.enabled = 0, 4, False
        self.tip = np.array([300.0, 0.0, 200.0])
        self.rpy = [180.0, 0.0, 0.0]
        self._v, self._v_from, self._v_until = np.zeros(3), 0.0, 0.0
        self.calls: list[tuple[str, tuple, dict, float]] = []
        self.fail: dict[str, int] = {}
        instances.append(self)

    def _record(self, name, args, kwargs) -> int:
        self.calls.append((name, args, kwargs, time.monotonic()))
        return self.fail.pop(name, 0)

    def _advance(self) -> None:
        now = time.monotonic()
        end = min(now, self._v_until)
        if end > self._v_from:
            self.tip = self.tip + self._v * (end - self._v_from)
        self._v_from = now

    def motion_enable(self, enable=True, servo_id=None):
        code = self._record("motion_enable", (enable,), {})
        self.enabled = bool(enable) if code == 0 else self.enabled
        return code

    def set_mode(self, mode=0, detection_param=0):
        code = self._record("set_mode", (mode,), {})
        self.mode = mode if code == 0 else self.mode
        return code

    def set_state(self, state=0):
        code = self._record("set_state", (state,), {})
        if code == 0:
            self._advance()
            self.state = state
            if state == 4:
                self._v_until = time.monotonic()
        return code

    def vc_set_cartesian_velocity(self, speeds, is_radian=None, is_tool_coord=False, duration=-1, **kwargs):
        code = self._record("vc_set_cartesian_velocity", (list(speeds),),
                            {"is_radian": is_radian, "is_tool_coord": is_tool_coord, "duration": duration})
        assert len(speeds) == 6, speeds
        assert is_tool_coord is False, "velocities must be in the base frame"
        if code:
            return code
        if not (self.enabled and self.mode == 5 and self.state == 0):
            return NOT_READY
        self._advance()
        now = time.monotonic()
        self._v = np.asarray(speeds[:3], dtype=np.float64)
        self._v_from = now
        self._v_until = now + duration if duration > 0 else float("inf")
        return 0

    def get_position(self, is_radian=None):
        code = self._record("get_position", (), {"is_radian": is_radian})
        self._advance()
        return code, [*self.tip.tolist(), *self.rpy]

    def set_position(self, x=None, y=None, z=None, roll=None, pitch=None, yaw=None, radius=None, speed=None,
                     mvacc=None, mvtime=None, relative=False, is_radian=None, wait=False, timeout=None, **kwargs):
        code = self._record("set_position", (x, y, z, roll, pitch, yaw),
                            {"speed": speed, "is_radian": is_radian, "wait": wait})
        if code:
            return code
        if not (self.enabled and self.mode == 0 and self.state == 0):
            return NOT_READY
        assert is_radian is False and wait is True
        self.tip = np.array([x, y, z], dtype=np.float64)
        self.rpy = [roll, pitch, yaw]
        return 0

    def get_err_warn_code(self, show=False, lang="en"):
        return self._record("get_err_warn_code", (), {}), [self.error_code, self.warn_code]

    def clean_error(self):
        code = self._record("clean_error", (), {})
        if code == 0:
            self.error_code = 0
        return code

    def disconnect(self):
        self._record("disconnect", (), {})
        self.connected = False

    # what a test asks the fake
    def velocity_commands(self) -> list[tuple[list, dict]]:
        return [(a[0], kw) for n, a, kw, _ in self.calls if n == "vc_set_cartesian_velocity"]

    def names(self) -> list[str]:
        return [n for n, *_ in self.calls]
