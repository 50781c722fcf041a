"""Crash campaign: kill -9 manual and LHI recordings at random (seeded) moments, resume each time, count the damage.

    .venv/bin/python benchmarks/crash_campaign.py --kills=50                 # the issue's campaign (~1 h on 2 cores)
    .venv/bin/python benchmarks/crash_campaign.py --kills=6 --max_delay_s=20  # a quick one

Kill i records with ``--mode=manual`` (even i) or ``--mode=lhi`` (odd i, an untrained ACT as the weak model) into
that mode's dataset, with ``--resume=true`` once it exists, and is sent SIGKILL after U(min_delay_s, max_delay_s)
seconds (``random.Random(seed)``): during start-up, mid-episode, inside a save or the commit, wherever it falls.
After each kill it checks, on the dataset exactly as the kill left it:

* finished episodes lost: episodes that ``meta/info.json`` counted after an earlier kill and no longer counts
  (what a resume rolled back, or a kill destroyed); target 0;
* unloadable: plain ``LeRobotDataset(repo_id, root)`` fails, or its frame count disagrees with info.json, or its
  last frame does not decode; target 0.

At the end each dataset gets one uninterrupted ``--resume=true --episodes=1`` and the same checks. Prints one line
per kill and the totals; ``--json`` writes them too.

Stop it early with Ctrl-C or SIGTERM (``kill <pid>``): the recording in flight gets a SIGTERM (a clean stop, which
waits for a save in progress to commit), is checked like a kill, and the totals of the kills done are printed
(``"stopped_early": true``); no recorder is left running.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("MUJOCO_GL", "egl")

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))  # the tests' weak model (act_fixtures)


def counted(root: Path) -> int | None:
    """Episodes info.json counts (None: missing or unreadable)."""
    try:
        return int(json.loads((root / "meta" / "info.json").read_text())["total_episodes"])
    except (OSError, ValueError, KeyError):
        return None


def loads(root: Path, repo_id: str) -> str | None:
    """Why plain LeRobot cannot use the dataset, or None."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    try:
        ds = LeRobotDataset(repo_id, root=root, video_backend="pyav")
        if len(ds) != ds.meta.total_frames or len(ds.hf_dataset) != ds.meta.total_frames:
            return f"{len(ds)} frames indexed, {len(ds.hf_dataset)} parquet rows, info.json counts {ds.meta.total_frames}"
        if len(ds):
            ds[len(ds) - 1]
    except Exception as e:  # noqa: BLE001  (any failure is the finding)
        return f"{type(e).__name__}: {str(e)[:200]}"
    return None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--kills", type=int, default=50)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--min_delay_s", type=float, default=2.0)
    ap.add_argument("--max_delay_s", type=float, default=30.0)
    ap.add_argument("--image_size", type=int, default=32)
    ap.add_argument("--storage", default="video", choices=("video", "image"))
    ap.add_argument("--out", default=None, help="work folder (default: a temporary one)")
    ap.add_argument("--json", default=None, help="write the figures here too")
    args = ap.parse_args()

    from act_fixtures import save_untrained_act

    from lerobot_lhi.interrupts import raise_on_sigterm

    out = Path(args.out or tempfile.mkdtemp(prefix="crash_campaign_"))
    weak = save_untrained_act(out / "weak", args.image_size, ("left", "right"))
    rng = random.Random(args.seed)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    best: dict[str, int] = {"manual": 0, "lhi": 0}  # the most episodes info.json ever counted, per dataset
    lost = unloadable = 0
    kills = {"manual": 0, "lhi": 0}
    rows = []

    def command(mode: str, episodes: int) -> list[str]:
        root = out / mode
        cmd = [
            sys.executable,
            "-m",
            "lerobot_lhi.cli",
            "record",
            f"--mode={mode}",
            f"--episodes={episodes}",
            f"--dataset.repo_id=local/{mode}",
            f"--dataset.root={root}",
            f"--env.image_size={args.image_size}",
            f"--dataset.storage={args.storage}",
            "--progress=false",
            f"--seed={1000 * (mode == 'lhi')}",
        ]
        if mode == "lhi":
            cmd += [f"--policy.path={weak}", "--env.reference_images=false", "--env.max_episode_steps=60"]
        if root.exists():
            cmd.append("--resume=true")
        return cmd

    def check(mode: str, what: str) -> dict:
        nonlocal lost, unloadable
        root = out / mode
        n = counted(root) or 0
        gone = max(0, best[mode] - n)
        why = loads(root, f"local/{mode}") if root.exists() and n else None
        lost += gone
        unloadable += why is not None
        best[mode] = max(best[mode], n)
        row = {"what": what, "mode": mode, "episodes": n, "lost": gone, "unloadable": why}
        rows.append(row)
        print(
            f"{what:>16} {mode:>6}: info.json counts {n:3d} episodes, lost {gone}, "
            f"{'UNLOADABLE: ' + why if why else 'loads'}",
            flush=True,
        )
        return row

    t0 = time.time()
    stopped = False
    raise_on_sigterm()  # a SIGTERM to the campaign stops it like Ctrl-C
    proc = None
    try:
        for i in range(args.kills):
            mode = "lhi" if i % 2 else "manual"
            delay = rng.uniform(args.min_delay_s, args.max_delay_s)
            # own session: a Ctrl-C in the campaign's terminal reaches the recorder only as the SIGTERM below
            proc = subprocess.Popen(
                command(mode, 10_000),
                cwd=REPO,
                env=env,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
                start_new_session=True,
            )
            try:
                proc.wait(delay)
            except subprocess.TimeoutExpired:
                os.kill(proc.pid, signal.SIGKILL)
                proc.wait()
            proc = None
            kills[mode] += 1
            check(mode, f"kill {i + 1} @{delay:4.1f}s")
        for mode in ("manual", "lhi"):
            r = subprocess.run(command(mode, 1), cwd=REPO, env=env, capture_output=True, text=True)
            row = check(mode, "final resume")
            if r.returncode != 0 or row["episodes"] != best[mode]:
                print(f"  final resume of {mode} exited {r.returncode}: {r.stderr.strip().splitlines()[-1:]}")
    except KeyboardInterrupt:
        stopped = True
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # a second Ctrl-C must not cut the check short
        if proc is not None:  # the recorder's own clean stop: a save in progress commits first
            proc.terminate()
            proc.wait()
            check(mode, "stopped (SIGTERM)")
    figures = {
        "kills": sum(kills.values()),
        "kills_per_mode": kills,
        "stopped_early": stopped,
        "seed": args.seed,
        "finished_episodes_lost": lost,
        "unloadable_after_a_kill": unloadable,
        "episodes": best,
        "wall_s": round(time.time() - t0, 1),
    }
    print(json.dumps(figures))
    if args.json:
        Path(args.json).write_text(json.dumps({**figures, "rows": rows}, indent=2))


if __name__ == "__main__":
    main()
