"""WireInsertionEnv: the bundled MuJoCo wire-insertion scene as a gymnasium env; its class docstring is the spec."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from lerobot_lhi.contract import CAMERAS, CONTROL_HZ, MAX_EPISODE_STEPS, REF_CAMERAS, TASK, V_MAX_MM_S  # noqa: F401
from lerobot_lhi.errors import UserError, in_range, one_of
from lerobot_lhi.scene import perturbations
from lerobot_lhi.scene.cameras import SensorModel, StereoCamera
from lerobot_lhi.scene.world import (
    CONDITION_CHOICES,
    CONDITIONS,
    GRASP_OFFSET_MM,
    LIGHTING_CHOICES,
    PLACEMENT_MM,
    THETA_RANGE_DEG,
    TIP_COMPLIANCE_M_PER_N,
    TIP_LOAD_N,
    WORKSPACE_M,
    EpisodeParams,
    SceneState,
    WireWorld,
)

# TASK, V_MAX_MM_S, CONTROL_HZ and MAX_EPISODE_STEPS are the contract's (lerobot_lhi/contract.py); importable here too
SUBSTEPS = 50  # x 1 ms physics = 1 / CONTROL_HZ
POS_BOUND_MM = 200.0
# a commanded x-velocity below this is a pull-back (recovery); each run of such steps counts once
PULLBACK_MM_S = -2.0


class WireInsertionEnv(gym.Env):
    """
    ## Description
    The paper's task in MuJoCo: a robot gripper holds a copper wire (0.8 mm across) and inserts it into a 1.8 mm hole
    in a 1 mm face plate, seen through a stereo camera. Two things change in every episode, as in the paper: where
    the hole is (the block turns by theta in [0, 30] deg about a post behind the hole and is placed with an offset)
    and how the wire sits in the fingers (grasp offset in [-5, 5] mm, tilt, pre-bend, reach). The two failures are
    the paper's: the tip passes outside the hole, or the wire bends on the plate. ``condition`` picks the set-up:
    ``"lab"`` (§4.3-4.5: blackout curtains, one fixed light, the wire attached by hand) or ``"room"`` (§4.6: sunny /
    cloudy / night light, the wire picked automatically: larger tilt, pre-bend and reach, clutter on the bench).
    ``lerobot_lhi/scene/world.py`` lists every range. ``perturbation`` moves one named factor away from the nominal
    scene at ``perturbation_level`` 1 .. 3 (the camera rig, the light, parts on the bench, the bench's and block's
    appearance, or the frames' quality; ``lerobot_lhi/scene/perturbations.py`` lists every range), drawn from a
    generator of its own so that the rest of the episode is the nominal one of the same seed. ``randomize`` draws
    the named factors per episode at training ranges (levels 0 .. 2, never the top level 3) for demonstrations that
    train robustness, from generators of their own as well.

    ## Action Space
    The robot tip's linear velocity in the world frame (+x = insertion direction, z up), ``Box(-20, 20, (3,),
    float32)``. Each component is clipped to ``V_MAX_MM_S`` = 20 mm/s (faster pushes make the wire snap through
    the face plate inside one physics step); a NaN / inf or non-numeric action raises ``ValueError`` before
    anything reaches the physics. Control runs at 20 Hz (``CONTROL_HZ``): each step holds the velocity for 50
    physics steps of 1 ms (converted to m/s once, in ``step``: the physics is SI).

    | Num | Action               | Min | Max | Unit |
    |-----|----------------------|-----|-----|------|
    | 0   | tip velocity along x | -20 | 20  | mm/s |
    | 1   | tip velocity along y | -20 | 20  | mm/s |
    | 2   | tip velocity along z | -20 | 20  | mm/s |

    ## Observation Space
    A ``Dict``; images are HWC ``uint8``, rendered at ``render_size`` and area-averaged down to ``image_size``.

    | Key                | Space                                             | Meaning                                    |
    |--------------------|---------------------------------------------------|--------------------------------------------|
    | `pixels/left`      | `Box(0, 255, (image_size, image_size, 3), uint8)` | left eye of the stereo camera              |
    | `pixels/right`     | as `left`                                         | right eye                                  |
    | `pixels/left_ref`  | as `left`, only with `reference_images`           | the no-wire image L^-1 (§4.6), per episode |
    | `pixels/right_ref` | as `left`, only with `reference_images`           | R^-1                                       |
    | `agent_pos`        | `Box(-200, 200, (3,), float32)`                   | gripper (robot tip) position in mm, world frame, origin at the nominal hole centre |

    ## Rewards
    1.0 on the step that ends a successful insertion, else 0.

    ## Starting State
    The gripper starts at p_home (a straight, centred wire's tip 12 mm in front of the nominal hole) plus, with
    ``start_noise``, p_noise ~ U[-2, 2] mm in x and U[-3, 3] mm in y and z (Algorithm 1). Every random quantity of
    an episode (hole pose, wire posture, lighting jitter, camera exposure, white balance and sensor noise) is drawn
    from the generator seeded by ``reset(seed=...)``; ``options`` may pin any of them (below).

    ## Episode End
    ### Termination
    1. The gripper's x reaches p_end (the loop condition of Algorithms 1-3): a success iff the wire tip is through
       the hole, else ``info["failure"]`` is ``"outside_hole"``, ``"wire_bent"`` or ``"not_inserted"``. A tip
       outside the hole or a bent wire earlier on is reported in ``info`` without ending the episode, so recovery
       stays possible.
    2. A penetration / instability guard fires: ``info["failure"]`` is ``"penetration"`` or ``"unstable"``.

    ### Truncation
    By ``gym.make``'s ``TimeLimit``: ``MAX_EPISODE_STEPS`` = 200 steps (10 s) unless ``max_episode_steps`` says
    otherwise; the env itself has no time limit. ``gym.make`` then applies ``EpisodeOutcome``, which names a
    truncation ``info["failure"] = "timeout"`` (and logs outcomes: ``lerobot_lhi/env/wrappers.py``).

    ## Info
    ``is_success``, ``failure`` (a ``Failure`` or None), ``outside_hole`` / ``wire_bent`` (now),
    ``ever_outside_hole`` / ``ever_wire_bent`` (this episode), ``pullbacks`` (runs of steps with an x-velocity
    below -2 mm/s, each counted once) and ``lighting`` (the episode's preset). With a ``perturbation``, ``reset``'s
    info also has ``perturbation``: ``{"factor", "level", ...}`` and the values drawn for the episode (mm, deg);
    with ``randomize``, ``randomized``: one such dict per randomized factor.

    ## Arguments
    ```python
    import gymnasium as gym
    import lerobot_lhi.env  # registers the id
    env = gym.make("lerobot_lhi/WireInsertion-v0", condition="room", image_size=64, max_episode_steps=400)
    ```

    | Parameter          | Type          | Default       | Description                                               |
    |--------------------|---------------|---------------|-----------------------------------------------------------|
    | `image_size`       | **int**       | `128`         | observed image side in px (the paper's 128 per eye)       |
    | `render_size`      | **int**       | `128`         | side the camera renders at before the area-average down   |
    | `condition`        | **str**       | `"lab"`       | `"lab"` or `"room"` (see Description)                     |
    | `lighting`         | **str**, None | `None`        | `curtain`, `sunny`, `cloudy`, `night` or `mixed` (1)      |
    | `reference_images` | **bool**      | `True`        | also observe the no-wire pair `left_ref`, `right_ref`     |
    | `start_noise`      | **bool**      | `True`        | start at p_home + p_noise (Algorithms 1-2) (2)            |
    | `render_images`    | **bool**      | `True`        | False: no rendering, zero pixels (physics-only runs)      |
    | `render_mode`      | **str**, None | `"rgb_array"` | `render()`: the side-by-side stereo frame, `render_size`  |
    | `perturbation`     | **str**, None | `None`        | `camera_pose`, `lighting`, `distractors`, `appearance`, `image_corruption` (3) |
    | `perturbation_level` | **int**, None | `None`      | 0 (nominal) .. 3; None with a factor: 1                   |
    | `randomize`        | **str**, None | `None`        | factors drawn per episode at training ranges, e.g. `"camera_pose,lighting"` (4) |

    (1) ``mixed`` draws one of the room's per episode; None takes the condition's (lab: curtain, room: mixed).
    (2) False: at p_home exactly, as Algorithm 3's autonomous runs; the random draws are the same either way.
    (3) One factor per env, at one level. Level 0 is the nominal scene bit for bit; a level without a factor, an
    unknown factor or a level outside 0 .. 3 raises a ``UserError`` naming the argument.
    (4) A comma-separated string or a sequence of factor names, each drawn at a level uniform in 0, 1, 2
    (``perturbations.TRAIN_LEVELS``); a factor may not be both randomized and the ``perturbation``.

    ## Reset options
    ``reset(options=...)`` pins an episode's draws (tests, demos), each within the range it is drawn from (the
    posture options: the widest condition's); a bad value raises ``ValueError`` and changes nothing, other keys are
    ignored. ``theta_deg`` (block yaw), ``grasp_offset_mm`` (y, z), ``start_mm`` (gripper x, y, z, within its
    workspace), ``tilt_deg`` (about y, z), ``reach_mm``, ``block_offset_mm`` (x, y, z), ``tip_load_n`` (x, y, z),
    ``lighting``.

    ## Version History
    * v0: the scene of this reproduction.
    """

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
        start_noise: bool = True,
        condition: str = "lab",
        perturbation: str | None = None,
        perturbation_level: int | None = None,
        randomize: str | tuple[str, ...] | None = None,
    ):
        one_of("condition", condition, CONDITION_CHOICES)
        lighting = CONDITIONS[condition].lighting if lighting is None else lighting
        one_of("lighting", lighting, LIGHTING_CHOICES)
        in_range("render_size", render_size, 1, integer=True)
        in_range(
            "image_size",
            image_size,
            1,
            render_size,
            integer=True,
            fix="images are area-downsampled from render_size" if image_size > render_size else None,
        )
        self.perturbation_level = perturbations.check(perturbation, perturbation_level)
        self.perturbation = perturbation
        self._factor_rng = perturbations.factor_rng(None, perturbation) if perturbation else None
        self.randomize = perturbations.check_randomize(randomize)
        if perturbation in self.randomize:
            raise UserError(
                "randomize",
                randomize,
                f"factors other than perturbation={perturbation!r}",
                "drop one of the two",
            )
        self._training_rngs = {f: perturbations.training_rng(None, f) for f in self.randomize}
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode={render_mode!r}: only 'rgb_array' is supported")
        self.image_size, self.render_size = image_size, render_size
        self.condition, self.lighting, self.reference_images = condition, lighting, reference_images
        self.render_mode, self.render_images = render_mode, render_images
        self.start_noise = start_noise
        self._pullbacks, self._retreating = 0, False
        self.world = WireWorld(substeps=SUBSTEPS)
        self.camera = StereoCamera(self.world.model, image_size, render_size) if render_images else None
        img = spaces.Box(0, 255, (image_size, image_size, 3), np.uint8)
        names = CAMERAS + (REF_CAMERAS if reference_images else ())
        self.observation_space = spaces.Dict(
            {
                "pixels": spaces.Dict({n: img for n in names}),
                "agent_pos": spaces.Box(-POS_BOUND_MM, POS_BOUND_MM, (3,), np.float32),
            }
        )
        self.action_space = spaces.Box(-V_MAX_MM_S, V_MAX_MM_S, (3,), np.float32)
        self._refs: dict[str, np.ndarray] = {}
        self._full_pair: tuple[np.ndarray, np.ndarray] | None = None

    # --- gym API ---------------------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        lighting, pinned = _override(self.lighting, options)  # a bad option changes nothing, not even the rng
        super().reset(seed=seed)
        self._pullbacks, self._retreating = 0, False
        params = EpisodeParams.sample(self.np_random, lighting, self.start_noise, self.condition)
        params = dataclasses.replace(params, **pinned)
        if self.perturbation is not None:
            # the factor's own stream: reseeded by (seed, factor) on a seeded reset, continued otherwise, as np_random
            if seed is not None:
                self._factor_rng = perturbations.factor_rng(seed, self.perturbation)
            draw = perturbations.sample(self.perturbation, self.perturbation_level, self._factor_rng, params)
            params = dataclasses.replace(params, perturbation=draw)
        if self.randomize:
            if seed is not None:
                self._training_rngs = {f: perturbations.training_rng(seed, f) for f in self.randomize}
            draws = tuple(
                perturbations.sample_training(f, self._training_rngs[f], params) for f in self.randomize
            )
            params = dataclasses.replace(params, randomized=draws)
        self.world.reset(params)
        self._refs = {}
        if self.camera is not None:
            if self.world.changed_textures:
                self.camera.upload_textures(self.world.changed_textures)
            self.camera.sensor = SensorModel(
                params.exposure,
                params.white_balance,
                params.noise_std,
                np.random.default_rng(params.noise_seed),
            )
            self.camera.corruption = perturbations.FrameCorruption.of(
                perturbations.draw_of(params, "image_corruption")
            )
        if self.camera is not None and self.reference_images:
            left, right = self.camera.render_pair(self.world.data, wire=False)
            self._refs = dict(zip(REF_CAMERAS, (left, right), strict=True))
        elif self.camera is not None:  # the same left/right frames with or without the no-wire pair
            self.camera.sensor.skip(self.camera.frame_shape)
            if self.camera.corruption is not None:
                self.camera.corruption.skip(self.camera.frame_shape)
        info = self._info(failure=None, success=False)
        if params.perturbation is not None:
            info["perturbation"] = params.perturbation.summary()
        if params.randomized:
            info["randomized"] = [p.summary() for p in params.randomized]
        return self._obs(), info

    def step(self, action):
        v = validate_action(action)
        self.world.step(v * 1e-3)  # mm/s -> m/s, the one unit conversion
        retreating = bool(v[0] < PULLBACK_MM_S)
        self._pullbacks += retreating and not self._retreating
        self._retreating = retreating
        guard = self.world.monitor.guard
        success, failure, terminated = False, None, False
        if guard:
            terminated, failure = True, guard
        elif self.world.reached_end():
            terminated = True
            failure = self.world.final_failure()
            success = failure is None
        reward = 1.0 if success else 0.0
        return self._obs(), reward, terminated, False, self._info(failure, success)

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
        pixels = dict(zip(CAMERAS, (left, right), strict=True))
        if self.reference_images:
            # copies: gymnasium requires fresh arrays per observation (callers may keep or modify them)
            blank = np.zeros_like(left)
            pixels.update({c: self._refs.get(c, blank).copy() for c in REF_CAMERAS})
        return {"pixels": pixels, "agent_pos": (self.world.gripper_pos() * 1e3).astype(np.float32)}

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
    if isinstance(value, (str, bytes, dict, bool, np.bool_)) or (
        isinstance(value, (list, tuple))
        and any(isinstance(x, (str, bytes, dict, bool, np.bool_, complex)) for x in value)
    ):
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
    allowed = (
        ("a real number" if n == 1 else f"{n} real numbers")
        + " within "
        + ", ".join(f"[{a:g}, {b:g}]" for a, b in zip(lo, hi, strict=True))
    )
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
        pinned["grasp_offset"] = (
            _option(options, "grasp_offset_mm", 2, -GRASP_OFFSET_MM, GRASP_OFFSET_MM) * 1e-3
        )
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
