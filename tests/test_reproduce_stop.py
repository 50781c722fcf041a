"""Stopping `lerobot-lhi reproduce`: a kill of the pipeline's own process ends the commands it started."""

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _children(pid: int) -> set[int]:
    kids = set()
    for task in Path(f"/proc/{pid}/task").glob("*"):
        with contextlib.suppress(OSError):
            kids |= {int(k) for k in (task / "children").read_text().split()}
    return kids


def test_a_kill_stops_the_commands_in_progress_and_says_how_to_go_on(tmp_path):
    out = tmp_path / "micro"
    env = {
        **os.environ,
        "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
        "HF_HUB_OFFLINE": "1",
        "OMP_NUM_THREADS": "1",
    }
    proc = subprocess.Popen(
        [sys.executable, "-m", "lerobot_lhi.cli", "reproduce", "--preset=micro", f"--output_dir={out}"],
        cwd=REPO,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline, kids = time.time() + 120, set()
        while time.time() < deadline and not kids and proc.poll() is None:
            kids = _children(proc.pid)
            time.sleep(0.1)
        assert kids, "reproduce started no command"
        # the first step (a recording) is well under way: its stop must not be taken for its end
        started = out / "data" / "manual_lab" / "meta" / "lhi_recording.json"
        while time.time() < deadline and not started.exists() and proc.poll() is None:
            time.sleep(0.1)
        time.sleep(1.0)
        proc.send_signal(signal.SIGTERM)  # the pipeline's process alone, as `kill <pid>` does
        _, err = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert "interrupted" in err and str(out / "done") in err and "Traceback" not in err, err
    # no step was finished: none is marked done (a rerun of the same command records it again)
    assert not list((out / "done").iterdir())
    alive = [k for k in kids if Path(f"/proc/{k}").exists()]
    for k in alive:
        os.kill(k, signal.SIGKILL)
    assert not alive, f"commands left running after the pipeline stopped: {alive}"


def test_a_step_is_marked_done_only_when_its_output_checks_out(tmp_path, monkeypatch):
    """A recording that ended saving fewer episodes than asked (an interrupted one, even if it exited 0) leaves no
    done marker, so rerunning the same command records it again; the full recording is marked."""
    import json

    import pytest

    from lerobot_lhi.experiments.reproduce import Pipeline, ReproduceConfig

    pipe = Pipeline(ReproduceConfig(preset="micro", output_dir=tmp_path))
    saved = [1]

    def fake_run(step, cmd):  # what the recording leaves: its info.json
        meta = pipe.dataset("manual_lab") / "meta"
        meta.mkdir(parents=True, exist_ok=True)
        (meta / "info.json").write_text(json.dumps({"total_episodes": saved[0]}))

    monkeypatch.setattr(pipe, "execute", fake_run)
    step = ("record_manual_lab", dict(pipe.steps())["record_manual_lab"])
    want = pipe.p.manual_episodes
    with pytest.raises(RuntimeError, match=f"holds 1 of its {want} episodes.*not marked done"):
        pipe.schedule([step], on_finish=lambda running: None)
    assert not pipe.marker("record_manual_lab").exists()
    saved[0] = want
    pipe.schedule([step], on_finish=lambda running: None)
    assert pipe.marker("record_manual_lab").exists()
