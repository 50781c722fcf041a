"""Crash safety: kill -9 during recording loses at most the episode in progress; an interrupted save is rolled
back by repair / --resume; --resume appends."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import tmpfs

from lerobot_lhi.recording.record import DatasetOptions, EnvOptions, RecordConfig, record
from lerobot_lhi.recording.root import JOURNAL, repair

REPO = Path(__file__).resolve().parents[1]


def _env():
    import datasets.config

    return {
        **os.environ,
        "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
        "HF_HUB_OFFLINE": "1",
        "OMP_NUM_THREADS": "1",
        "HF_DATASETS_CACHE": str(datasets.config.HF_DATASETS_CACHE),
    }


def _episodes(root):
    try:
        return json.loads((Path(root) / "meta" / "info.json").read_text())["total_episodes"]
    except (FileNotFoundError, json.JSONDecodeError):
        return 0


def _load(root):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset("local/crash", root=root, video_backend="pyav")


def _cfg(root, episodes, resume=False):
    return RecordConfig(
        mode="manual",
        episodes=episodes,
        progress=False,
        resume=resume,
        env=EnvOptions(image_size=32),
        dataset=DatasetOptions(repo_id="local/crash", root=str(root), storage="video"),
    )


def _record_cmd(root, *flags: str) -> list[str]:
    """``lerobot-lhi record`` of small manual episodes into ``root``, as a subprocess's command line."""
    return [
        sys.executable,
        "-m",
        "lerobot_lhi.cli",
        "record",
        "--mode=manual",
        "--dataset.repo_id=local/crash",
        f"--dataset.root={root}",
        "--env.image_size=32",
        "--progress=false",
        *flags,
    ]


