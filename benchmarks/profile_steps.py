"""Where one step of the reproduction spends its time, per step kind: process start-up, recording, training, the
validation pass and evaluation, each measured on the real commands at quick's sizes (128 px per eye, batch 32,
image storage) but few of them, and extrapolated per unit (per frame, optimizer step, checkpoint, process).

    OMP_NUM_THREADS=2 flock /tmp/cpu.lock .venv/bin/python benchmarks/profile_steps.py [--json profile.json]

The commands are the pipeline's own: each is built by the stage that runs it in ``lerobot-lhi reproduce``
(``stages/record.py``, ``train.py``, ``evaluate.py``) for a scaled-down quick preset, and runs as a process of its
own in the pipeline's environment (``Runner.run``: one torch thread per process, as two lanes on two cores get; the
reading patches). Each runs through this script's ``--child`` mode: the command's own console entry point, with
timers wrapped around the functions the tables name (wall, and CPU of the calling thread; a row's time includes the
rows under it, "rest" is what the wrapped calls under a row leave). The validation pass runs in this process, as
``stages/validate.py`` runs it in the pipeline's own (whose torch threads are ``OMP_NUM_THREADS``: ``make reproduce``
exports 2). Every figure is of this machine with nothing else running (the lock), one command at a time, except the
"beside" pair: a CNN² training run and an evaluation started together, as the pipeline's two lanes run them.
Then: quick's recording and training steps extrapolated from the per-unit costs (against a real run's step times,
``--quick_timing``), and what computes nothing, each with its saving over quick's steps and Table 4's (the plan's
own counts: processes, checkpoints, seeds, frames).
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import importlib
import inspect
import json
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from collections import defaultdict
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
# the console scripts the pipeline runs, by the name its commands start with: (module, entry point)
ENTRIES = {
    "lerobot-train": ("lerobot.scripts.lerobot_train", "main"),
    "lerobot-eval": ("lerobot.scripts.lerobot_eval", "main"),
    "lerobot-lhi": ("lerobot_lhi.cli", "main"),
}
# calls whose every wall time is kept: does a unit cost more as the dataset (or the run) grows?
SERIES = ("record_episode", "writer.save_episode", "next batch (DataLoader, 0 workers)")
RENDERED_PER_EVAL = 10  # lerobot-eval's eval_main renders (and writes the video of) its first 10 episodes


# ---------------------------------------------------------------------------------------------------- the timers
class Timers:
    """Calls, wall and CPU time (of the calling thread) of wrapped functions, keyed by the chain of wrapped calls
    each ran inside (``"main/update_policy/forward"``; one chain per thread, so a worker thread's calls start a chain
    of their own)."""

    def __init__(self):
        self.rows: dict[str, list[float]] = {}
        self.series: dict[str, list[float]] = defaultdict(list)  # SERIES labels: the wall of every call
        self._local = threading.local()
        self._lock = threading.Lock()
        self._wrapped: list[tuple[object, str, object]] = []

    @contextlib.contextmanager
    def span(self, label: str):
        stack = self._local.__dict__.setdefault("stack", [])
        stack.append(label)
        path = "/".join(stack)
        w, c = time.perf_counter(), time.thread_time()
        try:
            yield
        finally:
            dw, dc = time.perf_counter() - w, time.thread_time() - c
            stack.pop()
            with self._lock:
                if label in SERIES:
                    self.series[label].append(dw)
                row = self.rows.setdefault(path, [0, 0.0, 0.0])
                row[0] += 1
                row[1] += dw
                row[2] += dc

    def wrap(self, owner, name: str, label: str | None = None) -> None:
        """Time every call of ``owner.name`` (a module's function, or a class's method) under ``label``."""
        static = inspect.getattr_static(owner, name)
        inner = getattr(owner, name)
        label = label or name

        @functools.wraps(inner)
        def timed(*args, **kwargs):
            with self.span(label):
                return inner(*args, **kwargs)

        setattr(
            owner,
            name,
            classmethod(lambda cls, *a, **k: timed(*a, **k)) if isinstance(static, classmethod) else timed,
        )
        self._wrapped.append((owner, name, static))

    def wrap_generator(self, owner, name: str, label: str) -> None:
        """Time each item a generator function (``lerobot_train.cycle``) yields, under ``label``."""
        inner, static = getattr(owner, name), inspect.getattr_static(owner, name)
        timers = self

        def timed(*args, **kwargs):
            it = iter(inner(*args, **kwargs))
            while True:
                with timers.span(label):
                    try:
                        item = next(it)
                    except StopIteration:
                        return
                yield item

        setattr(owner, name, timed)
        self._wrapped.append((owner, name, static))

    def restore(self) -> None:
        for owner, name, static in reversed(self._wrapped):
            setattr(owner, name, static)
        self._wrapped.clear()


def overhead_us(n: int = 20000) -> float:
    """What one wrapped call adds (µs): the timers' own cost, for reading the per-call rows."""
    t = Timers()
    ns = type("NS", (), {"f": staticmethod(lambda: None)})
    bare = time.perf_counter()
    for _ in range(n):
        ns.f()
    bare = time.perf_counter() - bare
    t.wrap(ns, "f")
    w = time.perf_counter()
    for _ in range(n):
        ns.f()
    return 1e6 * (time.perf_counter() - w - bare) / n


# ------------------------------------------------------------------------------ what each step kind's child wraps
def wrap_scene(t: Timers) -> None:
    """The env's reset and step, the physics, the renders (record and evaluation alike)."""
    import mujoco

    from lerobot_lhi.env.gym_env import WireInsertionEnv
    from lerobot_lhi.scene.cameras import SensorModel, StereoCamera
    from lerobot_lhi.scene.world import WireWorld

    t.wrap(WireInsertionEnv, "reset", "env.reset")
    t.wrap(WireInsertionEnv, "step", "env.step")
    t.wrap(WireInsertionEnv, "render", "env.render (the video's frame)")
    t.wrap(WireInsertionEnv, "scene_state", "scene_state (the oracle's privileged state)")
    t.wrap(WireWorld, "reset", "world.reset (episode draw applied)")
    t.wrap(WireWorld, "_settle", "settle (150 x 1 ms damped physics)")
    t.wrap(WireWorld, "step", "physics (50 x 1 ms substeps + outcome checks)")
    t.wrap(mujoco, "mj_step", "mj_step")
    t.wrap(StereoCamera, "render_pair", "render stereo pair at 128 px")
    t.wrap(mujoco, "mjv_updateScene", "mjv_updateScene")
    t.wrap(mujoco, "mjr_render", "mjr_render")
    t.wrap(mujoco, "mjr_readPixels", "mjr_readPixels (waits for the rasteriser)")
    t.wrap(SensorModel, "capture", "sensor (exposure, white balance, noise)")
    t.wrap(StereoCamera, "downsample", "area-average to the image size")


