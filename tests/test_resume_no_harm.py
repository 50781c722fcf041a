"""No harm to what a user already has: ``--resume=true`` decides whether a folder is a dataset before it touches
anything, and its repairs remove only what a recording wrote, by the names it writes them under."""

import json
import re
from pathlib import Path

import pytest
from conftest import tmpfs

from lerobot_lhi.cli import main as cli_main
from lerobot_lhi.recording.record import DatasetOptions, EnvOptions, RecordConfig, record
from lerobot_lhi.recording.root import JOURNAL, RecordingError, repair

# what a user may keep in a folder: names that look like a recorder's temporaries, but are not its
USER_FILES = {
    "images/cat.png": b"\x89PNG not a frame",
    "tmp_old/x.txt": b"old",
    "report.tmp": b"a report",
    "docs/notes.tmp": b"notes",
    "README.txt": b"read me",
}


def _snapshot(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _fill(root: Path, files: dict[str, bytes]) -> None:
    for rel, data in files.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_bytes(data)


def _cfg(root, episodes=1, resume=False, storage="image"):
    return RecordConfig(
        mode="manual",
        episodes=episodes,
        progress=False,
        resume=resume,
        env=EnvOptions(image_size=32, max_episode_steps=8),
        dataset=DatasetOptions(repo_id="local/noharm", root=str(root), storage=storage),
    )


@pytest.mark.parametrize(
    "files",
    [
        USER_FILES,
        # only names a recorder's temporaries could have: the old repair wiped the folder and created a dataset
        {k: v for k, v in USER_FILES.items() if k != "README.txt"},
    ],
    ids=["with_readme", "only_lookalikes"],
)
def test_resume_on_a_folder_that_is_not_a_dataset_changes_nothing(tmp_path, capsys, files):
    root = tmp_path / "folder"
    _fill(root, files)
    before = _snapshot(root)
    with pytest.raises(SystemExit) as e:
        cli_main(
            [
                "record",
                "--mode=manual",
                "--episodes=1",
                "--progress=false",
                "--env.image_size=32",
                "--env.max_episode_steps=8",
                f"--dataset.root={root}",
                "--resume=true",
            ]
        )
    assert e.value.code == 2
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.startswith("lerobot-lhi record: error: ")]
    assert (
        len(lines) == 1
        and "is not a LeRobot dataset" in lines[0]
        and "nothing was changed" in lines[0].lower()
    ), err
    assert "repaired" not in err
    assert _snapshot(root) == before
    assert sorted(str(p.relative_to(root)) for p in root.rglob("*")) == sorted(
        {*before, *(str(Path(f).parent) for f in before if "/" in f)}
    )


def test_resume_of_a_dataset_keeps_a_users_files_and_removes_only_the_recorders(tmp_path):
    root = tmp_path / "ds"
    assert record(_cfg(root)).dataset_episodes == 1
    _fill(root, USER_FILES)
    # what a recording killed in its next episode leaves, by the names it writes them under
    ours = {
        "images/observation.images.left/episode-000001/frame-000000.png": b"x",
        "images/observation.images.left/episode-000001/frame-000001.png": b"x",
        "tmpab12_xyz/observation.images.right_streaming.mp4": b"x",
        "data/chunk-000/file-001.parquet.tmp": b"x",
        "meta/episodes/chunk-000/file-001.parquet.tmp": b"x",
        "tmp_lhi_meta/meta/stats.json": b"{}",
        ".lhi_pending.json.tmp": b"{",
    }
    _fill(root, ours)
    s = record(_cfg(root, resume=True))
    assert s.dataset_episodes == 2
    after = _snapshot(root)
    assert {k: after.get(k) for k in USER_FILES} == USER_FILES  # every file of the user's, byte for byte
    assert not any(k in after for k in ours)
    assert (
        not (root / "images" / "observation.images.left").exists() and (root / "images" / "cat.png").exists()
    )
    assert not (root / "tmpab12_xyz").exists() and not (root / "tmp_lhi_meta").exists()


