"""A person at the controls: any LeRobot ``Teleoperator`` as an Operator (CONTRACT.md Operator protocol).

Works with every teleoperator whose ``get_action()`` gives a Cartesian delta (``delta_x``, ``delta_y``,
``delta_z``: LeRobot's ``keyboard_ee``, ``gamepad``, or a plugin) and, for LHI, whose ``get_teleop_events()``
reports ``TeleopEvents.IS_INTERVENTION`` (the master robot's button ``b_t``). The delta is scaled to a tip
velocity: ``v_t = speed_mm_s · clip(delta, -1, 1)`` (keyboard deltas are -1/0/+1, gamepad sticks continuous),
axes in the world frame (+x = insertion direction).

While a display exists, :class:`StereoPreview` shows the stereo pair side by side (left | right), the paper's HMD
view, which is exactly the policy's input. Human mode without a display fails early with
:class:`NoDisplayError` (checked by :func:`require_display` before anything is recorded).
"""

from __future__ import annotations

import os
import sys
import time

import numpy as np

from lerobot_lhi.operators.base import OperatorCommand

DELTA_KEYS = ("delta_x", "delta_y", "delta_z")


def parse_axes(spec: str) -> list[tuple[int, float]]:
    """``"x,y,z"`` → for world axes x, y, z: (index into the teleop's (delta_x, delta_y, delta_z), sign).

    E.g. ``"-y,x,z"``: world +x (insertion) ← −delta_y (LeRobot's keyboard_ee: the up arrow), world +y ← delta_x
    (left arrow), world z ← delta_z (shift keys).
    """
    out = []
    for tok in spec.replace(" ", "").split(","):
        sign = -1.0 if tok.startswith("-") else 1.0
        name = tok.lstrip("+-")
        if name not in ("x", "y", "z"):
            raise ValueError(f"teleop axes {spec!r}: each entry must be [+-]x|y|z")
        out.append(("xyz".index(name), sign))
    if len(out) != 3:
        raise ValueError(f"teleop axes {spec!r}: need three entries (for world x, y, z)")
    return out


class NoDisplayError(RuntimeError):
    pass


def has_display() -> bool:
    if sys.platform.startswith("linux"):
        return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return True


def require_display(what: str = "--operator=human") -> None:
    if not has_display():
        raise NoDisplayError(
            f"{what} needs a display for the operator's stereo preview and for keyboard/gamepad input, but none "
            "was found (DISPLAY/WAYLAND_DISPLAY unset). Run on a desktop session (or forward X with ssh -X), or "
            "record headless with --operator=oracle."
        )


class StereoPreview:
    """Side-by-side stereo window (left | right, optional refs below), upscaled for visibility.

    Uses OpenCV's HighGUI when this OpenCV build has it, else matplotlib's interactive window.
    """

    def __init__(self, title: str = "lerobot-lhi: operator view (left | right)", scale: int = 4):
        require_display("the stereo preview")
        self.title, self.scale = title, scale
        self._backend = None
        self._fig = self._img = None

    @staticmethod
    def compose(pixels: dict, scale: int = 1) -> np.ndarray:
        """(H, 2W, 3) uint8: left | right (plus a second row left_ref | right_ref when present)."""
        rows = [np.concatenate([pixels["left"], pixels["right"]], axis=1)]
        if "left_ref" in pixels and "right_ref" in pixels:
            rows.append(np.concatenate([pixels["left_ref"], pixels["right_ref"]], axis=1))
        img = np.concatenate(rows, axis=0)
        if scale > 1:
            img = np.repeat(np.repeat(img, scale, axis=0), scale, axis=1)
        return img

    def show(self, pixels: dict) -> None:
        img = self.compose(pixels, self.scale)
        if self._backend is None:
            self._backend = self._pick_backend()
        if self._backend == "cv2":
            import cv2

            cv2.imshow(self.title, img[..., ::-1])
            cv2.waitKey(1)
        else:
            import matplotlib.pyplot as plt

            if self._fig is None:
                plt.ion()
                self._fig = plt.figure(self.title)
                self._img = plt.imshow(img)
                plt.axis("off")
            else:
                self._img.set_data(img)
            self._fig.canvas.draw_idle()
            plt.pause(0.001)

    @staticmethod
    def _pick_backend() -> str:
        try:
            import cv2

            cv2.namedWindow("__lhi_probe__")
            cv2.destroyWindow("__lhi_probe__")
            return "cv2"
        except Exception:  # opencv-python-headless has no HighGUI
            return "matplotlib"

    def close(self) -> None:
        if self._backend == "cv2":
            import cv2

            cv2.destroyAllWindows()
        elif self._fig is not None:
            import matplotlib.pyplot as plt

            plt.close(self._fig)


