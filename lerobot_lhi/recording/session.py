"""One recording run, wherever its frames come from (the bundled env or a LeRobot robot).

:func:`run_session` owns what both paths share: the recorder's lifetime (it holds the root's lock, repairs and
checks the root), the run's own metadata, Ctrl-C / SIGTERM (the episode in progress is dropped, the finished ones
are kept), the folder it created removed again when no episode was saved, the summary (``--summary_path``) and the
push. The paths differ only in ``loop``, which records the episodes, and ``close``, which releases their source.
"""

from __future__ import annotations

import json
import logging
import shutil
import signal
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

from lerobot_lhi.interrupts import exit_code, raise_on_sigterm
from lerobot_lhi.recording.writer import DatasetRecorder, DiskError, RecordingError, disk_errors

logger = logging.getLogger(__name__)


def dataset_root(cfg) -> Path:
    if cfg.dataset.root:
        return Path(cfg.dataset.root)
    from lerobot.utils.constants import HF_LEROBOT_HOME

    return Path(HF_LEROBOT_HOME) / cfg.dataset.repo_id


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


def run_session(
    cfg,
    root: Path,
    resume: bool,
    features: dict,
    fps: int,
    robot_type: str,
    command: str,
    loop: Callable[[DatasetRecorder, Summary], None],
    close: Callable[[Summary], None],
) -> Summary:
    """Record into ``root`` with ``loop(recorder, summary)``; ``close(summary)`` runs after the recorder is
    finalised, on every exit. ``cfg`` is a :class:`~lerobot_lhi.recording.record.RecordConfig`. Returns the summary."""
    from lerobot_lhi.recording.hub import push_dataset, write_recording_meta

    # what this run creates (root, or the first missing folder above it): removed again if no episode gets saved
    created = None if resume else next((p for p in (*reversed(root.parents), root) if not p.exists()), None)
    summary = Summary(mode=cfg.mode, root=str(root))
    rec = None
    prev_term = None
    try:
        try:
            rec = DatasetRecorder(
                cfg.dataset.repo_id,
                root,
                features,
                fps,
                use_videos=cfg.dataset.storage == "video",
                resume=resume,
                streaming_encoding=cfg.dataset.streaming_encoding,
                image_writer_threads=cfg.dataset.image_writer_threads,
                vcodec=cfg.dataset.vcodec,
                robot_type=robot_type,
                fast_image_stats=cfg.dataset.fast_image_stats,
            )
            with disk_errors(root, lambda: rec.num_episodes):
                write_recording_meta(root, command, cfg)
            t0, c0 = time.perf_counter(), time.process_time()
            prev_term = raise_on_sigterm()  # a kill stops like Ctrl-C: the episode in progress is dropped
            try:
                loop(rec, summary)
            except KeyboardInterrupt as stop:
                summary.interrupted = True
                summary.exit_code = exit_code(stop)
                logger.warning(
                    "interrupted: the episode in progress is discarded, the finished ones are kept"
                )
            finally:
                if prev_term is not None:
                    signal.signal(signal.SIGTERM, prev_term)
                rec.finalize()
        finally:
            close(summary)
    except BaseException as e:
        # not a root another recorder created meanwhile (refused before this one wrote anything)
        ours = rec is not None or not isinstance(e, RecordingError) or isinstance(e, DiskError)
        if created is not None and ours and (rec is None or rec.num_episodes == 0):
            shutil.rmtree(created, ignore_errors=True)
        raise
    summary.wall_s = time.perf_counter() - t0  # the episode loop incl. the final flush
    summary.cpu_s = time.process_time() - c0
    summary.frames_per_s = summary.frames / summary.wall_s if summary.wall_s > 0 else 0.0
    summary.dataset_episodes, summary.dataset_frames = rec.num_episodes, rec.num_frames
    if created is not None and rec.num_episodes == 0:
        logger.warning("no episode was saved: removed %s again", created)
        shutil.rmtree(created, ignore_errors=True)
    if cfg.summary_path:
        Path(cfg.summary_path).parent.mkdir(parents=True, exist_ok=True)
        Path(cfg.summary_path).write_text(json.dumps(asdict(summary), indent=2))
    if cfg.dataset.push_to_hub and not summary.interrupted:
        push_dataset(
            root,
            cfg.dataset.repo_id,
            mode=cfg.mode,
            private=cfg.dataset.private,
            tags=cfg.dataset.tags,
            license=cfg.dataset.license,
        )
    return summary