def test_a_rolled_back_save_removes_only_the_files_that_save_wrote(tmp_path):
    root = tmp_path / "ds"
    assert record(_cfg(root)).dataset_episodes == 1
    info = (root / "meta" / "info.json").read_text()
    stats = (root / "meta" / "stats.json").read_text()
    files = sorted(p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file())
    journal = {"episode_index": 1, "info": info, "stats": stats, "files": files}
    (root / JOURNAL).write_text(json.dumps(journal))
    # after the journal: the killed save's file (LeRobot's name), and a user's files added later
    _fill(root, {"data/chunk-000/file-001.parquet": b"half", "notes/later.txt": b"mine", "late.tmp": b"mine"})
    report = repair(root)
    assert report["rolled_back"] and report["removed"] == ["data/chunk-000/file-001.parquet"]
    assert (root / "notes/later.txt").read_bytes() == b"mine" and (root / "late.tmp").read_bytes() == b"mine"
    assert not (root / JOURNAL).exists()
    assert repair(root) == {"rolled_back": False, "removed": []}


def test_resume_refuses_a_dataset_of_another_schema_before_repairing_it(tmp_path):
    root = tmp_path / "ds"
    assert record(_cfg(root)).dataset_episodes == 1
    (root / "images/observation.images.left/episode-000001").mkdir(parents=True)
    (root / "images/observation.images.left/episode-000001/frame-000000.png").write_bytes(b"x")
    before = _snapshot(root)
    cfg = _cfg(root, resume=True)
    cfg.env.image_size = 48
    with pytest.raises(RecordingError, match="different schema"):
        record(cfg)
    assert _snapshot(root) == before


def test_an_unfinished_creation_is_started_over_by_name(tmp_path):
    """A recording killed before it saved an episode: only its own files, so --resume starts it over."""
    root = tmp_path / "ds"
    _fill(
        root,
        {
            "meta/info.json": b"",
            "images/observation.images.left/episode-000000/frame-000000.png": b"x",
            "tmpqwerty12/observation.images.left_streaming.mp4": b"x",
        },
    )
    assert record(_cfg(root, resume=True)).dataset_episodes == 1
    assert not (root / "images").exists() and not (root / "tmpqwerty12").exists()


@pytest.fixture
def tiny_disk(tmp_path):
    """A 3 MiB tmpfs."""
    with tmpfs(tmp_path / "disk", "3m") as mnt:
        yield mnt


@pytest.mark.parametrize("when", ["saving", "recording"])
def test_a_full_disk_under_the_default_storage_is_one_line_naming_the_file(
    tiny_disk, capsys, monkeypatch, when
):
    """The default storage (streaming video) on a disk that fills up ``when`` the first episode is saved (the first
    write to fail is then the data parquet's: pyarrow's error names no file, the recorder names it) or while it is
    recorded (the streaming encoder's thread fails first: LeRobot passes its error on as text, the recorder names the
    video file it was writing). Either ends in the one line of the other storages (exit 2) naming the file; on a new
    root the fix is to run the same command again (the folder that saved nothing is removed: --resume would find
    nothing), and that works."""
    import os

    from lerobot_lhi.recording import writer as W

    root = tiny_disk / "ds"
    argv = [
        "record",
        "--mode=manual",
        "--episodes=1",
        "--progress=false",
        "--env.image_size=32",
        "--env.max_episode_steps=12",
        f"--dataset.root={root}",
    ]
    filler = tiny_disk / "filler"

    def fill():
        st = os.statvfs(tiny_disk)
        filler.write_bytes(b"x" * (st.f_bavail * st.f_frsize - 4096))

    if when == "saving":
        real = W.DatasetRecorder.save_episode

        def fill_then_save(self):
            lerobots = self.ds.save_episode

            def fill_then_finish():  # the journal is written; the episode's files will not fit
                fill()
                return lerobots()

            self.ds.save_episode = fill_then_finish
            return real(self)

        monkeypatch.setattr(W.DatasetRecorder, "save_episode", fill_then_save)
        named = rf"cannot write {root}/data/chunk-000/file-000\.parquet\.tmp \(ENOSPC"
    else:
        real = W.DatasetRecorder.add_frame

        def fill_then_add(self, frame):  # the encoders write as frames come: the disk fills up under them
            if self.ds.writer.episode_buffer and self.ds.writer.episode_buffer["size"] == 2:
                fill()
            return real(self, frame)

        real_save = W.DatasetRecorder.save_episode

        def save_once_an_encoder_died(
            self,
        ):  # its writes are buffered: it may die a moment after the last frame
            import time

            threads = self.ds.writer._streaming_encoder._threads.values()
            deadline = time.monotonic() + 60
            while all(t.is_alive() for t in threads) and time.monotonic() < deadline:
                time.sleep(0.05)
            return real_save(self)

        monkeypatch.setattr(W.DatasetRecorder, "add_frame", fill_then_add)
        monkeypatch.setattr(W.DatasetRecorder, "save_episode", save_once_an_encoder_died)
        named = rf"cannot write {root}/tmp\w+/observation\.images\.\w+_streaming\.mp4 \(ENOSPC"
    with pytest.raises(SystemExit) as e:
        cli_main(argv)
    err = capsys.readouterr().err
    assert e.value.code == 2, err
    line = [x for x in err.splitlines() if x.startswith("lerobot-lhi record: error: ")]
    assert len(line) == 1 and "Traceback" not in err, err
    assert re.search(named, line[0]), line[0]
    assert "run the same command again" in line[0] and "--resume" not in line[0], line[0]
    assert not root.exists()  # it saved nothing: removed again
    filler.unlink()
    monkeypatch.undo()
    cli_main(argv)
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    assert LeRobotDataset("local/wire_insertion", root=root, video_backend="pyav").meta.total_episodes == 1