def test_kill_9_during_recording_keeps_finished_episodes_then_resume(tmp_path):
    root = tmp_path / "ds"
    cmd = _record_cmd(root, "--episodes=200")
    proc = subprocess.Popen(cmd, cwd=REPO, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 90
        while time.time() < deadline and not (_episodes(root) >= 2 and not (root / JOURNAL).exists()):
            assert proc.poll() is None, "recorder exited early"
            time.sleep(0.02)
        time.sleep(0.15)  # well inside the next episode
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    n = _episodes(root)
    assert n >= 2
    ds = _load(root)  # loads as it is, without any repair step (even if the kill hit a save)
    assert ds.meta.total_episodes == n and len(ds) == ds.meta.total_frames
    ds[len(ds) - 1]  # the last committed episode's video decodes
    s = record(_cfg(root, 1, resume=True))
    assert s.dataset_episodes == n + 1
    ds = _load(root)
    assert ds.meta.total_episodes == n + 1 and len(ds) == ds.meta.total_frames
    assert not list(root.glob("tmp*")) and not (root / "images").exists()


CRASH_IN_SAVE = textwrap.dedent("""
    import os, sys
    from lerobot_lhi.recording import writer as W
    from lerobot_lhi.recording.record import DatasetOptions, EnvOptions, RecordConfig, record
    orig, calls = W.DatasetRecorder.save_episode, [0]
    def save(self):
        calls[0] += 1
        if calls[0] == 3:  # die inside episode 2's save: its data parquet is written, its videos are not
            real, n = self.ds.writer.close_writer, [0]
            def close():  # LeRobot's own call (switching files) passes; the one right after the write dies
                n[0] += 1
                real()
                if n[0] == 2:
                    os._exit(9)
            self.ds.writer.close_writer = close
        orig(self)
    W.DatasetRecorder.save_episode = save
    record(RecordConfig(mode="manual", episodes=3, progress=False, env=EnvOptions(image_size=32),
                        dataset=DatasetOptions(repo_id="local/crash", root=sys.argv[1], storage=sys.argv[2])))
""")


def test_kill_inside_a_save_is_rolled_back(tmp_path):
    for storage in ("video", "image"):
        root = tmp_path / storage
        r = subprocess.run(
            [sys.executable, "-c", CRASH_IN_SAVE, str(root), storage],
            cwd=REPO,
            env=_env(),
            capture_output=True,
            timeout=120,
        )
        assert r.returncode == 9, r.stderr[-2000:]
        assert (root / JOURNAL).exists() and _episodes(root) == 2
        ds = _load(root)  # still loads as it is: every file on disk is complete, info.json counts 2 episodes
        assert ds.meta.total_episodes == 2 and len(ds) == ds.meta.total_frames == len(ds.hf_dataset)
        ds[len(ds) - 1]
        report = repair(root)  # what --resume does first: drops the half-saved episode's files
        assert report["rolled_back"] and report["removed"]
        assert _episodes(root) == 2 and not (root / JOURNAL).exists()
        ds = _load(root)
        assert ds.meta.total_episodes == 2 and len(ds) == ds.meta.total_frames == len(ds.hf_dataset)
        assert sorted(np.unique(ds.hf_dataset["episode_index"])) == [0, 1]
        assert repair(root) == {"rolled_back": False, "removed": []}  # idempotent
    s = record(_cfg(tmp_path / "video", 1, resume=True))
    assert s.dataset_episodes == 3
    assert _load(tmp_path / "video").meta.total_episodes == 3


@pytest.mark.parametrize("sig", [signal.SIGTERM, pytest.param(signal.SIGINT, marks=pytest.mark.slow)])
def test_sigint_and_sigterm_stop_cleanly(tmp_path, sig):
    """Ctrl-C / kill: the episode in progress is dropped, the finished ones are finalised, exit code 130 / 143
    (128 + the signal, as a shell reports it: whoever runs the command never takes it for a finished recording)."""
    root = tmp_path / sig.name
    cmd = _record_cmd(root, "--episodes=200")
    proc = subprocess.Popen(
        cmd, cwd=REPO, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True
    )
    deadline = time.time() + 90
    while time.time() < deadline and _episodes(root) < 2:
        time.sleep(0.05)
    proc.send_signal(sig)
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 128 + sig, out
    assert "[interrupted]" in out
    assert not (root / JOURNAL).exists() and not list(root.glob("tmp*")) and not (root / "images").exists()
    ds = _load(root)
    assert ds.meta.total_episodes >= 2 and len(ds) == ds.meta.total_frames


def test_a_signal_during_a_save_waits_for_the_commit(tmp_path, monkeypatch):
    """Ctrl-C / SIGTERM landing inside save_episode is delivered after the commit: the episode is kept, no journal
    is left behind, and finalize still works (LeRobot's half-consumed episode buffer is never seen)."""
    from lerobot_lhi.recording import features as F
    from lerobot_lhi.recording.episode import make_frame
    from lerobot_lhi.recording.writer import DatasetRecorder

    monkeypatch.setenv("HF_LEROBOT_HOME", str(tmp_path / "hf_lerobot"))
    rec = DatasetRecorder(
        "local/crash",
        tmp_path / "ds",
        F.dataset_features(16, False, use_videos=False),
        fps=20,
        use_videos=False,
    )
    cams = F.camera_names(False)
    obs = {"pixels": {c: np.zeros((16, 16, 3), np.uint8) for c in cams}, "agent_pos": np.zeros(3)}
    for t in range(3):
        rec.add_frame(
            make_frame(
                obs,
                action=np.zeros(3),
                executed=np.zeros(3),
                policy_action=np.zeros(3),
                angles=(0, 0),
                c=False,
                reward=0.0,
                done=t == 2,
                success=False,
                camera_names=cams,
            )
        )
    real = rec.ds.save_episode

    def interrupted_save():
        signal.raise_signal(signal.SIGINT)  # Ctrl-C as LeRobot starts writing
        real()

    monkeypatch.setattr(rec.ds, "save_episode", interrupted_save)
    # Ctrl-C's KeyboardInterrupt even where this process was started with SIGINT ignored (a shell's background job,
    # some CI runners): the recorder hands a held signal back to the handler it found, which would ignore it
    found = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt):
            rec.save_episode()
    finally:
        signal.signal(signal.SIGINT, found)
    assert rec.num_episodes == 1 and not (rec.root / JOURNAL).exists()
    rec.finalize()
    assert _load(rec.root).meta.total_episodes == 1


