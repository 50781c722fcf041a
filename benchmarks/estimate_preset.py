"""A preset's wall time from measured step times: ``lerobot-lhi reproduce``'s own plan and scheduling rule, replayed
on a clock instead of run.

    .venv/bin/python benchmarks/estimate_preset.py --preset=standard outputs/standard/timing.json [more timing.json]

Each step takes the seconds a ``timing.json`` measured for it (the last file that has it wins); the replay starts
steps exactly as ``Pipeline.schedule`` does (up to ``--parallel_runs`` at once, the earliest ready step of the plan
first, a step ready when none of its ``needs`` is still to run). A step no file measured takes the time of a
stand-in (``stand_in``), tried in turn until one was measured: a training replica's step (``train_baseline_seed1``,
``eval_baseline_curtain_None_seed2``) its replica 0's, the same command but for the seed; a randomized twin's step
of the robustness step (``record_manual_lab_rand``, ``train_proposed+sub_rand``) its nominal twin's, the same
command on a set of the same seeds and size; a robustness cell (``robust_baseline_rand_lighting_2_seed1``) its model
replica's table evaluation, the same lerobot-eval on the same seeds but for the factor (a factor that makes
episodes fail makes them longer, to the timeout: that part is not in the estimate). Prints the makespan, the steps
summed, how many steps took a stand-in's time, and the steps with none measured (counted as 0 s, and named, so the
estimate says what it leaves out). Measured step times already include running beside another step, as the
pipeline runs them. ``--train_seeds`` replays the preset with another replica count.
"""

from __future__ import annotations

import argparse
import heapq
import json
import re
import tempfile
from collections.abc import Callable
from pathlib import Path

from lerobot_lhi.experiments.plan import EVERY_RUN, PRESETS, RAND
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


def stand_in(pipe: Pipeline) -> Callable[[str], str | None]:
    """The step whose time a step not measured takes (see the module's docstring), or None."""
    table_eval = {
        (ev.variant, ev.replica): f"eval_{ev.key}" for ev in pipe.evaluations() if not ev.validation
    }
    cells = {c.step: table_eval.get((c.label.removesuffix(RAND), c.replica)) for c in pipe.robust_cells()}

    def of(name: str) -> str | None:
        if name in cells:
            return cells[name]
        if RAND in name:
            return name.replace(RAND, "", 1)
        base = re.sub(r"_seed\d+$", "", name)
        return base if base != name else None

    return of


def step_times(pipe: Pipeline, measured: dict[str, float]) -> tuple[dict[str, float], dict[str, str]]:
    """Each step of ``pipe``'s plan that ``measured`` or a stand-in's measurement times, and the stand-in each
    step not measured took its time from."""
    of, seconds, stood_in = stand_in(pipe), dict(measured), {}
    for name in (n for n, _ in pipe.steps() if n not in measured):
        other = of(name)
        while other is not None and other not in measured:
            other = of(other)
        if other is not None:
            seconds[name], stood_in[name] = measured[other], other
    return seconds, stood_in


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
    seconds, stood_in = step_times(pipe, seconds)
    missing = [n for n in order if n not in seconds and n not in EVERY_RUN]
    wall = replay(order, pipe.needs, seconds, args.parallel_runs)
    total = sum(seconds.get(n, 0.0) for n in order)
    print(
        f"preset {args.preset}: {len(order)} steps, {len(order) - len(missing)} timed "
        f"({len(stood_in)} of them by a stand-in's time)"
    )
    print(f"steps summed: {total / 60:.1f} min; replayed on {args.parallel_runs} lanes: {wall / 60:.1f} min")
    if missing:
        print("not measured (counted as 0 s):", ", ".join(missing))


if __name__ == "__main__":
    main()
