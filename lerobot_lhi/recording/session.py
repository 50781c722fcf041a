"""One recording run, wherever its frames come from (the bundled env or a LeRobot robot).

:func:`run_session` owns the whole run once its frame source, algorithm and operator are made: the recorder's
lifetime (it holds the root's lock, repairs and checks the root), the run's own metadata, the episodes (one
:func:`~lerobot_lhi.recording.episode.record_episode` each, seeded ``--seed`` + the dataset's episode index),
Ctrl-C / SIGTERM (the episode in progress is dropped, the finished ones are kept), closing the source and the
operator however the run ends, the folder it created removed again when no episode was saved, the summary
(``--summary_path``) and the push.
"""

from __future__ import annotations

import json
import logging
import shutil
import signal
import time
from dataclasses import asdict
from pathlib import Path

from lerobot_lhi.interrupts import exit_code, raise_on_sigterm
from lerobot_lhi.recording import features as F
from lerobot_lhi.recording.episode import Summary, record_episodes
from lerobot_lhi.recording.root import DiskError, RecordingError, disk_errors
from lerobot_lhi.recording.writer import DatasetRecorder

logger = logging.getLogger(__name__)


def run_session(cfg, root: Path, resume: bool, source, algorithm, operator, command: str) -> Summary:
    """Record ``cfg.episodes`` episodes of ``algorithm`` from ``source`` driven by ``operator`` into ``root``; the
    source and the operator are closed after the recorder is finalised, on every exit. ``cfg`` is a
    :class:`~lerobot_lhi.recording.record.RecordConfig`. Returns the summary."""
    import datasets

    from lerobot_lhi.recording.hub import push_dataset, write_recording_meta

    # what this run creates (root, or the first missing folder above it): removed again if no episode gets saved
    created = None if resume else next((p for p in (*reversed(root.parents), root) if not p.exists()), None)
    datasets.disable_progress_bars()
    video = cfg.dataset.storage == "video"
    features = F.dataset_features(source.image_size, F.REF_CAMERAS[0] in source.cams, video)
    summary = Summary(mode=cfg.mode, root=str(root))
    rec = None
    prev_term = None
    try:
        try:
            rec = DatasetRecorder(
                cfg.dataset.repo_id,
                root,
                features,
                source.fps,
                use_videos=video,
                resume=resume,
                streaming_encoding=cfg.dataset.streaming_encoding,
                image_writer_threads=cfg.dataset.image_writer_threads,
                vcodec=cfg.dataset.vcodec,
                robot_type=source.robot_type,
                fast_image_stats=cfg.dataset.fast_image_stats,
                # a paced loop hands its episode over when it ends (record_episode), faster than the encoders go
                encoder_queue=0 if operator.paced() else None,
            )
            with disk_errors(root, lambda: rec.num_episodes):
                write_recording_meta(root, command, cfg)
            t0, c0 = time.perf_counter(), time.process_time()
            prev_term = raise_on_sigterm()  # a kill stops like Ctrl-C: the episode in progress is dropped
            try:
                record_episodes(cfg, source, algorithm, operator, rec, summary)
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
            source.close()
            operator.close()
            summary.pacing = operator.pacing_report()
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
