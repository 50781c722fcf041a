"""A crash-safe LeRobotDataset v3 writer: every saved episode is durable, a kill -9 loses at most the one in progress.

LeRobot's writer keeps one parquet file open across episodes (its footer is written only by ``finalize()``), so a
hard kill normally leaves an unreadable dataset. Here every episode is *committed*:

1. files are capped at a tiny size (``data_files_size_in_mb`` / ``video_files_size_in_mb``), so each episode goes to
   its own data parquet, episode-metadata parquet and per-camera video file (nothing is appended in place);
2. each parquet file is closed (footer written) the moment LeRobot has written the episode into it, before the
   video flush (``lerobot_compat.close_files_as_written``), so at every instant the files on disk are complete;
3. a journal (``<root>/.lhi_pending.json``: the previous ``info.json``/``stats.json`` and the list of files) is
   written before the save and removed after the commit.

After a kill -9 at any point, plain ``LeRobotDataset(repo_id, root=root)`` loads the committed episodes (a
half-saved episode's complete files may linger, uncounted by ``info.json``); :func:`repair`, run by
``lerobot-lhi record --resume=true`` before it appends, rolls such a save back (restores info/stats, deletes the
files it created) and removes the in-progress episode's temporary frames.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import shutil
import signal
import threading
from pathlib import Path

from lerobot_lhi.errors import UserError, read_json
from lerobot_lhi import lerobot_compat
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
    prev = {s: signal.signal(s, lambda signum, frame: caught.append(signum)) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, handler in prev.items():
            signal.signal(s, handler)
    for signum in dict.fromkeys(caught):
        signal.raise_signal(signum)  # now handled as if it arrived here (KeyboardInterrupt, exit, ...)


class RecordingError(UserError):
    """A bad recording request (existing root, schema mismatch, ...). Raised before anything is written."""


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
_CREATION_FILES = {"meta/info.json", "meta/stats.json", "meta/tasks.parquet", "meta/lhi_recording.json", JOURNAL}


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
        reason = "meta/info.json is empty" if info.is_file() and info.stat().st_size == 0 else \
            "meta/info.json is cut short (not valid JSON)"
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
        if j is not None:
            keep = set(j["files"])
            for rel in _rel_files(root):
                if rel in ("meta/info.json", "meta/stats.json"):
                    continue
                if rel not in keep:
                    (root / rel).unlink()
                    removed.append(rel)
            _atomic_write(root / "meta/info.json", j["info"])
            if j["stats"] is None:
                (root / "meta/stats.json").unlink(missing_ok=True)
            else:
                _atomic_write(root / "meta/stats.json", j["stats"])
            rolled_back = True
        journal.unlink()
    for p in list(root.glob("images")) + [p for p in root.glob("tmp*") if p.is_dir()]:
        shutil.rmtree(p, ignore_errors=True)
        removed.append(p.name + "/")
    for p in root.rglob("*.tmp"):
        p.unlink()
    if rolled_back or removed:
        logger.warning("repaired %s: rolled back an interrupted save=%s, removed %s", root, rolled_back, removed)
    return {"rolled_back": rolled_back, "removed": removed}


def check_resumable(root: Path, features: dict, fps: int) -> dict:
    """Check an existing dataset matches the schema we would write; returns its info.json. Touches nothing."""
    info_path = root / "meta" / "info.json"
    if not info_path.exists():
        raise RecordingError(f"--resume: {root} is not a LeRobot dataset (no meta/info.json); nothing to resume")
    info = read_json(info_path, f"--resume: meta/info.json of {root}",
                     fix="the folder holds recorded data, so it is left as it is: restore that file from a copy, "
                         "or record into a new --dataset.root")
    theirs, ours = schema_signature(info["features"]), schema_signature(features)
    if theirs != ours:
        diff = sorted(k for k in set(theirs) | set(ours) if theirs.get(k) != ours.get(k))
        raise RecordingError(
            f"--resume: the dataset at {root} has a different schema than this recording would write; "
            f"differing features: " + ", ".join(f"{k} (dataset {theirs.get(k)}, ours {ours.get(k)})" for k in diff)
            + ". Use the same --image_size/--reference_images as the original recording, or a new --dataset.root."
        )
    if int(info["fps"]) != int(fps):
        raise RecordingError(f"--resume: the dataset at {root} was recorded at {info['fps']} fps, this env runs at {fps}")
    return info


class DatasetRecorder:
    """Owns one LeRobotDataset in write mode. ``add_frame`` during an episode, ``save_episode`` commits it."""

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
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        self.root = Path(root)
        self.repo_id = repo_id
        self.features = features
        enc_kw = {"streaming_encoding": streaming_encoding, "image_writer_threads": image_writer_threads}
        if vcodec:
            from lerobot.configs.video import RGBEncoderConfig

            enc_kw["rgb_encoder"] = RGBEncoderConfig(vcodec=vcodec)
        if resume:
            if not self.root.exists():
                raise RecordingError(f"--resume: {self.root} does not exist; nothing to resume (drop --resume to create it)")
            info = check_resumable(self.root, features, fps)
            self.use_videos = any(ft["dtype"] == "video" for ft in info["features"].values())
            if self.use_videos != use_videos:
                logger.warning("--resume: keeping the dataset's own storage (%s)", "video" if self.use_videos else "image")
            self.repair_report = repair(self.root)
            if not self.use_videos:
                enc_kw.pop("rgb_encoder", None)
            self.ds = LeRobotDataset.resume(repo_id, root=self.root, video_backend="pyav", **enc_kw)
        else:
            if self.root.exists():
                raise RecordingError(
                    f"--dataset.root={self.root} already exists; pass --resume=true to append episodes to it, "
                    "or choose a new --dataset.root (nothing was changed)"
                )
            self.use_videos = use_videos
            self.repair_report = None
            self.ds = LeRobotDataset.create(
                repo_id, fps=fps, features=features, root=self.root, robot_type=robot_type, use_videos=use_videos,
                data_files_size_in_mb=_TINY_MB, video_files_size_in_mb=_TINY_MB, metadata_buffer_size=1,
                video_backend="pyav", **enc_kw,
            )
        # one file per episode also when resuming a dataset recorded elsewhere with LeRobot's default file sizes
        # (otherwise the next episode would reopen, i.e. overwrite, the file the previous one was committed to)
        self.ds.meta.info.data_files_size_in_mb = _TINY_MB
        self.ds.meta.info.video_files_size_in_mb = _TINY_MB
        lerobot_compat.close_files_as_written(self.ds)
        lerobot_compat.fast_png(self.ds)
        self._finalized = False
        self._patches = contextlib.ExitStack()  # held for the recorder's life, released by finalize()
        if fast_image_stats:
            self._patches.enter_context(lerobot_compat.fast_image_stats())

    @property
    def num_episodes(self) -> int:
        return self.ds.meta.total_episodes

    @property
    def num_frames(self) -> int:
        return self.ds.meta.total_frames

    def add_frame(self, frame: dict) -> None:
        self.ds.add_frame({**frame, "task": TASK})

    def set_episode_column(self, key: str, values) -> None:
        """Overwrite a per-frame column of the episode in progress (labels known only at its end)."""
        lerobot_compat.set_episode_column(self.ds, key, values)

    def save_episode(self) -> None:
        """Commit the episode in progress (see the module docstring)."""
        meta_dir = self.root / "meta"
        stats = meta_dir / "stats.json"
        with _signals_held():
            journal = {
                "episode_index": self.num_episodes,
                "info": (meta_dir / "info.json").read_text(),
                "stats": stats.read_text() if stats.exists() else None,
                "files": _rel_files(self.root),
            }
            _atomic_write(self.root / JOURNAL, json.dumps(journal))
            with lerobot_compat.batched_embed_images():
                self.ds.save_episode()  # each parquet is closed (footer written) as soon as LeRobot has written it
            (self.root / JOURNAL).unlink()

    def discard_episode(self) -> None:
        if self.ds.has_pending_frames():
            self.ds.clear_episode_buffer()

    def finalize(self) -> None:
        if self._finalized:
            return
        try:
            self.discard_episode()
            self.ds.finalize()
        finally:
            self._finalized = True
            self._patches.close()
        if not (self.root / JOURNAL).exists():  # leave the in-progress episode's temp folders to repair() otherwise
            for p in [self.root / "images", *self.root.glob("tmp*")]:
                if p.is_dir():
                    shutil.rmtree(p, ignore_errors=True)
