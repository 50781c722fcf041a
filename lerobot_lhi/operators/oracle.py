"""OracleOperator: a scripted operator with privileged state (true hole pose, true wire tip).

Manual mode (Algorithm 1): approach a stand-off point in front of the hole with a proportional law, and once the
wire tip is on the hole's line (within ``tol``) feed along +x. Watch mode (Algorithm 2, LHI): the weak policy drives;
the oracle only presses the intervention button when a failure happens or is imminent, pulls the wire back to the
stand-off point while pressed, and releases when the wire is straight and safe again. In both modes ``velocity`` is
the operator's command v_t in mm/s (its insertion command while not pressed, its recovery command while pressed).

``human_like=True`` makes demonstrations less machine-perfect: the oracle reacts to the state as it was 1-2
control steps ago, adds velocity jitter and a slow drift, and draws its gain, feed speed and alignment tolerance per
episode. ``blind=True`` ignores the wire's posture (it assumes a centred, straight wire at the nominal reach): it
fails most episodes with both of the paper's failure patterns, which is how tests and demos make failures happen. ``aim_error_mm`` > 0
misjudges the tip's y, z by a N(0, aim_error_mm) offset drawn at every ``reset``: a stand-in for a weak policy
that sometimes fails and sometimes succeeds.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from lerobot_lhi.contract import (
    CONTROL_HZ,
    V_MAX_MM_S as V_MAX,  # mm/s, the env's velocity limit
)
from lerobot_lhi.operators.base import Operator, OperatorCommand
from lerobot_lhi.scene.outcome import PLATE_HALF_T, WIRE_R
from lerobot_lhi.scene.world import WIRE_REACH_M, SceneState

FACE_X = -(PLATE_HALF_T + WIRE_R) * 1e3  # tip-centre x (block frame, mm) at which the tip touches the face


@dataclass
class OracleOperator(Operator):
    human_like: bool = False
    watch: bool = False
    blind: bool = False
    aim_error_mm: float = 0.0
    kp: float = 5.0  # 1/s, proportional gain towards the target
    feed_speed: float = 10.0  # mm/s along +x once aligned
    tol: float = 0.15  # mm, lateral alignment needed before feeding
    standoff: float = 4.0  # mm in front of the hole centre: the alignment / safe point
    pull_speed: float = 10.0  # mm/s, straight pull-back while the tip is at the face (watch mode)
    # watch-mode triggers: wire near the face and off the hole's line, or early bending / face force
    warn_distance: float = 1.0  # mm in front of the face
    warn_lateral: float = 0.5  # mm off the hole's line
    warn_bend_deg: float = 4.0
    warn_force: float = 1.0  # N
    control_hz: float = float(CONTROL_HZ)
    pressed: bool = field(default=False, init=False)

    def __post_init__(self) -> None:
        self.reset(None)

    def reset(self, seed: int | None = None) -> None:
        self._rng = np.random.default_rng(seed)
        self.pressed = False
        self._feeding = False
        self._drift = np.zeros(3)
        self._history: deque[SceneState] = deque(maxlen=3)
        if self.human_like:
            r = self._rng
            self._lag = int(r.integers(1, 3))  # control steps of reaction lag
            self._kp = self.kp * r.uniform(0.7, 1.0)
            self._feed = self.feed_speed * r.uniform(0.7, 1.2)
            self._tol = self.tol * r.uniform(0.7, 1.2)
            self._jitter = r.uniform(0.2, 0.5)  # mm/s
        else:
            self._lag, self._kp, self._feed, self._tol, self._jitter = (
                0,
                self.kp,
                self.feed_speed,
                self.tol,
                0.0,
            )
        self._aim = (
            np.array([0.0, *self._rng.normal(0.0, self.aim_error_mm, 2)]) if self.aim_error_mm > 0 else 0.0
        )

    # --- the operator protocol -------------------------------------------------------------------------------
    def act(self, observation: dict | None, state: SceneState | None = None) -> OperatorCommand:
        if state is None:
            raise TypeError(
                "OracleOperator.act needs the scene's privileged state (env.unwrapped.scene_state())"
            )
        self._history.append(state)
        seen = self._history[max(0, len(self._history) - 1 - self._lag)]  # what a lagging human perceives
        v_ins = self._insertion(seen)
        if not self.watch:
            return OperatorCommand(self._noisy(v_ins), False)
        if self.pressed and self._safe(seen):
            self.pressed = False
        elif not self.pressed and self._danger(seen):
            self.pressed = True
            self._feeding = False
        v = self._recovery(seen) if self.pressed else v_ins
        return OperatorCommand(self._noisy(v), self.pressed)

    # --- policy pieces (mm, world frame) ---------------------------------------------------------------------
    def _tip(self, s: SceneState) -> np.ndarray:
        if self.blind:  # where the tip would be for a centred straight wire
            return s.gripper_pos + np.array([WIRE_REACH_M * 1e3, 0.0, 0.0]) + self._aim
        return s.tip_pos + self._aim

    def _tip_b(self, s: SceneState) -> np.ndarray:
        """Tip in the block frame as this oracle believes it."""
        r = _yaw(s.theta)
        return r.T @ (self._tip(s) - s.hole_pos)

    def _insertion(self, s: SceneState) -> np.ndarray:
        tip = self._tip(s)
        lateral = s.hole_pos[1:] - tip[1:]
        near_face = self._tip_b(s)[0] > FACE_X - 0.6
        if not self._feeding and np.max(np.abs(lateral)) <= self._tol:
            self._feeding = True
        if self._feeding:
            # keep correcting sideways until the tip is at the face; inside the hole sideways motion drags the wire
            v = np.array([self._feed, *(0.0 if near_face else self._kp) * lateral])
        else:
            target_x = s.hole_pos[0] - self.standoff
            v = self._kp * np.array([target_x - tip[0], *lateral])
        return np.clip(v, -V_MAX, V_MAX)

    def _danger(self, s: SceneState) -> bool:
        if s.wire_bent or s.outside_hole or s.bend_deg > self.warn_bend_deg or s.face_force > self.warn_force:
            return True
        tip_b = s.tip_in_block
        off_line = np.max(np.abs(s.tip_pos[1:] - s.hole_pos[1:])) > self.warn_lateral
        approaching = FACE_X - self.warn_distance < tip_b[0] and not s.inserted
        return bool(approaching and off_line)

    def _safe_point(self, s: SceneState) -> np.ndarray:
        return s.hole_pos - np.array([self.standoff, 0.0, 0.0])

    def _recovery(self, s: SceneState) -> np.ndarray:
        if s.tip_in_block[0] > FACE_X - 0.6:  # at / past the face: pull straight back first, no sideways drag
            return np.array([-self.pull_speed, 0.0, 0.0])
        return np.clip(self._kp * (self._safe_point(s) - s.tip_pos), -V_MAX, V_MAX)

    def _safe(self, s: SceneState) -> bool:
        err = np.abs(self._safe_point(s) - s.tip_pos)
        return bool(err[0] < 0.5 and np.max(err[1:]) < 0.3 and s.bend_deg < 2.0)

    def _noisy(self, v: np.ndarray) -> np.ndarray:
        if self.human_like:
            self._drift = 0.9 * self._drift + self._rng.normal(0.0, 0.3 * self._jitter, 3)
            v = v + self._drift + self._rng.normal(0.0, self._jitter, 3)
        return np.clip(v, -V_MAX, V_MAX).astype(np.float32)


def _yaw(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
