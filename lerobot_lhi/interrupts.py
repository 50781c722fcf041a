"""How a command is stopped: SIGTERM (``kill``) raises KeyboardInterrupt like Ctrl-C, so the commands that clean up
after one (the recorder keeps its finished episodes, the pipeline stops the commands it started) do the same for
both. Standard library only: every layer may use it."""

from __future__ import annotations

import signal
import threading


def raise_on_sigterm():
    """SIGTERM raises KeyboardInterrupt from now on; returns the previous handler (``signal.signal(SIGTERM, it)``
    restores it), or None off the main thread, where Python cannot set a handler."""
    if threading.current_thread() is not threading.main_thread():
        return None

    def handler(signum, frame):
        raise KeyboardInterrupt(f"signal {signum}")

    return signal.signal(signal.SIGTERM, handler)
