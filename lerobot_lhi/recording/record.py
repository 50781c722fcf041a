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

import logging
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import draccus

from lerobot_lhi.errors import UserError, check_device, in_range, one_of, run_main
from lerobot_lhi.operators.noise import NoiseConfig
from lerobot_lhi.recording.episode import Summary
from lerobot_lhi.recording.lhi import LHI
from lerobot_lhi.recording.manual import Manual
from lerobot_lhi.recording.root import RecordingError, check_root
from lerobot_lhi.recording.session import run_session
from lerobot_lhi.recording.sources import OPERATORS, EnvSource, RobotLoopOptions, RobotSource
from lerobot_lhi.recording.writer import video_size_problem

try:  # register LeRobot's Cartesian-delta teleoperators as --teleop.type choices
    from lerobot.robots.config import RobotConfig
    from lerobot.teleoperators.config import TeleoperatorConfig
    from lerobot.teleoperators.gamepad import configuration_gamepad  # noqa: F401
    from lerobot.teleoperators.keyboard import configuration_keyboard  # noqa: F401
except ImportError:  # pragma: no cover
    TeleoperatorConfig = RobotConfig = None  # type: ignore[assignment,misc]

logger = logging.getLogger(__name__)

# WireInsertionEnv keyword arguments --env.kwargs may set (the others have their own flags), with their types
ENV_KWARGS = {"render_size": int, "start_noise": bool, "render_images": bool}
DEFAULT_RENDER_SIZE = 128
MAX_RENDER_SIZE = 256  # the stereo pair is rendered side by side into the MJCF's 512 px offscreen buffer
# --mode: the algorithm's tick (Algorithm 1, Algorithm 2)
ALGORITHMS = {"manual": Manual, "lhi": LHI}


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
    # image_size, image_size..256, default 128), start_noise (bool), render_images (bool), e.g. '{"render_size": 256}'.
    kwargs: dict[str, Any] = field(default_factory=dict)
    # Perturbation factors drawn per episode at training ranges (levels 0 .. 2 of lerobot_lhi/scene/perturbations.py,
    # never the evaluation's top level), comma-separated, e.g. camera_pose,lighting: demonstrations for robustness.
    randomize: str | None = None

    def __post_init__(self) -> None:
        from lerobot_lhi.scene.perturbations import check_randomize
        from lerobot_lhi.scene.world import CONDITION_CHOICES, LIGHTING_CHOICES

        check_randomize(self.randomize, "--env.randomize")

        one_of("--env.condition", self.condition, CONDITION_CHOICES)
        if self.lighting is not None:
            one_of("--env.lighting", self.lighting, LIGHTING_CHOICES)
        unknown = sorted(set(self.kwargs) - set(ENV_KWARGS))
        if unknown:
            raise UserError(
                "--env.kwargs",
                unknown,
                "keys among " + ", ".join(ENV_KWARGS),
                "image_size, condition, "
                "lighting, reference_images and max_episode_steps have their own --env.* flags",
            )
        for key, kind in ENV_KWARGS.items():
            if key in self.kwargs and not (
                isinstance(self.kwargs[key], kind)
                and (kind is bool or not isinstance(self.kwargs[key], bool))
            ):
                raise UserError(f"--env.kwargs {key}", self.kwargs[key], f"a {kind.__name__}")
        render_size = self.kwargs.get("render_size", DEFAULT_RENDER_SIZE)
        in_range("--env.kwargs render_size", render_size, 1, MAX_RENDER_SIZE, integer=True)
        bigger = "--env.kwargs='{\"render_size\": 256}'"
        in_range(
            "--env.image_size",
            self.image_size,
            1,
            render_size,
            integer=True,
            fix=f"images are area-downsampled from render_size={render_size}: set {bigger} for larger ones"
            if self.image_size > render_size
            else None,
        )
        if self.max_episode_steps is not None:
            in_range("--env.max_episode_steps", self.max_episode_steps, 1, integer=True)


