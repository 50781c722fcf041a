"""Where a recording's frames come from: the bundled env (:class:`EnvSource`) or a LeRobot robot (:class:`RobotSource`).

Both give :func:`~lerobot_lhi.recording.episode.record_episode` the same things: the cameras and image size the
dataset schema and the weak model are built for, the rate, ``clip`` (the action box), ``open()`` (the source and its
operator, made), ``rollout(operator, seed, drive)`` (one episode as :class:`~lerobot_lhi.operators.rollout.Step` s)
and ``close()``.

    lerobot-lhi record --mode=manual --robot.type=lhi_sim_wire --teleop.type=lhi_sim_oracle --teleop.watch=false ...
    lerobot-lhi record --mode=lhi --robot.type=lhi_xarm6 --robot.ip=192.168.1.200 --teleop.type=geomagic_touch \\
        --policy.path=outputs/weak/checkpoints/last/pretrained_model --dataset.root=data/lhi_real ...

A robot speaks the Cartesian interface of :mod:`lerobot_lhi.robots.cartesian` (tip ``{x,y,z}.pos`` in mm,
velocity ``{x,y,z}.vel`` in mm/s) and has the cameras ``left`` and ``right`` (``left_ref`` / ``right_ref`` too when
it gives no-wire reference images). Its operator is the teleoperator
(:class:`~lerobot_lhi.operators.teleop.TeleopCommand`): ``{x,y,z}.vel`` in mm/s (ours) or LeRobot's Cartesian
delta ``delta_{x,y,z}`` (keyboard_ee, gamepad: scaled by ``--teleop_speed``, axes by ``--teleop_axes``). Its
intervention button is ``TeleopEvents.IS_INTERVENTION`` from ``get_teleop_events()`` or, with
``--robot_loop.intervention_key=<action key>``, a truthy value of that action key. Each control tick is paced to
``--robot_loop.fps`` unless the robot is simulated.

An episode starts with the robot's ``new_episode(seed)`` when it has one (the sim resets its scene, the xArm
goes to p_home + p_noise), else after ``--robot_loop.reset_time_s`` for the operator to reset the scene. It ends
when the robot says so (the sim's end of episode), when the tip passes ``--robot_loop.p_end_mm`` in x (the
paper's end condition), on the teleoperator's ``TERMINATE_EPISODE`` / ``SUCCESS`` / ``FAILURE`` events, or after
``--robot_loop.episode_time_s``. ``RERECORD_EPISODE`` discards it. Success is the sim's outcome, or the
operator's ``SUCCESS`` event on hardware.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass

import numpy as np

from lerobot_lhi.contract import CONTROL_HZ, GYM_ID, POS_KEYS, V_MAX_MM_S, VEL_KEYS
from lerobot_lhi.operators.rollout import Step, rollout
from lerobot_lhi.recording import features as F
from lerobot_lhi.recording.episode import EpisodeDiscarded
from lerobot_lhi.recording.root import RecordingError

logger = logging.getLogger(__name__)

# the teleoperator events that end a robot episode
END_EVENTS = ("TERMINATE_EPISODE", "SUCCESS", "FAILURE")


@dataclass
class RobotLoopOptions:
    # Control rate in Hz (default: the robot's control_hz, else CONTROL_HZ = 20, the rate the policies were
    # trained at).
    fps: float | None = None
    # Longest episode, seconds.
    episode_time_s: float = 20.0
    # Robots without new_episode(): seconds between episodes for the operator to reset the scene.
    reset_time_s: float = 0.0
    # End the episode once the tip's x (mm) reaches this (the paper's p_end); unset: never on position.
    p_end_mm: float | None = None
    # A teleoperator action key whose truthy value is the intervention button (default: TeleopEvents).
    intervention_key: str | None = None
    # Pace the loop to fps; default: yes, except for simulated robots.
    realtime: bool | None = None


def make_env(cfg):
    """The bundled scene for a :class:`~lerobot_lhi.recording.record.RecordConfig` (its ``--env.*``)."""
    import gymnasium as gym

    import lerobot_lhi.env  # noqa: F401  (registers the gym id)

    kwargs = dict(
        image_size=cfg.env.image_size,
        condition=cfg.env.condition,
        lighting=cfg.env.lighting,
        reference_images=cfg.env.reference_images,
        randomize=cfg.env.randomize,
        **cfg.env.kwargs,
    )
    if cfg.env.max_episode_steps:
        # gym.make's TimeLimit, the env's one time limit
        kwargs["max_episode_steps"] = cfg.env.max_episode_steps
    return gym.make(GYM_ID, disable_env_checker=True, **kwargs)


def env_fps(env) -> int:
    meta = getattr(env.unwrapped, "metadata", {}) or {}
    fps = meta.get("render_fps") or getattr(env.unwrapped, "control_hz", None) or CONTROL_HZ
    return int(round(fps))


class OracleChoice:
    """``--operator=oracle``: the mode's scripted operator."""

    def __init__(self, cfg):
        self.cfg = cfg

    def make(self):
        return self.cfg.algorithm.oracle(self.cfg)


