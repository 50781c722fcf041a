"""What a recording root holds and what may be done to it: the recorder's root lock, whether a folder is a dataset
(or a recording that saved nothing), and ``--resume``'s repair.

What ``--resume`` may remove is named, never globbed: LeRobot's files of a rolled-back save (``_SAVED``, only those
the journal did not list) and the recorder's temporaries (``_TEMPORARY``); before any of that, :func:`resume_target`
decides, reading only, that the folder is a dataset, or a recording that saved nothing and holds nothing else, and
refuses any other folder as it is. A recorder holds an exclusive ``flock`` on its root folder for its whole life (the
kernel drops it when the process ends, kill -9 included), so a second recorder on the same root stops with
:class:`RootBusy` before touching it. The writer that commits episodes is :mod:`lerobot_lhi.recording.writer`.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import logging
import os
import re
from pathlib import Path

from lerobot_lhi.errors import UserError, read_json
from lerobot_lhi.lerobot_compat import writing as lerobot_compat
from lerobot_lhi.recording.features import schema_signature

logger = logging.getLogger(__name__)

JOURNAL = ".lhi_pending.json"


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
        if e.errno in (errno.ENOSPC, errno.EDQUOT):
            first = f"free space on the disk that holds {root}"
        elif e.errno == errno.EROFS:
            first = f"make the disk of {root} writable (it is mounted read-only), or choose another --dataset.root"
        else:
            first = f"free space or make {root} writable"
        if episodes:
            then = (
                f"then run again with --resume=true: the dataset keeps its {episodes} finished episodes as they "
                "were, the one in progress was dropped"
            )
        else:  # a new root that saved nothing is removed again (run_session), so --resume would find nothing
            then = "then run the same command again: no episode was saved"
        return cls(f"cannot write {where} ({cause})", fix=f"{first}, {then}")


@contextlib.contextmanager
def disk_errors(root: Path, episodes, ds=None):
    """An ``OSError`` of the block as a :class:`DiskError` (``episodes()``: how many the dataset keeps); with
    ``ds`` (the LeRobotDataset written), so is a failure of its streaming video encoder's thread (a full disk,
    reported by LeRobot as a ``RuntimeError``)."""
    try:
        yield
    except OSError as e:
        raise DiskError.of(e, root, episodes()) from e
    except RuntimeError as e:
        cause = lerobot_compat.encoder_os_error(e, ds) if ds is not None else None
        if cause is None:
            raise
        raise DiskError.of(cause, root, episodes()) from e


@contextlib.contextmanager
def creation_mutex(root: Path):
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
            raise self.busy(root, what) from None

    @staticmethod
    def busy(root: Path, what: str = "--dataset.root") -> RootBusy:
        return RootBusy(
            f"{what}={root} is in use by another recording (it holds the folder's lock)",
            fix=f"wait for it to end, or use another {what} (nothing was changed)",
        )

    @staticmethod
    def held(root: Path, under_mutex: bool = False) -> bool:
        """Whether a live process holds ``root``'s lock. Probed without keeping it, under the creation mutex (where
        recorders take it; ``under_mutex``: the caller holds it already), so that the probe never makes a recorder
        taking it at that moment fail."""
        with contextlib.nullcontext() if under_mutex else creation_mutex(root):
            try:
                fd = os.open(root, os.O_RDONLY | os.O_DIRECTORY)
            except OSError:
                return False
            try:
                fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
            except BlockingIOError:
                return True
            finally:
                os.close(fd)  # and the probe's shared lock with it
            return False

    def release(self) -> None:
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None


# What a recording writes, by name. Nothing outside these names is ever removed by the recorder: a folder a user
# points --dataset.root at may hold anything (images/, tmp_old/, notes.tmp, ...), and only these are ours.
_CAM = r"observation\.images\.[\w.-]+"  # a camera key (LeRobot's image / video feature names)
_CHUNK_FILE = r"chunk-\d{3,}/file-\d{3,}"  # LeRobot's CHUNK_FILE_PATTERN
# what LeRobotDataset.create and our recorder write before the first episode is committed
_CREATION = re.compile(r"meta/info\.json|meta/stats\.json|meta/tasks\.parquet|meta/lhi_recording\.json")
# what one episode's save adds (LeRobot's DEFAULT_DATA_PATH / DEFAULT_EPISODES_PATH / DEFAULT_VIDEO_PATH): a rolled
# back save removes those of them the journal did not list
_SAVED = re.compile(
    rf"data/{_CHUNK_FILE}\.parquet|meta/episodes/{_CHUNK_FILE}\.parquet|videos/{_CAM}/{_CHUNK_FILE}\.mp4"
    r"|meta/tasks\.parquet"
)
# temporaries, removed after a kill: the journal and its staged copy, our staged metadata (hub.write_recording_meta,
# lerobot_compat.atomic_metadata's tmp_lhi_meta/ and *.parquet.tmp), LeRobot's frames of the episode in progress
# (DEFAULT_IMAGE_PATH) and its video encoders' tempfile.mkdtemp(dir=root) folders ("tmp" + 8 of [a-z0-9_])
_ENCODER_DIR = r"tmp[a-z0-9_]{8}"
_TEMPORARY = re.compile(
    rf"{re.escape(JOURNAL)}(\.tmp)?|meta/lhi_recording\.json\.tmp|tmp_lhi_meta/meta/(info|stats)\.json"
    rf"|(data|meta/episodes)/{_CHUNK_FILE}\.parquet\.tmp"
    rf"|images/{_CAM}/episode-\d{{6,}}/frame-\d{{6,}}\.(png|tiff)"
    rf"|{_ENCODER_DIR}/{_CAM}_(streaming|\d{{3,}})\.mp4"
)
# the folders those live in; a temporary one is removed once it is empty
_TEMPORARY_DIRS = re.compile(
    rf"images|images/{_CAM}|images/{_CAM}/episode-\d{{6,}}|{_ENCODER_DIR}|tmp_lhi_meta|tmp_lhi_meta/meta"
)
_DIRS = re.compile(
    rf"meta|meta/episodes|meta/episodes/chunk-\d{{3,}}|data|data/chunk-\d{{3,}}|videos|videos/{_CAM}"
    rf"|videos/{_CAM}/chunk-\d{{3,}}|{_TEMPORARY_DIRS.pattern}"
)


def _entries(root: Path) -> tuple[list[str], list[str]]:
    """The relative paths of the files and of the folders under ``root`` (symlinks count as files)."""
    files, dirs = [], []
    for dirpath, dirnames, filenames in os.walk(root):
        rel = Path(dirpath).relative_to(root)
        for d in list(dirnames):
            if (Path(dirpath) / d).is_symlink():
                dirnames.remove(d)
                filenames.append(d)
        dirs += [(rel / d).as_posix() for d in dirnames]
        files += [(rel / f).as_posix() for f in filenames]
    return sorted(files), sorted(dirs)


def _not_ours(root: Path) -> list[str]:
    """What under ``root`` a recording that saved no episode cannot have written (files and folders)."""
    files, dirs = _entries(root)
    known = lambda f: _CREATION.fullmatch(f) or _TEMPORARY.fullmatch(f)  # noqa: E731
    return [f for f in files if not known(f)] + [d + "/" for d in dirs if not _DIRS.fullmatch(d)]


def _is_info(info) -> bool:
    """A parsed LeRobot ``info.json``."""
    return isinstance(info, dict) and isinstance(info.get("features"), dict) and "total_episodes" in info


def _lerobot_info(text: str | None) -> bool:
    with contextlib.suppress(ValueError, TypeError):
        return _is_info(json.loads(text))
    return False


def is_dataset_info(path: Path) -> bool:
    with contextlib.suppress(OSError, UnicodeDecodeError):
        return _lerobot_info(path.read_text())
    return False


def _is_dataset(root: Path) -> bool:
    """A LeRobot dataset: ``meta/info.json`` is a LeRobot info file, or our journal holds the one it replaces."""
    if is_dataset_info(root / "meta" / "info.json"):
        return True
    with contextlib.suppress(OSError, UnicodeDecodeError, ValueError, TypeError, AttributeError):
        return _lerobot_info(json.loads((root / JOURNAL).read_text()).get("info"))
    return False


_DAMAGED_INFO = (
    "the folder holds recorded data, so it is left as it is: restore that file from a copy, "
    "or record into a new --dataset.root"
)


def resume_target(root: Path) -> str | None:
    """What ``--resume=true`` would do with the existing folder ``root``, decided before anything is touched:
    None (a LeRobot dataset: repair and append), or why it holds no recorded episode (a recording killed before it
    saved one: start it over, which loses nothing). Anything else is refused with a :class:`RecordingError`
    naming what the recorder did not write; nothing is changed."""
    broken = unfinished_creation(root)
    if broken is None and not _is_dataset(root):
        info = root / "meta" / "info.json"
        # recorded data beside a damaged info.json: the file is named, the folder left as it is
        if info.exists() and any(_SAVED.fullmatch(f) for f in _entries(root)[0]):
            read_json(info, f"--resume: meta/info.json of {root}", fix=_DAMAGED_INFO)
            raise RecordingError(f"--resume: {info} is not a LeRobot info file", fix=_DAMAGED_INFO)
        foreign = _not_ours(root) or ["meta/info.json"]
        raise RecordingError(
            f"--resume: {root} is not a LeRobot dataset"
            + ("" if (root / "meta" / "info.json").exists() else " (no meta/info.json)")
            + f" and holds files no recording wrote ({', '.join(foreign[:3])}{', ...' if len(foreign) > 3 else ''})",
            fix="nothing was changed: point --dataset.root at a dataset to append to, or at a new folder "
            "(it is created) without --resume",
        )
    return broken


def check_root(root: Path, resume: bool, under_mutex: bool = False) -> bool:
    """Refuse a --dataset.root that cannot be used; returns whether to append to it (False: create it). Reads only.

    A folder left by a recording killed before it saved its first episode (see :func:`unfinished_creation`) is
    named as such, unless a live recorder holds its lock; ``--resume`` starts it over (the recorder does, under the
    root's lock). With ``--resume`` a folder that is not a dataset is refused here (:func:`resume_target`).
    ``under_mutex``: the caller holds the creation mutex of ``root``'s parent.
    """
    if root.is_symlink() and not root.exists():
        raise RecordingError(
            f"--dataset.root={root} is a symlink to {os.readlink(root)}, which does not exist",
            fix="create the folder it points to, or remove the link, or choose another --dataset.root "
            "(nothing was changed)",
        )
    if root.exists() and not root.is_dir():
        raise RecordingError(f"--dataset.root={root} is a file", fix="choose a folder path (it is created)")
    if not root.exists():
        if resume:
            raise RecordingError(
                f"--resume: {root} does not exist; nothing to resume (drop --resume to create it)"
            )
        return False
    # a live recorder, maybe in its first episode, is never taken for a killed one
    if RootLock.held(root, under_mutex):
        raise RootLock.busy(root)
    if resume:
        resume_target(root)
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
    episode's temporaries, each by its name (no data, video or episode files, nothing of anyone else's), so
    starting it over loses nothing.
    """
    root = Path(root)
    info = root / "meta" / "info.json"
    try:
        parsed = json.loads(info.read_text())
        if not _is_info(parsed):
            return None  # someone else's JSON: not ours to start over
        if parsed.get("total_episodes") != 0:
            return None
        reason = "meta/info.json counts 0 episodes"
    except FileNotFoundError:
        reason = "meta/info.json is missing"
    except (json.JSONDecodeError, UnicodeDecodeError, IsADirectoryError):
        reason = (
            "meta/info.json is empty"
            if info.is_file() and info.stat().st_size == 0
            else "meta/info.json is cut short (not valid JSON)"
        )
    files, _ = _entries(root)
    if _not_ours(root):
        return None
    if not files:
        return "the folder is empty"
    return reason


def remove_temporaries(root: Path, journal: bool = True) -> list[str]:
    """Remove what a killed recording left by name (:data:`_TEMPORARY`; the journal too unless ``journal`` is
    False), then the temporary folders that are left empty. Returns what was removed (relative paths)."""
    files, dirs = _entries(root)
    removed = []
    for f in files:
        if _TEMPORARY.fullmatch(f) and (journal or f != JOURNAL):
            (root / f).unlink(missing_ok=True)
            removed.append(f)
    for d in sorted(dirs, key=lambda d: -d.count("/")):  # the deepest first
        if _TEMPORARY_DIRS.fullmatch(d):
            with contextlib.suppress(OSError):  # not empty: something else lives there, left as it is
                (root / d).rmdir()
    return removed


def start_over(root: Path) -> None:
    """Remove what a recording that saved no episode wrote (:func:`unfinished_creation` said it is nothing else),
    by name, then the folder itself, so that LeRobot can create it again."""
    files, dirs = _entries(root)
    for f in files:
        if _CREATION.fullmatch(f) or _TEMPORARY.fullmatch(f):
            (root / f).unlink()
    for d in sorted(dirs, key=lambda d: -d.count("/")):
        if _DIRS.fullmatch(d):
            (root / d).rmdir()
    root.rmdir()  # fails (and the recording stops) if anything else appeared meanwhile


def rel_files(root: Path) -> list[str]:
    out = []
    for dirpath, dirnames, filenames in os.walk(root):
        rel_dir = Path(dirpath).relative_to(root)
        if rel_dir.parts and (rel_dir.parts[0] == "images" or rel_dir.parts[0].startswith("tmp")):
            dirnames[:] = []
            continue
        out += [str(rel_dir / f) for f in filenames if f != JOURNAL]
    return sorted(out)


def atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with lerobot_compat.os_error_naming(tmp), open(tmp, "w") as f:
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
    atomic_write(path, text)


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
            for rel in rel_files(root):
                # only what LeRobot's save writes, by its names: anything else in the folder is not ours
                if _SAVED.fullmatch(rel) and rel not in keep:
                    (root / rel).unlink()
                    removed.append(rel)
            _restore(root / "meta/info.json", j["info"])
            _restore(root / "meta/stats.json", j["stats"])
            rolled_back = True
        journal.unlink()
    frames: dict[str, int] = {}  # the unsaved episode's frames, one entry per folder
    for rel in remove_temporaries(root):
        if rel.startswith("images/"):
            frames[rel.rsplit("/", 1)[0] + "/"] = frames.get(rel.rsplit("/", 1)[0] + "/", 0) + 1
        elif rel != JOURNAL:
            removed.append(rel)
    removed += [f"{d} ({n} frames)" for d, n in frames.items()]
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
        fix=_DAMAGED_INFO,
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
