"""A person at the controls: any LeRobot ``Teleoperator`` as an :class:`~lerobot_lhi.operators.base.Operator`.

Works with every teleoperator whose ``get_action()`` gives a Cartesian delta (``delta_x``, ``delta_y``,
``delta_z``: LeRobot's ``keyboard_ee``, ``gamepad``, or a plugin) and, for LHI, whose ``get_teleop_events()``
reports ``TeleopEvents.IS_INTERVENTION`` (the master robot's button ``b_t``; for ``keyboard_ee``: any movement key
held). The delta is scaled to a tip velocity: ``v_t = speed_mm_s · clip(delta, -1, 1)`` (keyboard deltas are
-1/0/+1, gamepad sticks continuous), axes in the world frame (+x = insertion direction).

:class:`StereoPreview` is the operator's view, the paper's HMD: both eyes' crops side by side at the env's render
size (sharp; the dataset keeps the policy's downsampled images), the no-wire pair below if asked, and a status
banner (button pressed / released, recovery steps so far). :class:`ControlClock` holds the control rate against
the wall clock and counts late frames. Human mode without a display, or without the teleoperator's optional
package, fails early with one line (:class:`TeleopSetupError`). :class:`TeleopCommand` is the robot path's operator
(``--robot.type``): a teleoperator's velocity in mm/s or its delta, without preview or clock.
"""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass

import numpy as np

from lerobot_lhi.contract import CAMERAS, CONTROL_HZ, REF_CAMERAS, V_MAX_MM_S, VEL_KEYS
from lerobot_lhi.errors import UserError
from lerobot_lhi.operators.base import Operator, OperatorCommand

DELTA_KEYS = ("delta_x", "delta_y", "delta_z")
# --teleop.type -> (our pip extra, the package LeRobot needs for it)
TELEOP_EXTRAS = {
    "keyboard": ("keyboard", "pynput"),
    "keyboard_ee": ("keyboard", "pynput"),
    "gamepad": ("gamepad", "pygame and hidapi"),
}
LATE_TICKS_KEPT = 50  # late ticks a pacing report names
PREVIEW_EYE_PX = 400  # on-screen width per eye the preview zooms to (integer factor of the render size)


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


class TeleopSetupError(UserError, RuntimeError):
    """A person's set-up is incomplete (no display, a missing optional package); the message says what to do."""


class NoDisplayError(TeleopSetupError):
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


def missing_extra_error(teleop_type: str, err: ImportError) -> TeleopSetupError:
    """LeRobot's ImportError for a teleoperator's optional package, as one line naming our extra."""
    extra, package = TELEOP_EXTRAS.get(teleop_type, (None, None))
    if extra is None:
        return TeleopSetupError(f"--teleop.type={teleop_type} cannot be loaded: {err}")
    return TeleopSetupError(
        f"--teleop.type={teleop_type} needs {package}, which is not installed: pip install "
        f"'lerobot_policy_lhi[{extra}]' (from a checkout: pip install -e '.[{extra}]')"
    )