class PersonChoice(OracleChoice):
    """``--operator=human``: a person at a LeRobot teleoperator (``--teleop.type``); checks for a display first."""

    def __init__(self, cfg):
        from lerobot_lhi.operators.teleop import require_display

        require_display()
        super().__init__(cfg)

    def make(self):
        from lerobot_lhi.operators.teleop import make_teleop_operator

        cfg = self.cfg
        return make_teleop_operator(
            cfg.teleop,
            speed_mm_s=cfg.teleop_speed,
            preview=cfg.preview,
            realtime_hz=CONTROL_HZ if cfg.realtime else None,
            axes=cfg.teleop_axes,
            lhi=cfg.algorithm.button,
            preview_reference=cfg.preview_reference,
        )


OPERATORS = {"oracle": OracleChoice, "human": PersonChoice}


def make_operator(cfg):
    """The env path's operator for a :class:`~lerobot_lhi.recording.record.RecordConfig` (``--operator``)."""
    return OPERATORS[cfg.operator](cfg).make()


class EnvSource:
    """The bundled scene (``gym.make`` with ``--env.*``), its operator the ``--operator`` choice."""

    def __init__(self, cfg):
        self.cfg = cfg
        self.image_size = cfg.env.image_size
        self.cams = F.camera_names(cfg.env.reference_images)
        self.robot_type = F.ROBOT_TYPE
        self.choice = OPERATORS[cfg.operator](cfg)
        self.env = self.fps = None  # made by open()

    def open(self):
        """Make the env, then the operator (a teleoperator connects when it is made: from here on the session
        closes it). Returns the operator."""
        self.env = make_env(self.cfg)
        self.fps = env_fps(self.env)
        try:
            operator = self.choice.make()
        except BaseException:
            self.env.close()
            raise
        operator.attach_env(self.env)  # a person's preview shows the render-size crops
        return operator

    def clip(self, v) -> np.ndarray:
        space = self.env.action_space
        return np.clip(v, space.low, space.high).astype(np.float32)

    def rollout(self, operator, seed: int, drive):
        return rollout(self.env, operator, seed, drive=drive)

    def close(self) -> None:
        self.env.close()


def robot_cameras(robot) -> tuple[tuple[str, ...], tuple[int, ...]]:
    """The stereo cameras the robot gives (``left``, ``right`` [, refs]) and their HWC shape; raises if it lacks any."""
    feats = robot.observation_features
    missing = [k for k in (*POS_KEYS, *F.CAMERAS) if k not in feats]
    acts = [k for k in VEL_KEYS if k not in robot.action_features]
    if missing or acts:
        raise RecordingError(
            f"--robot.type={robot.name}: lerobot-lhi records Cartesian robots with a stereo pair: observation "
            f"{list(POS_KEYS)} + cameras 'left', 'right', action {list(VEL_KEYS)}; missing observation {missing}, "
            f"action {acts} (it has {sorted(feats)} / {sorted(robot.action_features)})"
        )
    cams = F.camera_names(all(c in feats for c in F.REF_CAMERAS))
    shape = tuple(feats[F.CAMERAS[0]])
    if any(tuple(feats[c]) != shape for c in cams):
        raise RecordingError(
            f"--robot.type={robot.name}: cameras {cams} differ in shape: {[feats[c] for c in cams]}"
        )
    return cams, shape


def env_observation(obs: dict, cams: tuple[str, ...]) -> dict:
    """A robot observation in the env's form (what ``make_frame`` and the weak policy read)."""
    return {
        "pixels": {c: np.asarray(obs[c]) for c in cams},
        "agent_pos": np.array([float(obs[k]) for k in POS_KEYS], dtype=np.float32),
    }


