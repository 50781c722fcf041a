"""Inference cost of trained checkpoints, any LeRobot policy: milliseconds per control step at batch 1.

One control step is what ``lerobot-eval`` does each tick: preprocessor -> ``select_action`` -> postprocessor, on one
observation shaped as the checkpoint's ``input_features`` say. Chunking policies pay for a new chunk only when their
action queue runs dry (Diffusion every ``n_action_steps``), so the mean over consecutive steps is the per-step cost a
control loop sees; the max is its worst tick. The reproduction runs it in a process of its own, one torch thread:

    python -m lerobot_lhi.experiments.latency OUT.json NAME=CHECKPOINT [NAME=CHECKPOINT ...]
"""

from __future__ import annotations

import json
import statistics
import sys
import time
from pathlib import Path

import torch

from lerobot_lhi.errors import UserError, check_checkpoint, run_main

STEPS = 40  # timed control steps per checkpoint (after WARMUP), enough for 10 of Diffusion's 4-step chunks
WARMUP = 4


@torch.no_grad()
def control_step_ms(checkpoint: str | Path, steps: int = STEPS, seed: int = 0, device: str = "cpu") -> dict:
    """Per-step wall time (ms) of ``steps`` consecutive control steps of one episode, after ``WARMUP`` untimed ones.
    The observations are seeded noise of the checkpoint's input shapes: a network's arithmetic does not depend on
    pixel values."""
    from lerobot.configs.types import FeatureType

    from lerobot_lhi.policy.validate import load_policy

    policy, pre, post = load_policy(checkpoint, device)
    g = torch.Generator().manual_seed(seed)

    def observation() -> dict:
        return {
            k: (
                torch.rand(f.shape, generator=g)
                if f.type is FeatureType.VISUAL
                else torch.randn(f.shape, generator=g)
            )
            for k, f in policy.config.input_features.items()
        }

    policy.reset()
    times = []
    for i in range(WARMUP + steps):
        obs = observation()
        t0 = time.perf_counter()
        post(policy.select_action(pre(obs)))
        if i >= WARMUP:
            times.append(1000 * (time.perf_counter() - t0))
    return {
        "checkpoint": str(checkpoint),
        "mean_ms": statistics.fmean(times),
        "median_ms": statistics.median(times),
        "max_ms": max(times),
        "steps": steps,
        "threads": torch.get_num_threads(),
    }


def main(argv: list[str] | None = None) -> dict:
    args = sys.argv[1:] if argv is None else argv
    if len(args) < 2 or not all("=" in a for a in args[1:]):
        raise UserError("arguments", " ".join(args), "OUT.json NAME=CHECKPOINT [NAME=CHECKPOINT ...]")
    out, runs = Path(args[0]), dict(a.split("=", 1) for a in args[1:])
    for name, ck in runs.items():
        check_checkpoint(ck, name)
    torch.set_num_threads(1)  # one core per control loop, whatever OMP_NUM_THREADS says
    result = {name: control_step_ms(ck) for name, ck in runs.items()}
    out.write_text(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    run_main("python -m lerobot_lhi.experiments.latency", main, sys.argv[1:])
