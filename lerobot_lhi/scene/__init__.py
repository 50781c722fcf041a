"""The physical world: the MJCF scene, its per-episode randomisation, stereo cameras, outcome detectors."""

import os
import sys

# MuJoCo picks its GL backend once, when it is first imported: default to headless EGL when there is no display
# (the offscreen stereo renderer needs no window).
if sys.platform.startswith("linux") and not os.environ.get("DISPLAY"):
    os.environ.setdefault("MUJOCO_GL", "egl")
