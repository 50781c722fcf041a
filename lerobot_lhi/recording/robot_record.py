"""Algorithms 1 and 2 on a LeRobot robot and teleoperator instead of the bundled env (same dataset schema, labels).

    lerobot-lhi record --mode=manual --robot.type=lhi_sim_wire --teleop.type=lhi_sim_oracle --teleop.watch=false ...
    lerobot-lhi record --mode=lhi --robot.type=lhi_xarm6 --robot.ip=192.168.1.200 --teleop.type=geomagic_touch \\
        --policy.path=outputs/weak/checkpoints/last/pretrained_model --dataset.root=data/lhi_real ...

The robot speaks the Cartesian interface of :mod:`lerobot_lhi.robots.cartesian` (tip ``{x,y,z}.pos`` in mm,
velocity ``{x,y,z}.vel`` in mm/s) and has the cameras ``left`` and ``right`` (``left_ref`` / ``right_ref`` too when
it gives no-wire reference images). The teleoperator gives ``{x,y,z}.vel`` in mm/s (ours) or LeRobot's Cartesian
delta ``delta_{x,y,z}`` (keyboard_ee, gamepad: scaled by ``--teleop_speed``, axes by ``--teleop_axes``). Its
intervention button is ``TeleopEvents.IS_INTERVENTION`` from ``get_teleop_events()`` or, with
``--robot_loop.intervention_key=<action key>``, a truthy value of that action key.

Per control tick (paced to ``--robot_loop.fps`` unless the robot is simulated): observe, read the teleoperator,
then as in the sim — manual: execute ``M_t v_t`` (Algorithm 1's triangular noise on the operator's Cartesian
command), label ``v_t``; LHI: the weak policy's ``o_ins`` drives unless the button is held, in which case ``v_t``
does and the frame is labelled ``c_t = 1`` (Algorithm 2), recovery steps at the episode's end.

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

from lerobot_lhi.contract import (  # the bundled scene's limit; robots enforce their own too
    CONTROL_HZ,
    V_MAX_MM_S,
)
from lerobot_lhi.operators.base import OperatorCommand
from lerobot_lhi.operators.teleop import TeleopOperator
from lerobot_lhi.recording import features as F
from lerobot_lhi.recording.labels import intervention_segments, recovery_steps
from lerobot_lhi.recording.manual import EpisodeResult, derive_seed, make_frame, track_patterns
from lerobot_lhi.recording.writer import RecordingError, check_root
from lerobot_lhi.robots.cartesian import POS_KEYS, VEL_KEYS

logger = logging.getLogger(__name__)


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


class TeleopCommand(TeleopOperator):
    """The robot path's operator: a LeRobot teleoperator's Cartesian command in mm/s (``{x,y,z}.vel``) or its
    Cartesian delta (converted as :class:`TeleopOperator` does: axes, scaling), and its intervention button."""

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
            if self.intervention_key not in action:
                raise RecordingError(
                    f"--robot_loop.intervention_key={self.intervention_key!r} is not in the "
                    f"teleoperator's action {sorted(action)}"
                )
            cmd = OperatorCommand(velocity=cmd.velocity, intervention=bool(action[self.intervention_key]))
        return cmd

    def event(self, name: str) -> bool:
        """Whether the latest tick's events hold ``TeleopEvents.<name>`` (e.g. ``"RERECORD_EPISODE"``)."""
        from lerobot.teleoperators.utils import TeleopEvents

        return bool(self.last_events.get(getattr(TeleopEvents, name), False))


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


def record_robot_episode(
    robot,
    operator: TeleopCommand,
    mode: str,
    noise,
    weak,
    recorder,
    seed: int,
    cams: tuple[str, ...],
    opts: RobotLoopOptions,
    fps: float,
    realtime: bool,
) -> EpisodeResult | None:
    """Record one episode on the robot (Algorithm 1 or 2) and commit it; ``None`` if the operator discarded it."""
    from lerobot.utils.robot_utils import precise_sleep

    if hasattr(robot, "new_episode"):
        robot.new_episode(seed)
    elif opts.reset_time_s > 0:
        logger.info("reset the scene: the next episode starts in %.0f s", opts.reset_time_s)
        time.sleep(opts.reset_time_s)
    operator.reset(seed)
    noise.reset(derive_seed(seed, 1))
    if weak is not None:
        weak.reset()
    result = EpisodeResult(seed=int(seed))
    labels: list[bool] = []
    max_steps = max(1, int(round(opts.episode_time_s * fps)))
    obs = env_observation(robot.get_observation(), cams)
    for t in range(max_steps):
        tick = time.perf_counter()
        cmd = operator.act(obs)
        v = np.asarray(cmd.velocity, dtype=np.float32).reshape(3)
        if mode == "manual":  # Algorithm 1: ṽ_t = M_t v_t, the clean v_t is the label
            v_exec, angles = noise.apply(v)
            policy_action, c = np.zeros(3, np.float32), False
        else:  # Algorithm 2: the button hands the robot to the operator
            policy_action, angles = np.clip(weak(obs), -V_MAX_MM_S, V_MAX_MM_S), (0.0, 0.0)
            c = bool(cmd.intervention)
            v_exec = v if c else policy_action
        sent = robot.send_action(
            dict(zip(VEL_KEYS, (float(x) for x in np.clip(v_exec, -V_MAX_MM_S, V_MAX_MM_S)), strict=True))
        )
        executed = np.array([float(sent.get(k, 0.0)) for k in VEL_KEYS], np.float32)
        if operator.event("RERECORD_EPISODE"):
            logger.info("episode discarded by the operator (re-record)")
            recorder.discard_episode()
            return None
        track_patterns(result, getattr(robot, "info", None) or {})
        next_obs = env_observation(robot.get_observation(), cams)
        sim_done = bool(getattr(robot, "done", False))
        done = (
            sim_done
            or t == max_steps - 1
            or any(operator.event(e) for e in ("TERMINATE_EPISODE", "SUCCESS", "FAILURE"))
            or (opts.p_end_mm is not None and float(next_obs["agent_pos"][0]) >= opts.p_end_mm)
        )
        outcome = getattr(robot, "last_outcome", None) if sim_done else None
        success = bool(outcome["success"]) if outcome else operator.event("SUCCESS")
        recorder.add_frame(
            make_frame(
                obs,
                action=v,
                executed=executed,
                policy_action=policy_action,
                angles=angles,
                c=c,
                reward=1.0 if success and done else 0.0,
                done=done,
                success=success and done,
                camera_names=cams,
            )
        )
        labels.append(c)
        result.frames += 1
        obs = next_obs
        if done:
            result.success = success
            result.failure = (outcome or {}).get("failure") if outcome else (None if success else "unknown")
            break
        if realtime:
            precise_sleep(max(0.0, 1.0 / fps - (time.perf_counter() - tick)))
    result.noisy = noise.noisy_episode
    result.noise_events = noise.alpha.events + noise.beta.events
    result.interventions = len(intervention_segments(labels))
    result.intervention_frames = int(sum(labels))
    result.extra.update(operator.episode_info())
    recorder.set_episode_column(F.RECOVERY_STEPS, recovery_steps(labels).reshape(-1, 1))
    recorder.save_episode()
    return result


