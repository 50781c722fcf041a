"""A person's 20 Hz loop: late control ticks of a key-driven ``lerobot-lhi record --operator=human`` episode.

    flock /tmp/cpu.lock .venv/bin/python benchmarks/bench_human_loop.py [--frames 40,200] [--repeats 3] \\
        [--modes manual[,lhi]] [--beside-train] [--record_args="--policy.threads=2 ..."] [--against=../main]

On an X server of its own (Xvfb, as tests/test_human_x11.py starts it), one episode per length, mode and repeat of
``lerobot-lhi record --operator=human --teleop.type=keyboard_ee`` with the defaults a person gets (128 px, the
no-wire images, streaming video, the stereo preview), the arrow keys pressed and released by xdotool all through
the episode (up/down and left/right cancel out, so it runs its whole length). In ``lhi`` mode the weak model is the
LHI policy (``--policy.type=lhi``, stage 1) after two ``lerobot-train`` steps: its per-tick cost, not its skill; a
held key is the intervention button. Each row is the recording's own pacing report (``--summary_path``'s
``pacing``): late ticks (> 5 ms past their deadline) / ticks, which ticks of the episode were late, the worst, the
loop's work per tick, the cores other people's processes used meanwhile (from the preview's opening to the
recording's exit; /proc, every process outside this benchmark's own), and the recording's time off the clock (its
wall time less the episode's ticks: the reset, the first frame shown, the save).

``--beside-train``: the same beside a real ``lerobot-train --policy.type=lhi`` (torch on one thread, pinned to the
last CPU), measured once it logs its first step and checked to be still training when each episode ends. The
oracle records the tiny training set first (2 episodes of 40 frames). ``--against=<checkout>``: every episode is
recorded twice, with this checkout's ``lerobot_lhi`` and right after with that one's (a before / after that meets the
same load from others' jobs). Everything lives in a temporary folder; nothing is downloaded.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))  # the tests' X server and weak model
from x11_fixtures import lerobot_lhi, missing_x_tools, start_xvfb, stop_xvfb  # noqa: E402

WINDOW = "lerobot-lhi: operator view"
# one cycle of a person's keys: (key, held s, pause after s); up/down and left/right cancel out
KEYS = (("Up", 0.4, 0.2), ("Left", 0.3, 0.2), ("Down", 0.4, 0.2), ("Right", 0.3, 0.2))
IMAGE_SIZE = 128


def bench_env(tmp: Path, threads: int, repo: Path = REPO) -> dict:
    """The environment of the benchmark's commands; ``repo``: the checkout whose ``lerobot_lhi`` they import."""
    return {
        **os.environ,
        "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
        "HF_HUB_OFFLINE": "1",
        "HF_HOME": str(tmp / "hf"),
        "HF_LEROBOT_HOME": str(tmp / "hf_lerobot"),
        "OMP_NUM_THREADS": str(threads),
        "WANDB_MODE": "disabled",
        "SVT_LOG": "1",
        "LEROBOT_LHI_READING_PATCHES": "1",  # as lerobot-lhi reproduce trains
        "PYTHONPATH": os.pathsep.join([str(repo), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep),
    }


def run_checked(cmd: list[str], env: dict, what: str) -> None:
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=REPO)
    if r.returncode != 0:
        sys.exit(f"{what} failed ({' '.join(cmd)}):\n{(r.stdout + r.stderr)[-3000:]}")


