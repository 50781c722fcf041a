"""Camera ``type: zed_mini``: the Stereolabs ZED mini through its UVC side-by-side stream (OpenCV, no vendor SDK)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from lerobot.cameras.configs import CameraConfig

# per-eye size of the ZED's UVC modes, by the resolution name its calibration file uses
ZED_RESOLUTIONS = {"2K": (2208, 1242), "FHD": (1920, 1080), "HD": (1280, 720), "VGA": (672, 376)}


@CameraConfig.register_subclass("zed_mini")
@dataclass(kw_only=True)
class ZedMiniCameraConfig(CameraConfig):
    # /dev/videoN index, a device path, or a side-by-side video file.
    index_or_path: int | str | Path = 0
    # The factory calibration file (SN<serial>.conf, from the camera's serial number at Stereolabs, or
    # /usr/local/zed/settings/ where ZED tools ran once).
    calibration_file: str | Path = ""
    # Per-eye UVC mode: 2K | FHD | HD | VGA (the stream is twice as wide).
    resolution: str = "HD"
    # Region of interest [x, y, width, height] in rectified left-eye pixels; the same rows and columns are cut
    # from the right eye (rectified rows align, so the wire's parallax stays in x). Empty: the whole image.
    roi: list[int] = field(default_factory=list)
    # Side of the square images handed out (the ROI area-resized to it; 128 like the sim's default); 0: the ROI's
    # own size.
    output_size: int = 128
    # Frames read and dropped at connect (exposure settling).
    warmup_frames: int = 5

    def __post_init__(self) -> None:
        if self.resolution not in ZED_RESOLUTIONS:
            raise ValueError(
                f"zed_mini resolution must be one of {sorted(ZED_RESOLUTIONS)}, got {self.resolution!r}"
            )
        if self.roi and len(self.roi) != 4:
            raise ValueError(f"zed_mini roi is [x, y, width, height], got {self.roi}")
        eye_w, eye_h = ZED_RESOLUTIONS[self.resolution]
        self.width = self.width or 2 * eye_w
        self.height = self.height or eye_h
        self.fps = self.fps or 30
        if (self.width, self.height) != (2 * eye_w, eye_h):
            raise ValueError(
                f"zed_mini {self.resolution} streams {2 * eye_w}x{eye_h} side by side, "
                f"got width={self.width} height={self.height}"
            )