def wrap_policy(t: Timers) -> None:
    from lerobot.processor.pipeline import DataProcessorPipeline

    from lerobot_lhi.policy.modeling_lhi import LHIPolicy

    t.wrap(DataProcessorPipeline, "__call__", "processor (pre / post)")
    t.wrap(LHIPolicy, "select_action", "select_action (inference, Algorithm 3)")
    t.wrap(LHIPolicy, "build_feature_cache", "stage-2 feature table (frozen extractor over the frames)")


def wrap_record(t: Timers) -> None:
    from lerobot.datasets import dataset_writer, image_writer
    from lerobot.envs import utils as env_utils

    from lerobot_lhi.operators.oracle import OracleOperator
    from lerobot_lhi.operators.watch import WatchOracle
    from lerobot_lhi.recording import episode, lhi, manual, record, sources, writer

    wrap_scene(t)
    wrap_policy(t)
    t.wrap(record, "record", "record()")
    t.wrap(lhi.LHI, "load", "load the weak model")
    t.wrap(sources.EnvSource, "open", "make the env")
    t.wrap(writer.DatasetRecorder, "__init__", "create the dataset")
    t.wrap(episode, "record_episode", "record_episode")
    t.wrap(OracleOperator, "act", "oracle.act")
    t.wrap(WatchOracle, "act", "watching oracle.act (LHI)")
    t.wrap(manual.Manual, "drive", "Algorithm 1 tick (rotation noise)")
    t.wrap(lhi.LHI, "drive", "Algorithm 2 tick")
    t.wrap(lhi.WeakPolicy, "__call__", "weak policy")
    t.wrap(env_utils, "preprocess_observation", "preprocess_observation")
    t.wrap(writer.DatasetRecorder, "add_frame", "writer.add_frame (queues the PNGs)")
    t.wrap(writer.DatasetRecorder, "save_episode", "writer.save_episode")
    t.wrap(writer.DatasetRecorder, "finalize", "writer.finalize")
    t.wrap(dataset_writer.DatasetWriter, "_wait_image_writer", "wait for the PNG writer threads")
    t.wrap(dataset_writer, "compute_episode_stats", "episode statistics")
    t.wrap(dataset_writer.DatasetWriter, "_save_episode_data", "parquet (PNGs embedded)")
    t.wrap(image_writer, "write_image", "write_image (PNG encode, writer threads)")


def wrap_train(t: Timers) -> None:
    import torch
    from accelerate.optimizer import AcceleratedOptimizer
    from datasets.features.image import Image
    from lerobot.datasets import dataset_reader
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.scripts import lerobot_train as lt

    from lerobot_lhi.policy.modeling_lhi import LHIPolicy

    wrap_policy(t)
    t.wrap(lt, "make_train_eval_datasets", "load the dataset")
    t.wrap(lt, "make_policy", "make the policy")
    t.wrap(lt, "make_pre_post_processors", "make the processors")
    t.wrap(lt, "make_optimizer_and_scheduler", "make the optimizer")
    t.wrap_generator(lt, "cycle", "next batch (DataLoader, 0 workers)")
    t.wrap(LeRobotDataset, "__getitem__", "__getitem__")
    t.wrap(Image, "decode_example", "PNG decode (PIL)")
    t.wrap(dataset_reader, "hf_transform_to_torch", "to tensors (CHW float)")
    t.wrap(lt, "update_policy", "update_policy")
    t.wrap(LHIPolicy, "forward", "forward")
    t.wrap(torch.Tensor, "backward", "backward")
    t.wrap(AcceleratedOptimizer, "step", "optimizer.step")
    t.wrap(lt, "save_checkpoint", "save_checkpoint")


def wrap_eval(t: Timers) -> None:
    from lerobot.scripts import lerobot_eval as le

    wrap_scene(t)
    wrap_policy(t)
    t.wrap(le, "make_env", "make the env")
    t.wrap(le, "make_policy", "make the policy")
    t.wrap(le, "make_pre_post_processors", "make the processors")
    t.wrap(le, "rollout", "rollout (one episode)")
    t.wrap(le, "preprocess_observation", "preprocess_observation")
    t.wrap(le, "write_video", "write_video (mp4, a thread per video)")
    t.wrap(le, "close_envs", "close the env")


WRAPS = {"record": wrap_record, "train": wrap_train, "eval": wrap_eval}


def child(kind: str, stats: Path, cmd: list[str]) -> None:
    """Run ``cmd`` (a pipeline command) through its console entry point in this process, ``kind``'s functions
    timed, and write the rows to ``stats``."""
    started = time.time()
    t = Timers()
    module, entry = ENTRIES[Path(cmd[0]).name]
    try:
        with t.span("import (the command's modules)"):
            importlib.import_module(module)
            if module == "lerobot_lhi.cli":
                from lerobot_lhi.cli import COMMANDS

                importlib.import_module(COMMANDS[cmd[1]][0])
        with t.span("register plugins (ours: policy, env, reading patches)"):
            from lerobot.utils.import_utils import register_third_party_plugins

            register_third_party_plugins()
        with t.span("import (modules the timers wrap)"):
            WRAPS[kind](t)
        sys.argv = [cmd[0], *cmd[1:]]
        with t.span("main"):
            getattr(importlib.import_module(module), entry)()
    finally:
        stats.write_text(
            json.dumps(
                {
                    "started": started,
                    "ended": time.time(),
                    "main_thread_cpu": time.thread_time(),
                    "rows": t.rows,
                    "series": t.series,
                }
            )
        )


# --------------------------------------------------------------------------------------------- the parent's runs
def pipeline_env(threads: int) -> dict[str, str]:
    """The environment ``Runner.run`` gives a command of a lane with ``threads`` torch threads."""
    from lerobot_lhi.lerobot_compat.reading import READING_PATCHES_ENV

    return {
        **os.environ,
        "HF_HUB_OFFLINE": "1",
        "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
        READING_PATCHES_ENV: "1",
        "OMP_NUM_THREADS": str(threads),
        "MKL_NUM_THREADS": str(threads),
        "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")])),
    }


def run_measured(argv: list[str], env: dict, log: Path) -> dict:
    """Run a process; its wall time and CPU time (user + system, every thread), from its own rusage."""
    with open(log, "w") as f:
        f.write(" ".join(argv) + "\n\n")
        f.flush()
        w = time.perf_counter()
        launched = time.time()
        proc = subprocess.Popen(argv, stdout=f, stderr=subprocess.STDOUT, env=env)
        _, status, usage = os.wait4(proc.pid, 0)
        proc.returncode = os.waitstatus_to_exitcode(status)
        wall = time.perf_counter() - w
    if proc.returncode:
        tail = "".join(log.read_text().splitlines(keepends=True)[-30:])
        raise RuntimeError(f"{argv[:3]} failed (exit {proc.returncode}); log {log}:\n{tail}")
    return {"wall": wall, "cpu": usage.ru_utime + usage.ru_stime, "launched": launched}