class Trainer:
    """A ``lerobot-train`` of the LHI policy on ``dataset`` until stopped, one torch thread, pinned to ``cpu``; its
    log in a file."""

    def __init__(self, tmp: Path, dataset: Path, cpu: int, env: dict):
        self.log = tmp / "train.log"
        self.proc = subprocess.Popen(
            train_cmd(tmp, dataset, "train", 1_000_000),
            env=env,
            stdout=self.log.open("w"),
            stderr=subprocess.STDOUT,
            cwd=REPO,
            preexec_fn=lambda: os.sched_setaffinity(0, {cpu}),
        )

    def steps(self) -> int:
        return self.log.read_text(errors="replace").count(" step:")

    def wait_training(self, timeout_s: float = 300) -> None:
        deadline = time.monotonic() + timeout_s
        while self.steps() == 0:
            if self.proc.poll() is not None or time.monotonic() > deadline:
                sys.exit(f"lerobot-train did not start training:\n{self.log.read_text()[-3000:]}")
            time.sleep(0.5)

    def running(self) -> bool:
        return self.proc.poll() is None

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def press_keys(display: str, stop: threading.Event) -> None:
    """A person's keys until ``stop``: each cycle one xdotool process (its own sleeps between the events)."""
    chain = []
    for key, hold, pause in KEYS:
        chain += ["keydown", key, "sleep", str(hold), "keyup", key, "sleep", str(pause)]
    while not stop.is_set():
        subprocess.run(["xdotool", *chain], env={**os.environ, "DISPLAY": display}, capture_output=True)


def wait_window(display: str, proc: subprocess.Popen, timeout_s: float = 300) -> None:
    deadline = time.monotonic() + timeout_s
    while proc.poll() is None and time.monotonic() < deadline:
        found = subprocess.run(
            ["xdotool", "search", "--name", WINDOW],
            env={**os.environ, "DISPLAY": display},
            capture_output=True,
        )
        if found.returncode == 0:
            return
        time.sleep(0.2)
    out = proc.communicate(timeout=60)[0] if proc.poll() is not None else "(still running)"
    sys.exit(f"the recording's preview did not open:\n{out[-3000:]}")