class ControlClock:
    """Paces a loop to ``hz`` on the wall clock; counts the ticks that start late.

    A tick is late when it starts more than ``tolerance`` of a period after its deadline (the loop's work took
    longer than what was left of the period). One late tick is caught up on the next; a stall longer than a
    period drops the lost ticks instead of bursting through them. The report names the late ticks by their index
    in their episode (the first :data:`LATE_TICKS_KEPT`): where in an episode the loop falls behind.
    """

    def __init__(self, hz: float, tolerance: float = 0.1):
        self.period = 1.0 / float(hz)
        self.hz = float(hz)
        self.tolerance_s = tolerance * self.period
        self.ticks = self.late = 0
        self.worst_late_s = 0.0
        self.work_s: list[float] = []  # per tick: the loop's own time, from one tick's start to the next wait
        self.late_ticks: list[int] = []  # index in its episode of each late tick
        self._episode_tick = 0
        self._next: float | None = None
        self._started: float | None = None

    def restart(self) -> None:
        """New episode: the time between episodes (saving, reset) is not a late frame."""
        self._next = self._started = None
        self._episode_tick = 0

    def wait(self) -> bool:
        """Sleep until this tick's deadline; returns True when the tick starts late."""
        now = time.monotonic()
        late = False
        if self._started is not None:
            self.work_s.append(now - self._started)
        if self._next is None:
            self._next = now
        elif now < self._next:
            time.sleep(self._next - now)
        elif now - self._next > self.tolerance_s:
            late = True
            self.late += 1
            self.worst_late_s = max(self.worst_late_s, now - self._next)
            self.late_ticks.append(self._episode_tick)
        self.ticks += 1
        self._episode_tick += 1
        self._next = (now if now - self._next > self.period else self._next) + self.period
        self._started = time.monotonic()
        return late

    def report(self) -> dict:
        work = np.asarray(self.work_s) * 1e3 if self.work_s else np.zeros(1)
        return {
            "hz": self.hz,
            "frames": self.ticks,
            "late_frames": self.late,
            "late_tolerance_ms": round(1e3 * self.tolerance_s, 1),
            "worst_late_ms": round(1e3 * self.worst_late_s, 1),
            "work_ms_median": round(float(np.median(work)), 1),
            "work_ms_max": round(float(work.max()), 1),
            "late_ticks": self.late_ticks[:LATE_TICKS_KEPT],
        }


@dataclass
class Cue:
    """What the preview's banner says (intervention state for LHI)."""

    t_s: float
    velocity: np.ndarray
    lhi: bool = False
    pressed: bool = False
    press_steps: int = 0  # recovery steps of the current (or the last) press
    presses: int = 0
    recovery_frames: int = 0

    def text(self) -> str:
        v = "v=(" + ", ".join(f"{c:+.0f}" for c in self.velocity) + ") mm/s"
        if not self.lhi:
            return f"manual  t={self.t_s:4.1f}s  {v}"
        if self.pressed:
            return f"INTERVENTION: button pressed  recovery step {self.press_steps}  {v}"
        return (
            f"policy drives: button released  t={self.t_s:4.1f}s  presses {self.presses}, "
            f"recovery steps {self.recovery_frames}"
        )


