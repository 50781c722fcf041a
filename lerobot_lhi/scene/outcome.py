"""Outcome detectors: pure functions of the sim state, plus a monitor that accumulates them over an episode.

The paper's two failure patterns (Fig. 5): (1) the wire tip passes outside the hole, (2) the wire bends against the
screw face. Both are judged on the wire tip expressed in the block frame (origin at the hole centre on the face
plate's mid-plane, x into the hole); the geometry constants mirror assets/wire_insertion.xml.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from lerobot_lhi.contract import Failure

# block geometry (metres, block frame) -- keep in sync with the MJCF
PLATE_HALF_T = 0.5e-3
HOLE_R = 0.9e-3  # inradius of the octagonal hole (1.8 mm across flats)
OUTLINE_Y = 5.2e-3  # face outline half-width
OUTLINE_TOP = 4.5e-3  # top of the face (the block closes the face down to the table)
CHAMBER_X = (PLATE_HALF_T, 9.8e-3)
CHAMBER_Y = (-4.5e-3, 1.4e-3)
CHAMBER_Z = (-1.4e-3, 1.4e-3)
WIRE_R = 0.4e-3

INSERTED_DEPTH = (
    2.5e-3  # tip this far past the hole centre (2 mm behind the plate, inside the chamber) = inserted
)
BEND_DEG = 10.0  # free wire 0.2 deg, clean insertions <= 6 deg
FACE_FORCE_N = 3.0  # wire-block normal force while the tip has not passed the plate (clean <= 0.1 N)
PENETRATION_M = (
    0.4e-3  # a contact deeper than r + this = the wire centre is inside a solid: a physics artefact
)
MAX_VERTEX_SPEED = 2.0  # m/s; the gripper moves at <= 20 mm/s, so anything near this is an instability


def in_chamber(tip_b: np.ndarray, depth: float = INSERTED_DEPTH) -> bool:
    """Wire tip through the hole: inside the chamber and at least ``depth`` past the hole centre."""
    return bool(
        depth <= tip_b[0] <= CHAMBER_X[1]
        and CHAMBER_Y[0] <= tip_b[1] <= CHAMBER_Y[1]
        and CHAMBER_Z[0] <= tip_b[2] <= CHAMBER_Z[1]
    )


def past_face(tip_b: np.ndarray) -> bool:
    return bool(tip_b[0] > -PLATE_HALF_T)


def outside_hole(tip_b: np.ndarray) -> bool:
    """Pattern 1: the tip is past the face plane but outside the block's outline (beside or above the block)."""
    return past_face(tip_b) and bool(abs(tip_b[1]) > OUTLINE_Y or tip_b[2] > OUTLINE_TOP)


def bend_angle_deg(verts: np.ndarray, first_free: int = 1) -> float:
    """Angle between the first free segment and the last one (pattern 2's shape cue)."""
    a = verts[first_free + 1] - verts[first_free]
    b = verts[-1] - verts[-2]
    # exact near 0, unlike acos
    return float(np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b)), np.dot(a, b))))


def _inside_outline(yz: np.ndarray) -> bool:
    """More than PENETRATION_M inside the face outline (the face is closed down to the table)."""
    return bool(abs(yz[0]) <= OUTLINE_Y - PENETRATION_M and yz[1] <= OUTLINE_TOP - PENETRATION_M)


def crossed_plate_outside_hole(prev_b: np.ndarray, tip_b: np.ndarray) -> bool:
    """The tip centre crossed the plate's mid-plane inside solid material (tunnelling), not through the hole.

    Same rule as the contact check: the centre is more than PENETRATION_M inside the solid (beyond the hole wall,
    inside the outline). A tip that snaps sideways off the face's edge moves ~1 mm between two checks, so the
    interpolated crossing point only counts if the tip also ended up inside the outline.
    """
    if not (prev_b[0] <= 0.0 < tip_b[0]) or not _inside_outline(tip_b[1:]):
        return False
    s = -prev_b[0] / max(tip_b[0] - prev_b[0], 1e-12)
    yz = prev_b[1:] + s * (tip_b[1:] - prev_b[1:])
    return _inside_outline(yz) and bool(np.max(np.abs(yz)) > HOLE_R + PENETRATION_M)


