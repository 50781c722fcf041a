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
        proc.send_signal(signal.SIGTERM)  # the pipeline's process alone, as `kill <pid>` does
        _, err = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert "interrupted" in err and str(out / "done") in err and "Traceback" not in err, err
    alive = [k for k in kids if Path(f"/proc/{k}").exists()]
    for k in alive:
        os.kill(k, signal.SIGKILL)
    assert not alive, f"commands left running after the pipeline stopped: {alive}"