class TeleopOperator:
    """Operator protocol around a LeRobot ``Teleoperator`` (``reset(seed)``, ``act(observation, state)``)."""

    def __init__(self, teleop, speed_mm_s: float = 10.0, v_max: float = 20.0, preview: StereoPreview | None = None,
                 realtime_hz: float | None = None, axes: str = "x,y,z"):
        """``realtime_hz``: pace ``act`` to this control rate (a person needs the sim at wall-clock speed).
        ``axes``: which teleop delta drives each world axis (:func:`parse_axes`)."""
        self.teleop = teleop
        self.speed = float(speed_mm_s)
        self.v_max = float(v_max)
        self.preview = preview
        self.realtime_hz = realtime_hz
        self.axes = parse_axes(axes)
        self._next_tick: float | None = None
        self.last_events: dict = {}

    def connect(self) -> None:
        if not getattr(self.teleop, "is_connected", False):
            self.teleop.connect()

    def disconnect(self) -> None:
        if getattr(self.teleop, "is_connected", False):
            self.teleop.disconnect()
        if self.preview is not None:
            self.preview.close()

    def reset(self, seed: int | None = None) -> None:  # a person needs no seed
        self.last_events = {}
        self._next_tick = None

    def act(self, observation: dict, state=None) -> OperatorCommand:
        from lerobot.teleoperators.utils import TeleopEvents

        if self.preview is not None:
            self.preview.show(observation["pixels"])
        if self.realtime_hz:
            now = time.monotonic()
            if self._next_tick is not None and now < self._next_tick:
                time.sleep(self._next_tick - now)
            self._next_tick = max(now, self._next_tick or now) + 1.0 / self.realtime_hz
        action = self.teleop.get_action()
        missing = [k for k in DELTA_KEYS if k not in action]
        if missing:
            raise ValueError(
                f"teleoperator {type(self.teleop).__name__} gives {sorted(action)}; a Cartesian delta "
                f"{list(DELTA_KEYS)} is needed (e.g. --teleop.type=keyboard_ee or gamepad)"
            )
        raw = [float(action[k]) for k in DELTA_KEYS]
        delta = np.clip(np.array([sign * raw[i] for i, sign in self.axes]), -1.0, 1.0)
        velocity = np.clip(self.speed * delta, -self.v_max, self.v_max).astype(np.float32)
        events = self.teleop.get_teleop_events() if hasattr(self.teleop, "get_teleop_events") else {}
        self.last_events = events
        intervention = bool(events.get(TeleopEvents.IS_INTERVENTION, events.get("is_intervention", False)))
        return OperatorCommand(velocity=velocity, intervention=intervention)


def make_teleop_operator(teleop_config, speed_mm_s: float = 10.0, preview: bool = True,
                         realtime_hz: float | None = 20.0, axes: str | None = None) -> TeleopOperator:
    """Build the teleoperator from a LeRobot ``TeleoperatorConfig`` (``--teleop.type=...``), check the display."""
    require_display()
    from lerobot.teleoperators import make_teleoperator_from_config

    teleop = make_teleoperator_from_config(teleop_config)  # keyboard_ee, gamepad, ... (or a plugin's)
    if axes is None:  # keyboard_ee: up arrow = insert (+x), left/right = ±y, shift/right-shift = ∓z
        axes = "-y,x,z" if teleop_config.type == "keyboard_ee" else "x,y,z"
    op = TeleopOperator(teleop, speed_mm_s=speed_mm_s, preview=StereoPreview() if preview else None,
                        realtime_hz=realtime_hz, axes=axes)
    op.connect()
    return op
