"""`lerobot-lhi record`: manual (Algorithm 1) or LHI (Algorithm 2) demonstrations into a LeRobotDataset v3.

    lerobot-lhi record --mode=manual --dataset.repo_id=local/lhi_manual --dataset.root=data/manual --episodes=80
    lerobot-lhi record --mode=lhi --policy.path=outputs/train/weak/checkpoints/last/pretrained_model \\
        --dataset.repo_id=local/lhi_lhi --dataset.root=data/lhi --episodes=40 --seed=50000
    lerobot-lhi record ... --resume=true          # append episodes to an existing dataset (after a crash, too)
    lerobot-lhi record ... --operator=human --teleop.type=keyboard_ee    # a person (needs a display)

Episode i of the dataset (counting resumed ones) is recorded with seed ``--seed + i``: same seed, same episode.
Python entry points: :func:`record` (a :class:`RecordConfig`) and :func:`main` (the CLI).
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import signal
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import draccus

from lerobot_lhi.operators.noise import NoiseConfig, RotationNoise
from lerobot_lhi.contract import CONTROL_HZ, GYM_ID
from lerobot_lhi.recording import features as F
from lerobot_lhi.errors import UserError, check_checkpoint, check_device, in_range, one_of, run_main
from lerobot_lhi.interrupts import raise_on_sigterm
from lerobot_lhi.recording.robot_record import RobotLoopOptions
from lerobot_lhi.recording.writer import (DatasetRecorder, DiskError, RecordingError, check_root, disk_errors,
                                          video_size_problem)

try:  # register LeRobot's Cartesian-delta teleoperators as --teleop.type choices
    from lerobot.robots.config import RobotConfig
    from lerobot.teleoperators.config import TeleoperatorConfig
    from lerobot.teleoperators.gamepad import configuration_gamepad  # noqa: F401
    from lerobot.teleoperators.keyboard import configuration_keyboard  # noqa: F401
except ImportError:  # pragma: no cover
    TeleoperatorConfig = RobotConfig = None  # type: ignore[assignment,misc]

logger = logging.getLogger(__name__)

# WireInsertionEnv keyword arguments --env.kwargs may set (the others have their own flags), with their types
ENV_KWARGS = {"render_size": int, "start_noise": bool, "render_images": bool, "outcome_log": str}
DEFAULT_RENDER_SIZE = 128
MAX_RENDER_SIZE = 256  # the stereo pair is rendered side by side into the MJCF's 512 px offscreen buffer


@dataclass
class DatasetOptions:
    # Dataset id (also the Hub repo id when pushing).
    repo_id: str = "local/wire_insertion"
    # Local folder; must not exist unless --resume=true. Default: $HF_LEROBOT_HOME/<repo_id>.
    root: str | None = None
    # "video" (streaming AV1, faster to record, see benchmarks/bench_record.py) or "image" (PNG in parquet,
    # faster to read for training).
    storage: str = "video"
    # Video codec (lerobot's default libsvtav1 when unset); only with storage=video.
    vcodec: str | None = None
    # Encode video while recording instead of after each episode (faster).
    streaming_encoding: bool = True
    # Threads writing PNGs asynchronously (0 = in the recording loop).
    image_writer_threads: int = 0
    # Per-episode image statistics on 2x-subsampled frames for images of 96-299 px (LeRobot itself subsamples
    # >= 300 px): ~2 ms less CPU per frame and camera at 128²; mean/std agree to ~0.01, tail quantiles (q01/q99)
    # can move by up to ~0.1 (the thin wire is partly skipped). No effect below 96 px.
    fast_image_stats: bool = False
    # Publish to the Hugging Face Hub at the end (LeRobot's push_to_hub + our card).
    push_to_hub: bool = False
    # Push: create the Hub repo as private.
    private: bool = False
    # Push: extra card tags (LeRobot, lerobot-lhi, wire-insertion, ... are always added).
    tags: list[str] = field(default_factory=list)
    # Push: license identifier for the card.
    license: str = "apache-2.0"

    def __post_init__(self) -> None:
        if self.vcodec is not None:
            from lerobot.configs.video import RGBEncoderConfig

            try:
                RGBEncoderConfig(vcodec=self.vcodec)
            except ValueError as e:  # an unknown name, or a codec this ffmpeg build lacks
                raise UserError("--dataset.vcodec", self.vcodec, fix=str(e)) from None


@dataclass
class EnvOptions:
    # Policy/dataset image resolution per eye (rendered at render_size, then area-downsampled). 128 is the paper's
    # scale; 64 records and trains ~3x faster but the thin wire is then ~1.4 px wide and the model orderings change.
    image_size: int = 128
    # lab (paper §4.3-4.5: curtains, wire attached by hand) | room (§4.6: no curtains, automatic picking).
    condition: str = "lab"
    # curtain | sunny | cloudy | night | mixed (one of sunny / cloudy / night per episode); unset: the condition's
    # (lab: curtain, room: mixed).
    lighting: str | None = None
    # Also record the no-wire reference images (observation.images.left_ref / right_ref).
    reference_images: bool = True
    # Truncate episodes after this many control steps (default: the registered 200 = 10 s).
    max_episode_steps: int | None = None
    # Extra WireInsertionEnv kwargs as a JSON object: render_size (px rendered before the area-downsample to
    # image_size, image_size..256, default 128), start_noise (bool), render_images (bool), outcome_log (a path),
    # e.g. '{"render_size": 256}'.
    kwargs: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        from lerobot_lhi.scene.world import CONDITION_CHOICES, LIGHTING_CHOICES

        one_of("--env.condition", self.condition, CONDITION_CHOICES)
        if self.lighting is not None:
            one_of("--env.lighting", self.lighting, LIGHTING_CHOICES)
        unknown = sorted(set(self.kwargs) - set(ENV_KWARGS))
        if unknown:
            raise UserError("--env.kwargs", unknown, "keys among " + ", ".join(ENV_KWARGS), "image_size, condition, "
                            "lighting, reference_images and max_episode_steps have their own --env.* flags")
        for key, kind in ENV_KWARGS.items():
            if key in self.kwargs and not (isinstance(self.kwargs[key], kind) and
                                           (kind is bool or not isinstance(self.kwargs[key], bool))):
                raise UserError(f"--env.kwargs {key}", self.kwargs[key], f"a {kind.__name__}")
        render_size = self.kwargs.get("render_size", DEFAULT_RENDER_SIZE)
        in_range("--env.kwargs render_size", render_size, 1, MAX_RENDER_SIZE, integer=True)
        bigger = "--env.kwargs='{\"render_size\": 256}'"
        in_range("--env.image_size", self.image_size, 1, render_size, integer=True,
                 fix=f"images are area-downsampled from render_size={render_size}: set {bigger} for larger ones"
                 if self.image_size > render_size else None)
        if self.max_episode_steps is not None:
            in_range("--env.max_episode_steps", self.max_episode_steps, 1, integer=True)


@dataclass
class PolicyOptions:
    # LHI mode: the weak model, any LeRobot policy checkpoint folder (config.json + model.safetensors + processors).
    path: str | None = None
    # Device the weak model runs on: cpu | cuda | cuda:<index> | mps.
    device: str = "cpu"

    def __post_init__(self) -> None:
        if self.path is not None:
            check_device("--policy.device", self.device)


@dataclass
class RecordConfig:
    # manual (Algorithm 1: operator + triangular rotation noise) | lhi (Algorithm 2: weak policy + interventions).
    mode: str = "manual"
    dataset: DatasetOptions = field(default_factory=DatasetOptions)
    env: EnvOptions = field(default_factory=EnvOptions)
    policy: PolicyOptions = field(default_factory=PolicyOptions)
    # Triangular rotation noise of manual mode (--noise.enable=false switches it off).
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    # Episodes to record in this run.
    episodes: int = 10
    # Seed of dataset episode 0; episode i uses seed + i.
    seed: int = 0
    # Append to an existing --dataset.root (rolls back an interrupted save first).
    resume: bool = False
    # oracle (the scene's scripted operator, headless) | human (a LeRobot teleoperator, needs a display).
    operator: str = "oracle"
    # Manual mode: the oracle's human-like variant (imperfect, reacts to noise).
    oracle_human_like: bool = True
    # LHI with the oracle: when it presses the button. failure (once the wire passed outside the hole or bent:
    # the paper's "falls into errors like Fig. 5") | imminent (its early warning) | mixed (one per episode).
    lhi_trigger: str = "failure"
    # Human operator: a LeRobot teleoperator giving a Cartesian delta, e.g. --teleop.type=keyboard_ee | gamepad.
    teleop: TeleoperatorConfig | None = None
    # Record on a LeRobot robot instead of the bundled env (with --teleop.type), e.g. lhi_sim_wire | lhi_xarm6.
    robot: RobotConfig | None = None
    # The robot loop: rate, episode end, intervention button (recording/robot_record.py).
    robot_loop: RobotLoopOptions = field(default_factory=RobotLoopOptions)
    # Human operator: tip speed in mm/s for a full-scale delta.
    teleop_speed: float = 10.0
    # Human operator: which teleop delta drives world x,y,z, e.g. "-y,x,z" (default: that for keyboard_ee, so the
    # up arrow inserts; "x,y,z" for other teleoperators).
    teleop_axes: str | None = None
    # Human operator: show the side-by-side stereo preview window (the crops at the env's render size).
    preview: bool = True
    # Human operator: also show the no-wire reference pair in the preview, below the live pair.
    preview_reference: bool = False
    # Human operator: run the sim at wall-clock speed (the control rate); false = as fast as possible.
    realtime: bool = True
    # Write the end summary as JSON here too.
    summary_path: str | None = None
    # Show tqdm progress.
    progress: bool = True

    def __post_init__(self) -> None:
        from lerobot_lhi.recording.hub import check_repo_id
        from lerobot_lhi.recording.lhi import LHI_TRIGGERS

        check_repo_id("--dataset.repo_id", self.dataset.repo_id)  # also the folder name under $HF_LEROBOT_HOME

        one_of("--mode", self.mode, ("manual", "lhi"))
        one_of("--operator", self.operator, ("oracle", "human"))
        one_of("--lhi_trigger", self.lhi_trigger, LHI_TRIGGERS)
        one_of("--dataset.storage", self.dataset.storage, ("video", "image"))
        in_range("--episodes", self.episodes, 1, integer=True, fix="record at least one episode")
        in_range("--seed", self.seed, 0, 2**31 - 1, integer=True)
        in_range("--dataset.image_writer_threads", self.dataset.image_writer_threads, 0, integer=True)
        in_range("--teleop_speed", self.teleop_speed, 0.0)
        if self.dataset.storage == "video":
            problem = video_size_problem(self.env.image_size, self.dataset.vcodec)
            if problem:
                raise UserError("--env.image_size", self.env.image_size, problem,
                                "choose another size, or --dataset.storage=image (PNG frames, any size)")


def dataset_root(cfg: RecordConfig) -> Path:
    if cfg.dataset.root:
        return Path(cfg.dataset.root)
    from lerobot.utils.constants import HF_LEROBOT_HOME

    return Path(HF_LEROBOT_HOME) / cfg.dataset.repo_id


def make_env(cfg: RecordConfig):
    import gymnasium as gym

    import lerobot_lhi.env  # noqa: F401  (registers the gym id)

    kwargs = dict(image_size=cfg.env.image_size, condition=cfg.env.condition, lighting=cfg.env.lighting,
                  reference_images=cfg.env.reference_images, **cfg.env.kwargs)
    if cfg.env.max_episode_steps:
        # the TimeLimit (gym.make consumes max_episode_steps) and the env's own timeout, which names the failure
        kwargs["max_episode_steps"] = kwargs["timeout_steps"] = cfg.env.max_episode_steps
    return gym.make(GYM_ID, disable_env_checker=True, **kwargs)


def env_fps(env) -> int:
    meta = getattr(env.unwrapped, "metadata", {}) or {}
    fps = meta.get("render_fps") or getattr(env.unwrapped, "control_hz", None) or CONTROL_HZ
    return int(round(fps))


def make_operator(cfg: RecordConfig):
    if cfg.operator == "human":
        from lerobot_lhi.operators.teleop import make_teleop_operator, require_display

        require_display()
        if cfg.teleop is None:
            raise RecordingError("--operator=human needs a teleoperator: --teleop.type=keyboard_ee (or gamepad, ...)")
        return make_teleop_operator(cfg.teleop, speed_mm_s=cfg.teleop_speed, preview=cfg.preview,
                                    realtime_hz=CONTROL_HZ if cfg.realtime else None, axes=cfg.teleop_axes,
                                    lhi=cfg.mode == "lhi", preview_reference=cfg.preview_reference)
    if cfg.mode == "manual":
        from lerobot_lhi.operators.oracle import OracleOperator

        return OracleOperator(human_like=cfg.oracle_human_like)
    from lerobot_lhi.recording.lhi import WatchOracle

    return WatchOracle(cfg.lhi_trigger)


@dataclass
class Summary:
    mode: str
    root: str
    episodes: int = 0
    frames: int = 0
    dataset_episodes: int = 0
    dataset_frames: int = 0
    successes: int = 0
    failures: dict = field(default_factory=dict)
    episodes_outside_hole: int = 0
    episodes_wire_bent: int = 0
    interventions: int = 0
    intervention_frames: int = 0
    episodes_with_intervention: int = 0
    noisy_episodes: int = 0
    noise_events: int = 0
    wall_s: float = 0.0  # the episode loop incl. the final flush (env / dataset / policy set-up excluded)
    cpu_s: float = 0.0  # process CPU time over the same span (all threads)
    frames_per_s: float = 0.0
    interrupted: bool = False
    # human operator at wall-clock speed: the control loop's rate, late frames, work per frame (ControlClock)
    pacing: dict | None = None
    # one dict per recorded episode: dataset episode index, seed, frames, success, failure, patterns seen,
    # interventions, noise (--summary_path keeps them)
    per_episode: list = field(default_factory=list)

    def add(self, r, episode_index: int | None = None) -> None:
        self.per_episode.append({"episode_index": episode_index, "seed": r.seed, "frames": r.frames,
                                 "success": r.success, "failure": r.failure, "outside_hole": r.outside_hole,
                                 "wire_bent": r.wire_bent, "interventions": r.interventions,
                                 "intervention_frames": r.intervention_frames, "noisy": r.noisy,
                                 "noise_events": r.noise_events, **r.extra})
        self.episodes += 1
        self.frames += r.frames
        self.successes += int(r.success)
        self.episodes_outside_hole += int(r.outside_hole)
        self.episodes_wire_bent += int(r.wire_bent)
        self.interventions += r.interventions
        self.intervention_frames += r.intervention_frames
        self.episodes_with_intervention += int(r.interventions > 0)
        self.noisy_episodes += int(r.noisy)
        self.noise_events += r.noise_events
        if not r.success:
            key = getattr(r.failure, "value", r.failure) or "none"  # Failure.TIMEOUT -> "timeout"
            self.failures[key] = self.failures.get(key, 0) + 1

    def text(self) -> str:
        lines = [
            f"recorded {self.episodes} {self.mode} episodes, {self.frames} frames in {self.wall_s:.1f} s "
            f"({self.frames_per_s:.0f} frames/s, {1e3 * self.cpu_s / max(1, self.frames):.1f} CPU ms/frame) -> {self.root} (now {self.dataset_episodes} episodes, "
            f"{self.dataset_frames} frames)" + ("  [interrupted]" if self.interrupted else ""),
            f"  success {self.successes}/{self.episodes}; failures {self.failures or '{}'}; "
            f"episodes with pattern 1 (outside hole) {self.episodes_outside_hole}, pattern 2 (bent) {self.episodes_wire_bent}",
        ]
        if self.mode == "lhi":
            lines.append(f"  interventions {self.interventions} segments, {self.intervention_frames} recovery frames "
                         f"({self.intervention_frames / max(1, self.frames):.1%}), in {self.episodes_with_intervention} episodes")
        else:
            lines.append(f"  noisy episodes {self.noisy_episodes}, triangular noise events {self.noise_events}")
        if self.pacing:
            p = self.pacing
            lines.append(f"  control loop {p['hz']:.0f} Hz: {p['late_frames']}/{p['frames']} frames late "
                         f"(> {p['late_tolerance_ms']} ms past their tick, worst {p['worst_late_ms']} ms); "
                         f"work per frame median {p['work_ms_median']} ms, max {p['work_ms_max']} ms")
        return "\n".join(lines)


def record(cfg: RecordConfig, command: str | None = None) -> Summary:
    """Record ``cfg.episodes`` episodes; returns the summary. Raises RecordingError on bad input before writing.

    ``command`` (the CLI line) is kept with the config in ``meta/lhi_recording.json`` for the dataset card.
    """
    if cfg.robot is not None:
        from lerobot_lhi.recording.robot_record import record_on_robot

        return record_on_robot(cfg, command)
    root = dataset_root(cfg)
    resume = check_root(root, cfg.resume)  # fails fast; the recorder checks again under the root's lock
    if cfg.mode == "lhi" and not cfg.policy.path:
        raise RecordingError("--mode=lhi needs the weak model: --policy.path=<LeRobot policy checkpoint folder>")
    if cfg.mode == "lhi":
        check_checkpoint(cfg.policy.path, error=RecordingError)
    if cfg.operator == "human":
        from lerobot_lhi.operators.teleop import require_display

        require_display()
    cams = F.camera_names(cfg.env.reference_images)
    weak = None
    if cfg.mode == "lhi":
        from lerobot_lhi.recording.lhi import WeakPolicy

        weak = WeakPolicy(cfg.policy.path, cfg.env.image_size, cams, device=cfg.policy.device)
    operator = make_operator(cfg)
    env = make_env(cfg)
    if cfg.operator == "human":
        operator.attach_env(env)  # the preview shows the render-size crops
    import datasets

    datasets.disable_progress_bars()
    feats = F.dataset_features(cfg.env.image_size, cfg.env.reference_images, cfg.dataset.storage == "video")
    # what this run creates (root, or the first missing folder above it): removed again if no episode gets saved
    created = None if resume else next((p for p in (*reversed(root.parents), root) if not p.exists()), None)
    rec = None
    try:
        rec = DatasetRecorder(cfg.dataset.repo_id, root, feats, env_fps(env), use_videos=cfg.dataset.storage == "video",
                              resume=resume, streaming_encoding=cfg.dataset.streaming_encoding,
                              image_writer_threads=cfg.dataset.image_writer_threads, vcodec=cfg.dataset.vcodec,
                              fast_image_stats=cfg.dataset.fast_image_stats)
        summary = _record_episodes(cfg, command, root, rec, env, operator, weak, cams)
    except BaseException as e:
        env.close()
        # not a root another recorder created meanwhile (refused before this one wrote anything)
        ours = rec is not None or not isinstance(e, RecordingError) or isinstance(e, DiskError)
        if created is not None and ours and (rec is None or rec.num_episodes == 0):
            shutil.rmtree(created, ignore_errors=True)
        raise
    if created is not None and rec.num_episodes == 0:
        logger.warning("no episode was saved: removed %s again", created)
        shutil.rmtree(created, ignore_errors=True)
    if cfg.summary_path:
        Path(cfg.summary_path).parent.mkdir(parents=True, exist_ok=True)
        Path(cfg.summary_path).write_text(json.dumps(asdict(summary), indent=2))
    if cfg.dataset.push_to_hub and not summary.interrupted:
        from lerobot_lhi.recording.hub import push_dataset

        push_dataset(root, cfg.dataset.repo_id, mode=cfg.mode, private=cfg.dataset.private,
                     tags=cfg.dataset.tags, license=cfg.dataset.license, record_config=cfg)
    return summary


def _record_episodes(cfg: RecordConfig, command: str | None, root: Path, rec: DatasetRecorder, env, operator, weak,
                     cams) -> Summary:
    """The episode loop: each finished episode is committed; Ctrl-C / SIGTERM drop only the one in progress."""
    from lerobot_lhi.recording.hub import write_recording_meta

    with disk_errors(root, lambda: rec.num_episodes):
        write_recording_meta(root, command or f"lerobot_lhi.recording.record.record({cfg.mode!r} mode)", cfg)
    summary = Summary(mode=cfg.mode, root=str(root))
    noise = RotationNoise(cfg.noise)
    first = rec.num_episodes
    t0, c0 = time.perf_counter(), time.process_time()
    prev_term = raise_on_sigterm()  # a kill stops like Ctrl-C: the episode in progress is dropped
    bar = None
    if cfg.progress:
        from tqdm import tqdm

        bar = tqdm(total=cfg.episodes, unit="ep", desc=f"record {cfg.mode}", dynamic_ncols=True)
    try:
        for i in range(cfg.episodes):
            seed = cfg.seed + first + i
            if cfg.mode == "manual":
                from lerobot_lhi.recording.manual import record_manual_episode

                r = record_manual_episode(env, operator, noise, rec, seed, camera_names=cams)
            else:
                from lerobot_lhi.recording.lhi import record_lhi_episode

                r = record_lhi_episode(env, operator, weak, rec, seed, camera_names=cams)
            summary.add(r, episode_index=first + i)
            if bar is not None:
                bar.update(1)
                post = {"ok": f"{summary.successes}/{summary.episodes}", "frames": summary.frames}
                if cfg.mode == "lhi":
                    post["interv"] = summary.interventions
                bar.set_postfix(post)
    except KeyboardInterrupt:
        summary.interrupted = True
        logger.warning("interrupted: the episode in progress is discarded, the finished ones are kept")
    finally:
        if prev_term is not None:
            signal.signal(signal.SIGTERM, prev_term)
        if bar is not None:
            bar.close()
        rec.finalize()
        env.close()
        if hasattr(operator, "disconnect"):
            operator.disconnect()
    summary.wall_s = time.perf_counter() - t0
    summary.cpu_s = time.process_time() - c0
    summary.frames_per_s = summary.frames / summary.wall_s if summary.wall_s > 0 else 0.0
    summary.dataset_episodes, summary.dataset_frames = rec.num_episodes, rec.num_frames
    if cfg.operator == "human":
        summary.pacing = operator.pacing_report()
    return summary


def main(argv: list[str] | None = None) -> Summary:
    """``lerobot-lhi record``: parse ``argv`` (default: ``sys.argv[1:]``), record, print the summary."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ.setdefault("SVT_LOG", "1")  # SVT-AV1: errors only (it prints a banner per encoded video otherwise)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    args = sys.argv[1:] if argv is None else list(argv)
    from lerobot.utils.import_utils import register_third_party_plugins

    register_third_party_plugins()  # as lerobot-record does: every plugin's --robot.type / --teleop.type
    cfg = draccus.parse(RecordConfig, args=args, prog="lerobot-lhi record")
    summary = record(cfg, command=" ".join(["lerobot-lhi record", *args]))
    print(summary.text())
    return summary


if __name__ == "__main__":
    run_main("lerobot-lhi record", main, sys.argv[1:])
