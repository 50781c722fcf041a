"""Scene benchmark, per condition (lab, room): control steps/s with and without stereo rendering, render ms per
stereo pair, oracle episodes/min, oracle / human-like / blind success per lighting preset; wall and CPU time (these
machines are shared: CPU time is the steadier figure).

    MUJOCO_GL=egl OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_scene.py [--episodes 100] [--quick]
"""

from __future__ import annotations

import argparse
import collections
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from lerobot_lhi.env.gym_env import WireInsertionEnv  # noqa: E402
from lerobot_lhi.operators.oracle import OracleOperator  # noqa: E402
from lerobot_lhi.operators.rollout import run_episode  # noqa: E402
from lerobot_lhi.scene.world import CONDITIONS, ROOM_PRESETS  # noqa: E402


class Clock:
    def __enter__(self):
        self.w, self.c = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc):
        self.wall, self.cpu = time.perf_counter() - self.w, time.process_time() - self.c


def rollouts(env, op, seeds):
    with Clock() as t:
        results = [run_episode(env, op, seed=s) for s in seeds]
    steps = sum(r["steps"] for r in results)
    return results, steps, t


def line(name, n_ep, steps, t):
    print(
        f"{name:<34} {n_ep:4d} ep {steps:6d} steps | {steps / t.wall:7.1f} steps/s wall {steps / t.cpu:7.1f} /CPU-s"
        f" | {n_ep / t.wall * 60:6.1f} ep/min wall {n_ep / t.cpu * 60:6.1f} /CPU-min"
        f" | wall {t.wall:6.2f} s CPU {t.cpu:6.2f} s"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=100, help="seeded oracle episodes per lighting preset")
    ap.add_argument("--timing_episodes", type=int, default=30)
    ap.add_argument("--quick", action="store_true", help="10 episodes per preset, 10 timing episodes")
    ap.add_argument(
        "--headless", action="store_true", help="success runs without rendering (the oracle never looks)"
    )
    args = ap.parse_args()
    if args.quick:
        args.episodes, args.timing_episodes = 10, 10
    seeds = range(args.timing_episodes)
    print(
        f"cpus={os.cpu_count()} load={os.getloadavg()[0]:.2f}  (20 Hz control, 50 x 1 ms substeps, 128 px per eye)"
    )

    # rendering cost alone (the camera's sensor model included)
    env = WireInsertionEnv(image_size=128, render_size=128)
    env.reset(seed=0)
    n = 200
    with Clock() as t:
        for _ in range(n):
            env.camera.render_pair(env.world.data)
    print(
        f"render: {t.wall / n * 1e3:.2f} ms wall / {t.cpu / n * 1e3:.2f} ms CPU per stereo pair (2 x 128 px + sensor)"
    )

    # why 128 px: how much of the 0.8 mm wire survives per image size
    wire_visibility()

    for cond in CONDITIONS:
        headless = WireInsertionEnv(render_images=False, condition=cond)
        _, steps, t = rollouts(headless, OracleOperator(), seeds)
        line(f"{cond}: oracle, no rendering", len(seeds), steps, t)
        rendered = WireInsertionEnv(condition=cond)
        _, steps, t = rollouts(rendered, OracleOperator(), seeds)
        line(f"{cond}: oracle, stereo + reference", len(seeds), steps, t)
        rendered.close()

    # success: run each preset's own episodes (its own seeded draws)
    print(
        f"\nsuccess over seeds 0..{args.episodes - 1} ({'physics only' if args.headless else 'oracle with stereo + reference rendering'}):"
    )
    for cond in CONDITIONS:
        lights = ("curtain",) if cond == "lab" else (*ROOM_PRESETS, "mixed")
        for mode, kwargs in (
            ("oracle", {}),
            ("human-like", {"human_like": True}),
            ("blind", {"blind": True}),
        ):
            for preset in lights if mode == "oracle" else lights[:1]:
                e = WireInsertionEnv(
                    render_images=not args.headless and mode == "oracle", lighting=preset, condition=cond
                )
                results, steps, t = rollouts(e, OracleOperator(**kwargs), range(args.episodes))
                ok = sum(r["success"] for r in results)
                fails = collections.Counter(str(r["failure"]) for r in results if not r["success"])
                bend = np.mean([r["max_bend_deg"] for r in results if r["success"]] or [np.nan])
                print(
                    f"  {cond:<4} {mode:<10} {preset:<8} {ok:3d}/{len(results)} = {100 * ok / len(results):5.1f} %  "
                    f"failures {dict(fails)}  mean steps {steps / len(results):.1f}  mean max bend (successes) "
                    f"{bend:.2f} deg  [{len(results) / t.cpu * 60:.0f} ep/CPU-min]"
                )
                e.close()
    random_policy(20 if args.quick else 60)


def wire_visibility(seeds=range(5)) -> None:
    """Wire pixels (wire vs no-wire image differ) and their contrast, per observation size."""
    for size, render in ((64, 64), (64, 128), (96, 96), (128, 128)):
        env = WireInsertionEnv(image_size=size, render_size=render)
        px, contrast = [], []
        for s in seeds:
            obs, _ = env.reset(seed=s, options={"lighting": "night" if s % 2 else "curtain"})
            for _ in range(12):  # the tip a few mm in front of the face
                obs = env.step(np.array([10.0, 0, 0]))[0]
            diff = np.abs(obs["pixels"]["left"].astype(int) - obs["pixels"]["left_ref"].astype(int)).max(-1)
            px.append((diff > 25).sum())
            contrast.append(diff.max())
        env.close()
        print(
            f"wire at {size:3d} px (rendered {render:3d}): {np.mean(px):6.1f} visible wire px/image, "
            f"peak contrast {np.mean(contrast):5.1f}/255"
        )


def random_policy(n: int = 60) -> None:
    """Guard rates under a smooth random policy (forced contacts everywhere): penetration / instability artefacts."""
    env, rng = WireInsertionEnv(render_images=False), np.random.default_rng(0)
    counts = collections.Counter()
    for s in range(n):
        env.reset(seed=s)
        v, done = np.zeros(3), False
        while not done:
            v = 0.8 * v + rng.normal(0, 8, 3) + np.array([3.0, 0, 0])
            _, _, term, trunc, info = env.step(v)
            done = term or trunc
        counts[str(info["failure"] or "success")] += 1
    print(f"  random     curtain  outcomes over {n} episodes: {dict(counts)}")


if __name__ == "__main__":
    main()
