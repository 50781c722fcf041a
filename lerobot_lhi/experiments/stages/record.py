"""The record stage: a demonstration or LHI set recorded by ``lerobot-lhi record`` as a command of its own."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from lerobot_lhi.experiments.plan import randomized, reads_references, sized
from lerobot_lhi.experiments.stages.workspace import Workspace


def run(
    ws: Workspace,
    mode: str,
    condition: str,
    episodes: int,
    seed: int,
    policy_path: Path | None = None,
    image_size: int | None = None,
    randomize: tuple[str, ...] = (),
) -> None:
    """``randomize``: the factors drawn per episode at their training ranges (the robustness step's twin set,
    ``randomized``'s name: the same seeds, so the same episodes but for the factors)."""
    name = f"{mode}_{condition}" if image_size is None else sized(f"{mode}_{condition}", image_size)
    name = randomized(name) if randomize else name
    cmd = [
        str(ws.bin / "lerobot-lhi"),
        "record",
        f"--mode={mode}",
        f"--episodes={episodes}",
        f"--seed={seed}",
        f"--dataset.repo_id=local/lhi_{name}",
        f"--dataset.root={ws.dataset(name)}",
        f"--env.image_size={image_size or ws.p.image_size}",
        f"--env.condition={condition}",
        # PNG frames in parquet: ~10x faster to read back than video, and reading is what bounds training here
        "--dataset.storage=image",
        # PNG encoding on a second core while the scene steps; image statistics on 2x-subsampled frames (our
        # policy does not normalise images; the peers' mean/std agree to ~0.01): 17 -> 10 s per 6 episodes
        "--dataset.image_writer_threads=2",
        "--dataset.fast_image_stats=true",
        # the no-wire pair only where a model reads it (Table 4's room models): in the lab it would double the
        # PNGs written and decoded per frame; the eyes' frames are the same either way
        f"--env.reference_images={str(reads_references(condition)).lower()}",
    ]
    if randomize:
        cmd.append(f"--env.randomize={','.join(randomize)}")
    if policy_path is not None:
        cmd += [f"--policy.path={policy_path}", f"--policy.device={ws.cfg.device}"]
    if ws.dataset(name).exists():  # a killed earlier try: record it again from scratch
        shutil.rmtree(ws.dataset(name))
    ws.recorded[f"record_{name}"] = (ws.dataset(name), episodes)
    ws.execute(f"record_{name}", cmd)


def unfinished_output(ws: Workspace, step: str) -> str | None:
    """What is missing of a finished step's output (a recording: every episode asked for), else None."""
    if step not in ws.recorded:
        return None
    root, episodes = ws.recorded[step]
    try:
        saved = json.loads((root / "meta" / "info.json").read_text())["total_episodes"]
    except (OSError, ValueError, KeyError, TypeError):
        return f"no readable {root / 'meta' / 'info.json'}"
    return None if saved == episodes else f"{root} holds {saved} of its {episodes} episodes"