class Profile:
    """The profiled commands, built by the pipeline's own stages for ``preset`` in ``work``."""

    def __init__(self, work: Path, preset, threads: int):
        from lerobot_lhi.experiments.reproduce import Pipeline, ReproduceConfig

        self.work, self.threads = work, threads
        self.pipe = Pipeline(ReproduceConfig(preset="quick", output_dir=work / "run"), preset)
        self.captured: list[list[str]] = []
        # the stages hand their command to ``execute``: it is kept here and run by ``profile`` instead
        self.pipe.execute = lambda step, cmd: self.captured.append(cmd)
        self.results: dict[str, dict] = {}

    def built(self, stage_call) -> list[str]:
        """The command one stage call builds (the pipeline would run it as it is)."""
        self.captured.clear()
        stage_call()
        (cmd,) = self.captured
        return cmd

    def profile(self, name: str, kind: str, cmd: list[str]) -> dict:
        stats = self.work / f"{name.replace('/', '_')}.stats.json"
        argv = [
            sys.executable,
            str(Path(__file__).resolve()),
            "--child",
            kind,
            "--stats",
            str(stats),
            "--",
            *cmd,
        ]
        res = run_measured(argv, pipeline_env(self.threads), self.work / f"{name.replace('/', '_')}.log")
        res |= json.loads(stats.read_text())
        res["command"] = " ".join([Path(cmd[0]).name, *cmd[1:]])
        self.results[name] = res
        print(f"  {name}: {res['wall']:.1f} s wall, {res['cpu']:.1f} s CPU", file=sys.stderr)
        return res

    def in_process(self, name: str, fn, wraps) -> dict:
        """``fn()`` in this process (as the pipeline runs the validation pass), ``wraps(timers)`` timed."""
        t = Timers()
        wraps(t)
        w, c = time.perf_counter(), time.process_time()
        try:
            with (
                t.span("main"),
                contextlib.redirect_stdout(sys.stderr),
            ):  # its loaders print: stdout is the tables
                fn()
        finally:
            t.restore()
        res = {"wall": time.perf_counter() - w, "cpu": time.process_time() - c, "rows": t.rows}
        self.results[name] = res
        print(f"  {name}: {res['wall']:.1f} s wall, {res['cpu']:.1f} s CPU", file=sys.stderr)
        return res


