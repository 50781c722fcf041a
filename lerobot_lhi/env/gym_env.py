"""WireInsertionEnv: the bundled MuJoCo wire-insertion scene as a gymnasium env (like gymnasium's MuJoCo envs).

Units and control, defined here once:
- action: the robot tip's linear velocity in **mm/s**, float32 (3,), world frame (+x = insertion direction, z up),
  ``Box(-V_MAX_MM_S, V_MAX_MM_S)`` with V_MAX_MM_S = 20 mm/s; each component is clipped to that limit (faster
  pushes make the 0.8 mm wire snap through the 1 mm face plate inside one physics step). A NaN/inf action raises
  ``ValueError`` before anything reaches the physics. Converted to m/s once, in ``step``.
- control at CONTROL_HZ = 20 Hz; each step integrates the velocity over SUBSTEPS = 50 physics steps of 1 ms.
- observation: ``{"pixels": {"left", "right"[, "left_ref", "right_ref"]}, "agent_pos"}``; images HWC uint8
  (image_size, image_size, 3) rendered at render_size and area-averaged down; ``agent_pos`` = the gripper (robot
  tip) position in **mm**, float32 (3,), world frame with the origin at the hole centre. ``*_ref`` are the
  no-wire reference images of paper §4.6, rendered once per episode (the scene is static within an episode).
- an episode runs while the gripper's x < p_end (paper Algorithms 1-3); it then terminates, as a success iff the
  wire tip is through the hole. Failure events (``outside_hole``, ``wire_bent``) are reported in ``info`` without
  ending the episode, so recovery stays possible. A penetration / instability guard terminates with a named
  ``info["failure"]``; after ``timeout_steps`` (default 200 = 10 s) it truncates with failure "timeout". The gym id
  is registered with the same ``max_episode_steps`` (a TimeLimit, which lerobot-eval needs); gym.make consumes that
  kwarg, so pass ``timeout_steps`` too when you change it (the lerobot EnvConfig does).
- reward: 1.0 on the successful last step, else 0.

Scene conditions (``condition``), after the paper: ``"lab"`` (§4.3-4.5: blackout curtains, one fixed light, the
wire attached by hand: small posture noise) and ``"room"`` (§4.6: sunny / cloudy / night light, the wire picked
automatically: larger tilt, pre-bend and a random grasp position along the wire, clutter on the bench). In both the
hole moves (the block turns about a pivot behind the hole and is placed with an offset) and the camera adds
exposure, white balance and sensor noise. ``lighting=None`` takes the condition's (lab: curtain, room: mixed).

``reset(seed=..., options=...)`` draws every random quantity from the seeded generator (scene/world.py lists the
ranges). ``options`` may pin any of them for tests and demos: ``theta_deg``, ``grasp_offset_mm`` (y, z),
``start_mm`` (gripper x, y, z), ``tilt_deg`` (about y, z), ``reach_mm``, ``block_offset_mm`` (x, y, z),
``tip_load_n`` (x, y, z), ``lighting``, each within the range it is drawn from (``start_mm``: the gripper
workspace; the posture options: the widest condition's); other keys are ignored. A bad action or option raises
``ValueError`` and changes nothing.
"""

from __future__ import annotations

import dataclasses
import json

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from lerobot_lhi.contract import CAMERAS, CONTROL_HZ, MAX_EPISODE_STEPS, REF_CAMERAS, TASK, V_MAX_MM_S, Failure
from lerobot_lhi.errors import UserError
from lerobot_lhi.scene.cameras import SensorModel, StereoCamera
from lerobot_lhi.scene.world import (
    CONDITION_CHOICES, CONDITIONS, GRASP_OFFSET_MM, LIGHTING_CHOICES, PLACEMENT_MM, THETA_RANGE_DEG,
    TIP_COMPLIANCE_M_PER_N, TIP_LOAD_N, WORKSPACE_M, EpisodeParams, SceneState, WireWorld,
)

# TASK, V_MAX_MM_S, CONTROL_HZ and MAX_EPISODE_STEPS are the contract's (lerobot_lhi/contract.py); importable here too
SUBSTEPS = 50  # x 1 ms physics = 1 / CONTROL_HZ
POS_BOUND_MM = 200.0
# a commanded x-velocity below this is a pull-back (recovery); each run of such steps counts once
PULLBACK_MM_S = -2.0


class WireInsertionEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": CONTROL_HZ}
    task = TASK
    task_description = TASK

    def __init__(
        self,
        image_size: int = 128,
        render_size: int = 128,
        lighting: str | None = None,
        reference_images: bool = True,
        render_mode: str | None = "rgb_array",
        render_images: bool = True,
        timeout_steps: int = MAX_EPISODE_STEPS,
        outcome_log: str | None = None,
        step_log: str | None = None,
        start_noise: bool = True,
        condition: str = "lab",
    ):
        """``render_images=False`` skips all rendering (pixels are zeros): for physics-only benchmarks and oracles.

        ``start_noise=False`` starts every episode at p_home exactly (Algorithm 3's autonomous runs); True adds
        p_noise (Algorithms 1-2). The random draws are the same either way.

        ``outcome_log``: append one JSON line per finished episode (seed, success, failure, pull-backs, steps) to this
        file — how evaluations get the failure breakdown that lerobot-eval's own ``eval_info.json`` does not keep.

        ``step_log``: append one JSON line per state, the reset's (t = 0) and each step's (t = steps taken): seed, t,
        the action that led there, the gripper and the wire tip (world mm), the tip in the block frame (mm: x into the
        hole, z up; origin at the hole centre), bend and face force — where along the approach things happen, for
        diagnosing a closed loop (``lerobot_lhi.experiments.diagnose``).
        """
        if condition not in CONDITION_CHOICES:
            raise ValueError(f"condition={condition!r}: expected one of {CONDITION_CHOICES}")
        lighting = CONDITIONS[condition].lighting if lighting is None else lighting
        if lighting not in LIGHTING_CHOICES:
            raise ValueError(f"lighting={lighting!r}: expected one of {LIGHTING_CHOICES}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode={render_mode!r}: only 'rgb_array' is supported")
        self.image_size, self.render_size = image_size, render_size
        self.condition, self.lighting, self.reference_images = condition, lighting, reference_images
        self.render_mode, self.render_images = render_mode, render_images
        self.timeout_steps, self.start_noise = timeout_steps, start_noise
        self.outcome_log = outcome_log
        self.step_log = step_log
        self._seed: int | None = None
        self._pullbacks, self._retreating = 0, False
        self.world = WireWorld(substeps=SUBSTEPS)
        self.camera = StereoCamera(self.world.model, image_size, render_size) if render_images else None
        img = spaces.Box(0, 255, (image_size, image_size, 3), np.uint8)
        names = CAMERAS + (REF_CAMERAS if reference_images else ())
        self.observation_space = spaces.Dict({
            "pixels": spaces.Dict({n: img for n in names}),
            "agent_pos": spaces.Box(-POS_BOUND_MM, POS_BOUND_MM, (3,), np.float32),
        })
        self.action_space = spaces.Box(-V_MAX_MM_S, V_MAX_MM_S, (3,), np.float32)
        self._refs: dict[str, np.ndarray] = {}
        self._full_pair: tuple[np.ndarray, np.ndarray] | None = None
        self._done = False

    # --- gym API ---------------------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        lighting, pinned = _override(self.lighting, options)  # a bad option changes nothing, not even the rng
        super().reset(seed=seed)
        self._seed = seed
        self._pullbacks, self._retreating = 0, False
        params = EpisodeParams.sample(self.np_random, lighting, self.start_noise, self.condition)
        params = dataclasses.replace(params, **pinned)
        self.world.reset(params)
        self._done = False
        self._refs = {}
        if self.camera is not None:
            self.camera.sensor = SensorModel(params.exposure, params.white_balance, params.noise_std,
                                             np.random.default_rng(params.noise_seed))
        if self.camera is not None and self.reference_images:
            left, right = self.camera.render_pair(self.world.data, wire=False)
            self._refs = dict(zip(REF_CAMERAS, (left, right)))
        elif self.camera is not None:  # the same left/right frames with or without the no-wire pair
            self.camera.sensor.skip(self.camera.frame_shape)
        if self.step_log:
            self._log_step(None)
        return self._obs(), self._info(failure=None, success=False)

    def step(self, action):
        v = validate_action(action)
        self.world.step(v * 1e-3)  # mm/s -> m/s, the one unit conversion
        retreating = bool(v[0] < PULLBACK_MM_S)
        self._pullbacks += retreating and not self._retreating
        self._retreating = retreating
        guard = self.world.monitor.guard
        success, failure = False, None
        terminated = truncated = False
        if guard:
            terminated, failure = True, guard
        elif self.world.reached_end():
            terminated = True
            failure = self.world.final_failure()
            success = failure is None
        elif self.world.n_steps >= self.timeout_steps:
            truncated, failure = True, Failure.TIMEOUT
        self._done = terminated or truncated
        if self.step_log:
            self._log_step(v)
        if self._done and self.outcome_log:
            self._log_outcome(success, failure)
        reward = 1.0 if success else 0.0
        return self._obs(), reward, terminated, truncated, self._info(failure, success)

    def render(self):
        """Side-by-side stereo frame (render_size x 2*render_size), what the paper's operator saw in the HMD."""
        if self.camera is None:
            return np.zeros((self.render_size, 2 * self.render_size, 3), np.uint8)
        if self._full_pair is None:
            self._full_pair = self.camera.render_pair(self.world.data, size=self.render_size)
        return np.concatenate(self._full_pair, axis=1)

    def close(self):
        if self.camera is not None:
            self.camera.close()
            self.camera = None

    # --- ours ------------------------------------------------------------------------------------------------
    def scene_state(self) -> SceneState:
        """Privileged state (true hole pose, wire tip, flags) for scripted operators; never for policies."""
        return self.world.state()

    def reference_pair(self) -> tuple[np.ndarray, np.ndarray] | None:
        return tuple(self._refs[c] for c in REF_CAMERAS) if self._refs else None

    def _obs(self) -> dict:
        self._full_pair = None
        if self.camera is not None:
            # render once at render_size; keep it for render() and area-average it down for the observation
            self._full_pair = self.camera.render_pair(self.world.data, size=self.render_size)
            left, right = (self.camera.downsample(img) for img in self._full_pair)
        else:
            left = right = np.zeros((self.image_size, self.image_size, 3), np.uint8)
        pixels = dict(zip(CAMERAS, (left, right)))
        if self.reference_images:
            # copies: gymnasium requires fresh arrays per observation (callers may keep or modify them)
            blank = np.zeros_like(left)
            pixels.update({c: self._refs.get(c, blank).copy() for c in REF_CAMERAS})
        return {"pixels": pixels, "agent_pos": (self.world.gripper_pos() * 1e3).astype(np.float32)}

    def _log_outcome(self, success: bool, failure: str | None) -> None:
        record = {"seed": self._seed, "success": bool(success), "failure": failure, "pullbacks": self._pullbacks,
                  "steps": self.world.n_steps, "lighting": self.world.params.lighting, "condition": self.condition,
                  "ever_outside_hole": bool(self.world.monitor.ever_outside_hole),
                  "ever_wire_bent": bool(self.world.monitor.ever_wire_bent)}
        with open(self.outcome_log, "a") as f:
            f.write(json.dumps(record) + "\n")

    def _log_step(self, action: np.ndarray | None) -> None:
        s = self.world.state()
        record = {"seed": self._seed, "t": s.step, "action": None if action is None else np.round(action, 4).tolist(),
                  "gripper_mm": np.round(s.gripper_pos, 4).tolist(), "tip_mm": np.round(s.tip_pos, 4).tolist(),
                  "tip_block_mm": np.round(s.tip_in_block, 4).tolist(), "bend_deg": round(float(s.bend_deg), 3),
                  "face_force_n": round(float(s.face_force), 4), "inserted": s.inserted}
        with open(self.step_log, "a") as f:
            f.write(json.dumps(record) + "\n")

    def _info(self, failure: str | None, success: bool) -> dict:
        mon = self.world.monitor
        return {
            "is_success": bool(success),
            "outside_hole": bool(mon.outside_hole),
            "wire_bent": bool(mon.wire_bent),
            "ever_outside_hole": bool(mon.ever_outside_hole),
            "ever_wire_bent": bool(mon.ever_wire_bent),
            "failure": failure,
            "pullbacks": self._pullbacks,
            "lighting": self.world.params.lighting,
        }


