"""A crash-safe LeRobotDataset v3 writer: every saved episode is durable, a kill -9 loses at most the one in progress.

LeRobot's writer keeps one parquet file open across episodes (its footer is written only by ``finalize()``), so a
hard kill normally leaves an unreadable dataset. Here every episode is *committed*:

1. files are capped at a tiny size (``data_files_size_in_mb`` / ``video_files_size_in_mb``), so each episode goes to
   its own data parquet, episode-metadata parquet and per-camera video file (nothing is appended in place);
2. each parquet file is closed (footer written) the moment LeRobot has written the episode into it, before the
   video flush (``lerobot_compat.close_files_as_written``), so at every instant the files on disk are complete;
3. the episode's data and episode-metadata parquet files are written as ``*.parquet.tmp`` (LeRobot's reader skips
   them), ``meta/stats.json`` is replaced by an atomic rename, and then the parquet files and ``meta/info.json``
   (``lerobot_compat.atomic_metadata``); the rename of the ``info.json`` that counts the episode is its commit;
4. a journal (``<root>/.lhi_pending.json``: the previous ``info.json``/``stats.json`` and the list of files) is
   written before the save and removed after the commit.

After a kill -9 at any point, plain ``LeRobotDataset(repo_id, root=root)`` loads the committed episodes, and
nothing else but in the microseconds between the parquet renames and the ``info.json`` one (there its
``hf_dataset`` would hold the half-committed episode's rows too); :func:`repair`, run by
``lerobot-lhi record --resume=true`` before it reads anything, rolls such a save back (restores info/stats,
deletes the files it created) or, when ``info.json`` already counts the episode, keeps it; and it removes the
in-progress episode's temporary frames. What ``--resume`` may touch, and the root lock, are
:mod:`lerobot_lhi.recording.root`'s. A write that fails (full disk, read-only folder) rolls the episode in progress
back and raises :class:`~lerobot_lhi.recording.root.DiskError`.
"""

from __future__ import annotations

import contextlib
import json
import logging
import signal
import threading
from pathlib import Path

from lerobot_lhi.lerobot_compat import writing as lerobot_compat
from lerobot_lhi.recording.features import TASK
from lerobot_lhi.recording.root import (
    JOURNAL,
    DiskError,
    RootLock,
    atomic_write,
    check_resumable,
    check_root,
    creation_mutex,
    disk_errors,
    is_dataset_info,
    rel_files,
    remove_temporaries,
    repair,
    resume_target,
    start_over,
    unfinished_creation,
)

logger = logging.getLogger(__name__)

# one file per episode: any positive size below one episode's files forces a new file for every episode
_TINY_MB = 1e-6