def startup(work: Path, threads: int, repeats: int) -> dict:
    """A no-op run (``--help``) of each command the pipeline starts, and where its imports go."""
    bindir = Path(sys.executable).parent
    out = {}
    for name, args in (
        ("lerobot-train", ["--help"]),
        ("lerobot-eval", ["--help"]),
        ("lerobot-lhi record", ["--help"]),
    ):
        exe, *sub = name.split()
        runs = [
            run_measured([str(bindir / exe), *sub, *args], pipeline_env(threads), work / "help.log")
            for _ in range(repeats)
        ]
        module = ENTRIES[exe][0] if not sub else "lerobot_lhi.recording.record"
        code = (
            f"import {module}; from lerobot.utils.import_utils import register_third_party_plugins; "
            "register_third_party_plugins()"
        )
        proc = subprocess.run(
            [sys.executable, "-X", "importtime", "-c", code],
            env=pipeline_env(threads),
            capture_output=True,
            text=True,
            check=True,
        )
        by_package: dict[str, float] = defaultdict(float)
        for line in proc.stderr.splitlines():
            m = re.match(r"import time:\s+(\d+) \|\s+\d+ \|\s*(\S+)", line)
            if m:
                by_package[m.group(2).split(".")[0]] += int(m.group(1)) / 1e6
        out[name] = {
            "wall": sorted(r["wall"] for r in runs)[len(runs) // 2],
            "cpu": sorted(r["cpu"] for r in runs)[len(runs) // 2],
            "imports": dict(sorted(by_package.items(), key=lambda kv: -kv[1])),
        }
        print(
            f"  {name} --help: {out[name]['wall']:.1f} s wall, {out[name]['cpu']:.1f} s CPU", file=sys.stderr
        )
    return out


# ------------------------------------------------------------------------------------------------- the tables
def total(rows: dict, label: str, under: str = "") -> list[float]:
    """[calls, wall, cpu] of every row whose last call is ``label`` (inside a chain containing ``under``)."""
    acc = [0, 0.0, 0.0]
    for path, (n, w, c) in rows.items():
        parts = path.split("/")
        if parts[-1] == label and (not under or under in parts[:-1]):
            acc = [acc[0] + n, acc[1] + w, acc[2] + c]
    return acc


def tree_table(res: dict, unit: str, units: float, min_share: float = 0.002) -> str:
    """A process's rows as a nested table: a row's time includes the rows under it; ``rest`` is its own time
    outside the rows under it. ``units``: how many ``unit`` the process did (per-unit column)."""
    rows = res["rows"]
    wall = res.get("wall", 0.0)
    children: dict[str, list[str]] = defaultdict(list)
    for path in rows:
        parent = path.rpartition("/")[0]
        children[parent].append(path)
    lines = [
        f"| where (nested: a row includes the rows under it) | calls | wall s | CPU s | ms per {unit} | % of wall |",
        "|---|---|---|---|---|---|",
    ]

    def emit(path: str, depth: int) -> None:
        n, w, c = rows[path]
        if wall and w / wall < min_share:
            return
        label = path.rpartition("/")[2]
        lines.append(
            f"| {'· ' * depth}{label} | {n:g} | {w:.2f} | {c:.2f} | {1e3 * w / units:.2f} | {100 * w / wall:.1f} |"
        )
        kids = sorted(children.get(path, []), key=lambda p: -rows[p][1])
        for kid in kids:
            emit(kid, depth + 1)
        if kids:
            rw = w - sum(rows[k][1] for k in kids)
            rc = c - sum(rows[k][2] for k in kids)
            if wall and rw / wall >= min_share:
                lines.append(
                    f"| {'· ' * (depth + 1)}rest | | {rw:.2f} | {rc:.2f} | {1e3 * rw / units:.2f} | "
                    f"{100 * rw / wall:.1f} |"
                )

    for top in sorted(children[""], key=lambda p: (p.count("/"), -rows[p][1])):
        emit(top, 0)
    return "\n".join(lines)


def process_line(res: dict) -> str:
    """The process as a whole: wall and CPU from its rusage, and what its rows do not hold."""
    rows = res["rows"]
    inside = sum(w for p, (n, w, c) in rows.items() if "/" not in p and not p.startswith("write_"))
    threads_cpu = res["cpu"] - res.get("main_thread_cpu", res["cpu"])
    interp = res["started"] - res["launched"] if "started" in res else 0.0
    return (
        f"process: {res['wall']:.1f} s wall, {res['cpu']:.1f} s CPU (all threads; {threads_cpu:.1f} s of it "
        f"outside the main thread); interpreter start before the first line {interp:.2f} s, exit after the "
        f"last {res['wall'] - interp - inside:.2f} s"
    )


# labels of the work a process does per unit (episode, batch, checkpoint, frame encoded); the rest of its wall is
# its fixed cost: interpreter start, imports, plugins, set-up (env, dataset, policy, optimizer) and exit
WORK = (
    "record_episode",
    "writer.finalize",
    "rollout (one episode)",
    "next batch (DataLoader, 0 workers)",
    "update_policy",
    "save_checkpoint",
    "stage-2 feature table (frozen extractor over the frames)",
)


def fixed_s(res: dict) -> float:
    """A process's fixed cost (wall): what it spends outside its per-unit work (``WORK``)."""
    return res["wall"] - sum(total(res["rows"], label, "main")[1] for label in WORK)


def per(res: dict, label: str, n: float | None = None, under: str = "") -> float:
    """Wall seconds of ``label`` per call (or per ``n``)."""
    calls, wall, _ = total(res["rows"], label, under)
    return wall / (n if n is not None else max(1, calls))


def validation_model(v: dict, frames: float, checkpoints: int) -> float:
    """A validation pass over ``frames`` held-out frames and ``checkpoints`` checkpoints, from a profiled pass: the
    dataset opened once (its fixed part) + frames decoded once, then per checkpoint its load and its per-frame
    work (loss; stage 2's feature table too)."""
    n_ck, n_fr = total(v["rows"], "score_checkpoint")[0], v["frames"]
    read = total(v["rows"], "read the held-out frames")[1]
    decode = total(v["rows"], "PNG decode (PIL)")[1]
    per_frame_ck = (
        total(v["rows"], "loss over the held-out frames")[1]
        + total(v["rows"], "stage-2 feature table (frozen extractor over the frames)")[1]
    ) / (n_ck * n_fr)
    load = per(v, "load the checkpoint")
    return (read - decode) + decode / n_fr * frames + checkpoints * (load + per_frame_ck * frames)


def train_model(t: dict, steps: int, checkpoints: int, table_frames: float = 0.0) -> float:
    """A lerobot-train run of ``steps`` steps from a profiled one: its fixed cost, the steps (batch + update), the
    checkpoints, and stage 2's feature table over ``table_frames`` frames."""
    n = total(t["rows"], "update_policy")[0]
    step = (
        total(t["rows"], "update_policy")[1] + total(t["rows"], "next batch (DataLoader, 0 workers)")[1]
    ) / n
    table = total(t["rows"], "stage-2 feature table (frozen extractor over the frames)")
    table_per_frame = table[1] / t["table_frames"] if table[0] else 0.0
    return (
        fixed_s(t) + steps * step + checkpoints * per(t, "save_checkpoint") + table_frames * table_per_frame
    )


def report(r: dict, starts: dict, p, args, timer_us: float) -> str:
    """The tables of every profiled run (``r``: name -> run), of the scaled-down preset ``p``; ``timer_us``: what
    a wrapped call costs the timers."""
    out = [
        f"Timers: {timer_us:.1f} µs per wrapped call, inside the figures (the physics rows: 50 mj_step calls "
        "per control step).",
        "",
        "### Process start-up: a no-op run (`--help`) of each command the pipeline starts",
        "",
        "| command | wall s (median) | CPU s | import self-time by package (`python -X importtime`), s |",
        "|---|---|---|---|",
    ]
    for name, s in starts.items():
        top = ", ".join(f"{k} {v:.2f}" for k, v in list(s["imports"].items())[:7])
        out.append(f"| `{name} --help` | {s['wall']:.2f} | {s['cpu']:.2f} | {top} |")
    out.append("")

    def section(title: str, name: str, unit: str, units: float, note: str) -> None:
        res = r[name]
        out.extend([f"### {title}", ""])
        if "command" in res:
            out.extend([f"`{res['command']}`", "", process_line(res) + f"; fixed cost {fixed_s(res):.1f} s."])
        else:
            out.append(f"{res['wall']:.1f} s wall, {res['cpu']:.1f} s CPU, torch threads {res['threads']}.")
        out.extend(["", note, "", tree_table(res, unit, units), ""])

    for name, title in (
        ("record_manual_lab", "manual, lab"),
        ("record_lhi_lab", "LHI, lab, the CNN² run's checkpoint as the weak model"),
        ("record_manual_room", "manual, room, the no-wire pair recorded too"),
    ):
        if name in r:
            rows = r[name]["rows"]
            frames, eps = total(rows, "env.step")[0], total(rows, "record_episode")[0]
            ser = r[name].get("series", {})
            growth = (
                f" Per episode, first {GROWTH} against last {GROWTH}: {growth_text(ser, 'record_episode', 's')}; "
                f"its save: {growth_text(ser, 'writer.save_episode', 's')}."
                if len(ser.get("record_episode", ())) >= 2 * GROWTH
                else ""
            )
            section(
                f"Recording ({title}): {eps} episodes, {frames} frames",
                name,
                "frame",
                frames,
                f"{frames / eps:.1f} frames per episode; {1e3 * per(r[name], 'record_episode', frames):.1f} ms of "
                "the main thread per frame, the PNGs encoded by the writer's 2 threads beside it." + growth,
            )
    for name, title in (
        ("train_baseline", "Training, stage 1, baseline CNN"),
        ("train_proposed", "Training, stage 1, CNN²"),
        ("train_room_proposed+ref", "Training, stage 1, CNN² + no-wire images (room, 4 cameras)"),
        ("train_baseline+sub", "Training, stage 2, baseline + one-frame classifier"),
        ("train_proposed+sub", "Training, stage 2, CNN² + LSTM classifier"),
    ):
        if name in r:
            rows = r[name]["rows"]
            steps, saves = total(rows, "update_policy")[0], total(rows, "save_checkpoint")
            table = (
                f"; feature table over {r[name]['table_frames']} frames"
                if total(rows, "stage-2 feature table (frozen extractor over the frames)")[0]
                else ""
            )
            section(
                f"{title}: {steps} optimizer steps at batch {p.batch_size}, {saves[0]} checkpoints",
                name,
                "optimizer step",
                steps,
                f"{1e3 * saves[1] / max(1, saves[0]):.0f} ms per checkpoint saved{table}; a batch, first {GROWTH} "
                f"against last {GROWTH}: "
                f"{growth_text(r[name].get('series', {}), 'next batch (DataLoader, 0 workers)', 'ms', 1e3)}.",
            )
    for name in ("validate_baseline", "validate_proposed", "validate_baseline+sub", "validate_proposed+sub"):
        if name in r:
            cks = total(r[name]["rows"], "score_checkpoint")[0]
            section(
                f"Validation pass ({name.removeprefix('validate_')}): {cks} checkpoints, {r[name]['frames']} "
                "held-out frames, in the pipeline's own process",
                name,
                "checkpoint",
                cks,
                "`stages/validate.select_checkpoint`, as `train.run` calls it after lerobot-train.",
            )
    for name in ("eval_baseline", "eval_proposed+sub"):
        if name in r:
            rows = r[name]["rows"]
            steps, eps = total(rows, "env.step")[0], total(rows, "rollout (one episode)")[0]
            section(
                f"Evaluation ({name.removeprefix('eval_')}): {eps} episodes, {steps} control steps",
                name,
                "control step",
                steps,
                f"{steps / eps:.0f} steps per episode (a model of {p.stage1_steps} steps: its episodes run long); "
                f"{1e3 * per(r[name], 'rollout (one episode)', steps):.1f} ms per control step, "
                f"{per(r[name], 'env.reset'):.3f} s per reset.",
            )
    if any(k.startswith("pair_") for k in r):
        out.extend(
            [
                "### Two steps side by side (the pipeline's two lanes, one torch thread each)",
                "",
                pairs_table(r),
                "",
            ]
        )
    out.extend(["### Quick's training and recording steps, extrapolated", "", extrapolate(r, args), ""])
    out.extend(["### What computes nothing: estimated savings", "", savings(r, args)])
    return "\n".join(out)


GROWTH = 3  # calls averaged at each end of a series


def growth_text(series: dict, label: str, unit: str, scale: float = 1.0) -> str:
    """The mean of the first and of the last ``GROWTH`` calls of ``label``."""
    xs = series.get(label, [])
    if len(xs) < 2 * GROWTH:
        return "n/a"
    first, last = (scale * sum(part) / GROWTH for part in (xs[:GROWTH], xs[-GROWTH:]))
    return f"{first:.3g} → {last:.3g} {unit}"


def pairs_table(r: dict) -> str:
    """Per-unit costs of the runs started side by side against the same runs alone."""
    lines = [
        "| run | beside | alone | side by side | change |",
        "|---|---|---|---|---|",
    ]
    cases = (
        (
            "pair_eval/train_proposed",
            "train_proposed",
            "an evaluation",
            "update_policy",
            "ms per optimizer step",
        ),
        (
            "pair_eval/eval_proposed+sub",
            "eval_proposed+sub",
            "CNN² training",
            "rollout (one episode)",
            "ms per control step",
        ),
        (
            "pair_train/train_proposed",
            "train_proposed",
            "baseline training",
            "update_policy",
            "ms per optimizer step",
        ),
        (
            "pair_train/train_baseline",
            "train_baseline",
            "CNN² training",
            "update_policy",
            "ms per optimizer step",
        ),
    )
    for paired, alone, beside, label, unit in cases:
        if paired not in r or alone not in r:
            continue
        n = "env.step" if label.startswith("rollout") else label
        a = total(r[alone]["rows"], label)[1] / total(r[alone]["rows"], n)[0]
        b = total(r[paired]["rows"], label)[1] / total(r[paired]["rows"], n)[0]
        what = paired.split("/")[1].removeprefix("train_").removeprefix("eval_")
        lines.append(
            f"| {what} ({unit}) | {beside} | {1e3 * a:.1f} | {1e3 * b:.1f} | {100 * (b / a - 1):+.0f} % |"
        )
    return "\n".join(lines)


def plan(preset) -> tuple[list[str], list]:
    """A preset's steps and the evaluations they run, from the pipeline's own plan."""
    from lerobot_lhi.experiments.reproduce import Pipeline, ReproduceConfig

    with tempfile.TemporaryDirectory() as tmp:
        pipe = Pipeline(ReproduceConfig(preset="quick", output_dir=Path(tmp)), preset)
        steps = [n for n, _ in pipe.steps()]
        return steps, [ev for ev in pipe.evaluations() if f"eval_{ev.key}" in steps]


def extrapolate(r: dict, args) -> str:
    """Quick's recording and training steps from the profiled per-unit costs (one lane, an idle machine) against
    the times a real quick run measured (``--quick_timing``: two lanes, beside other jobs). "Compute" is the work
    no cut of what computes nothing can touch at the same budget and seeds: a recording's scene, renders, oracle and
    weak policy; a training run's forward, backward and optimizer steps and its stage-2 feature table."""
    from lerobot_lhi.experiments.plan import PRESETS
    from lerobot_lhi.experiments.stages.workspace import Workspace

    q = PRESETS["quick"]
    timing = json.loads(args.quick_timing.read_text())
    m_fpe = r["record_manual_lab"]["frames_per_episode"]
    m_val = Workspace.split(q.manual_episodes, 0.1)[1]
    l_val = Workspace.split(q.lhi_episodes, 0.1, 0.1)[1]
    val_frames, lval_frames = len(m_val) * m_fpe, len(l_val) * args.lhi_frames_per_episode
    table_frames = q.lhi_episodes * args.lhi_frames_per_episode  # every frame of the LHI set (see savings)
    core_labels = (
        "env.step",
        "env.reset",
        "Algorithm 1 tick (rotation noise)",
        "Algorithm 2 tick",
        "oracle.act",
    )

    def rec(name: str, frames: float) -> tuple[float, float]:
        res = r[name]
        n = total(res["rows"], "env.step")[0]
        core = sum(total(res["rows"], label)[1] for label in core_labels) / n
        return fixed_s(res) + frames * per(res, "record_episode", n), frames * core

    def trained(name: str, steps: int, table: float = 0.0) -> tuple[float, float]:
        t = r[name]
        feats = total(t["rows"], "stage-2 feature table (frozen extractor over the frames)")[1]
        core = steps * per(t, "update_policy") + (table * feats / t["table_frames"] if feats else 0.0)
        return train_model(t, steps, q.checkpoints, table), core

    rows = []  # (step names, what, extrapolated, compute, how many such steps quick runs)
    rows.append(
        (
            ["record_manual_lab"],
            f"{q.manual_episodes} episodes × {m_fpe:.1f} frames",
            *rec("record_manual_lab", q.manual_episodes * m_fpe),
            1,
        )
    )
    rows.append(
        (
            ["record_lhi_lab"],
            f"{q.lhi_episodes} episodes × {args.lhi_frames_per_episode:g} frames",
            *rec("record_lhi_lab", q.lhi_episodes * args.lhi_frames_per_episode),
            1,
        )
    )
    for name, steps_of in (("baseline", ["train_baseline"]), ("proposed", ["train_weak", "train_proposed"])):
        model, core = trained(f"train_{name}", q.stage1_steps)
        model += validation_model(r[f"validate_{name}"], val_frames, q.checkpoints)
        if name == "proposed":
            model += fixed_s(r["train_proposed"])  # the weak model's branch: a second process of the run
        what = f"{q.stage1_steps} steps, {q.checkpoints} checkpoints, validation on {val_frames:.0f} frames"
        rows.append((steps_of, what, model, core, q.train_seeds))
    for name in ("baseline+sub", "proposed+sub"):
        model, core = trained(f"train_{name}", q.stage2_steps, table_frames)
        model += validation_model(r[f"validate_{name}"], lval_frames, q.checkpoints)
        what = f"feature table over {table_frames:.0f} frames, {q.stage2_steps} steps, validation on {lval_frames:.0f} frames"
        rows.append(([f"train_{name}"], what, model, core, 1))
    lines = [
        "| step(s) | what | extrapolated: one lane, idle (s) | of it compute (s) | measured in quick (s) | measured / extrapolated |",
        "|---|---|---|---|---|---|",
    ]
    sums = [0.0, 0.0, 0.0]
    for names, what, model, core, copies in rows:
        measured = sum(timing.get(n, 0.0) for n in names)
        lines.append(
            f"| {' + '.join(names)} | {what} | {model:.0f} | {core:.0f} | {measured:.0f} | {measured / model:.1f} |"
        )
        # a replica: the same command but for its seed (the CNN² replicas without the weak model's branch)
        replicas = [f"{n}_seed{i}" for i in range(1, copies) for n in names if n != "train_weak"]
        extra = (copies - 1) * (model - (fixed_s(r["train_proposed"]) if "train_weak" in names else 0.0))
        sums = [
            sums[0] + model + extra,
            sums[1] + core * copies,
            sums[2] + measured + sum(timing.get(n, 0.0) for n in replicas),
        ]
    lines.append(
        f"| **quick's 2 recording + 9 training steps** (replicas as their replica 0) | | {sums[0] / 60:.1f} min | "
        f"{sums[1] / 60:.1f} min | {sums[2] / 60:.1f} min | {sums[2] / sums[0]:.1f} |"
    )
    return "\n".join(lines)


def savings(r: dict, args) -> str:
    """Each thing that computes nothing: its unit cost measured here, times how often quick's lab steps (Tables
    1-3) and its room steps (Table 4) pay for it."""
    from lerobot_lhi.experiments.plan import EVAL_SEED, PRESETS, VAL_SEED
    from lerobot_lhi.experiments.stages.workspace import Workspace

    q = replace(PRESETS["quick"], conditions=("lab",))
    q_steps, q_evs = plan(q)
    f_steps, f_evs = plan(PRESETS["quick"])
    t4_steps = [s for s in f_steps if s not in q_steps]
    t4_evs = [ev for ev in f_evs if ev not in q_evs]
    lines = [
        f"| what computes nothing | unit: wall s (measured here) | quick's {len(q_steps)} steps: units, min | Table 4's "
        f"{len(t4_steps)} steps: units, min | how it could go |",
        "|---|---|---|---|---|",
    ]
    sums = [0.0, 0.0]

    def row(what: str, unit: str, cost: float, n_q: float, n_t4: float, how: str, seconds=None) -> None:
        """``seconds``: (quick's, Table 4's) where the units do not all cost ``cost``."""
        q_s, t4_s = seconds or (cost * n_q, cost * n_t4)
        sums[0] += q_s
        sums[1] += t4_s
        lines.append(
            f"| {what} | {unit}: {cost:.3g} | {n_q:.0f}, {q_s / 60:.1f} | {n_t4:.0f}, {t4_s / 60:.1f} | {how} |"
        )

    ev = r["eval_baseline"]

    def per_ck(evs) -> int:
        """Evaluations beyond the first of their checkpoint."""
        return len(evs) - len({e.run for e in evs})

    row(
        "a lerobot-eval process per evaluation: the threshold sweep and its selected run (5 per stage-2 "
        "checkpoint), Table 4's 3 lightings per checkpoint",
        "fixed cost of an eval process (start-up, set-up, exit)",
        fixed_s(ev),
        per_ck(q_evs),
        per_ck(t4_evs),
        f"one process per checkpoint: {len({e.run for e in q_evs})} instead of {len(q_evs)} in quick, "
        f"{len({e.run for e in t4_evs})} instead of {len(t4_evs)} in Table 4",
    )
    l_val = Workspace.split(q.lhi_episodes, 0.1, 0.1)[1]
    lval_frames = len(l_val) * args.lhi_frames_per_episode

    def stage2_redo(name: str) -> float:
        """Seconds per held-out frame and checkpoint a stage-2 validation pass spends on the frozen extractor: the
        LSTM's feature table and the loss (whose first batch the table check encodes again; the one-frame
        classifier's loss runs the extractor on every frame; the heads themselves are a few ms)."""
        v = r[f"validate_{name}"]
        n_ck = total(v["rows"], "score_checkpoint")[0]
        work = total(v["rows"], "stage-2 feature table (frozen extractor over the frames)")[1]
        work += total(v["rows"], "loss over the held-out frames")[1]
        return work / (n_ck * v["frames"])

    redo = {s: stage2_redo(s) for s in ("baseline+sub", "proposed+sub")}
    frames_redo = (q.checkpoints - 1) * lval_frames  # per stage-2 run
    q_runs = [s.removeprefix("train_") for s in q_steps if s.removeprefix("train_") in redo]
    t4_runs = [s for s in t4_steps if s.startswith("train_") and s.endswith("+sub")]
    refs = r.get("train_room_proposed+ref")
    refs_ratio = per(refs, "forward") / per(r["train_proposed"], "forward") if refs else 1.0
    row(
        "stage-2 validation: the frozen extractor's features of the held-out frames, computed again for every "
        f"checkpoint ({q.checkpoints - 1} of {q.checkpoints} times for nothing; {lval_frames:.0f} frames per run; "
        "the LSTM's table check encodes its first batch once more)",
        f"a frame's features at CNN² (baseline: {redo['baseline+sub']:.3g}; Table 4's 4 cameras: x{refs_ratio:.2f})",
        redo["proposed+sub"],
        frames_redo * len(q_runs),
        frames_redo * len(t4_runs),
        "compute them once per run and score every checkpoint's heads on them",
        (
            frames_redo * sum(redo[run] for run in q_runs),
            frames_redo * len(t4_runs) * redo["proposed+sub"] * refs_ratio,
        ),
    )

    def table_per_frame(name: str) -> float:
        t = r[f"train_{name}"]
        return (
            total(t["rows"], "stage-2 feature table (frozen extractor over the frames)")[1]
            / t["table_frames"]
        )

    l_train = Workspace.split(q.lhi_episodes, 0.1, 0.1)[0]
    unread = (q.lhi_episodes - len(l_train)) * args.lhi_frames_per_episode  # per stage-2 run
    row(
        "stage-2 training: the feature table encodes every frame of the LHI set, its validation and test "
        f"episodes too ({q.lhi_episodes - len(l_train)} of {q.lhi_episodes}; the run reads only its "
        "`--dataset.episodes`)",
        f"a frame encoded, 1 thread, CNN² (baseline: {table_per_frame('baseline+sub'):.3g})",
        table_per_frame("proposed+sub"),
        unread * len(q_runs),
        unread * len(t4_runs),
        "encode only the run's training episodes (feature_table.open_dataset opens the whole dataset)",
        (
            unread * sum(table_per_frame(run) for run in q_runs),
            unread * len(t4_runs) * table_per_frame("proposed+sub") * refs_ratio,
        ),
    )
    tr = r["train_proposed"]
    decode = per(tr, "__getitem__", total(tr["rows"], "update_policy")[0] * q.batch_size)
    m_train = Workspace.split(q.manual_episodes, 0.1)[0]
    distinct = len(m_train) * r["record_manual_lab"]["frames_per_episode"]
    again = max(0.0, q.stage1_steps * q.batch_size - distinct)
    stage1_q = [s for s in q_steps if s.startswith("train_") and "+sub" not in s and not s.endswith("weak")]
    stage1_t4 = [s for s in t4_steps if s.startswith("train_") and "+sub" not in s and not s.endswith("weak")]
    t4_decode = sum(2 if "+ref" in s else 1 for s in stage1_t4)  # 4 cameras read: twice the PNGs
    row(
        "stage 1: the same PNG frames decoded again every epoch (2.5 epochs of 9 600 samples)",
        "a sample read and decoded (2 cameras)",
        decode,
        again * len(stage1_q),
        again * t4_decode,
        f"decode a run's ~{distinct:.0f} training frames once (~{distinct * 2 * 3 * 128 * 128 / 2**20:.0f} MiB "
        "as uint8) and index them",
    )
    tr_fixed = fixed_s(tr)
    row(
        "the CNN² run's second lerobot-train start-up (stopped at the weak model's epoch, resumed)",
        "fixed cost of a train process",
        tr_fixed,
        sum(s.endswith("weak") for s in q_steps),
        sum(s.endswith("weak") for s in t4_steps),
        "kept: the LHI set records while the CNN² run goes on",
    )

    def n_reset(evs) -> int:
        """Resets of a seed some earlier evaluation of the plan reset already (same condition and lighting)."""
        seen, again = set(), 0
        for e in evs:
            n, first = (q.val_episodes, VAL_SEED) if e.validation else (q.eval_episodes, EVAL_SEED)
            key = (e.condition, e.lighting, first)
            again += n if key in seen else 0
            seen.add(key)
        return again

    row(
        "env.reset of the same seed in every evaluation (its draw, the 150 ms settle, its first render)",
        "a reset",
        per(ev, "env.reset"),
        n_reset(q_evs),
        n_reset(t4_evs),
        "cache the settled state per (condition, lighting, seed): too small to matter",
    )

    def episodes(evs) -> int:
        return sum(q.val_episodes if e.validation else q.eval_episodes for e in evs)

    row(
        "the reset lerobot-eval's vector env does when an episode ends (SAME_STEP autoreset: an unseeded episode "
        "never stepped; 2 resets per episode here)",
        "a reset",
        per(ev, "env.reset"),
        episodes(q_evs),
        episodes(t4_evs),
        "lerobot's FreezeAfterEpisodeEnd around our vector env, or autoreset off for a batch of one: too small "
        "to matter",
    )
    vid = total(ev["rows"], "write_video (mp4, a thread per video)")
    frames_per_video = total(ev["rows"], "env.render (the video's frame)")[0] / max(1, vid[0])
    per_frame = (
        vid[1] / max(1, vid[0]) + per(ev, "env.render (the video's frame)") * frames_per_video
    ) / frames_per_video

    def unkept(evs) -> int:
        """Videos written that the report does not keep."""
        written = sum(
            min(RENDERED_PER_EVAL, q.val_episodes if e.validation else q.eval_episodes) for e in evs
        )
        return written - sum(0 if e.validation else q.videos for e in evs)

    row(
        f"rollout videos written and dropped (lerobot-eval writes {RENDERED_PER_EVAL} per evaluation; the report "
        f"keeps {q.videos} per evaluation, none of a sweep)",
        "a 40-frame video (frames + encoding)",
        40 * per_frame,
        unkept(q_evs),
        unkept(t4_evs),
        "an option of lerobot-eval for the videos rendered (max_episodes_rendered is fixed at 10): too small to matter",
    )
    lines.append(f"| **sum** | | {sums[0] / 60:.1f} min | {sums[1] / 60:.1f} min | |")
    return "\n".join(lines)


# ------------------------------------------------------------------------------------------------------ the plan
def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--child", choices=list(WRAPS), help=argparse.SUPPRESS)
    ap.add_argument("--stats", type=Path, help=argparse.SUPPRESS)
    ap.add_argument(
        "--episodes", type=int, default=3, help="manual episodes recorded per condition (last held out)"
    )
    ap.add_argument(
        "--lhi_episodes", type=int, default=3, help="LHI episodes (1 trains, 1 validates, 1 tests)"
    )
    ap.add_argument("--train_steps", type=int, default=20, help="optimizer steps per training run")
    ap.add_argument("--eval_episodes", type=int, default=3)
    ap.add_argument("--help_runs", type=int, default=3, help="no-op runs per command (the median is printed)")
    ap.add_argument(
        "--no_room", action="store_true", help="skip the room (Table 4's 4-camera recording and model)"
    )
    ap.add_argument("--no_pair", action="store_true", help="skip the two steps run side by side")
    ap.add_argument(
        "--lhi_frames_per_episode",
        type=float,
        default=52.5,
        help="a quick LHI episode's frames, for the extrapolation (2026-12-20 quick: Table 2's 210 test frames "
        "over its 4 test episodes; the weak model here is weaker, its episodes longer)",
    )
    ap.add_argument(
        "--work", type=Path, default=None, help="keep the runs here (default: a temporary folder)"
    )
    ap.add_argument("--json", type=Path, default=None, help="write every row here too")
    ap.add_argument(
        "--report_from",
        type=Path,
        default=None,
        help="print the tables of a --json of an earlier run (same sizes)",
    )
    ap.add_argument(
        "--quick_timing", type=Path, default=REPO / "docs/results/quick-2026-12-20-epyc-timing.json"
    )
    args, rest = ap.parse_known_args()
    if args.child:
        return child(args.child, args.stats, rest[1:] if rest[:1] == ["--"] else rest)

    import torch

    from lerobot_lhi.experiments.plan import PRESETS, STAGE1, STAGE2, Evaluation
    from lerobot_lhi.experiments.reproduce import ReproduceConfig
    from lerobot_lhi.experiments.stages import evaluate, record, train, validate

    lanes = ReproduceConfig.parallel_runs
    threads = max(1, (os.cpu_count() or 1) // lanes) if lanes > 1 else (os.cpu_count() or 1)
    preset = replace(
        PRESETS["quick"],
        manual_episodes=args.episodes,
        lhi_episodes=args.lhi_episodes,
        stage1_steps=args.train_steps,
        stage2_steps=args.train_steps,
        eval_episodes=args.eval_episodes,
        val_episodes=args.eval_episodes,
        checkpoints=2,
    )
    if args.report_from:
        saved = json.loads(args.report_from.read_text())
        timer_us = saved.get("timer_overhead_us") or overhead_us()
        return print(report(saved["runs"], saved["startup"], preset, args, timer_us))
    work = args.work or Path(tempfile.mkdtemp(prefix="profile_steps_"))
    work.mkdir(parents=True, exist_ok=True)
    prof = Profile(work, preset, threads)
    pipe = prof.pipe
    print(f"profiling in {work} ({threads} torch thread(s) per command)", file=sys.stderr)

    starts = startup(work, threads, args.help_runs)

    m_train, m_val = pipe.split(preset.manual_episodes, 0.1)[:2]
    l_train, l_val, _ = pipe.split(preset.lhi_episodes, 0.1, 0.1)

    def recorded(name: str, mode: str, cond: str, n: int, seed: int, policy=None) -> None:
        res = prof.profile(
            name, "record", prof.built(lambda: record.run(pipe, mode, cond, n, seed, policy_path=policy))
        )
        res["frames_per_episode"] = (
            total(res["rows"], "env.step")[0] / total(res["rows"], "record_episode")[0]
        )

    def trained(run: str, stage_call, dataset: str, val_eps: list[int] | None) -> None:
        res = prof.profile(f"train_{run}", "train", prof.built(stage_call))
        from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

        meta = LeRobotDatasetMetadata(f"local/lhi_{dataset}", root=pipe.dataset(dataset))
        # stage 2's feature table encodes every frame of the dataset (feature_table.open_dataset reads them all)
        res["table_frames"] = int(meta.total_frames)
        if val_eps is None:
            return
        from datasets.features.image import Image

        from lerobot_lhi.policy import validate as pv
        from lerobot_lhi.policy.modeling_lhi import LHIPolicy

        def wraps(t: Timers) -> None:
            t.wrap(pv, "select_best", "select_best")
            t.wrap(pv, "load_batches", "read the held-out frames")
            t.wrap(Image, "decode_example", "PNG decode (PIL)")
            t.wrap(pv, "score_checkpoint", "score_checkpoint")
            t.wrap(LHIPolicy, "from_pretrained", "load the checkpoint")
            t.wrap(
                LHIPolicy, "build_feature_cache", "stage-2 feature table (frozen extractor over the frames)"
            )
            t.wrap(LHIPolicy, "loss_terms", "loss over the held-out frames")

        v = prof.in_process(
            f"validate_{run}",
            lambda: validate.select_checkpoint(pipe, pipe.out / "train" / run, dataset, val_eps),
            wraps,
        )
        v["threads"] = torch.get_num_threads()
        sel = json.loads((pipe.out / "train" / run / "selected.json").read_text())
        v["frames"] = sel["scores"][0]["n_frames"]

    seed = pipe.manual_seed("lab")
    recorded("record_manual_lab", "manual", "lab", preset.manual_episodes, seed)
    lab = {v.name: v for v in STAGE1 if v.condition == "lab"}
    for name in ("baseline", "proposed"):
        v = lab[name]
        trained(
            v.run,
            lambda v=v: train.run(pipe, v.run, "manual_lab", m_train, v.steps(preset), pipe._stage1_args(v)),
            "manual_lab",
            m_val,
        )
    recorded("record_lhi_lab", "lhi", "lab", preset.lhi_episodes, seed + 50_000, pipe.checkpoint("proposed"))
    for v in (v for v in STAGE2 if v.condition == "lab"):
        trained(
            v.run,
            lambda v=v: train.run(
                pipe, v.run, "lhi_lab", l_train, preset.stage2_steps, pipe._stage2_args(v, v.base)
            ),
            "lhi_lab",
            l_val,
        )
    evals = {
        "eval_baseline": Evaluation("baseline", "baseline", "lab", "curtain"),
        "eval_proposed+sub": Evaluation(
            "proposed+sub", "proposed+sub", "lab", "curtain", preset.table4_threshold, validation=True
        ),
    }
    for name, ev in evals.items():
        prof.profile(name, "eval", prof.built(lambda ev=ev: evaluate.run(pipe, ev)))
    if not args.no_pair:  # the pipeline's two lanes: two steps side by side, one torch thread each
        cnn, cnn2 = lab["baseline"], lab["proposed"]

        def stage1(run: str, v) -> list[str]:
            return prof.built(
                lambda: train.run(pipe, run, "manual_lab", m_train, v.steps(preset), pipe._stage1_args(v))
            )

        for pair in (
            [
                ("pair_eval/train_proposed", "train", stage1("proposed_pair", cnn2)),
                (
                    "pair_eval/eval_proposed+sub",
                    "eval",
                    prof.built(lambda: evaluate.run(pipe, evals["eval_proposed+sub"])),
                ),
            ],
            [
                ("pair_train/train_proposed", "train", stage1("proposed_pair2", cnn2)),
                ("pair_train/train_baseline", "train", stage1("baseline_pair2", cnn)),
            ],
        ):
            with ThreadPoolExecutor(2) as pool:
                list(pool.map(lambda job: prof.profile(*job), pair))
    if not args.no_room:
        room_seed = pipe.manual_seed("room")
        recorded("record_manual_room", "manual", "room", preset.manual_episodes, room_seed)
        v = next(v for v in STAGE1 if v.run == "room_proposed+ref")
        trained(
            v.run,
            lambda: train.run(pipe, v.run, "manual_room", m_train, v.steps(preset), pipe._stage1_args(v)),
            "manual_room",
            None,
        )

    timer_us = overhead_us()
    print(report(prof.results, starts, preset, args, timer_us))
    if args.json:
        saved = {"startup": starts, "runs": prof.results, "timer_overhead_us": timer_us}
        args.json.write_text(json.dumps(saved, indent=1))


if __name__ == "__main__":
    main()
