"""A preset's wall time from measured step times: ``lerobot-lhi reproduce``'s own plan and scheduling rule, replayed
on a clock instead of run.

    .venv/bin/python benchmarks/estimate_preset.py --preset=standard outputs/standard/timing.json [more timing.json]

Each step takes the seconds a ``timing.json`` measured for it (the last file that has it wins); the replay starts
steps exactly as ``Pipeline.schedule`` does (up to ``--parallel_runs`` at once, the earliest ready step of the plan
first, a step ready when none of its ``needs`` is still to run). A training replica's step (``train_baseline_seed1``,
``eval_baseline_curtain_None_seed2``) no file measured takes its replica 0's time: the same command but for the
seed. Prints the makespan, the steps summed, and the steps no file measured (counted as 0 s, and named, so the
estimate says what it leaves out). Measured step times already include running beside another step, as the
pipeline runs them. ``--train_seeds`` replays the preset with another replica count.
"""

from __future__ import annotations

import argparse
import heapq
import json
import re
import tempfile
from pathlib import Path

from lerobot_lhi.experiments.plan import EVERY_RUN, PRESETS
from lerobot_lhi.experiments.reproduce import Pipeline, ReproduceConfig


def replay(
    order: list[str], needs: dict[str, tuple[str, ...]], seconds: dict[str, float], lanes: int
) -> float:
    """The makespan of ``order`` under the pipeline's rule, each step lasting ``seconds[step]``."""
    pending, running, clock = list(order), [], 0.0  # running: heap of (end time, step)

    def ready(name: str) -> bool:
        wait_for = needs.get(name, order[: order.index(name)])
        return not set(wait_for) & (set(pending) | {n for _, n in running})

    while pending or running:
        while len(running) < lanes and (start := next(filter(ready, pending), None)):
            pending.remove(start)
            heapq.heappush(running, (clock + seconds.get(start, 0.0), start))
        if not running:
            raise RuntimeError(f"steps {pending} wait for steps that are not in the plan")
        clock, _ = heapq.heappop(running)
    return clock


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("timing", nargs="+", type=Path, help="timing.json files of runs of this preset")
    ap.add_argument("--preset", default="standard", choices=list(PRESETS))
    ap.add_argument("--parallel_runs", type=int, default=2)
    ap.add_argument("--train_seeds", type=int, default=None, help="training replicas (default: the preset's)")
    args = ap.parse_args()
    seconds: dict[str, float] = {}
    for path in args.timing:
        seconds.update(json.loads(path.read_text()))
    with tempfile.TemporaryDirectory() as tmp:
        pipe = Pipeline(
            ReproduceConfig(preset=args.preset, output_dir=Path(tmp), train_seeds=args.train_seeds)
        )
        order = [name for name, _ in pipe.steps()]
    for name in order:  # a replica not measured: its replica 0's time
        if name not in seconds and (base := re.sub(r"_seed\d+$", "", name)) in seconds:
            seconds[name] = seconds[base]
    missing = [n for n in order if n not in seconds and n not in EVERY_RUN]
    wall = replay(order, pipe.needs, seconds, args.parallel_runs)
    total = sum(seconds.get(n, 0.0) for n in order)
    print(f"preset {args.preset}: {len(order)} steps, {len(order) - len(missing)} measured")
    print(f"steps summed: {total / 60:.1f} min; replayed on {args.parallel_runs} lanes: {wall / 60:.1f} min")
    if missing:
        print("not measured (counted as 0 s):", ", ".join(missing))


if __name__ == "__main__":
    main()
