"""The wire-insertion world: load the MJCF once, randomise it per episode from one generator, step it.

SI units inside (metres, m/s); the gym env converts its mm / mm/s interface once. World frame: origin at the hole
centre on the face plate's mid-plane, +x = insertion direction, z up.

Per-episode randomisation (every draw from the ``np.random.Generator`` passed to ``sample``):
- block yaw theta ~ U[0, 30] deg about z (paper Fig. 12);
- grasp offset of the wire in the fingers ~ U[-5, 5] mm in y and z (paper §4.1);
- gripper start p_home + p_noise (Algorithm 1 l.3): p_home puts a straight, centred wire's tip 12 mm in front of
  the hole; p_noise ~ U[-2, 2] mm in x and U[-3, 3] mm in y and z;
- lighting preset with per-episode jitter (``LIGHTING``), "mixed" draws one of the four presets;
- a 3 mN lateral tip load in a random direction: the wire's imperfection (a perfectly straight column pushed
  head-on never buckles, it tunnels through the plate instead).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from lerobot_lhi.scene import outcome
from lerobot_lhi.scene.cameras import configure_stereo_rig

ASSET = Path(__file__).parent / "assets" / "wire_insertion.xml"

THETA_RANGE_DEG = (0.0, 30.0)
GRASP_OFFSET_MM = 5.0
WIRE_REACH_M = 0.0385  # gripper origin (wire vertex 0) -> tip of the straight wire, along +x
P_HOME_M = np.array([-0.012 - WIRE_REACH_M, 0.0, 0.0])
P_NOISE_MM = np.array([2.0, 3.0, 3.0])  # half-ranges of the uniform start noise
P_END_M = 0.005 - WIRE_REACH_M  # gripper x at which a straight wire's tip is 5 mm past the hole centre
WORKSPACE_M = (np.array([-0.09, -0.025, -0.006]), np.array([P_END_M + 0.002, 0.025, 0.025]))  # gripper box
TIP_LOAD_N = 0.003
CHECK_EVERY = 10  # physics substeps between outcome checks (10 ms)

# Lighting presets: per light (key, fill, spot) diffuse RGB, specular scale, ambient RGB; headlight (ambient, diffuse).
# "curtain" is the paper's §4.3-4.5 setting (one fixed light behind blackout curtains) and is not jittered;
# sunny / cloudy / night (§4.6) get +-15 % intensity and small colour / direction jitter per episode.
LIGHTING: dict[str, dict] = {
    "curtain": dict(
        key=((0.75, 0.75, 0.75), 0.15, (0.12, 0.12, 0.12)), fill=((0, 0, 0), 0.0, (0, 0, 0)),
        spot=((0, 0, 0), 0.0, (0, 0, 0)), headlight=((0.08, 0.08, 0.08), (0.25, 0.25, 0.25)), jitter=0.0),
    "sunny": dict(
        key=((1.05, 0.97, 0.82), 0.6, (0.22, 0.21, 0.18)), fill=((0.25, 0.25, 0.28), 0.1, (0, 0, 0)),
        spot=((0, 0, 0), 0.0, (0, 0, 0)), headlight=((0.1, 0.1, 0.1), (0.15, 0.15, 0.15)), jitter=0.15),
    "cloudy": dict(
        key=((0.32, 0.35, 0.40), 0.05, (0.30, 0.32, 0.36)), fill=((0.25, 0.27, 0.32), 0.0, (0, 0, 0)),
        spot=((0, 0, 0), 0.0, (0, 0, 0)), headlight=((0.15, 0.16, 0.18), (0.2, 0.2, 0.22)), jitter=0.15),
    "night": dict(
        key=((0.04, 0.04, 0.06), 0.0, (0.02, 0.02, 0.03)), fill=((0, 0, 0), 0.0, (0, 0, 0)),
        spot=((1.3, 1.0, 0.65), 0.4, (0, 0, 0)), headlight=((0.03, 0.03, 0.04), (0.06, 0.06, 0.07)), jitter=0.15),
}
PRESETS = tuple(LIGHTING)
LIGHTING_CHOICES = (*PRESETS, "mixed")


@dataclass(frozen=True)
class EpisodeParams:
    """Everything random about one episode (SI units)."""

    theta: float  # block yaw, rad
    grasp_offset: np.ndarray  # (2,) wire offset in the fingers, y and z, m
    start: np.ndarray  # (3,) gripper start, m
    lighting: str  # the preset actually used (never "mixed")
    light_gain: np.ndarray  # (4,) intensity factors for key, fill, spot, headlight
    light_tint: np.ndarray  # (3,) colour factors
    key_dir: np.ndarray  # (3,) key light direction
    tip_load: np.ndarray  # (3,) imperfection force on the tip, N

    @staticmethod
    def sample(rng: np.random.Generator, lighting: str = "curtain", start_noise: bool = True) -> EpisodeParams:
        """``start_noise=False`` starts at p_home exactly (Algorithm 3); the draws are the same either way."""
        if lighting not in LIGHTING_CHOICES:
            raise ValueError(f"lighting={lighting!r}: expected one of {LIGHTING_CHOICES}")
        theta = np.radians(rng.uniform(*THETA_RANGE_DEG))
        grasp = rng.uniform(-GRASP_OFFSET_MM, GRASP_OFFSET_MM, size=2) * 1e-3
        start = P_HOME_M + rng.uniform(-1.0, 1.0, size=3) * P_NOISE_MM * 1e-3 * float(start_noise)
        preset = PRESETS[rng.integers(len(PRESETS))] if lighting == "mixed" else lighting
        j = LIGHTING[preset]["jitter"]
        gain = 1.0 + rng.uniform(-j, j, size=4)
        tint = 1.0 + rng.uniform(-j / 3, j / 3, size=3)
        key_dir = np.array([0.7, 0.5, -0.7]) + rng.uniform(-j, j, size=3) * np.array([2.0, 2.0, 0.0])
        phi = rng.uniform(0, 2 * np.pi)
        load = TIP_LOAD_N * np.array([0.0, np.cos(phi), np.sin(phi)])
        return EpisodeParams(theta, grasp, start, preset, gain, tint, key_dir / np.linalg.norm(key_dir), load)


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
        self._mocap = m.body("gripper").mocapid[0]
        flex = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_FLEX, "wire")
        self._v0 = int(m.flex_vertadr[flex])
        self._nv = int(m.flex_vertnum[flex])
        self._tip_body = int(m.flex_vertbodyid[self._v0 + self._nv - 1])
        self._lights = [m.light(n).id for n in ("key", "fill", "spot")]
        # vertex translation dofs (m/s); the rod's twist hinges (rad/s) spin fast legitimately when it snaps
        self._slide_dofs = np.flatnonzero(m.jnt_type[m.dof_jntid] == mujoco.mjtJoint.mjJNT_SLIDE)
        self.monitor = outcome.OutcomeMonitor()
        self.params: EpisodeParams | None = None
        self.n_steps = 0

    # --- episode ---------------------------------------------------------------------------------------------
    def reset(self, params: EpisodeParams) -> None:
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        m.body_quat[self._block] = [np.cos(params.theta / 2), 0.0, 0.0, np.sin(params.theta / 2)]
        m.body_pos[self._wire_root] = [0.0, *params.grasp_offset]
        d.mocap_pos[self._mocap] = params.start
        self._apply_lighting(params)
        d.xfrc_applied[self._tip_body, :3] = params.tip_load
        mujoco.mj_forward(m, d)
        self.params = params
        self.monitor = outcome.OutcomeMonitor()
        self.n_steps = 0
        self.monitor.update(m, d, self.wire_vertices(), self.tip_in_block(), 0.0)

    def _apply_lighting(self, p: EpisodeParams) -> None:
        spec = LIGHTING[p.lighting]
        m = self.model
        for i, (lid, name) in enumerate(zip(self._lights, ("key", "fill", "spot"))):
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
        return self.data.flexvert_xpos[self._v0:self._v0 + self._nv]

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
