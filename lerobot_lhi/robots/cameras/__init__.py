"""Cameras: ``zed_mini`` (the ZED mini's UVC side-by-side stream, rectified with OpenCV)."""

from lerobot_lhi.robots.cameras import config_zed_mini  # noqa: F401