class RobotSource:
    """A LeRobot robot (``--robot.type``), made but not connected until :meth:`open`; its operator the
    teleoperator (``--teleop.type``)."""

    def __init__(self, cfg):
        from lerobot.robots import make_robot_from_config

        self.cfg, self.opts = cfg, cfg.robot_loop
        robot_cfg = cfg.robot
        if hasattr(robot_cfg, "auto_reset"):  # this loop owns the episode boundaries
            robot_cfg = dataclasses.replace(robot_cfg, auto_reset=False)
        self.robot = robot = make_robot_from_config(robot_cfg)
        self.cams, shape = robot_cameras(robot)  # before connecting anything
        if shape[0] != shape[1]:
            raise RecordingError(
                f"--robot.type={robot.name}: cameras are {shape[:2]}; the schema needs square images"
            )
        self.image_size, self.robot_type = shape[0], robot.name
        self.hz = float(self.opts.fps or getattr(robot, "control_hz", None) or CONTROL_HZ)
        self.fps = int(round(self.hz))
        self.realtime = (
            self.opts.realtime if self.opts.realtime is not None else not getattr(robot, "simulated", False)
        )

    def open(self):
        """Make the teleoperator's operator (it connects when the session starts), connect the robot. Returns the
        operator."""
        from lerobot.teleoperators import make_teleoperator_from_config

        from lerobot_lhi.operators.teleop import TeleopCommand

        cfg = self.cfg
        teleop = make_teleoperator_from_config(cfg.teleop)
        axes = cfg.teleop_axes or ("-y,x,z" if cfg.teleop.type == "keyboard_ee" else "x,y,z")
        operator = TeleopCommand(
            teleop, speed_mm_s=cfg.teleop_speed, axes=axes, intervention_key=self.opts.intervention_key
        )
        self.robot.connect()
        return operator

    def clip(self, v) -> np.ndarray:
        return np.clip(v, -V_MAX_MM_S, V_MAX_MM_S).astype(np.float32)

    def rollout(self, operator, seed: int, drive):
        """One episode on the robot, tick by tick (see the module docstring); raises :class:`EpisodeDiscarded` when
        the operator asks for a re-record."""
        from lerobot.utils.robot_utils import precise_sleep

        robot, opts = self.robot, self.opts
        if hasattr(robot, "new_episode"):
            robot.new_episode(seed)
        elif opts.reset_time_s > 0:
            logger.info("reset the scene: the next episode starts in %.0f s", opts.reset_time_s)
            time.sleep(opts.reset_time_s)
        operator.reset(seed)
        max_steps = max(1, int(round(opts.episode_time_s * self.hz)))
        obs = env_observation(robot.get_observation(), self.cams)
        for t in range(max_steps):
            tick = time.perf_counter()
            cmd = operator.act(obs)
            action, extra = drive(obs, cmd)
            sent = robot.send_action(dict(zip(VEL_KEYS, (float(x) for x in self.clip(action)), strict=True)))
            executed = np.array([float(sent.get(k, 0.0)) for k in VEL_KEYS], np.float32)
            if operator.event("RERECORD_EPISODE"):
                raise EpisodeDiscarded
            info = dict(getattr(robot, "info", None) or {})  # the failure patterns, as the env reports them
            next_obs = env_observation(robot.get_observation(), cams=self.cams)
            sim_done = bool(getattr(robot, "done", False))
            ended = any(operator.event(e) for e in END_EVENTS) or (
                opts.p_end_mm is not None and float(next_obs["agent_pos"][0]) >= opts.p_end_mm
            )
            outcome = getattr(robot, "last_outcome", None) if sim_done else None
            success = bool(outcome["success"]) if outcome else operator.event("SUCCESS")
            info["is_success"] = success
            info["failure"] = outcome.get("failure") if outcome else (None if success else "unknown")
            done = sim_done or ended or t == max_steps - 1
            reward = 1.0 if success and done else 0.0
            yield Step(
                t, obs, cmd, executed, next_obs, reward, sim_done or ended, t == max_steps - 1, info, extra
            )
            if done:
                return
            if self.realtime:
                precise_sleep(max(0.0, 1.0 / self.hz - (time.perf_counter() - tick)))
            obs = next_obs

    def close(self) -> None:
        self.robot.disconnect()  # hardware robots stop their motion here
