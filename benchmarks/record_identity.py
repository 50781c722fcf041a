"""Proof that a refactor of the recording code leaves the recorded bytes alone.

    python benchmarks/record_identity.py record OUT [--weak DIR]   # 4 small datasets with the importable code
    python benchmarks/record_identity.py compare A B               # every file of A against B, byte for byte

``record`` writes, with whatever ``lerobot_lhi`` is on ``PYTHONPATH``, two episodes each of: the env path in
manual mode (video) and LHI mode (image), the robot path (the sim robot ``lhi_sim_wire`` with the oracle
teleoperator) in manual mode (image) and LHI mode (video). The weak model is a tiny untrained ACT saved once in
``--weak`` (default ``OUT/weak``); pass the same folder to both runs so both read the same weights. Run it once
with the old code and once with the new one, into two folders, then ``compare`` them: it lists every file that
differs (or exists on one side only) and, for a JSON file, the keys that differ. Exit status 1 if any does.
Both run with ``PYTHONHASHSEED=0`` (without it ``meta/stats.json`` orders its keys differently from run to run).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
COMMON = ["--episodes=2", "--seed=11", "--progress=false"]
ENV = ["--env.image_size=64", "--env.max_episode_steps=50"]
ROBOT = [
    "--robot.type=lhi_sim_wire",
    "--robot.env.image_size=64",
    "--robot.env.episode_length=50",
    "--teleop.type=lhi_sim_oracle",
]


def runs(out: Path, weak: Path) -> dict[str, list[str]]:
    lhi = ["--mode=lhi", f"--policy.path={weak}", "--lhi_trigger=imminent"]
    return {
        "env_manual": ["--mode=manual", *ENV, "--dataset.storage=video"],
        "env_lhi": [*lhi, *ENV, "--env.reference_images=false", "--dataset.storage=image"],
        "robot_manual": ["--mode=manual", *ROBOT, "--teleop.watch=false", "--dataset.storage=image"],
        "robot_lhi": [*lhi, *ROBOT, "--robot.env.reference_images=false", "--dataset.storage=video"],
    }


def record(out: Path, weak: Path | None) -> None:
    import numpy as np

    sys.path.insert(0, str(REPO / "tests"))
    from act_fixtures import save_untrained_act

    from lerobot_lhi.recording.record import main

    weak = weak or out / "weak"
    if not (weak / "config.json").exists():
        stats = {
            f"observation.images.{c}": {"mean": np.full((3, 1, 1), 0.3), "std": np.full((3, 1, 1), 0.2)}
            for c in ("left", "right")
        }
        stats |= {
            "observation.state": {"mean": np.array([-40.0, 0, 0]), "std": np.array([5.0, 3, 3])},
            "action": {"mean": np.array([10.0, 0, 0]), "std": np.array([0.5, 0.5, 0.5])},
        }
        save_untrained_act(weak, 64, ("left", "right"), stats=stats)
    for name, args in runs(out, weak.resolve()).items():
        root = out / name
        if root.exists():
            print(f"{name}: {root} exists, kept")
            continue
        # the same (relative) root on both runs: the command line is stored in meta/lhi_recording.json
        cwd = os.getcwd()
        os.chdir(out)
        try:
            main([*args, *COMMON, f"--dataset.repo_id=local/{name}", f"--dataset.root={name}"])
        finally:
            os.chdir(cwd)


def _json_diff(a: Path, b: Path) -> list[str]:
    def load(p: Path):
        text = p.read_text()
        if p.suffix == ".jsonl":
            return [json.loads(line) for line in text.splitlines() if line.strip()]
        return json.loads(text)

    def walk(x, y, at: str) -> list[str]:
        if isinstance(x, dict) and isinstance(y, dict):
            return [d for k in sorted(set(x) | set(y)) for d in walk(x.get(k), y.get(k), f"{at}.{k}")]
        if isinstance(x, list) and isinstance(y, list) and len(x) == len(y):
            return [d for i, (u, v) in enumerate(zip(x, y, strict=True)) for d in walk(u, v, f"{at}[{i}]")]
        return [] if x == y else [f"{at}: {x!r} != {y!r}"]

    return walk(load(a), load(b), "")


def compare(a: Path, b: Path) -> int:
    def files(root: Path) -> set[str]:
        return {
            str(p.relative_to(root)) for p in root.rglob("*") if p.is_file() and "weak" not in p.parts[:1]
        }

    fa, fb = files(a), files(b)
    bad = 0
    for rel in sorted(fa | fb):
        if rel.split(os.sep)[0] == "weak":
            continue
        if rel not in fa or rel not in fb:
            print(f"ONLY IN {'A' if rel in fa else 'B'}: {rel}")
            bad += 1
        elif (a / rel).read_bytes() != (b / rel).read_bytes():
            bad += 1
            print(f"DIFFERS: {rel}")
            if rel.endswith((".json", ".jsonl")):
                for line in _json_diff(a / rel, b / rel)[:20]:
                    print("   ", line)
    same = len(fa & fb) - sum(1 for r in fa & fb if r.split(os.sep)[0] == "weak")
    print(f"{same} files in both; {bad} differ or exist on one side only")
    return 1 if bad else 0


def cli() -> int:
    if (
        os.environ.get("PYTHONHASHSEED") != "0"
    ):  # else meta/stats.json lists its keys in another order per run
        os.execve(sys.executable, [sys.executable, *sys.argv], {**os.environ, "PYTHONHASHSEED": "0"})
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("record")
    r.add_argument("out", type=Path)
    r.add_argument("--weak", type=Path)
    c = sub.add_parser("compare")
    c.add_argument("a", type=Path)
    c.add_argument("b", type=Path)
    args = p.parse_args()
    if args.cmd == "record":
        args.out.mkdir(parents=True, exist_ok=True)
        record(args.out.resolve(), args.weak.resolve() if args.weak else None)
        return 0
    return compare(args.a, args.b)


if __name__ == "__main__":
    sys.exit(cli())
