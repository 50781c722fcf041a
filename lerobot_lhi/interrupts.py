"""How a command is stopped: SIGTERM (``kill``) raises KeyboardInterrupt like Ctrl-C, so the commands that clean up
after one (the recorder keeps its finished episodes, the pipeline stops the commands it started) do the same for
both. Standard library only: every layer may use it.

A command stopped this way exits ``128 + signal`` (130 for Ctrl-C, 143 for SIGTERM), as a shell reports a process
killed by the signal, so whatever runs it (a pipeline, a script's ``set -e``) never takes it for a finished run."""

from __future__ import annotations

import signal
import threading


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised as a KeyboardInterrupt (``raise_on_sigterm``)."""

    signum = signal.SIGTERM


def exit_code(interrupt: BaseException | None) -> int:
    """The exit status of a command stopped by ``interrupt``: 143 for SIGTERM, 130 for Ctrl-C (SIGINT)."""
    return 128 + int(getattr(interrupt, "signum", signal.SIGINT))


def raise_on_sigterm():
    """SIGTERM raises KeyboardInterrupt from now on; returns the previous handler (``signal.signal(SIGTERM, it)``
    restores it), or None off the main thread, where Python cannot set a handler."""
    if threading.current_thread() is not threading.main_thread():
        return None

    def handler(signum, frame):
        raise Terminated(f"signal {signum}")

    return signal.signal(signal.SIGTERM, handler)