class StereoPreview:
    """The operator's window: left | right at render size (optional no-wire pair below), zoomed by an integer
    factor, under a status banner that turns red while the intervention button is pressed.

    Drawn with Tk (a ``PhotoImage`` per frame: ~3 ms at 768 x 410 px, where matplotlib's redraw took 27-45 ms of
    CPU per frame and broke 20 Hz; the no-wire pair is uploaded once per episode), which works with
    opencv-python-headless; OpenCV's HighGUI if Tk is missing.
    """

    BANNER_PX = 26

    def __init__(
        self,
        title: str = "lerobot-lhi: operator view (left | right)",
        reference: bool = False,
        eye_px: int = PREVIEW_EYE_PX,
    ):
        require_display("the stereo preview")
        self.title, self.reference, self.eye_px = title, reference, eye_px
        self._backend = None
        self._root = None
        self.closed = False  # the person closed the window: recording goes on without it

    @staticmethod
    def compose(
        pair: np.ndarray, refs: np.ndarray | None = None, scale: int = 1, cue: Cue | None = None
    ) -> np.ndarray:
        """(banner + H·scale [+ H·scale], 2W·scale, 3) uint8 from side-by-side (H, 2W, 3) pairs."""
        import cv2

        img = pair if refs is None else np.concatenate([pair, refs], axis=0)
        if scale > 1:
            img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)  # crisp pixels
        if cue is None:
            return np.ascontiguousarray(img)
        banner = np.empty((StereoPreview.BANNER_PX, img.shape[1], 3), np.uint8)
        banner[:] = (200, 30, 30) if cue.pressed else (40, 40, 40)
        cv2.putText(
            banner, cue.text(), (8, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA
        )
        img = np.concatenate([banner, img], axis=0)
        if cue.pressed:  # a red frame too: visible from the corner of the eye
            cv2.rectangle(img, (0, 0), (img.shape[1] - 1, img.shape[0] - 1), (200, 30, 30), 4)
        return img

    def scale_for(self, eye_width: int) -> int:
        return max(1, self.eye_px // eye_width)

    def show(self, pair: np.ndarray, refs: np.ndarray | None = None, cue: Cue | None = None) -> None:
        if self.closed:
            return
        scale = self.scale_for(pair.shape[1] // 2)
        live = self.compose(pair, None, scale, cue)
        refs = refs if self.reference else None
        if self._backend is None:
            self._backend = self._pick_backend()
        if self._backend == "tk":
            self._show_tk(live, refs, scale)
        else:
            import cv2

            img = live if refs is None else np.concatenate([live, self.compose(refs, None, scale)], axis=0)
            cv2.imshow(self.title, img[..., ::-1])
            cv2.waitKey(1)

    def _show_tk(self, live: np.ndarray, refs: np.ndarray | None, scale: int) -> None:
        import tkinter as tk

        if self._root is None:
            self._root = tk.Tk()
            self._root.title(self.title)
            self._root.protocol("WM_DELETE_WINDOW", self.close)
            self._labels = [tk.Label(self._root, bd=0) for _ in range(2)]
            for label in self._labels:
                label.pack()
            self._photos, self._shown_refs = [None, None], None
        self._put(0, live)
        if refs is not self._shown_refs:  # the no-wire pair changes once per episode: upload it only then
            self._shown_refs = refs
            self._put(1, None if refs is None else self.compose(refs, None, scale))
        self._root.update()

    def _put(self, i: int, img: np.ndarray | None) -> None:
        import tkinter as tk

        label, photo = self._labels[i], self._photos[i]
        if img is None:
            label.configure(image="")
            self._photos[i] = None
            return
        h, w = img.shape[:2]
        if photo is None or (photo.height(), photo.width()) != (h, w):
            photo = self._photos[i] = tk.PhotoImage(master=self._root, width=w, height=h)
            label.configure(image=photo)
        photo.configure(data=b"P6 %d %d 255\n" % (w, h) + img.tobytes(), format="PPM")

    @staticmethod
    def _pick_backend() -> str:
        try:
            import tkinter  # noqa: F401

            return "tk"
        except ImportError:
            pass
        try:
            import cv2

            cv2.namedWindow("__lhi_probe__")
            cv2.destroyWindow("__lhi_probe__")
            return "cv2"
        except Exception:  # noqa: BLE001  (opencv-python-headless has no HighGUI)
            raise TeleopSetupError(
                "the stereo preview needs Tk (python3-tk on Debian/Ubuntu) or opencv-python's "
                "HighGUI; install one, or record with --preview=false"
            ) from None

    def close(self) -> None:
        self.closed = True
        if self._root is not None:
            self._root.destroy()
            self._root = None
        elif self._backend == "cv2":
            import cv2

            cv2.destroyAllWindows()


class TeleopOperator(Operator):
    """A LeRobot ``Teleoperator`` as an Operator: :meth:`connect` connects it, :meth:`close` disconnects it again."""

    def __init__(
        self,
        teleop,
        speed_mm_s: float = 10.0,
        v_max: float = V_MAX_MM_S,
        preview: StereoPreview | None = None,
        realtime_hz: float | None = None,
        axes: str = "x,y,z",
        lhi: bool = False,
    ):
        """``realtime_hz``: pace ``act`` to this control rate (a person needs the sim at wall-clock speed).
        ``axes``: which teleop delta drives each world axis (:func:`parse_axes`). ``lhi``: the preview's banner
        shows the intervention button (in manual mode the button means nothing)."""
        self.teleop = teleop
        self.speed = float(speed_mm_s)
        self.v_max = float(v_max)
        self.preview = preview
        self.clock = ControlClock(realtime_hz) if realtime_hz else None
        self.axes = parse_axes(axes)
        self.lhi = lhi
        self.last_events: dict = {}
        self._env = None
        self._refs: np.ndarray | None = None
        self._cue = Cue(0.0, np.zeros(3), lhi=lhi)
        self._steps = 0
        self._drew = True  # the last tick drew the preview

    def attach_env(self, env) -> None:
        """Show ``env.render()`` (the render-size stereo pair) in the preview instead of the observation's images."""
        self._env = env

    def connect(self) -> None:
        if not getattr(self.teleop, "is_connected", False):
            self.teleop.connect()

    def close(self) -> None:
        if getattr(self.teleop, "is_connected", False):
            self.teleop.disconnect()
        if self.preview is not None:
            self.preview.close()

    def reset(self, seed: int | None = None) -> None:  # a person needs no seed
        self.last_events = {}
        self._cue = Cue(0.0, np.zeros(3), lhi=self.lhi)
        self._steps = 0
        if self.clock is not None:
            self.clock.restart()
        self._refs = None
        if self.preview is not None and self._env is not None:
            if self.preview.reference:
                self._refs = self._refs_at_render_size()
            # the start frame now, before the clock runs (the first show opens the window: ~0.1 s)
            self.preview.show(*self._view(None), self._cue)

    def _refs_at_render_size(self) -> np.ndarray | None:
        """The env's own no-wire pair, side by side, at the render size (rendering another would draw from the
        camera's sensor-noise generator and change the episode's frames)."""
        import cv2

        env = self._env.unwrapped
        pair = env.reference_pair() if hasattr(env, "reference_pair") else None
        if pair is None:
            return None
        refs, r = np.concatenate(pair, axis=1), env.render_size
        return refs if refs.shape[0] == r else cv2.resize(refs, (2 * r, r), interpolation=cv2.INTER_LINEAR)

    def act(self, observation: dict, state=None) -> OperatorCommand:
        late = self.clock.wait() if self.clock is not None else False
        action = self.teleop.get_action()
        cmd = self.command(action, self._events())
        if self.preview is not None:
            self._update_cue(cmd.velocity, cmd.intervention)
            # behind the clock (a busy machine): skip this preview frame to catch up, never two in a row
            self._drew = not (late and self._drew)
            if self._drew:
                self.preview.show(*self._view(observation), self._cue)
        return cmd

    def _view(self, observation: dict) -> tuple[np.ndarray, np.ndarray | None]:
        """(live pair, no-wire pair) side by side: the env's render-size crops, else the observation's images."""
        if self._env is not None:
            return self._env.render(), self._refs
        px = observation["pixels"]
        refs = np.concatenate([px[c] for c in REF_CAMERAS], axis=1) if REF_CAMERAS[0] in px else None
        return np.concatenate([px[c] for c in CAMERAS], axis=1), refs

    def _events(self) -> dict:
        """The teleoperator's events for the action just read."""
        # LeRobot's keyboard teleoperators forget every key in get_teleop_events() and count on the OS's key
        # repeat to see a held key again; X delivers the repeats late (in a burst at the release), so a held arrow
        # would move one tick only. Keep what was held: a key stays down until its release event.
        held = getattr(self.teleop, "current_pressed", None)
        held = dict(held) if isinstance(held, dict) else None
        events = self.teleop.get_teleop_events() if hasattr(self.teleop, "get_teleop_events") else {}
        if held is not None:
            self.teleop.current_pressed.update(held)
        return events

    def command(self, action: dict, events: dict) -> OperatorCommand:
        """An action already read from the teleoperator (its Cartesian delta) and its events as the tick's command:
        the delta on the world axes, scaled to mm/s and clipped; the button is ``TeleopEvents.IS_INTERVENTION``.
        Raises ValueError naming the keys the action has when it is no Cartesian delta."""
        from lerobot.teleoperators.utils import TeleopEvents

        missing = [k for k in DELTA_KEYS if k not in action]
        if missing:
            raise ValueError(
                f"teleoperator {type(self.teleop).__name__} gives {sorted(action)}; a Cartesian delta "
                f"{list(DELTA_KEYS)} is needed (e.g. --teleop.type=keyboard_ee or gamepad)"
            )
        raw = [float(action[k]) for k in DELTA_KEYS]
        delta = np.clip(np.array([sign * raw[i] for i, sign in self.axes]), -1.0, 1.0)
        velocity = np.clip(self.speed * delta, -self.v_max, self.v_max).astype(np.float32)
        self.last_events = events
        intervention = bool(events.get(TeleopEvents.IS_INTERVENTION, events.get("is_intervention", False)))
        return OperatorCommand(velocity=velocity, intervention=intervention)

    def _update_cue(self, velocity: np.ndarray, pressed: bool) -> None:
        c = self._cue
        if pressed:
            c.press_steps = c.press_steps + 1 if c.pressed else 1
            c.presses += int(not c.pressed)
            c.recovery_frames += 1
        c.pressed, c.velocity = pressed, velocity
        c.t_s = self._steps * (self.clock.period if self.clock else 0.05)
        self._steps += 1

    def event(self, name: str) -> bool:
        """Whether the latest tick's events hold ``TeleopEvents.<name>`` (e.g. ``"RERECORD_EPISODE"``)."""
        from lerobot.teleoperators.utils import TeleopEvents

        return bool(self.last_events.get(getattr(TeleopEvents, name), False))

    def paced(self) -> bool:
        return self.clock is not None

    def pacing_report(self) -> dict | None:
        return self.clock.report() if self.clock is not None else None


class TeleopCommand(TeleopOperator):
    """The robot path's operator: a LeRobot teleoperator's Cartesian command in mm/s (``{x,y,z}.vel``) or its
    Cartesian delta (converted as :class:`TeleopOperator` does: axes, scaling), and its intervention button:
    ``TeleopEvents.IS_INTERVENTION``, or a truthy value of the action key ``intervention_key``."""

    def __init__(
        self,
        teleop,
        speed_mm_s: float = 10.0,
        axes: str | None = None,
        intervention_key: str | None = None,
        v_max: float = V_MAX_MM_S,
    ):
        super().__init__(teleop, speed_mm_s=speed_mm_s, v_max=v_max, axes=axes or "x,y,z")
        self.intervention_key = intervention_key

    def connect(self) -> None:
        super().connect()
        self._check_key(self.teleop.action_features)

    def _check_key(self, keys) -> None:
        if self.intervention_key is not None and self.intervention_key not in keys:
            raise UserError(
                f"--robot_loop.intervention_key={self.intervention_key!r} is not in the "
                f"teleoperator's action {sorted(keys)}"
            )

    def act(self, observation: dict | None, state=None) -> OperatorCommand:
        from lerobot.teleoperators.utils import TeleopEvents

        action = self.teleop.get_action()
        events = self.teleop.get_teleop_events() if hasattr(self.teleop, "get_teleop_events") else {}
        if all(k in action for k in VEL_KEYS):
            v = np.clip([float(action[k]) for k in VEL_KEYS], -self.v_max, self.v_max).astype(np.float32)
            cmd = OperatorCommand(
                velocity=v, intervention=bool(events.get(TeleopEvents.IS_INTERVENTION, False))
            )
            self.last_events = events
        else:  # delta_{x,y,z} (keyboard_ee, gamepad, ...); raises naming what is missing
            cmd = self.command(action, events)
        if self.intervention_key is not None:
            self._check_key(action)
            cmd = OperatorCommand(velocity=cmd.velocity, intervention=bool(action[self.intervention_key]))
        return cmd


def make_teleop_operator(
    teleop_config,
    speed_mm_s: float = 10.0,
    preview: bool = True,
    realtime_hz: float | None = float(CONTROL_HZ),
    axes: str | None = None,
    lhi: bool = False,
    preview_reference: bool = False,
) -> TeleopOperator:
    """Build and connect the teleoperator from a LeRobot ``TeleoperatorConfig`` (``--teleop.type=...``).

    Raises :class:`TeleopSetupError` (one line: what to install or run) when there is no display or the
    teleoperator's optional package is missing.
    """
    require_display()
    from lerobot.teleoperators import make_teleoperator_from_config

    if axes is None:  # keyboard_ee: up arrow = insert (+x), left/right = ±y, shift/right-shift = ∓z
        axes = "-y,x,z" if teleop_config.type == "keyboard_ee" else "x,y,z"
    try:  # keyboard_ee checks for pynput when built, the gamepad for pygame / hidapi when connected
        teleop = make_teleoperator_from_config(teleop_config)  # keyboard_ee, gamepad, ... (or a plugin's)
        op = TeleopOperator(teleop, speed_mm_s=speed_mm_s, realtime_hz=realtime_hz, axes=axes, lhi=lhi)
        op.connect()
    except ImportError as e:
        raise missing_extra_error(teleop_config.type, e) from None
    if preview:
        op.preview = StereoPreview(reference=preview_reference)
    return op
