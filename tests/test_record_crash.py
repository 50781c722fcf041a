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

from lerobot_lhi.recording.record import DatasetOptions, EnvOptions, RecordConfig, record
from lerobot_lhi.recording.writer import JOURNAL, repair


REPO = Path(__file__).resolve().parents[1]


def _env():
    import datasets.config

    return {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "HF_HUB_OFFLINE": "1",
            "OMP_NUM_THREADS": "1", "HF_DATASETS_CACHE": str(datasets.config.HF_DATASETS_CACHE)}


def _episodes(root):
    try:
        return json.loads((Path(root) / "meta" / "info.json").read_text())["total_episodes"]
    except (FileNotFoundError, json.JSONDecodeError):
        return 0


def _load(root):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset("local/crash", root=root, video_backend="pyav")


def _cfg(root, episodes, resume=False):
    return RecordConfig(mode="manual", episodes=episodes, progress=False, resume=resume, env=EnvOptions(image_size=32),
                        dataset=DatasetOptions(repo_id="local/crash", root=str(root), storage="video"))


def test_kill_9_during_recording_keeps_finished_episodes_then_resume(tmp_path):
    root = tmp_path / "ds"
    cmd = [sys.executable, "-m", "lerobot_lhi.cli", "record", "--mode=manual", "--episodes=200",
           "--dataset.repo_id=local/crash", f"--dataset.root={root}", "--env.image_size=32", "--progress=false"]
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
        r = subprocess.run([sys.executable, "-c", CRASH_IN_SAVE, str(root), storage], cwd=REPO, env=_env(),
                           capture_output=True, timeout=120)
        assert r.returncode == 9, r.stderr[-2000:]
        assert (root / JOURNAL).exists() and _episodes(root) == 2
        ds = _load(root)  # still loads as it is: every file on disk is complete, info.json counts 2 episodes
        assert ds.meta.total_episodes == 2 and len(ds) == ds.meta.total_frames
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
    """Ctrl-C / kill: the episode in progress is dropped, the finished ones are finalised, exit code 0."""
    root = tmp_path / sig.name
    cmd = [sys.executable, "-m", "lerobot_lhi.cli", "record", "--mode=manual", "--episodes=200",
           "--dataset.repo_id=local/crash", f"--dataset.root={root}", "--env.image_size=32", "--progress=false"]
    proc = subprocess.Popen(cmd, cwd=REPO, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    deadline = time.time() + 90
    while time.time() < deadline and _episodes(root) < 2:
        time.sleep(0.05)
    proc.send_signal(sig)
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 0, out
    assert "[interrupted]" in out
    assert not (root / JOURNAL).exists() and not list(root.glob("tmp*")) and not (root / "images").exists()
    ds = _load(root)
    assert ds.meta.total_episodes >= 2 and len(ds) == ds.meta.total_frames


def test_a_signal_during_a_save_waits_for_the_commit(tmp_path, monkeypatch):
    """Ctrl-C / SIGTERM landing inside save_episode is delivered after the commit: the episode is kept, no journal
    is left behind, and finalize still works (LeRobot's half-consumed episode buffer is never seen)."""
    from lerobot_lhi.recording import features as F
    from lerobot_lhi.recording.manual import make_frame
    from lerobot_lhi.recording.writer import DatasetRecorder

    monkeypatch.setenv("HF_LEROBOT_HOME", str(tmp_path / "hf_lerobot"))
    rec = DatasetRecorder("local/crash", tmp_path / "ds", F.dataset_features(16, False, use_videos=False), fps=20,
                          use_videos=False)
    cams = F.camera_names(False)
    obs = {"pixels": {c: np.zeros((16, 16, 3), np.uint8) for c in cams}, "agent_pos": np.zeros(3)}
    for t in range(3):
        rec.add_frame(make_frame(obs, action=np.zeros(3), executed=np.zeros(3), policy_action=np.zeros(3),
                                 angles=(0, 0), c=False, reward=0.0, done=t == 2, success=False, camera_names=cams))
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
