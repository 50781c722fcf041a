import functools

from . import hd


def hd_callback(input_function):
    """As the real decorator: run the function inside a device frame (without the ctypes wrapping)."""

    @functools.wraps(input_function)
    def _callback():
        hd.begin_frame()
        input_function()
        hd.end_frame()

    return _callback
