"""The ZED mini as a LeRobot camera without the vendor SDK (paper §3.3's stereo input).

The camera is a UVC device streaming both eyes side by side (left | right). Each frame is split, undistorted and
rectified with OpenCV from the factory calibration file (``SN<serial>.conf``: per-eye ``fx fy cx cy k1 k2 p1 p2
k3`` in ``[LEFT_CAM_<RES>]`` / ``[RIGHT_CAM_<RES>]``, and in ``[STEREO]`` the baseline in mm, ``TY``, ``TZ`` and the
right eye's rotation ``RX_<RES>``, ``CV_<RES>`` (about y), ``RZ_<RES>`` as a Rodrigues vector), then both eyes
are cut to the same ROI and area-resized to ``output_size``. Rectified rows align, so the wire's parallax is a
pure x shift, as in the sim's parallel-axis cameras.

:meth:`read_pair` gives ``(left, right)``, RGB HWC uint8; :meth:`read` the two side by side (the operator's HMD
view), so the class also works as a plain LeRobot camera.
"""

from __future__ import annotations

import configparser
import logging
from pathlib import Path

import numpy as np
from lerobot.cameras.camera import Camera

from lerobot_lhi.robots.cameras.config_zed_mini import ZED_RESOLUTIONS, ZedMiniCameraConfig

logger = logging.getLogger(__name__)


def read_zed_calibration(path: str | Path, resolution: str = "HD") -> dict:
    """``{"K_left", "D_left", "K_right", "D_right", "R", "T", "size"}`` from a ZED calibration file (OpenCV
    convention: ``R``, ``T`` map left-eye coordinates to right-eye ones; T in mm, so T[0] = -baseline)."""
    import cv2

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(
            f"ZED calibration file {path} not found (download SN<serial>.conf for your "
            "camera's serial number from Stereolabs, or copy it from /usr/local/zed/settings/)"
        )
    conf = configparser.ConfigParser()
    conf.optionxform = str  # keys are case-sensitive (CV_HD, RX_HD)
    conf.read(path)
    res = resolution
    out: dict = {"size": ZED_RESOLUTIONS[resolution]}
    for eye in ("left", "right"):
        section = f"{eye.upper()}_CAM_{res}"
        if section not in conf:
            raise ValueError(f"{path}: no [{section}] section (resolution {resolution})")
        s = conf[section]
        out[f"K_{eye}"] = np.array(
            [[float(s["fx"]), 0.0, float(s["cx"])], [0.0, float(s["fy"]), float(s["cy"])], [0.0, 0.0, 1.0]]
        )
        out[f"D_{eye}"] = np.array([float(s.get(k, 0.0)) for k in ("k1", "k2", "p1", "p2", "k3")])
    st = conf["STEREO"]
    rvec = np.array(
        [float(st.get(f"RX_{res}", 0.0)), float(st.get(f"CV_{res}", 0.0)), float(st.get(f"RZ_{res}", 0.0))]
    )
    out["R"], _ = cv2.Rodrigues(rvec)
    out["T"] = np.array([-float(st["Baseline"]), float(st.get("TY", 0.0)), float(st.get("TZ", 0.0))])
    return out


class StereoRectifier:
    """Side-by-side frame -> rectified, ROI-cropped, resized (left, right). Maps computed once."""

    def __init__(self, calib: dict, roi: list[int] | None = None, output_size: int = 0):
        import cv2

        w, h = calib["size"]
        r1, r2, p1, p2, *_ = cv2.stereoRectify(
            calib["K_left"],
            calib["D_left"],
            calib["K_right"],
            calib["D_right"],
            (w, h),
            calib["R"],
            calib["T"],
            flags=cv2.CALIB_ZERO_DISPARITY,
            alpha=0,
        )
        self.maps = [
            cv2.initUndistortRectifyMap(calib[f"K_{e}"], calib[f"D_{e}"], r, p, (w, h), cv2.CV_32FC1)
            for e, r, p in (("left", r1, p1), ("right", r2, p2))
        ]
        self.size = (w, h)
        x, y, rw, rh = roi or (0, 0, w, h)
        if x < 0 or y < 0 or x + rw > w or y + rh > h or rw <= 0 or rh <= 0:
            raise ValueError(f"roi {roi} is outside the {w}x{h} eye image")
        self.roi = (x, y, rw, rh)
        self.output_size = output_size

    def __call__(self, sbs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        import cv2

        w, h = self.size
        if sbs.shape[:2] != (h, 2 * w):
            raise ValueError(f"side-by-side frame is {sbs.shape[1]}x{sbs.shape[0]}, expected {2 * w}x{h}")
        x, y, rw, rh = self.roi
        out = []
        for eye, (mx, my) in zip((sbs[:, :w], sbs[:, w:]), self.maps, strict=True):
            img = cv2.remap(eye, mx, my, cv2.INTER_LINEAR)[y : y + rh, x : x + rw]
            if self.output_size:
                img = cv2.resize(img, (self.output_size, self.output_size), interpolation=cv2.INTER_AREA)
            out.append(np.ascontiguousarray(img))
        return out[0], out[1]


class ZedMiniCamera(Camera):
    def __init__(self, config: ZedMiniCameraConfig):
        super().__init__(config)
        self.config = config
        self.capture = None
        self.rectifier: StereoRectifier | None = None

    @property
    def is_connected(self) -> bool:
        return self.capture is not None

    @staticmethod
    def find_cameras() -> list[dict]:
        return []  # a ZED mini is a UVC device: list it with `lerobot-find-cameras opencv`

    @property
    def eye_shape(self) -> tuple[int, int, int]:
        """HWC of each eye's output image."""
        if self.config.output_size:
            return (self.config.output_size, self.config.output_size, 3)
        w, h = ZED_RESOLUTIONS[self.config.resolution]
        _, _, rw, rh = self.config.roi or (0, 0, w, h)
        return (rh, rw, 3)

    def connect(self, warmup: bool = True) -> None:
        import cv2

        if self.is_connected:
            raise RuntimeError(f"{self} is already connected")
        self.rectifier = StereoRectifier(
            read_zed_calibration(self.config.calibration_file, self.config.resolution),
            self.config.roi,
            self.config.output_size,
        )
        src = self.config.index_or_path
        cap = cv2.VideoCapture(str(src) if isinstance(src, Path) else src)
        if not cap.isOpened():
            raise ConnectionError(
                f"ZED mini {src!r}: OpenCV cannot open it (check the USB 3 port and /dev/video*)"
            )
        cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.config.width)  # selects the UVC mode; ignored for a file
        cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.config.height)
        cap.set(cv2.CAP_PROP_FPS, self.config.fps)
        self.capture = cap
        for _ in range(self.config.warmup_frames if warmup else 0):
            self.capture.read()

    def _grab(self) -> np.ndarray:
        import cv2

        if self.capture is None:
            raise RuntimeError(f"{self} is not connected")
        ok, frame = self.capture.read()
        if not ok or frame is None:
            raise RuntimeError(
                f"ZED mini {self.config.index_or_path!r}: no frame (unplugged, or the file ended)"
            )
        return cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)

    def read_pair(self) -> tuple[np.ndarray, np.ndarray]:
        return self.rectifier(self._grab())

    def read(self) -> np.ndarray:
        return np.concatenate(self.read_pair(), axis=1)

    def async_read(self, timeout_ms: float = 200) -> np.ndarray:
        return self.read()

    def read_latest(self, max_age_ms: int = 500) -> np.ndarray:
        return self.read()

    def disconnect(self) -> None:
        if self.capture is not None:
            self.capture.release()
            self.capture = None
