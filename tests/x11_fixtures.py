"""An X server of one's own (Xvfb) and keys pressed on it (xdotool), for the tests and benchmarks of a person at the
keyboard: xdotool's XTEST events reach pynput as a keyboard's."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

X_TOOLS = ("Xvfb", "xdotool")


def missing_x_tools() -> list[str]:
    return [t for t in X_TOOLS if shutil.which(t) is None]


def start_xvfb() -> tuple[subprocess.Popen, str | None]:
    """A fresh Xvfb on a free display: (its process, ``":N"``, or None when it did not start). Xvfb writes its
    display number to ``-displayfd`` once it accepts clients, so nothing polls and no display number is guessed."""
    read, write = os.pipe()
    xvfb = subprocess.Popen(
        ["Xvfb", "-displayfd", str(write), "-screen", "0", "1280x1024x24", "-nolisten", "tcp"],
        pass_fds=(write,),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    os.close(write)
    with os.fdopen(read) as f:
        number = f.readline().strip()
    if not number:
        xvfb.kill()
        return xvfb, None
    return xvfb, f":{number}"


def stop_xvfb(xvfb: subprocess.Popen) -> None:
    xvfb.terminate()
    xvfb.wait(10)


def xdotool(display: str, *args: str) -> str:
    return subprocess.run(
        ["xdotool", *args],
        env={**os.environ, "DISPLAY": display},
        check=True,
        timeout=120,
        capture_output=True,
        text=True,
    ).stdout


def lerobot_lhi() -> list[str]:
    """The ``lerobot-lhi`` command of this interpreter's env."""
    script = Path(sys.executable).with_name("lerobot-lhi")
    return [str(script)] if script.exists() else [sys.executable, "-m", "lerobot_lhi.cli"]