@contextlib.contextmanager
def _signals_held():
    """Hold SIGINT / SIGTERM until the block is done, then deliver them: Ctrl-C or a kill never cuts a commit
    half-way (LeRobot's half-consumed episode buffer would break ``finalize``); kill -9 still can, which the journal
    covers. Outside the main thread, where Python cannot set handlers, nothing is held."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    prev = {}
    try:
        for s in (signal.SIGINT, signal.SIGTERM):  # one landing half-way here still gets its handler back
            prev[s] = signal.signal(s, lambda signum, frame: caught.append(signum))
        yield
    finally:
        for s, handler in prev.items():
            signal.signal(s, handler)
    for signum in dict.fromkeys(caught):
        signal.raise_signal(signum)  # now handled as if it arrived here (KeyboardInterrupt, exit, ...)


def video_size_problem(size: int, vcodec: str | None) -> str | None:
    """What frame sizes ``vcodec`` (None: LeRobot's libsvtav1) encodes, if ``size`` x ``size`` is not one of them.

    Measured with LeRobot's own encoder settings (yuv420p, crf 30, g 2; 30 frames per size, pyav 0.x): libsvtav1
    dies with SIGFPE inside the encoder (the process exits 136, printing nothing) for 4-24 px and refuses 1-2 px;
    25 px and up work. libx264 refuses odd sizes, libx265 odd ones and 8 px (16 works); libaom-av1 took 2-25 px.
    """
    codec = {None: "libsvtav1", "auto": "libsvtav1", "av1": "libsvtav1"}.get(vcodec, vcodec)
    if codec == "libsvtav1" and size < 25:
        return "at least 25 px with the AV1 encoder libsvtav1 (it crashes with SIGFPE on smaller frames)"
    if codec == "h264" and size % 2:
        return "an even size with --dataset.vcodec=h264 (yuv420p)"
    if codec == "hevc" and (size % 2 or size < 16):
        return "an even size of at least 16 px with --dataset.vcodec=hevc (yuv420p)"
    return None


class DatasetRecorder:
    """Owns one LeRobotDataset in write mode. ``add_frame`` during an episode, ``save_episode`` commits it.

    Holds the root's lock from before it reads anything until :meth:`finalize`. With ``resume`` it first repairs
    what a killed recording left (:func:`repair`), then starts over a folder that holds no episode
    (:func:`unfinished_creation`), else checks the schema and appends.
    """

    def __init__(
        self,
        repo_id: str,
        root: str | Path,
        features: dict,
        fps: int,
        use_videos: bool = True,
        resume: bool = False,
        streaming_encoding: bool = True,
        image_writer_threads: int = 0,
        vcodec: str | None = None,
        robot_type: str = "wire_insertion_sim",
        fast_image_stats: bool = False,
        encoder_queue: int | None = None,
    ):
        """``encoder_queue``: frames the streaming video encoders buffer per camera (LeRobot's default when None;
        0: no bound, for an episode handed over in one go, which a bounded queue would drop frames of)."""
        self.root = Path(root)
        self.repo_id = repo_id
        self.features = features
        self.lock: RootLock | None = None
        self.repair_report = None
        enc_kw = {"streaming_encoding": streaming_encoding, "image_writer_threads": image_writer_threads}
        if encoder_queue is not None:
            enc_kw["encoder_queue_maxsize"] = encoder_queue
        if vcodec:
            from lerobot.configs.video import RGBEncoderConfig

            enc_kw["rgb_encoder"] = RGBEncoderConfig(vcodec=vcodec)
        create = dict(fps=fps, features=features, robot_type=robot_type, use_videos=use_videos, enc_kw=enc_kw)
        resume = check_root(self.root, resume)
        try:
            with disk_errors(self.root, lambda: 0):
                if resume:
                    self._open(resume_info=lambda: check_resumable(self.root, features, fps), create=create)
                else:
                    with creation_mutex(self.root):
                        # again, now that no other recorder can create it
                        check_root(self.root, False, under_mutex=True)
                        self._create(**create)
        except BaseException:
            if self.lock is not None:
                self.lock.release()
            raise
        # one file per episode also when resuming a dataset recorded elsewhere with LeRobot's default file sizes
        # (otherwise the next episode would reopen, i.e. overwrite, the file the previous one was committed to)
        self.ds.meta.info.data_files_size_in_mb = _TINY_MB
        self.ds.meta.info.video_files_size_in_mb = _TINY_MB
        lerobot_compat.close_files_as_written(self.ds)
        lerobot_compat.fast_png(self.ds)
        self._finalized = False
        self._broken = False  # a failed write left LeRobot's writer half-way: finalize() must not flush it
        self._patches = contextlib.ExitStack()  # held for the recorder's life, released by finalize()
        if fast_image_stats:
            self._patches.enter_context(lerobot_compat.fast_image_stats())

    def _create(self, fps, features, robot_type, use_videos, enc_kw) -> None:
        """Under the creation mutex: LeRobot creates the root, then it is locked."""
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        self.use_videos = use_videos
        self.ds = LeRobotDataset.create(
            self.repo_id,
            fps=fps,
            features=features,
            root=self.root,
            robot_type=robot_type,
            use_videos=use_videos,
            data_files_size_in_mb=_TINY_MB,
            video_files_size_in_mb=_TINY_MB,
            metadata_buffer_size=1,
            video_backend="pyav",
            **enc_kw,
        )
        self.lock = RootLock(self.root)

    def _open(self, resume_info, create: dict) -> None:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        with creation_mutex(self.root):
            self.lock = RootLock(self.root)
        # decided before anything is touched: a folder that is not a dataset is refused as it is, and so is a
        # dataset of another schema
        if resume_target(self.root) is None and is_dataset_info(self.root / "meta" / "info.json"):
            resume_info()
        # the journal may hold the last version of info.json
        self.repair_report = repair(self.root)
        broken = unfinished_creation(self.root)
        if broken:
            logger.warning("--resume: %s holds no recorded episode (%s): starting it over", self.root, broken)
            with creation_mutex(self.root):
                start_over(self.root)
                self.lock.release()
                self._create(**create)
            return
        info = resume_info()
        self.use_videos = any(ft["dtype"] == "video" for ft in info["features"].values())
        if self.use_videos != create["use_videos"]:
            logger.warning(
                "--resume: keeping the dataset's own storage (%s)", "video" if self.use_videos else "image"
            )
        enc_kw = dict(create["enc_kw"])
        if not self.use_videos:
            enc_kw.pop("rgb_encoder", None)
        self.ds = LeRobotDataset.resume(self.repo_id, root=self.root, video_backend="pyav", **enc_kw)

    @property
    def num_episodes(self) -> int:
        return self.ds.meta.total_episodes

    @property
    def num_frames(self) -> int:
        return self.ds.meta.total_frames

    def add_frame(self, frame: dict) -> None:
        try:
            # image storage writes each frame's PNGs here
            with disk_errors(self.root, lambda: self.num_episodes, self.ds):
                self.ds.add_frame({**frame, "task": TASK})
        except DiskError:
            self._broken = True
            raise

    def set_episode_column(self, key: str, values) -> None:
        """Overwrite a per-frame column of the episode in progress (labels known only at its end)."""
        lerobot_compat.set_episode_column(self.ds, key, values)

    def save_episode(self) -> None:
        """Commit the episode in progress (see the module docstring). A failed write rolls it back (the dataset
        stays as LeRobot loads it, with the episodes before) and raises :class:`DiskError`."""
        meta_dir = self.root / "meta"
        stats = meta_dir / "stats.json"
        committed = self.num_episodes
        with _signals_held():
            journal = {
                "episode_index": committed,
                "info": (meta_dir / "info.json").read_text(),
                "stats": stats.read_text() if stats.exists() else None,
                "files": rel_files(self.root),
            }
            try:
                with disk_errors(self.root, lambda: committed, self.ds):
                    if (failed := lerobot_compat.encoder_failure(self.ds)) is not None:
                        raise failed  # the episode's video could not be written: the first write that failed
                    atomic_write(self.root / JOURNAL, json.dumps(journal))
                    with lerobot_compat.batched_embed_images(), lerobot_compat.atomic_metadata(committed):
                        self.ds.save_episode()  # each parquet is closed (footer written) as soon as it is written
                    (self.root / JOURNAL).unlink()
            except DiskError:
                self._broken = True
                # closes the cut file: deleting it then frees its space
                lerobot_compat.abandon_writer(self.ds)
                with contextlib.suppress(OSError):
                    repair(self.root)
                raise

    def discard_episode(self) -> None:
        if self.ds.has_pending_frames():
            self.ds.clear_episode_buffer()

    def finalize(self) -> None:
        if self._finalized:
            return
        try:
            if self._broken:  # LeRobot's writer would flush the failed episode: release its resources only
                lerobot_compat.abandon_writer(self.ds)
            else:
                self.discard_episode()
                self.ds.finalize()
        finally:
            self._finalized = True
            self._patches.close()
            if not (self.root / JOURNAL).exists():  # leave the in-progress episode's temporaries to repair()
                with contextlib.suppress(OSError):
                    remove_temporaries(self.root)
            if self.lock is not None:
                self.lock.release()