SIGNAL_IN_SAVE = textwrap.dedent("""
    import os, signal, sys
    from lerobot_lhi.recording import writer as W
    from lerobot_lhi.recording.record import DatasetOptions, EnvOptions, RecordConfig, record
    root, storage, moment, sig = sys.argv[1:]
    orig = W.DatasetRecorder.save_episode
    def save(self):
        if self.num_episodes == 2 and moment == "published":  # its parquet files renamed in, info.json not yet
            from lerobot_lhi.lerobot_compat import writing as C
            publish = C._StagedParquet.publish
            C._StagedParquet.publish = lambda staged: (publish(staged), os._exit(9))
        elif self.num_episodes == 2:  # inside episode 2's save, right after one of its parquet files is closed
            owner, name, nth = {"data": (self.ds.writer, "close_writer", 2),  # (1st: LeRobot switching files)
                                "episode_meta": (self.ds.meta, "_close_writer", 1)}[moment]
            real, n = getattr(owner, name), [0]
            def closed():
                real()
                n[0] += 1
                if n[0] == nth:
                    os._exit(9) if sig == "KILL" else signal.raise_signal(getattr(signal, "SIG" + sig))
            setattr(owner, name, closed)
        orig(self)
    W.DatasetRecorder.save_episode = save
    s = record(RecordConfig(mode="manual", episodes=4, progress=False, env=EnvOptions(image_size=32),
                            dataset=DatasetOptions(repo_id="local/crash", root=root, storage=storage)))
    print("interrupted" if s.interrupted else "not interrupted", s.dataset_episodes)
""")


@pytest.mark.parametrize(
    "storage,moment",
    [("image", "data"), ("video", "episode_meta"), pytest.param("video", "data", marks=pytest.mark.slow)],
)
@pytest.mark.parametrize("sig", ["KILL", "TERM", pytest.param("INT", marks=pytest.mark.slow)])
def test_a_kill_or_signal_inside_a_save_leaves_no_uncounted_rows(tmp_path, storage, moment, sig):
    """Plain LeRobot loads exactly the rows info.json counts after kill -9 / SIGTERM / Ctrl-C right after the
    episode's data or episode-metadata parquet is written (LeRobot writes them before the metadata commit): a kill
    leaves the episode out, a signal waits for its commit, and every finished episode is kept either way."""
    root = tmp_path / "ds"
    r = subprocess.run(
        [sys.executable, "-c", SIGNAL_IN_SAVE, str(root), storage, moment, sig],
        cwd=REPO,
        env=_env(),
        capture_output=True,
        text=True,
        timeout=120,
    )
    killed = sig == "KILL"
    assert r.returncode == (9 if killed else 0), r.stderr[-2000:]
    assert killed or r.stdout.split() == ["interrupted", "3"]
    assert (root / JOURNAL).exists() == killed
    ds = _load(root)
    assert ds.meta.total_episodes == (2 if killed else 3)
    assert len(ds.hf_dataset) == ds.meta.total_frames == len(ds)
    assert len(ds.meta.episodes) == ds.meta.total_episodes
    assert sorted(np.unique(ds.hf_dataset["episode_index"])) == list(range(ds.meta.total_episodes))
    ds[len(ds) - 1]


def test_a_kill_between_the_parquet_renames_and_the_commit_is_what_resume_repairs(tmp_path):
    """The one moment a plain reader sees rows info.json does not count (as the README says): between the renames of
    the episode's parquet files into place and the info.json rename. --resume rolls it back."""
    root = tmp_path / "ds"
    r = subprocess.run(
        [sys.executable, "-c", SIGNAL_IN_SAVE, str(root), "image", "published", "KILL"],
        cwd=REPO,
        env=_env(),
        capture_output=True,
        timeout=120,
    )
    assert r.returncode == 9, r.stderr[-2000:]
    ds = _load(root)
    assert ds.meta.total_episodes == 2 and len(ds) == ds.meta.total_frames < len(ds.hf_dataset)
    s = record(_cfg(root, 1, resume=True))
    assert s.dataset_episodes == 3
    ds = _load(root)
    assert len(ds.hf_dataset) == ds.meta.total_frames and ds.meta.total_episodes == 3