def record_on_robot(cfg, command: str | None = None):
    """``lerobot-lhi record`` with ``--robot.type``: what :func:`lerobot_lhi.recording.record.record` does for the
    env, on a LeRobot robot and teleoperator (the same session: :func:`~lerobot_lhi.recording.session.run_session`).
    Returns its ``Summary``."""
    import datasets
    from lerobot.robots import make_robot_from_config
    from lerobot.teleoperators import make_teleoperator_from_config

    from lerobot_lhi.operators.noise import RotationNoise
    from lerobot_lhi.recording.session import dataset_root, run_session

    root = dataset_root(cfg)
    opts: RobotLoopOptions = cfg.robot_loop
    resume = check_root(root, cfg.resume)  # fails fast; the recorder checks again under the root's lock
    if cfg.teleop is None:
        raise RecordingError(
            "--robot.type needs a teleoperator: --teleop.type=... (e.g. lhi_sim_oracle, "
            "geomagic_touch, keyboard_ee)"
        )
    if cfg.mode == "lhi" and not cfg.policy.path:
        raise RecordingError(
            "--mode=lhi needs the weak model: --policy.path=<LeRobot policy checkpoint folder>"
        )
    robot_cfg = cfg.robot
    if hasattr(robot_cfg, "auto_reset"):  # this loop owns the episode boundaries
        robot_cfg = dataclasses.replace(robot_cfg, auto_reset=False)
    robot = make_robot_from_config(robot_cfg)
    cams, shape = robot_cameras(robot)  # before connecting anything
    if shape[0] != shape[1]:
        raise RecordingError(
            f"--robot.type={robot.name}: cameras are {shape[:2]}; the schema needs square images"
        )
    weak = None
    if cfg.mode == "lhi":
        from lerobot_lhi.recording.lhi import WeakPolicy

        weak = WeakPolicy(cfg.policy.path, shape[0], cams, device=cfg.policy.device)
    fps = float(opts.fps or getattr(robot, "control_hz", None) or CONTROL_HZ)
    realtime = opts.realtime if opts.realtime is not None else not getattr(robot, "simulated", False)
    datasets.disable_progress_bars()
    feats = F.dataset_features(shape[0], F.REF_CAMERAS[0] in cams, cfg.dataset.storage == "video")
    teleop = make_teleoperator_from_config(cfg.teleop)
    axes = cfg.teleop_axes or ("-y,x,z" if cfg.teleop.type == "keyboard_ee" else "x,y,z")
    operator = TeleopCommand(
        teleop, speed_mm_s=cfg.teleop_speed, axes=axes, intervention_key=opts.intervention_key
    )
    noise = RotationNoise(cfg.noise)

    def loop(rec, summary) -> None:
        operator.connect()
        if opts.intervention_key is not None and opts.intervention_key not in teleop.action_features:
            raise RecordingError(
                f"--robot_loop.intervention_key={opts.intervention_key!r} is not in the "
                f"teleoperator's action {sorted(teleop.action_features)}"
            )
        first = rec.num_episodes
        i = 0
        while summary.episodes < cfg.episodes:
            r = record_robot_episode(
                robot, operator, cfg.mode, noise, weak, rec, cfg.seed + first + i, cams, opts, fps, realtime
            )
            i += 1
            if r is not None:
                summary.add(r, episode_index=rec.num_episodes - 1)

    def close(summary) -> None:
        robot.disconnect()  # hardware robots stop their motion here
        operator.close()

    robot.connect()
    return run_session(
        cfg,
        root,
        resume,
        feats,
        int(round(fps)),
        robot.name,
        command or f"lerobot_lhi.recording.robot_record({cfg.mode!r} mode)",
        loop,
        close,
    )