@dataclass
class WireContacts:
    """Wire-vs-solid contacts of one physics state."""

    face_force: float  # summed normal force on the wire, N
    max_depth: float  # deepest penetration (positive), m


def wire_contacts(model: mujoco.MjModel, data: mujoco.MjData) -> WireContacts:
    force, depth = 0.0, 0.0
    f6 = np.zeros(6)
    for i in range(data.ncon):
        c = data.contact[i]
        if c.flex[0] < 0 and c.flex[1] < 0:
            continue
        depth = max(depth, -float(c.dist))
        mujoco.mj_contactForce(model, data, i, f6)
        force += abs(f6[0])
    return WireContacts(force, depth)


@dataclass
class OutcomeMonitor:
    """Accumulates failure events over an episode; ``update`` runs every few physics substeps (10 ms)."""

    outside_hole: bool = False  # the condition held at some check during the current control step
    wire_bent: bool = False
    ever_outside_hole: bool = False
    ever_wire_bent: bool = False
    first_failure: Failure | None = None  # OUTSIDE_HOLE / WIRE_BENT, whichever happened first
    guard: Failure | None = None  # PENETRATION / UNSTABLE: the episode must end
    max_bend_deg: float = 0.0
    max_face_force: float = 0.0
    bend_deg: float = 0.0
    face_force: float = 0.0
    _prev_tip_b: np.ndarray | None = None

    def begin_step(self) -> None:
        self.outside_hole = self.wire_bent = False

    def update(
        self,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        verts: np.ndarray,
        tip_b: np.ndarray,
        vert_speed: float,
    ) -> None:
        if not (np.all(np.isfinite(verts)) and vert_speed < MAX_VERTEX_SPEED):
            self.guard = Failure.UNSTABLE
            return
        contacts = wire_contacts(model, data)
        self.bend_deg = bend_angle_deg(verts)
        # counted until the tip is through the plate: a tip pressed on the face sinks ~0.1-0.2 mm into it (soft
        # contact), so "in front of the face plane" would drop the force exactly when it peaks
        self.face_force = contacts.face_force if tip_b[0] < PLATE_HALF_T else 0.0
        self.max_bend_deg = max(self.max_bend_deg, self.bend_deg)
        self.max_face_force = max(self.max_face_force, self.face_force)
        if contacts.max_depth > WIRE_R + PENETRATION_M or (
            self._prev_tip_b is not None and crossed_plate_outside_hole(self._prev_tip_b, tip_b)
        ):
            self.guard = Failure.PENETRATION
        self._prev_tip_b = tip_b.copy()
        if outside_hole(tip_b):
            self.outside_hole = self.ever_outside_hole = True
            self.first_failure = self.first_failure or Failure.OUTSIDE_HOLE
        if self.bend_deg > BEND_DEG or self.face_force > FACE_FORCE_N:
            self.wire_bent = self.ever_wire_bent = True
            self.first_failure = self.first_failure or Failure.WIRE_BENT


def final_failure(tip_b: np.ndarray, monitor: OutcomeMonitor) -> Failure | None:
    """Reason an episode that reached p_end did not succeed (None = success).

    The first failure event wins: with friction 0.3 a wire bent on the face slides along it and off its edge, so
    pattern 2 often ends looking like pattern 1.
    """
    if in_chamber(tip_b):
        return None
    if monitor.first_failure:
        return monitor.first_failure
    if outside_hole(tip_b):
        return Failure.OUTSIDE_HOLE
    return Failure.WIRE_BENT if not past_face(tip_b) else Failure.NOT_INSERTED