@dataclass
class PolicyOptions:
    # LHI mode: the weak model, any LeRobot policy checkpoint folder (config.json + model.safetensors + processors).
    path: str | None = None
    # Device the weak model runs on: cpu | cuda | cuda:<index> | mps.
    device: str = "cpu"
    # Torch threads for the weak model. Default: torch's own (one per core), but 1 for a person at wall-clock speed
    # (--operator=human, --realtime=true): torch's threads wait for each other at every operation, and a core busy
    # with something else (a training run) then stalls the 20 Hz loop (docs/RECORDING.md).
    threads: int | None = None

    def __post_init__(self) -> None:
        if self.path is not None:
            check_device("--policy.device", self.device)
        if self.threads is not None:
            in_range("--policy.threads", self.threads, 1, integer=True)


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
    # The robot loop: rate, episode end, intervention button (recording/sources.py).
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
        from lerobot_lhi.operators.watch import LHI_TRIGGERS
        from lerobot_lhi.recording.hub import check_repo_id

        # also the folder name under $HF_LEROBOT_HOME
        check_repo_id("--dataset.repo_id", self.dataset.repo_id)

        one_of("--mode", self.mode, ALGORITHMS)
        one_of("--operator", self.operator, OPERATORS)
        if self.teleop is None and self.robot is not None:
            raise RecordingError(
                "--robot.type needs a teleoperator: --teleop.type=... (e.g. lhi_sim_oracle, "
                "geomagic_touch, keyboard_ee)"
            )
        if self.teleop is None and self.operator == "human":
            raise RecordingError(
                "--operator=human needs a teleoperator: --teleop.type=keyboard_ee (or gamepad, ...)"
            )
        if self.policy.threads is None and self.operator == "human" and self.realtime:
            self.policy.threads = 1
        one_of("--lhi_trigger", self.lhi_trigger, LHI_TRIGGERS)
        one_of("--dataset.storage", self.dataset.storage, ("video", "image"))
        in_range("--episodes", self.episodes, 1, integer=True, fix="record at least one episode")
        in_range("--seed", self.seed, 0, 2**31 - 1, integer=True)
        in_range("--dataset.image_writer_threads", self.dataset.image_writer_threads, 0, integer=True)
        in_range("--teleop_speed", self.teleop_speed, 0.0)
        if self.dataset.storage == "video":
            problem = video_size_problem(self.env.image_size, self.dataset.vcodec)
            if problem:
                raise UserError(
                    "--env.image_size",
                    self.env.image_size,
                    problem,
                    "choose another size, or --dataset.storage=image (PNG frames, any size)",
                )

    @property
    def algorithm(self) -> type[Manual] | type[LHI]:
        """The ``--mode``'s tick: :class:`~lerobot_lhi.recording.manual.Manual` or :class:`~.lhi.LHI`."""
        return ALGORITHMS[self.mode]


def dataset_root(cfg: RecordConfig) -> Path:
    """``--dataset.root``, by default ``$HF_LEROBOT_HOME/<repo_id>``."""
    if cfg.dataset.root:
        return Path(cfg.dataset.root)
    from lerobot.utils.constants import HF_LEROBOT_HOME

    return Path(HF_LEROBOT_HOME) / cfg.dataset.repo_id


def record(cfg: RecordConfig, command: str | None = None) -> Summary:
    """Record ``cfg.episodes`` episodes; returns the summary. Raises RecordingError on bad input before writing.

    ``command`` (the CLI line) is kept with the config in ``meta/lhi_recording.json`` for the dataset card.
    """
    # what --mode and --robot.type choose: Algorithm 1 or 2, over the bundled env or a LeRobot robot
    algorithm_type, source_type = cfg.algorithm, (EnvSource if cfg.robot is None else RobotSource)
    root = dataset_root(cfg)
    resume = check_root(root, cfg.resume)  # fails fast; the recorder checks again under the root's lock
    algorithm = algorithm_type(cfg)  # LHI: the weak model's checkpoint checked
    source = source_type(cfg)  # cheap checks first: a display, the robot's cameras
    algorithm.load(source)
    operator = source.open()
    command = command or f"lerobot_lhi.recording.record.record({cfg.mode!r} mode)"
    return run_session(cfg, root, resume, source, algorithm, operator, command)


def main(argv: list[str] | None = None) -> Summary:
    """``lerobot-lhi record``: parse ``argv`` (default: ``sys.argv[1:]``), record, print the summary."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    # SVT-AV1: errors only (it prints a banner per encoded video otherwise)
    os.environ.setdefault("SVT_LOG", "1")
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    args = sys.argv[1:] if argv is None else list(argv)
    from lerobot.utils.import_utils import register_third_party_plugins

    register_third_party_plugins()  # as lerobot-record does: every plugin's --robot.type / --teleop.type
    cfg = draccus.parse(RecordConfig, args=args, prog="lerobot-lhi record")
    summary = record(cfg, command=" ".join(["lerobot-lhi record", *args]))
    print(summary.text())
    if summary.interrupted:  # 130 / 143: not a finished recording, for whoever runs this command
        sys.exit(summary.exit_code)
    return summary


if __name__ == "__main__":
    run_main("lerobot-lhi record", main, sys.argv[1:])