def _real_array(value) -> np.ndarray | None:
    """``value`` as a float64 array if it is real numbers (ints or floats, any shape), else None.

    Stricter than ``np.asarray``, which turns ``"1"``, ``True`` or ``1+0j`` into numbers and integers beyond int64
    into objects."""
    if isinstance(value, (str, bytes, dict, bool, np.bool_)) or (isinstance(value, (list, tuple)) and any(
            isinstance(x, (str, bytes, dict, bool, np.bool_, complex)) for x in value)):
        return None
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError, OverflowError):  # ragged lists, objects numpy cannot read
        return None
    return arr.astype(np.float64) if arr.dtype.kind in "iuf" else None


def validate_action(action) -> np.ndarray:
    """(3,) finite real velocity in mm/s, clipped to +-V_MAX_MM_S; anything else raises ValueError (numeric strings,
    booleans, complex numbers, dicts and integers too large for a float included)."""
    v = _real_array(action)
    if v is None:
        raise ValueError(f"action must be 3 real numbers (tip velocity in mm/s), got {action!r:.200}")
    if v.shape != (3,):
        raise ValueError(f"action must have shape (3,) (tip velocity in mm/s), got shape {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"action contains NaN or inf: {v.tolist()} (tip velocity in mm/s); refusing to step")
    return np.clip(v, -V_MAX_MM_S, V_MAX_MM_S)


def _option(options: dict, key: str, n: int, lo, hi) -> np.ndarray:
    """``options.pop(key)`` as n finite reals within [lo, hi] per component (a scalar when n == 1), else a
    ValueError naming the option."""
    value = options.pop(key)
    arr = _real_array(value)
    lo, hi = np.broadcast_to(np.asarray(lo, float), (n,)), np.broadcast_to(np.asarray(hi, float), (n,))
    allowed = ("a real number" if n == 1 else f"{n} real numbers") + " within " + \
        ", ".join(f"[{a:g}, {b:g}]" for a, b in zip(lo, hi))
    if arr is None or arr.shape != ((n,) if n > 1 else ()):
        raise UserError(f"reset option {key!r}", value, allowed)
    arr = arr.reshape(n)
    if not (np.all(np.isfinite(arr)) and np.all(arr >= lo) and np.all(arr <= hi)):
        raise UserError(f"reset option {key!r}", value, allowed)
    return arr


def _override(lighting: str, options: dict | None) -> tuple[str, dict]:
    """The episode's lighting and the EpisodeParams fields pinned by ``reset(options=...)``, each within the range
    the scene samples it from (the gripper start: within its workspace). NaN, wrong shapes and out-of-range values
    raise ValueError before anything reaches MuJoCo."""
    if options is not None and not isinstance(options, dict):
        raise UserError("reset options", options, "a dict (theta_deg, grasp_offset_mm, start_mm, lighting)")
    options = dict(options or {})
    lighting = options.pop("lighting", lighting)
    if not isinstance(lighting, str) or lighting not in LIGHTING_CHOICES:
        raise UserError("reset option 'lighting'", lighting, "one of " + ", ".join(LIGHTING_CHOICES))
    pinned = {}
    if "theta_deg" in options:
        pinned["theta"] = float(np.radians(_option(options, "theta_deg", 1, *THETA_RANGE_DEG)[0]))
    if "grasp_offset_mm" in options:
        pinned["grasp_offset"] = _option(options, "grasp_offset_mm", 2, -GRASP_OFFSET_MM, GRASP_OFFSET_MM) * 1e-3
    if "start_mm" in options:
        pinned["start"] = _option(options, "start_mm", 3, *(np.round(b * 1e3, 3) for b in WORKSPACE_M)) * 1e-3
    # the posture draws: within the widest condition's ranges
    tilt, reach = max(c.tilt_deg for c in CONDITIONS.values()), max(c.reach_mm for c in CONDITIONS.values())
    load = TIP_LOAD_N + max(c.bend_mm for c in CONDITIONS.values()) * 1e-3 / TIP_COMPLIANCE_M_PER_N
    if "tilt_deg" in options:
        pinned["tilt"] = np.radians(_option(options, "tilt_deg", 2, -tilt, tilt))
    if "reach_mm" in options:
        pinned["reach"] = float(_option(options, "reach_mm", 1, -reach, reach)[0]) * 1e-3
    if "block_offset_mm" in options:
        pinned["block_offset"] = _option(options, "block_offset_mm", 3, -PLACEMENT_MM, PLACEMENT_MM) * 1e-3
    if "tip_load_n" in options:
        pinned["tip_load"] = _option(options, "tip_load_n", 3, -round(load, 4), round(load, 4))
    # other keys are ignored, as gymnasium envs do (lerobot-eval passes its own, e.g. "lerobot_new_rollout")
    return lighting, pinned