def record_episode(
    tmp: Path, display: str, env: dict, mode: str, frames: int, weak: Path | None, tag: str, extra: list[str]
) -> dict:
    """One episode of ``frames`` ticks at the keyboard; returns its pacing report and the time spent off its clock."""
    summary = tmp / f"{tag}.json"
    cmd = [
        *lerobot_lhi(),
        "record",
        f"--mode={mode}",
        "--operator=human",
        "--teleop.type=keyboard_ee",
        "--episodes=1",
        f"--env.image_size={IMAGE_SIZE}",
        f"--env.max_episode_steps={frames}",
        f"--dataset.root={tmp / tag}",
        "--dataset.repo_id=local/bench_human",
        f"--summary_path={summary}",
        "--progress=false",
    ]
    cmd += [f"--policy.path={weak}"] if mode == "lhi" else ["--noise.enable=false"]
    cmd += extra
    proc = subprocess.Popen(
        cmd, env={**env, "DISPLAY": display}, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    stop = threading.Event()
    keys = threading.Thread(target=press_keys, args=(display, stop), daemon=True)
    try:
        wait_window(display, proc)  # the preview opens before the episode's clock starts
        others0, t0 = others_cpu_s(), time.monotonic()
        keys.start()
        out, _ = proc.communicate(timeout=600)
        others = others_cores(others0, others_cpu_s(), time.monotonic() - t0)
    finally:
        stop.set()
        if proc.poll() is None:
            proc.kill()
        if keys.is_alive():
            keys.join(10)
        for key, _, _ in KEYS:  # none left held for the next episode
            subprocess.run(
                ["xdotool", "keyup", key], env={**os.environ, "DISPLAY": display}, capture_output=True
            )
    if proc.returncode != 0:
        sys.exit(f"the recording failed:\n{out[-3000:]}")
    s = json.loads(summary.read_text())
    if s["frames"] != frames:
        sys.exit(f"the episode ran {s['frames']} frames, not {frames}:\n{out[-2000:]}")
    if "dropped" in out:  # LeRobot's streaming encoder lost frames: the video no longer matches the rows
        sys.exit(f"the recording dropped video frames:\n{out[-3000:]}")
    # beyond the episode's ticks: the reset, the first frame shown, the episode's save
    return {**s["pacing"], "off_clock_s": s["wall_s"] - frames / s["pacing"]["hz"], "others_cores": others}


def oracle_dataset(tmp: Path, env: dict) -> Path:
    """A tiny manual set the oracle records, for the training run."""
    root = tmp / "train_set"
    run_checked(
        [
            *lerobot_lhi(),
            "record",
            "--mode=manual",
            "--episodes=2",
            f"--env.image_size={IMAGE_SIZE}",
            "--env.max_episode_steps=40",
            "--dataset.storage=image",
            "--dataset.repo_id=local/bench_train",
            f"--dataset.root={root}",
            "--progress=false",
        ],
        env,
        "the oracle's recording",
    )
    return root


def train_cmd(tmp: Path, dataset: Path, out: str, steps: int) -> list[str]:
    """``lerobot-train`` of the LHI policy (stage 1, its defaults) on ``dataset``."""
    return [
        str(Path(sys.executable).with_name("lerobot-train")),
        "--policy.type=lhi",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        "--dataset.repo_id=local/bench_train",
        f"--dataset.root={dataset}",
        "--dataset.video_backend=pyav",
        f"--output_dir={tmp / out}",
        f"--steps={steps}",
        f"--save_freq={steps}",
        "--batch_size=8",
        "--num_workers=0",
        "--log_freq=1",
        "--wandb.enable=false",
    ]


def weak_model(tmp: Path, dataset: Path, env: dict) -> Path:
    """The LHI policy after two training steps on the oracle's set: the weak model's per-tick cost, not its skill."""
    run_checked(train_cmd(tmp, dataset, "weak", 2), env, "the weak model's lerobot-train")
    return tmp / "weak" / "checkpoints" / "last" / "pretrained_model"


def others_cpu_s() -> dict[int, float]:
    """CPU seconds so far of every process outside this benchmark's own tree, by pid (what others run beside it)."""
    procs = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                f = (d / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:  # ended meanwhile
                continue
            procs[int(d.name)] = (int(f[1]), (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK"))
    ours, me = set(), os.getpid()
    for pid in procs:
        chain, p = [], pid
        while p in procs and p not in ours and p != me and p > 1:
            chain.append(p)
            p = procs[p][0]
        if p == me or p in ours:
            ours.update(chain)
    return {pid: cpu for pid, (_, cpu) in procs.items() if pid not in ours and pid != me}


def others_cores(before: dict[int, float], after: dict[int, float], wall_s: float) -> float:
    """How many cores the others' processes used on average between two :func:`others_cpu_s` snapshots."""
    return sum(cpu - before.get(pid, 0.0) for pid, cpu in after.items()) / max(wall_s, 1e-9)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", default="40,200", help="episode lengths, comma-separated")
    ap.add_argument("--modes", default="manual", help="manual and/or lhi (the LHI policy as the weak model)")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--beside-train", action="store_true", help="also measure beside a lerobot-train run")
    ap.add_argument("--idle", default="true", help="false: only beside the training run")
    ap.add_argument(
        "--train_cpu", type=int, default=None, help="the CPU the training run is pinned to (last)"
    )
    ap.add_argument(
        "--threads", type=int, default=2, help="OMP_NUM_THREADS of the recording (as the docs say)"
    )
    ap.add_argument("--record_args", default="", help="more lerobot-lhi record flags, space-separated")
    ap.add_argument(
        "--against",
        type=Path,
        default=None,
        help="another checkout (e.g. main's): each episode is also recorded with its lerobot_lhi, right after "
        "this one's, so both meet the same load",
    )
    args = ap.parse_args()
    missing = missing_x_tools()
    if missing:
        sys.exit(f"needs {' and '.join(missing)} (Debian: apt-get install xvfb xdotool)")
    for module, install in (
        ("pynput", "pip install -e '.[keyboard]'"),
        ("tkinter", "apt-get install python3-tk"),
    ):
        if importlib.util.find_spec(module) is None:
            sys.exit(f"needs {module} for the keyboard and the preview: {install}")
    lengths = [int(n) for n in args.frames.split(",")]
    modes = args.modes.split(",")
    extra = args.record_args.split()
    conditions = (["idle"] if args.idle == "true" else []) + (
        ["beside lerobot-train"] if args.beside_train else []
    )
    recorders = {"this": REPO} | ({"against": args.against.resolve()} if args.against else {})

    tmp = Path(tempfile.mkdtemp(prefix="bench_human_"))
    envs = {name: bench_env(tmp, args.threads, repo) for name, repo in recorders.items()}
    xvfb, display = start_xvfb()
    if display is None:
        sys.exit("Xvfb did not start")
    rows = []
    try:
        need_set = args.beside_train or "lhi" in modes
        dataset = oracle_dataset(tmp, envs["this"]) if need_set else None
        weak = weak_model(tmp, dataset, bench_env(tmp, 1)) if "lhi" in modes else None
        for condition in conditions:
            trainer = None
            if condition != "idle":
                cpu = args.train_cpu if args.train_cpu is not None else max(os.sched_getaffinity(0))
                trainer = Trainer(tmp, dataset, cpu, bench_env(tmp, 1))
                trainer.wait_training()
            try:
                for mode in modes:
                    for frames in lengths:
                        for r in range(args.repeats):
                            for name, env in envs.items():
                                tag = f"{condition.split()[0]}_{mode}_{frames}_{r}_{name}"
                                pace = record_episode(tmp, display, env, mode, frames, weak, tag, extra)
                                if trainer is not None and not trainer.running():
                                    sys.exit(
                                        f"lerobot-train ended during {tag}:\n{trainer.log.read_text()[-2000:]}"
                                    )
                                rows.append((condition, mode, frames, name, pace))
                                print(tag, json.dumps(pace), flush=True)
                if trainer is not None:
                    print(f"lerobot-train: {trainer.steps()} steps logged", flush=True)
            finally:
                if trainer is not None:
                    trainer.stop()
    finally:
        stop_xvfb(xvfb)
        shutil.rmtree(tmp, ignore_errors=True)

    cpu_model = next(
        (
            ln.split(":", 1)[1].strip()
            for ln in Path("/proc/cpuinfo").read_text().splitlines()
            if "model name" in ln
        ),
        "?",
    )
    print(
        f"\n{cpu_model}, {os.cpu_count()} CPUs; {IMAGE_SIZE} px, preview on, streaming video, keys by xdotool"
        + (f"; {' '.join(extra)}" if extra else "")
        + "".join(f"; {name} = {repo}" for name, repo in recorders.items() if args.against)
    )
    print(
        f"{'condition':<22} {'mode':<7} {'frames':>6} {'code':<8} {'late':>9} {'late %':>7} {'worst ms':>9} "
        f"{'work ms med/max':>16} {'others':>6} {'off-clock s':>11}  late ticks"
    )
    for condition, mode, frames, name, p in rows:
        late = f"{p['late_frames']}/{p['frames']}"
        # a recorder from before the report named them: not reported
        ticks = ",".join(str(t) for t in p["late_ticks"]) or "-" if "late_ticks" in p else "(not reported)"
        print(
            f"{condition:<22} {mode:<7} {frames:>6} {name:<8} {late:>9} "
            f"{100 * p['late_frames'] / p['frames']:>6.1f}% {p['worst_late_ms']:>9.1f} "
            f"{p['work_ms_median']:>7.1f}/{p['work_ms_max']:<8.1f} {p['others_cores']:>6.2f} "
            f"{p['off_clock_s']:>11.1f}  {ticks}"
        )
    if args.repeats > 1:
        for key in dict.fromkeys(row[:4] for row in rows):
            pct = [100 * p["late_frames"] / p["frames"] for *k, p in rows if tuple(k) == key]
            print(
                f"{' '.join(map(str, key))}: late % median {statistics.median(pct):.1f}, max {max(pct):.1f}"
            )


if __name__ == "__main__":
    main()
