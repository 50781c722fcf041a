"""The wire-insertion world: load the MJCF once, randomise it per episode from one generator, step it.

SI units inside (metres, m/s); the gym env converts its mm / mm/s interface once. World frame: origin at the hole
centre on the face plate's mid-plane for the block at theta = 0 without placement offset (the *nominal* hole),
+x = insertion direction, z up.

The paper's two uncertainties, per episode (every draw from the ``np.random.Generator`` passed to ``sample``):

Hole position (both conditions)
- block yaw theta ~ U[0, 30] deg (paper Fig. 12) about a vertical axis PIVOT_X_M = 6 mm behind the hole (the block's
  mounting post), so the hole itself moves: by d(1 - cos theta) in depth (0 ... +0.80 mm) and -d sin theta sideways
  (0 ... -3.0 mm);
- the block's placement on the board: U[-0.5, 0.5] mm in x and U[-1.5, 1.5] mm in y.
  Together the hole centre lies in x in [-0.5, 1.3] mm, y in [-4.5, 1.5] mm, z = 0.

Wire posture (per ``Condition``: the lab of §4.3-4.5, wire attached by hand; the room of §4.6, automatic picking)
- grasp offset of the wire in the fingers ~ U[-5, 5] mm in y and z (paper §4.1), both conditions;
- tilt of the wire in the fingers about y and z ~ U[-t, t] each: lab t = 3 deg, room t = 4 deg (at the 38.5 mm
  reach, 4 deg moves the tip 2.7 mm and turns its axis);
- pre-bend: the wire is rarely straight. A static lateral load on the tip in a random direction bends the free
  35 mm like a cantilever, tip deflection ~ U[0, b]: lab b = 0.6 mm, room b = 1.0 mm (the load also breaks the
  symmetry of a perfectly straight column, which pushed head-on would never buckle but tunnel through the plate);
- grasp position along the wire (the reach: where the tip is along the insertion axis) ~ U[-r, r]: lab r = 1.0 mm,
  room r = 1.5 mm.
  The lab's ranges are two thirds of the room's: a person attaching the wire by hand places it more carefully than
  the automatic picking does, but not to a tenth of a millimetre. (At t = 2 deg, b = 0.3 mm, r = 0.5 mm the baseline
  CNN inserted 36/36 from p_home: too little uncertainty to rank models.)

Start, light and camera
- gripper start p_home + p_noise (Algorithm 1 l.3): p_home puts a straight, centred wire's tip 12 mm in front of the
  nominal hole; p_noise ~ U[-2, 2] mm in x and U[-3, 3] mm in y and z;
- lighting preset (``LIGHTING``; "mixed" draws one of the room's sunny / cloudy / night) with per-episode jitter of
  intensity, colour and key direction;
- per-episode camera exposure and white balance, and per-frame sensor noise (``scene.cameras.SensorModel``);
- room only: material tints of bench and block, and up to six low clutter parts on the bench off the approach.

Perturbation factors (``scene/perturbations.py`` is their spec, with every range): camera rig pose, lighting,
distractors, appearance and image corruption at levels 0 (nominal) .. 3, each drawn from its own generator (never
the one above), so a seed's draws here are the same under every factor and level; ``randomized`` holds the
training draws of the same factors (``randomize``), from generators of their own too.

p_end: the episode ends when the gripper's x reaches P_END_M, where a straight, centred wire's tip is 6.5 mm past
the nominal hole; at every hole depth and reach above the tip is then 3.2-8.5 mm past the hole, inside the chamber.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from lerobot_lhi.contract import ROOM_LIGHTING
from lerobot_lhi.scene import outcome, perturbations
from lerobot_lhi.scene.cameras import configure_stereo_rig, move_rig

ASSET = Path(__file__).parent / "assets" / "wire_insertion.xml"

THETA_RANGE_DEG = (0.0, 30.0)
PIVOT_X_M = 0.006  # block yaw axis, behind the hole centre (block frame x)
PLACEMENT_MM = np.array([0.5, 1.5, 0.0])  # half-ranges of the block's placement offset on the board
GRASP_OFFSET_MM = 5.0
WIRE_REACH_M = 0.0385  # gripper origin (wire vertex 0) -> tip of the straight wire, along +x
P_HOME_M = np.array([-0.012 - WIRE_REACH_M, 0.0, 0.0])
P_NOISE_MM = np.array([2.0, 3.0, 3.0])  # half-ranges of the uniform start noise
# gripper x at which a straight, centred wire's tip is 6.5 mm past the nominal hole
P_END_M = 0.0065 - WIRE_REACH_M
# gripper box; z down to -9 mm keeps the fingers (2.8 mm below the gripper origin) above the bench at -12 mm
WORKSPACE_M = (np.array([-0.09, -0.025, -0.009]), np.array([P_END_M + 0.002, 0.025, 0.025]))
TIP_LOAD_N = 0.003  # the smallest lateral tip load (imperfection), also with no pre-bend
# tip deflection per newton of lateral tip load, measured on the compiled rod (tests/test_scene_world.py checks it;
# the Euler-Bernoulli cantilever L^3 / 3EI with EI = 6e-4 N m^2 gives 0.024 m/N for the free 35 mm alone)
TIP_COMPLIANCE_M_PER_N = 0.0274
CHECK_EVERY = 10  # physics substeps between outcome checks (10 ms)
SETTLE_S = 0.15  # damped settling of the loaded wire at reset (the rod is undamped during the episode)


@dataclass(frozen=True)
class Condition:
    """The paper's two set-ups: how much the wire's posture varies and what the bench looks like."""

    tilt_deg: float  # half-range of the wire's tilt in the fingers, about y and about z
    bend_mm: float  # maximum pre-bend (tip deflection of the free wire)
    reach_mm: float  # half-range of the grasp position along the wire
    clutter: bool  # parts on the bench, material tints
    lighting: str  # default lighting


CONDITIONS: dict[str, Condition] = {
    # §4.3-4.5: blackout curtains, one fixed light, wire attached to the fingers by hand
    "lab": Condition(tilt_deg=3.0, bend_mm=0.6, reach_mm=1.0, clutter=False, lighting="curtain"),
    # §4.6: no curtains (sunny / cloudy / night), the wire picked automatically: more posture, random grasp position
    "room": Condition(tilt_deg=4.0, bend_mm=1.0, reach_mm=1.5, clutter=True, lighting="mixed"),
}

# Lighting presets: per light (key, fill, spot) diffuse RGB, specular scale, ambient RGB; headlight (ambient, diffuse);
# per-episode jitter; the camera's exposure range, white-balance jitter and sensor noise (std in 8-bit levels before
# the exposure gain). "curtain" is §4.3-4.5's single fixed light behind blackout curtains (no jitter); sunny / cloudy /
# night follow §4.6: bright direct sun that over-exposes the bench and glints on the copper (the thin tip washes into
# the background), flat bluish daylight, a dim warm desk lamp with the camera's gain (and noise) turned up.
# Cast shadows are off everywhere: on a software renderer a 1024 shadow map costs 6-10 ms per stereo step.
LIGHTING: dict[str, dict] = {
    "curtain": dict(
        key=((0.75, 0.75, 0.75), 0.15, (0.12, 0.12, 0.12)),
        fill=((0, 0, 0), 0.0, (0, 0, 0)),
        spot=((0, 0, 0), 0.0, (0, 0, 0)),
        headlight=((0.08, 0.08, 0.08), (0.25, 0.25, 0.25)),
        jitter=0.0,
        exposure=(1.0, 1.0),
        white_balance=0.0,
        noise=1.0,
    ),
    "sunny": dict(
        key=((1.6, 1.45, 1.2), 1.0, (0.30, 0.28, 0.24)),
        fill=((0.30, 0.32, 0.36), 0.2, (0, 0, 0)),
        spot=((0, 0, 0), 0.0, (0, 0, 0)),
        headlight=((0.10, 0.10, 0.10), (0.15, 0.15, 0.15)),
        jitter=0.15,
        exposure=(1.1, 1.5),
        white_balance=0.05,
        noise=1.5,
    ),
    "cloudy": dict(
        key=((0.32, 0.35, 0.40), 0.05, (0.30, 0.32, 0.36)),
        fill=((0.25, 0.27, 0.32), 0.0, (0, 0, 0)),
        spot=((0, 0, 0), 0.0, (0, 0, 0)),
        headlight=((0.15, 0.16, 0.18), (0.2, 0.2, 0.22)),
        jitter=0.15,
        exposure=(0.9, 1.2),
        white_balance=0.05,
        noise=2.0,
    ),
    "night": dict(
        key=((0.04, 0.04, 0.06), 0.0, (0.02, 0.02, 0.03)),
        fill=((0, 0, 0), 0.0, (0, 0, 0)),
        spot=((1.3, 1.0, 0.65), 0.4, (0, 0, 0)),
        headlight=((0.03, 0.03, 0.04), (0.06, 0.06, 0.07)),
        jitter=0.15,
        exposure=(1.4, 1.9),
        white_balance=0.05,
        noise=3.5,
    ),
}
PRESETS = tuple(LIGHTING)
ROOM_PRESETS = ROOM_LIGHTING  # what "mixed" draws from: §4.6's room has no curtains
LIGHTING_CHOICES = (*PRESETS, "mixed")
CONDITION_CHOICES = tuple(CONDITIONS)
N_CLUTTER = 6
# clutter stays off the approach corridor and the block: |y| >= 9 mm there
CLUTTER_BOX_MM = ((-45.0, 20.0), (-24.0, 24.0))
CLUTTER_CORRIDOR_MM = ((-35.0, 14.0), 9.0)


def _quat_yz(tilt: np.ndarray) -> np.ndarray:
    """Rotation by tilt[1] about z, then tilt[0] about y (rad), as a MuJoCo quaternion."""
    qz = np.array([np.cos(tilt[1] / 2), 0.0, 0.0, np.sin(tilt[1] / 2)])
    qy = np.array([np.cos(tilt[0] / 2), 0.0, np.sin(tilt[0] / 2), 0.0])
    q = np.zeros(4)
    mujoco.mju_mulQuat(q, qz, qy)
    return q


@dataclass(frozen=True)
class EpisodeParams:
    """Everything random about one episode (SI units)."""

    theta: float  # block yaw about its pivot, rad
    block_offset: np.ndarray  # (3,) placement of the block on the board, m
    grasp_offset: np.ndarray  # (2,) wire offset in the fingers, y and z, m
    tilt: np.ndarray  # (2,) wire tilt in the fingers about y and z, rad
    reach: float  # grasp position along the wire: + puts the tip further forward, m
    start: np.ndarray  # (3,) gripper start, m
    lighting: str  # the preset actually used (never "mixed")
    light_gain: np.ndarray  # (4,) intensity factors for key, fill, spot, headlight
    light_tint: np.ndarray  # (3,) colour factors
    key_dir: np.ndarray  # (3,) key light direction
    tip_load: np.ndarray  # (3,) lateral load on the tip (imperfection + pre-bend), N
    exposure: float  # camera gain
    white_balance: np.ndarray  # (3,) per-channel camera gains
    noise_std: float  # sensor noise, 8-bit levels
    noise_seed: int  # seeds the per-frame sensor noise of this episode
    condition: str = "lab"
    material_tint: np.ndarray = field(default_factory=lambda: np.ones((2, 3)))  # bench, block rgb factors
    clutter: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # (k, 3) x, y (m) and yaw (rad)
    # a perturbation factor's draw (scene/perturbations.py), from its own generator: None is the nominal scene
    perturbation: perturbations.Perturbation | None = None
    # the training draws of ``randomize`` (scene/perturbations.py), one per factor, each from its own generator
    randomized: tuple[perturbations.Perturbation, ...] = ()

    @staticmethod
    def sample(
        rng: np.random.Generator,
        lighting: str | None = None,
        start_noise: bool = True,
        condition: str = "lab",
    ) -> EpisodeParams:
        """``lighting=None`` uses the condition's; ``start_noise=False`` starts at p_home exactly (Algorithm 3).

        The draws are the same whatever ``start_noise`` is, so a seed gives the same scene with and without it.
        """
        if condition not in CONDITIONS:
            raise ValueError(f"condition={condition!r}: expected one of {CONDITION_CHOICES}")
        cond = CONDITIONS[condition]
        lighting = cond.lighting if lighting is None else lighting
        if lighting not in LIGHTING_CHOICES:
            raise ValueError(f"lighting={lighting!r}: expected one of {LIGHTING_CHOICES}")
        theta = np.radians(rng.uniform(*THETA_RANGE_DEG))
        grasp = rng.uniform(-GRASP_OFFSET_MM, GRASP_OFFSET_MM, size=2) * 1e-3
        start = P_HOME_M + rng.uniform(-1.0, 1.0, size=3) * P_NOISE_MM * 1e-3 * float(start_noise)
        preset = ROOM_PRESETS[rng.integers(len(ROOM_PRESETS))] if lighting == "mixed" else lighting
        spec = LIGHTING[preset]
        j = spec["jitter"]
        gain = 1.0 + rng.uniform(-j, j, size=4)
        tint = 1.0 + rng.uniform(-j / 3, j / 3, size=3)
        key_dir = np.array([0.7, 0.5, -0.7]) + rng.uniform(-j, j, size=3) * np.array([2.0, 2.0, 0.0])
        phi = rng.uniform(0, 2 * np.pi)
        bend = rng.uniform(0.0, cond.bend_mm) * 1e-3
        load = (TIP_LOAD_N + bend / TIP_COMPLIANCE_M_PER_N) * np.array([0.0, np.cos(phi), np.sin(phi)])
        block = rng.uniform(-1.0, 1.0, size=3) * PLACEMENT_MM * 1e-3
        tilt = np.radians(rng.uniform(-cond.tilt_deg, cond.tilt_deg, size=2))
        reach = rng.uniform(-cond.reach_mm, cond.reach_mm) * 1e-3
        exposure = rng.uniform(*spec["exposure"])
        wb = 1.0 + rng.uniform(-1.0, 1.0, size=3) * spec["white_balance"]
        noise_seed = int(rng.integers(2**31))
        materials = np.ones((2, 3))
        clutter = np.zeros((0, 3))
        if cond.clutter:
            materials = 1.0 + rng.uniform(-0.08, 0.08, size=(2, 3))
            clutter = _sample_clutter(rng, int(rng.integers(2, N_CLUTTER + 1)))
        return EpisodeParams(
            theta,
            block,
            grasp,
            tilt,
            reach,
            start,
            preset,
            gain,
            tint,
            key_dir / np.linalg.norm(key_dir),
            load,
            exposure,
            wb,
            spec["noise"],
            noise_seed,
            condition,
            materials,
            clutter,
        )

    def hole_position(self) -> np.ndarray:
        """Where the hole centre is (m, world): the pivot turn plus the placement offset."""
        return hole_position(self.theta, self.block_offset)


def hole_position(theta: float, block_offset: np.ndarray) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([PIVOT_X_M * (1.0 - c), -PIVOT_X_M * s, 0.0]) + np.asarray(block_offset, float)


def _sample_clutter(rng: np.random.Generator, k: int) -> np.ndarray:
    (x0, x1), (y0, y1) = CLUTTER_BOX_MM
    (cx0, cx1), half_y = CLUTTER_CORRIDOR_MM
    out = []
    while len(out) < k:
        x, y = rng.uniform(x0, x1), rng.uniform(y0, y1)
        if cx0 <= x <= cx1 and abs(y) < half_y:
            continue
        out.append((x * 1e-3, y * 1e-3, rng.uniform(0, np.pi)))
    return np.array(out)


@dataclass(frozen=True)
class SceneState:
    """Privileged state for scripted operators and tests (mm, world frame unless noted)."""

    gripper_pos: np.ndarray  # (3,) robot tip / gripper (= agent_pos)
    tip_pos: np.ndarray  # (3,) wire tip
    tip_dir: np.ndarray  # (3,) unit direction of the wire's last segment
    tip_in_block: np.ndarray  # (3,) wire tip in the block frame (origin hole centre, x into the hole)
    hole_pos: np.ndarray  # (3,) hole centre (mid-plate)
    hole_axis: np.ndarray  # (3,) unit, block x axis in the world
    theta: float  # block yaw, rad
    grasp_offset: np.ndarray  # (2,) wire offset in y, z
    tilt_deg: np.ndarray  # (2,) wire tilt in the fingers about y, z
    reach: float  # grasp position along the wire (+ = tip further forward)
    p_end: float  # gripper x that ends the episode
    bend_deg: float
    face_force: float  # N
    inserted: bool  # tip through the hole now
    outside_hole: bool  # during the last control step
    wire_bent: bool
    ever_outside_hole: bool
    ever_wire_bent: bool
    step: int


@dataclass
class WireWorld:
    """MuJoCo model + data of the scene; ``reset(params)`` applies an episode, ``step(v)`` advances one control tick."""

    substeps: int = 50
    model: mujoco.MjModel = field(init=False)
    data: mujoco.MjData = field(init=False)

    def __post_init__(self) -> None:
        self.model = mujoco.MjModel.from_xml_path(str(ASSET))
        configure_stereo_rig(self.model)
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._block = m.body("block").id
        self._wire_root = m.body("wire_root").id
        self._wire_root_pos0 = m.body_pos[self._wire_root].copy()
        self._clutter = [m.geom(f"clutter{i}").id for i in range(N_CLUTTER)]
        self._clutter_quat0 = m.geom_quat[self._clutter].copy()
        self._clutter_z = -0.012 + np.array([_resting_height(m, g) for g in self._clutter])
        self._materials = [m.material(n).id for n in ("bench", "plastic")]
        self._mat_rgba0 = m.mat_rgba[self._materials].copy()
        self._distractors = [m.geom(f"distractor{i}").id for i in range(max(perturbations.DISTRACTOR_COUNT))]
        self._distractor_pos0 = m.geom_pos[self._distractors].copy()
        self._distractor_quat0 = m.geom_quat[self._distractors].copy()
        self._distractor_z = -0.012 + np.array([_resting_height(m, g) for g in self._distractors])
        self._rig0 = np.array(
            [np.concatenate([m.camera(n).pos, m.camera(n).quat]) for n in ("left", "right")]
        )
        self._textures = [m.texture(n).id for n in ("bench", "plastic")]
        self._tex_data0 = [self._texture(t).copy() for t in self._textures]
        self._texrepeat0 = m.mat_texrepeat[self._materials].copy()
        self._retextured = False
        # textures whose data changed at the last reset: a renderer must upload them (StereoCamera.upload_textures)
        self.changed_textures: list[int] = []
        self._mocap = m.body("gripper").mocapid[0]
        flex = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_FLEX, "wire")
        self._v0 = int(m.flex_vertadr[flex])
        self._nv = int(m.flex_vertnum[flex])
        self._tip_body = int(m.flex_vertbodyid[self._v0 + self._nv - 1])
        self._lights = [m.light(n).id for n in ("key", "fill", "spot")]
        # vertex translation dofs (m/s); the rod's twist hinges (rad/s) spin fast legitimately when it snaps
        self._slide_dofs = np.flatnonzero(m.jnt_type[m.dof_jntid] == mujoco.mjtJoint.mjJNT_SLIDE)
        self._wire_dofs = np.flatnonzero(
            np.isin(m.jnt_bodyid[m.dof_jntid], m.flex_vertbodyid[self._v0 : self._v0 + self._nv])
        )
        self.monitor = outcome.OutcomeMonitor()
        self.params: EpisodeParams | None = None
        self.n_steps = 0

    # --- episode ---------------------------------------------------------------------------------------------
    def reset(self, params: EpisodeParams) -> None:
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        m.body_quat[self._block] = [np.cos(params.theta / 2), 0.0, 0.0, np.sin(params.theta / 2)]
        m.body_pos[self._block] = params.hole_position()
        m.body_pos[self._wire_root] = self._wire_root_pos0 + [params.reach, *params.grasp_offset]
        m.body_quat[self._wire_root] = _quat_yz(params.tilt)
        d.mocap_pos[self._mocap] = params.start
        self._apply_lighting(perturbations.relight(params))
        self._apply_bench(params)
        self._apply_perturbation(params)
        d.xfrc_applied[self._tip_body, :3] = params.tip_load
        self._settle()
        self.params = params
        self.monitor = outcome.OutcomeMonitor()
        self.n_steps = 0
        self.monitor.update(m, d, self.wire_vertices(), self.tip_in_block(), 0.0)

    def _settle(self) -> None:
        """Let the loaded wire take its bent rest shape before the episode starts.

        The rod must stay undamped while pinned to the mocap gripper, so a load switched on at t = 0 would ring for
        the whole episode: damp the vertex dofs for SETTLE_S, then start from rest with time reset to 0.
        """
        m, d = self.model, self.data
        damping = m.dof_damping[self._wire_dofs].copy()
        m.dof_damping[self._wire_dofs] = 0.05
        for _ in range(int(SETTLE_S / m.opt.timestep)):
            mujoco.mj_step(m, d)
        m.dof_damping[self._wire_dofs] = damping
        d.qvel[:] = 0.0
        d.time = 0.0
        mujoco.mj_forward(m, d)

    def _apply_bench(self, p: EpisodeParams) -> None:
        m = self.model
        m.mat_rgba[self._materials, :3] = np.clip(self._mat_rgba0[:, :3] * p.material_tint, 0, 1)
        for i, g in enumerate(self._clutter):
            if i < len(p.clutter):
                x, y, yaw = p.clutter[i]
                m.geom_pos[g] = [x, y, self._clutter_z[i]]
                q = np.zeros(4)
                mujoco.mju_mulQuat(
                    q, np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]), self._clutter_quat0[i]
                )
                m.geom_quat[g] = q
            else:
                m.geom_pos[g] = [0.0, 0.0, -0.05]  # parked under the table, out of every camera's view

    def _texture(self, tex: int) -> np.ndarray:
        """A texture's pixels, a (h, w, 3) view into ``model.tex_data``."""
        m = self.model
        h, w, c = int(m.tex_height[tex]), int(m.tex_width[tex]), int(m.tex_nchannel[tex])
        return m.tex_data[m.tex_adr[tex] : m.tex_adr[tex] + h * w * c].reshape(h, w, c)

    def _apply_perturbation(self, params: EpisodeParams) -> None:
        """The rig's pose, the distractors and the textures: nominal unless a draw of the episode (its perturbation
        or a randomized factor) moves them (lighting is applied with the lights, image corruption by the camera).
        Nominal values are restored from copies, bit for bit."""
        m = self.model
        if p := perturbations.draw_of(params, "camera_pose"):
            v = p.values
            move_rig(m, self._rig0, np.asarray(v["shift_mm"]) * 1e-3, perturbations.rotation(v["turn_deg"]))
        else:
            for i, name in enumerate(("left", "right")):
                m.camera(name).pos[:], m.camera(name).quat[:] = self._rig0[i, :3], self._rig0[i, 3:]
        m.geom_pos[self._distractors] = self._distractor_pos0
        m.geom_quat[self._distractors] = self._distractor_quat0
        parts = perturbations.draw_of(params, "distractors")
        for i, (x, y, yaw) in enumerate(parts.values["parts_mm_deg"] if parts else ()):
            g = self._distractors[i]
            m.geom_pos[g] = [x * 1e-3, y * 1e-3, self._distractor_z[i]]
            a = np.radians(yaw)
            q = np.zeros(4)
            mujoco.mju_mulQuat(
                q, np.array([np.cos(a / 2), 0.0, 0.0, np.sin(a / 2)]), self._distractor_quat0[i]
            )
            m.geom_quat[g] = q
        self.changed_textures = []
        m.mat_texrepeat[self._materials] = self._texrepeat0
        if p := perturbations.draw_of(params, "appearance"):
            v = p.values
            rgb = (v["bench_rgb"], v["block_rgb"])
            contrast = (v["bench_contrast"], 1.0)
            for tex, tex0, c, k in zip(self._textures, self._tex_data0, rgb, contrast, strict=True):
                self._texture(tex)[:] = perturbations.retexture(tex0, c, k)
            m.mat_texrepeat[self._materials[0]] = self._texrepeat0[0] * v["bench_grain"]
            self._retextured, self.changed_textures = True, list(self._textures)
        elif self._retextured:
            for tex, tex0 in zip(self._textures, self._tex_data0, strict=True):
                self._texture(tex)[:] = tex0
            self._retextured, self.changed_textures = False, list(self._textures)

    def _apply_lighting(self, p: EpisodeParams) -> None:
        spec = LIGHTING[p.lighting]
        m = self.model
        for i, (lid, name) in enumerate(zip(self._lights, ("key", "fill", "spot"), strict=True)):
            diffuse, specular, ambient = spec[name]
            g = p.light_gain[i]
            m.light_diffuse[lid] = np.clip(np.array(diffuse) * p.light_tint * g, 0, 2)
            m.light_specular[lid] = specular * g
            m.light_ambient[lid] = np.clip(np.array(ambient) * g, 0, 1)
            m.light_active[lid] = float(max(diffuse) > 0 or max(ambient) > 0)
        m.light_dir[self._lights[0]] = p.key_dir
        ambient, diffuse = spec["headlight"]
        m.vis.headlight.ambient[:] = np.array(ambient) * p.light_gain[3]
        m.vis.headlight.diffuse[:] = np.array(diffuse) * p.light_gain[3]

    # --- stepping --------------------------------------------------------------------------------------------
    def step(self, velocity: np.ndarray) -> None:
        """One control tick: move the gripper at ``velocity`` (m/s, already validated/clipped) for ``substeps``."""
        m, d = self.model, self.data
        dt = m.opt.timestep
        lo, hi = WORKSPACE_M
        self.monitor.begin_step()
        for k in range(1, self.substeps + 1):
            # integrate the mocap target every substep so the motion is smooth (no 1 mm jumps per tick)
            d.mocap_pos[self._mocap] = np.clip(d.mocap_pos[self._mocap] + velocity * dt, lo, hi)
            mujoco.mj_step(m, d)
            if k % CHECK_EVERY == 0:
                speed = float(np.max(np.abs(d.qvel[self._slide_dofs]), initial=0.0))
                self.monitor.update(m, d, self.wire_vertices(), self.tip_in_block(), speed)
                if self.monitor.guard:
                    break
        self.n_steps += 1

    # --- state -----------------------------------------------------------------------------------------------
    def wire_vertices(self) -> np.ndarray:
        return self.data.flexvert_xpos[self._v0 : self._v0 + self._nv]

    def gripper_pos(self) -> np.ndarray:
        return self.data.mocap_pos[self._mocap].copy()

    def tip_pos(self) -> np.ndarray:
        return self.wire_vertices()[-1].copy()

    def block_rotation(self) -> np.ndarray:
        return self.data.xmat[self._block].reshape(3, 3)

    def tip_in_block(self) -> np.ndarray:
        return self.block_rotation().T @ (self.tip_pos() - self.data.xpos[self._block])

    def inserted(self) -> bool:
        return outcome.in_chamber(self.tip_in_block())

    def reached_end(self) -> bool:
        return bool(self.gripper_pos()[0] >= P_END_M)

    def final_failure(self) -> str | None:
        return outcome.final_failure(self.tip_in_block(), self.monitor)

    def state(self) -> SceneState:
        mon, v = self.monitor, self.wire_vertices()
        seg = v[-1] - v[-2]
        return SceneState(
            gripper_pos=self.gripper_pos() * 1e3,
            tip_pos=self.tip_pos() * 1e3,
            tip_dir=seg / np.linalg.norm(seg),
            tip_in_block=self.tip_in_block() * 1e3,
            hole_pos=self.data.xpos[self._block] * 1e3,
            hole_axis=self.block_rotation()[:, 0].copy(),
            theta=float(self.params.theta),
            grasp_offset=np.asarray(self.params.grasp_offset) * 1e3,
            tilt_deg=np.degrees(self.params.tilt),
            reach=float(self.params.reach) * 1e3,
            p_end=P_END_M * 1e3,
            bend_deg=mon.bend_deg,
            face_force=mon.face_force,
            inserted=self.inserted(),
            outside_hole=mon.outside_hole,
            wire_bent=mon.wire_bent,
            ever_outside_hole=mon.ever_outside_hole,
            ever_wire_bent=mon.ever_wire_bent,
            step=self.n_steps,
        )


def _resting_height(model: mujoco.MjModel, geom: int) -> float:
    """Half-height of a clutter geom lying on the bench (boxes flat, cylinders / capsules on their side)."""
    size = model.geom_size[geom]
    t = model.geom_type[geom]
    if t == mujoco.mjtGeom.mjGEOM_BOX:
        return float(size[2])
    lying = abs(model.geom_quat[geom][0]) < 0.99  # rotated off the vertical
    return float(size[0]) if lying else float(size[1])
