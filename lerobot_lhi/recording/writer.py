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
in-progress episode's temporary frames.

A recorder holds an exclusive ``flock`` on its root folder for its whole life (the kernel drops it when the process
ends, kill -9 included), so a second recorder on the same root stops with :class:`RootBusy` before touching it.
A write that fails (full disk, read-only folder) rolls the episode in progress back and raises :class:`DiskError`.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import logging
import os
import shutil
import signal
import threading
from pathlib import Path

from lerobot_lhi import lerobot_compat
from lerobot_lhi.errors import UserError, read_json
from lerobot_lhi.recording.features import TASK, schema_signature

logger = logging.getLogger(__name__)

JOURNAL = ".lhi_pending.json"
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


class RecordingError(UserError):
    """A bad recording request (existing root, schema mismatch, ...). Raised before anything is written."""


class RootBusy(RecordingError):
    """Another process records into (or resumes) this dataset root."""


class DiskError(RecordingError):
    """A dataset file could not be written (full disk, read-only folder, ...); the finished episodes are kept."""

    @classmethod
    def of(cls, e: OSError, root: Path, episodes: int) -> DiskError:
        where = e.filename or root
        cause = f"{errno.errorcode.get(e.errno, e.errno)}: {os.strerror(e.errno)}" if e.errno else str(e)
        return cls(
            f"cannot write {where} ({cause})",
            fix=f"free space or make {root} writable, then run again with --resume=true: the dataset keeps "
            f"its {episodes} finished episodes as they were, the one in progress was dropped",
        )


@contextlib.contextmanager
def disk_errors(root: Path, episodes):
    """An ``OSError`` of the block as a :class:`DiskError` (``episodes()``: how many the dataset keeps)."""
    try:
        yield
    except OSError as e:
        raise DiskError.of(e, root, episodes()) from e


@contextlib.contextmanager
def _creation_mutex(root: Path):
    """Held (blocking, briefly) on the parent folder while a root is created or locked, so that no recorder finds a
    root between LeRobot's ``mkdir`` and its creator's lock."""
    root.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(root.parent, os.O_RDONLY | os.O_DIRECTORY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)


class RootLock:
    """An exclusive ``flock`` on the dataset folder itself (no lock file to go stale: the kernel releases it when
    the holder exits, kill -9 included)."""

    def __init__(self, root: Path, what: str = "--dataset.root"):
        self.root = root
        self.fd: int | None = os.open(root, os.O_RDONLY | os.O_DIRECTORY)
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self.release()
            raise RootBusy(
                f"{what}={root} is in use by another recording (it holds the folder's lock)",
                fix=f"wait for it to end, or use another {what} (nothing was changed)",
            ) from None

    def release(self) -> None:
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None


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


# what LeRobotDataset.create and our recorder write before the first episode is committed
_CREATION_FILES = {
    "meta/info.json",
    "meta/stats.json",
    "meta/tasks.parquet",
    "meta/lhi_recording.json",
    JOURNAL,
}


def check_root(root: Path, resume: bool) -> bool:
    """Refuse a --dataset.root that cannot be used; returns whether to append to it (False: create it). Reads only.

    A folder left by a recording killed before it saved its first episode (see :func:`unfinished_creation`) is
    named as such; ``--resume`` starts it over (the recorder does, under the root's lock).
    """
    if root.exists() and not root.is_dir():
        raise RecordingError(f"--dataset.root={root} is a file", fix="choose a folder path (it is created)")
    if not root.exists():
        if resume:
            raise RecordingError(
                f"--resume: {root} does not exist; nothing to resume (drop --resume to create it)"
            )
        return False
    if resume:
        return True
    broken = unfinished_creation(root)
    if broken:
        raise RecordingError(
            f"--dataset.root={root} holds no recorded episode ({broken}): left by a recording killed before it "
            "saved one, it does not load",
            fix=f"pass --resume=true to start it over, or remove it (rm -r {root}) and run again",
        )
    raise RecordingError(
        f"--dataset.root={root} already exists; pass --resume=true to append episodes to it, "
        "or choose a new --dataset.root (nothing was changed)"
    )


def unfinished_creation(root: str | Path) -> str | None:
    """Why ``root`` holds no recorded episode (a recording killed before it saved its first one), else None.

    LeRobot writes ``meta/info.json`` in place, so a kill at that instant leaves it empty (or cut short); such a
    folder loads nowhere and blocks a new recording; a kill during the first episode leaves a dataset of 0
    episodes. Either is recognised only when the folder holds nothing but what a creation writes and the unsaved
    episode's temporary frames (no data, video or episode files), so starting it over loses nothing.
    """
    root = Path(root)
    info = root / "meta" / "info.json"
    try:
        parsed = json.loads(info.read_text())
        if not isinstance(parsed, dict) or "features" not in parsed:
            reason = "meta/info.json is not a LeRobot info file"
        elif parsed.get("total_episodes") == 0:
            reason = "meta/info.json counts 0 episodes"
        else:
            return None
    except FileNotFoundError:
        reason = "meta/info.json is missing"
    except (json.JSONDecodeError, UnicodeDecodeError, IsADirectoryError):
        reason = (
            "meta/info.json is empty"
            if info.is_file() and info.stat().st_size == 0
            else "meta/info.json is cut short (not valid JSON)"
        )
    files = [f.relative_to(root).as_posix() for f in root.rglob("*") if f.is_file()]
    if not files:
        return "the folder is empty"
    temporary = lambda f: f.endswith(".tmp") or f.split("/")[0] == "images" or f.startswith("tmp")  # noqa: E731
    if any(f not in _CREATION_FILES and not temporary(f) for f in files):
        return None
    return reason


