"""A fake of pyOpenHaptics' ``hd`` module: the stylus follows ``script(t)`` -> (velocity mm/s (3,), buttons bits).

Like the real device, it is only readable inside a servo frame (between begin/end frame of a scheduler
callback); ``frames`` counts them.
"""

import threading
import time

from .hd_define import HD_CURRENT_VELOCITY
from .hdu_matrix import hduVector3Dd

script = lambda t: ([0.0, 0.0, 0.0], 0)  # noqa: E731
t0 = time.monotonic()
frames = 0
_in_frame = threading.local()


def _now():
    vel, buttons = script(time.monotonic() - t0)
    return list(vel), int(buttons)


def _get_doublev(code, dtype):
    assert getattr(_in_frame, "on", False), "device state read outside a servo frame"
    assert code == HD_CURRENT_VELOCITY and dtype is hduVector3Dd
    data = dtype()
    data[:] = _now()[0]
    return data


def get_buttons():
    assert getattr(_in_frame, "on", False), "device state read outside a servo frame"
    return _now()[1]


def begin_frame(_id=None):
    _in_frame.on = True


def end_frame(_id=None):
    global frames
    _in_frame.on = False
    frames += 1


def get_error():
    return False
