"""One recorded episode, whatever the frames come from and whichever algorithm moves the robot.

:func:`record_episode` is the recording's one episode loop: a frame source (``recording/sources.py``: the bundled
env, or a LeRobot robot) rolls the episode out step by step; at each step the operator's command ``v_t`` (clipped
to the source's action box) and button go to the algorithm's tick (Algorithm 1: ``recording/manual.py``,
Algorithm 2: ``recording/lhi.py``), which decides what moves the robot; every step is stored as one frame of the
dataset schema (``features.py``), and the episode is committed at its end. :func:`record_episodes` records a run's
episodes one after the other into its :class:`Summary`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from lerobot_lhi.recording import features as F

logger = logging.getLogger(__name__)


@dataclass
class EpisodeResult:
    """What one recorded episode did (for the end summary and tests)."""

    seed: int
    frames: int = 0
    success: bool = False
    failure: str | None = None
    outside_hole: bool = False  # failure pattern 1 seen at any step
    wire_bent: bool = False  # failure pattern 2 seen at any step
    interventions: int = 0  # intervention segments (LHI)
    intervention_frames: int = 0
    noise_events: int = 0  # triangular events started (α + β, manual)
    noisy: bool = False
    extra: dict = field(default_factory=dict)


class EpisodeDiscarded(Exception):
    """The operator asked for the episode in progress to be recorded again (LeRobot's ``RERECORD_EPISODE``)."""


def derive_seed(seed: int, stream: int) -> np.random.Generator:
    """Independent generator per consumer (env/operator/noise) from one episode seed."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(stream)]))


def make_frame(
    obs: dict,
    *,
    action,
    executed,
    policy_action,
    angles,
    c: bool,
    reward: float,
    done: bool,
    success: bool,
    camera_names: tuple[str, ...],
) -> dict:
    """One dataset frame in the contract's schema (``observation.recovery_steps`` is filled at episode end)."""
    frame = {F.IMAGE_PREFIX + cam: obs["pixels"][cam] for cam in camera_names}
    frame.update(
        {
            F.STATE: np.asarray(obs["agent_pos"], dtype=np.float32).reshape(3),
            F.ACTION: np.asarray(action, dtype=np.float32).reshape(3),
            F.EXECUTED_ACTION: np.asarray(executed, dtype=np.float32).reshape(3),
            F.POLICY_ACTION: np.asarray(policy_action, dtype=np.float32).reshape(3),
            F.NOISE_ANGLES: np.asarray(angles, dtype=np.float32).reshape(2),
            F.INTERVENTION_LABEL: np.array([1.0 if c else 0.0], dtype=np.float32),
            F.RECOVERY_STEPS: np.zeros(1, dtype=np.float32),
            F.INTERVENTION: np.array([bool(c)]),
            F.REWARD: np.array([reward], dtype=np.float32),
            F.DONE: np.array([bool(done)]),
            F.SUCCESS: np.array([bool(success)]),
        }
    )
    return frame


def track_patterns(result: EpisodeResult, info: dict) -> None:
    """Note in ``result`` the failure patterns a step's ``info`` reports (the env's, or the sim robot's)."""
    result.outside_hole |= bool(info.get("outside_hole", False) or info.get("ever_outside_hole", False))
    result.wire_bent |= bool(info.get("wire_bent", False) or info.get("ever_wire_bent", False))


def record_episode(source, operator, algorithm, recorder, seed: int) -> EpisodeResult | None:
    """Record one episode of ``algorithm`` (its tick: ``drive(clip, obs, v_t, b_t) -> (executed, policy_action,
    angles, c_t)``) from ``source`` into ``recorder`` (a :class:`~lerobot_lhi.recording.writer.DatasetRecorder`, or
    ``None`` to only run it) and commit it. Same ``seed`` → same episode (scene, operator, noise are seeded from
    it). Returns the episode's result, ``None`` when the operator discarded it (nothing of it is kept)."""
    algorithm.reset(seed)
    result = EpisodeResult(seed=int(seed))
    labels: list[bool] = []
    # a loop paced to the wall clock (a person's) keeps its frames until the episode ends: the writer's work (the
    # video encoders' start and ~20 ms of CPU per frame beside the loop, or the PNGs) then runs between episodes
    held: list[dict] | None = [] if recorder is not None and operator.paced() else None

    def drive(obs, cmd):
        v = source.clip(np.asarray(cmd.velocity, dtype=np.float32).reshape(3))
        v_exec, policy_action, angles, c = algorithm.drive(source.clip, obs, v, bool(cmd.intervention))
        return v_exec, (v, policy_action, angles, c)

    info: dict = {}
    try:
        for step in source.rollout(operator, int(seed), drive):
            v, policy_action, angles, c = step.extra
            info = step.info
            success = bool(info.get("is_success", False)) and step.done
            track_patterns(result, info)
            if recorder is not None:
                frame = make_frame(
                    step.obs,
                    action=v,
                    executed=step.action,
                    policy_action=policy_action,
                    angles=angles,
                    c=c,
                    reward=1.0 if success else 0.0,
                    done=step.done,
                    success=success,
                    camera_names=source.cams,
                )
                if held is None:
                    recorder.add_frame(frame)
                else:
                    held.append(frame)
            labels.append(c)
            result.frames += 1
    except EpisodeDiscarded:
        logger.info("episode discarded by the operator (re-record)")
        if recorder is not None:
            recorder.discard_episode()
        return None
    for frame in held or ():
        recorder.add_frame(frame)
    result.success = bool(info.get("is_success", False))
    result.failure = info.get("failure")
    result.extra.update(operator.episode_info())
    algorithm.finish(result, labels, recorder)
    if recorder is not None:
        recorder.save_episode()
    return result


@dataclass
class Summary:
    """A recording run's end summary (printed, and kept with ``--summary_path``): the run's episodes and their
    outcomes, labels and noise, and how fast it went."""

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
    # the exit status an interrupted run ends with (130: Ctrl-C, 143: SIGTERM), None when it was not
    exit_code: int | None = None
    # human operator at wall-clock speed: the control loop's rate, late frames, work per frame (ControlClock)
    pacing: dict | None = None
    # one dict per recorded episode: dataset episode index, seed, frames, success, failure, patterns seen,
    # interventions, noise (--summary_path keeps them)
    per_episode: list = field(default_factory=list)

    def add(self, r, episode_index: int | None = None) -> None:
        self.per_episode.append(
            {
                "episode_index": episode_index,
                "seed": r.seed,
                "frames": r.frames,
                "success": r.success,
                "failure": r.failure,
                "outside_hole": r.outside_hole,
                "wire_bent": r.wire_bent,
                "interventions": r.interventions,
                "intervention_frames": r.intervention_frames,
                "noisy": r.noisy,
                "noise_events": r.noise_events,
                **r.extra,
            }
        )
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
            lines.append(
                f"  interventions {self.interventions} segments, {self.intervention_frames} recovery frames "
                f"({self.intervention_frames / max(1, self.frames):.1%}), in {self.episodes_with_intervention} episodes"
            )
        else:
            lines.append(
                f"  noisy episodes {self.noisy_episodes}, triangular noise events {self.noise_events}"
            )
        if self.pacing:
            p = self.pacing
            lines.append(
                f"  control loop {p['hz']:.0f} Hz: {p['late_frames']}/{p['frames']} frames late "
                f"(> {p['late_tolerance_ms']} ms past their tick, worst {p['worst_late_ms']} ms); "
                f"work per frame median {p['work_ms_median']} ms, max {p['work_ms_max']} ms"
            )
        return "\n".join(lines)


def record_episodes(cfg, source, algorithm, operator, rec, summary: Summary) -> None:
    """Record until ``summary`` counts ``cfg.episodes`` (an episode the operator discarded is recorded again, with
    the next seed), with a progress bar unless ``--progress=false``."""
    operator.connect()
    first, tries = rec.num_episodes, 0
    bar = None
    if cfg.progress:
        from tqdm import tqdm

        bar = tqdm(total=cfg.episodes, unit="ep", desc=f"record {cfg.mode}", dynamic_ncols=True)
    try:
        while summary.episodes < cfg.episodes:
            r = record_episode(source, operator, algorithm, rec, cfg.seed + first + tries)
            tries += 1
            if r is None:
                continue
            summary.add(r, episode_index=rec.num_episodes - 1)
            if bar is not None:
                bar.update(1)
                post = {"ok": f"{summary.successes}/{summary.episodes}", "frames": summary.frames}
                if algorithm.button:
                    post["interv"] = summary.interventions
                bar.set_postfix(post)
    finally:
        if bar is not None:
            bar.close()