KILL_AT = textwrap.dedent("""
    import os, sys
    from pathlib import Path
    from lerobot_lhi.recording import writer as W
    from lerobot_lhi.recording.record import DatasetOptions, EnvOptions, RecordConfig, record
    root, storage, where = Path(sys.argv[1]), sys.argv[2], sys.argv[3]
    if where == "after_commit":  # info.json counts episode 2 (and stats.json has it), the journal is still there
        orig = W.DatasetRecorder.save_episode
        def save(self):
            real = self.ds.save_episode
            def saved():
                real()
                if self.num_episodes == 3:
                    os._exit(9)
            self.ds.save_episode = saved
            orig(self)
        W.DatasetRecorder.save_episode = save
    else:  # "in_info_write": inside LeRobot's rewrite of the info.json that counts episode 2 (open(.., "w") done)
        from lerobot.datasets import io_utils
        real_json = io_utils.write_json
        def write_json(data, fpath):
            if Path(fpath).name == "info.json" and data.get("total_episodes") == 3:
                Path(fpath).parent.mkdir(parents=True, exist_ok=True)
                open(fpath, "w").close()
                os._exit(9)
            real_json(data, fpath)
        io_utils.write_json = write_json
    record(RecordConfig(mode="manual", episodes=4, progress=False, env=EnvOptions(image_size=32),
                        dataset=DatasetOptions(repo_id="local/crash", root=str(root), storage=storage)))
""")


def _kill_at(root, where, storage="image"):
    r = subprocess.run(
        [sys.executable, "-c", KILL_AT, str(root), storage, where],
        cwd=REPO,
        env=_env(),
        capture_output=True,
        timeout=120,
    )
    assert r.returncode == 9, r.stderr[-2000:]


def test_resume_keeps_an_episode_info_json_counts(tmp_path):
    """A kill between the commit (info.json counts the episode) and the journal's removal: --resume keeps it."""
    root = tmp_path / "ds"
    _kill_at(root, "after_commit")
    assert (root / JOURNAL).exists() and _episodes(root) == 3
    ds = _load(root)
    assert ds.meta.total_episodes == 3 and len(ds) == ds.meta.total_frames
    ds[len(ds) - 1]  # the episode the journal was about loads
    s = record(_cfg(root, 1, resume=True))
    assert s.dataset_episodes == 4
    ds = _load(root)
    assert (
        sorted(np.unique(ds.hf_dataset["episode_index"])) == [0, 1, 2, 3] and len(ds) == ds.meta.total_frames
    )


def test_a_kill_inside_the_info_json_rewrite_resumes(tmp_path):
    """LeRobot rewrites info.json in place: a kill there never leaves it empty now, and a dataset that has an empty
    one (a recorder of before) is restored from the journal by --resume before it reads info.json."""
    root = tmp_path / "ds"
    _kill_at(root, "in_info_write")
    assert _episodes(root) == 2 and (root / JOURNAL).exists()
    assert _load(root).meta.total_episodes == 2  # plain LeRobot loads it as it is
    (root / "meta" / "info.json").write_text("")  # what the in-place rewrite left before
    s = record(_cfg(root, 1, resume=True))
    assert s.dataset_episodes == 3
    ds = _load(root)
    assert sorted(np.unique(ds.hf_dataset["episode_index"])) == [0, 1, 2] and len(ds) == ds.meta.total_frames