def _rel_files(root: Path) -> list[str]:
    out = []
    for dirpath, dirnames, filenames in os.walk(root):
        rel_dir = Path(dirpath).relative_to(root)
        if rel_dir.parts and (rel_dir.parts[0] == "images" or rel_dir.parts[0].startswith("tmp")):
            dirnames[:] = []
            continue
        out += [str(rel_dir / f) for f in filenames if f != JOURNAL]
    return sorted(out)


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _restore(path: Path, text: str | None) -> None:
    """``path`` back to ``text`` (None: absent); untouched when it already is (no space needed on a full disk)."""
    if text is None:
        path.unlink(missing_ok=True)
        return
    with contextlib.suppress(OSError, UnicodeDecodeError):
        if path.read_text() == text:
            return
    _atomic_write(path, text)


def _counts(info: Path, episodes: int) -> bool:
    """Whether ``info`` is a complete info.json counting at least ``episodes`` episodes."""
    try:
        return int(json.loads(info.read_text())["total_episodes"]) >= episodes
    except (OSError, ValueError, KeyError, TypeError):
        return False


def repair(root: str | Path) -> dict:
    """Bring a dataset left by a killed recording back to its last committed episode. Idempotent.

    Returns ``{"rolled_back": bool, "removed": [relative paths]}``.
    """
    root = Path(root)
    removed: list[str] = []
    rolled_back = False
    journal = root / JOURNAL
    if journal.exists():
        try:
            j = json.loads(journal.read_text())
        except json.JSONDecodeError:  # killed while writing the journal itself: nothing was saved yet
            j = None
        if j is not None and _counts(root / "meta/info.json", j["episode_index"] + 1):
            logger.info(
                "%s: the interrupted save of episode %d had committed; kept", root, j["episode_index"]
            )
        elif j is not None:
            keep = set(j["files"])
            for rel in _rel_files(root):
                if rel in ("meta/info.json", "meta/stats.json"):
                    continue
                if rel not in keep:
                    (root / rel).unlink()
                    removed.append(rel)
            _restore(root / "meta/info.json", j["info"])
            _restore(root / "meta/stats.json", j["stats"])
            rolled_back = True
        journal.unlink()
    for p in list(root.glob("images")) + [p for p in root.glob("tmp*") if p.is_dir()]:
        shutil.rmtree(p, ignore_errors=True)
        removed.append(p.name + "/")
    for p in root.rglob("*.tmp"):
        p.unlink()
    if rolled_back or removed:
        logger.warning(
            "repaired %s: rolled back an interrupted save=%s, removed %s", root, rolled_back, removed
        )
    return {"rolled_back": rolled_back, "removed": removed}


def check_resumable(root: Path, features: dict, fps: int) -> dict:
    """Check an existing dataset matches the schema we would write; returns its info.json. Touches nothing."""
    info_path = root / "meta" / "info.json"
    if not info_path.exists():
        raise RecordingError(
            f"--resume: {root} is not a LeRobot dataset (no meta/info.json); nothing to resume"
        )
    info = read_json(
        info_path,
        f"--resume: meta/info.json of {root}",
        fix="the folder holds recorded data, so it is left as it is: restore that file from a copy, "
        "or record into a new --dataset.root",
    )
    theirs, ours = schema_signature(info["features"]), schema_signature(features)
    if theirs != ours:
        diff = sorted(k for k in set(theirs) | set(ours) if theirs.get(k) != ours.get(k))
        raise RecordingError(
            f"--resume: the dataset at {root} has a different schema than this recording would write; "
            f"differing features: "
            + ", ".join(f"{k} (dataset {theirs.get(k)}, ours {ours.get(k)})" for k in diff)
            + ". Use the same --image_size/--reference_images as the original recording, or a new --dataset.root."
        )
    if int(info["fps"]) != int(fps):
        raise RecordingError(
            f"--resume: the dataset at {root} was recorded at {info['fps']} fps, this env runs at {fps}"
        )
    return info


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
    ):
        self.root = Path(root)
        self.repo_id = repo_id
        self.features = features
        self.lock: RootLock | None = None
        self.repair_report = None
        enc_kw = {"streaming_encoding": streaming_encoding, "image_writer_threads": image_writer_threads}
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
                    with _creation_mutex(self.root):
                        check_root(self.root, False)  # again, now that no other recorder can create it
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

        with _creation_mutex(self.root):
            self.lock = RootLock(self.root)
        # before reading info.json: the journal may hold its last version
        self.repair_report = repair(self.root)
        broken = unfinished_creation(self.root)
        if broken:
            logger.warning("--resume: %s holds no recorded episode (%s): starting it over", self.root, broken)
            with _creation_mutex(self.root):
                shutil.rmtree(self.root)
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
            with disk_errors(self.root, lambda: self.num_episodes):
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
                "files": _rel_files(self.root),
            }
            try:
                with disk_errors(self.root, lambda: committed):
                    _atomic_write(self.root / JOURNAL, json.dumps(journal))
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
            if not (self.root / JOURNAL).exists():  # leave the in-progress episode's temp folders to repair()
                for p in [self.root / "images", *self.root.glob("tmp*")]:
                    if p.is_dir():
                        shutil.rmtree(p, ignore_errors=True)
            if self.lock is not None:
                self.lock.release()