def _first_episode_root(root: Path) -> None:
    """What a live recorder in its first episode has on disk: a 0-episode info.json, its run's metadata, frames."""
    from lerobot_lhi.recording import features as F

    info = {"codebase_version": "v3.0", "fps": 20, "total_episodes": 0, "features": F.dataset_features(32)}
    _fill(
        root,
        {
            "meta/info.json": json.dumps(info).encode(),
            "meta/lhi_recording.json": b"[]",
            "images/observation.images.left/episode-000000/frame-000000.png": b"x",
        },
    )


@pytest.mark.parametrize("resume", [False, True])
def test_a_live_recorder_in_its_first_episode_is_never_called_dead(tmp_path, resume):
    """The root's lock is consulted before the "left by a killed recording ... rm -r" advice."""
    from lerobot_lhi.recording.root import RootBusy, RootLock, check_root

    root = tmp_path / "ds"
    _first_episode_root(root)
    before = _snapshot(root)
    live = RootLock(
        root
    )  # the live recorder's lock (another open file: flock conflicts within a process too)
    try:
        with pytest.raises(RootBusy) as e:
            check_root(root, resume)
        assert "in use by another recording" in str(e.value) and "rm -r" not in str(e.value)
        with pytest.raises(RootBusy):
            record(_cfg(root, resume=resume))
        assert _snapshot(root) == before
    finally:
        live.release()
    # once it is gone, its leftovers are named as such
    with pytest.raises(RecordingError, match="holds no recorded episode.*rm -r"):
        check_root(root, False)


def test_a_dangling_symlink_root_is_named_as_such(tmp_path, capsys):
    root = tmp_path / "link"
    root.symlink_to(tmp_path / "gone")
    with pytest.raises(SystemExit) as e:
        cli_main(["record", "--progress=false", "--env.image_size=32", f"--dataset.root={root}"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    line = [x for x in err.splitlines() if x.startswith("lerobot-lhi record: error: ")]
    assert len(line) == 1 and "symlink" in line[0] and str(tmp_path / "gone") in line[0], err
    assert "EEXIST" not in err and "free space" not in err.lower()
    assert root.is_symlink() and not (tmp_path / "gone").exists()


def test_an_encoder_disk_error_is_a_disk_error_naming_its_video_file(tmp_path):
    """LeRobot's streaming encoder passes its thread's OSError on as text (RuntimeError): disk_errors reads the
    errno back and names the video file the thread was writing."""
    from types import SimpleNamespace

    from lerobot_lhi.recording.root import DiskError, disk_errors

    video = tmp_path / "ds" / "tmpab12cd34" / "observation.images.left_streaming.mp4"
    ds = SimpleNamespace(writer=SimpleNamespace(_streaming_encoder=SimpleNamespace(_video_paths={})))
    for failed in ("failed", "crashed"):
        text = f"Encoder thread for observation.images.left {failed}: [Errno 28] No space left on device: '{video}'"
        with pytest.raises(DiskError) as e, disk_errors(tmp_path / "ds", lambda: 0, ds):
            raise RuntimeError(text)
        msg = str(e.value)
        assert f"cannot write {video} (ENOSPC" in msg and "run the same command again" in msg, msg
        assert "--resume" not in msg
    with (
        pytest.raises(DiskError, match="keeps its 3 finished episodes"),
        disk_errors(tmp_path, lambda: 3, ds),
    ):
        raise RuntimeError(
            "Encoder thread for observation.images.left failed: [Errno 28] No space left on device"
        )
    with pytest.raises(RuntimeError, match="not alive"), disk_errors(tmp_path, lambda: 0, ds):
        raise RuntimeError(
            "Encoder thread for observation.images.left is not alive"
        )  # no errno: not ours to name