def test_two_processes_on_one_root(tmp_path):
    """A --resume=true on a root another recorder writes to stops with one line and touches nothing; after that
    recorder is killed -9, its lock is gone with it."""
    root = tmp_path / "ds"
    cmd = _record_cmd(root, "--dataset.storage=image")
    first = subprocess.Popen(
        [*cmd, "--episodes=200"], cwd=REPO, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    try:
        deadline = time.time() + 90
        while time.time() < deadline and _episodes(root) < 1:
            assert first.poll() is None, "recorder exited early"
            time.sleep(0.05)
        second = subprocess.run(
            [*cmd, "--episodes=1", "--resume=true"],
            cwd=REPO,
            env=_env(),
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert second.returncode == 2, second.stderr[-2000:]
        assert second.stderr.strip().splitlines()[-1].startswith("lerobot-lhi record: error: ")
        assert "in use by another recording" in second.stderr and "Traceback" not in second.stderr
        assert first.poll() is None  # the live recorder goes on
        n = _episodes(root)
        while time.time() < deadline and _episodes(root) < n + 1:
            time.sleep(0.05)
        assert _episodes(root) >= n + 1, "the first recorder stopped saving"
        os.kill(first.pid, signal.SIGKILL)
        first.wait(60)  # a loaded machine can take a while to reap it
    finally:
        if first.poll() is None:
            first.kill()
    n = _episodes(root)
    third = subprocess.run(
        [*cmd, "--episodes=1", "--resume=true"],
        cwd=REPO,
        env=_env(),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert third.returncode == 0, third.stderr[-2000:]
    assert _load(root).meta.total_episodes == n + 1


FULL_DISK = textwrap.dedent("""
    import os, sys
    from pathlib import Path
    from lerobot_lhi.errors import run_main
    from lerobot_lhi.recording import writer as W
    from lerobot_lhi.recording.record import main
    filler = Path(sys.argv[1])
    orig = W.DatasetRecorder.save_episode
    def save(self):
        if self.num_episodes == 2:  # the disk fills up but for 64 KiB as LeRobot starts writing episode 2
            real = self.ds.writer._save_episode_data
            def fill_then_save(buffer):
                st = os.statvfs(filler.parent)
                with open(filler, "wb") as f:
                    f.write(b"x" * (st.f_bavail * st.f_frsize - 64 * 1024))
                return real(buffer)
            self.ds.writer._save_episode_data = fill_then_save
        orig(self)
    W.DatasetRecorder.save_episode = save
    run_main("lerobot-lhi record", main, sys.argv[2:])
""")


@pytest.fixture
def small_disk(tmp_path):
    """A 64 MiB tmpfs."""
    with tmpfs(tmp_path / "disk", "64m") as mnt:
        yield mnt


def _one_error_line(r, *words):
    assert r.returncode == 2, r.stderr[-3000:]
    lines = [line for line in r.stderr.splitlines() if line.startswith("lerobot-lhi record: error: ")]
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr[-3000:]
    for w in words:
        assert w in lines[0], lines[0]


@pytest.mark.parametrize("storage", ["image", pytest.param("video", marks=pytest.mark.slow)])
def test_a_full_disk_or_a_read_only_root_keeps_every_finished_episode(small_disk, storage):
    root = small_disk / "ds"
    flags = [
        "--mode=manual",
        "--dataset.repo_id=local/crash",
        f"--dataset.root={root}",
        "--env.image_size=32",
        "--progress=false",
        f"--dataset.storage={storage}",
    ]
    r = subprocess.run(
        [sys.executable, "-c", FULL_DISK, str(small_disk / "filler"), *flags, "--episodes=4"],
        cwd=REPO,
        env=_env(),
        capture_output=True,
        text=True,
        timeout=180,
    )
    _one_error_line(r, "cannot write " + str(root), "ENOSPC", "2 finished episodes")
    ds = _load(root)  # plain LeRobot, no repair step
    assert ds.meta.total_episodes == 2 and len(ds) == ds.meta.total_frames == len(ds.hf_dataset)
    ds[len(ds) - 1]
    assert not (root / JOURNAL).exists() and not (root / "data/chunk-000/file-002.parquet").exists()
    (small_disk / "filler").unlink()
    subprocess.run(["mount", "-o", "remount,ro", str(small_disk)], check=True)
    r = subprocess.run(
        [sys.executable, "-m", "lerobot_lhi.cli", "record", *flags, "--episodes=1", "--resume=true"],
        cwd=REPO,
        env=_env(),
        capture_output=True,
        text=True,
        timeout=180,
    )
    _one_error_line(r, str(root), "EROFS")
    subprocess.run(["mount", "-o", "remount,rw", str(small_disk)], check=True)
    assert record(_cfg(root, 1, resume=True)).dataset_episodes == 3
    assert _load(root).meta.total_episodes == 3
