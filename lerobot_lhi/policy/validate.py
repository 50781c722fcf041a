"""Model selection by validation loss (the paper keeps "the weights with the smallest validation loss").

LeRobot 0.6.1 can log an eval loss during training (``--dataset.eval_split`` + ``--eval_steps``) but never selects
a checkpoint. This scores every saved checkpoint of a lerobot-train run (``<run_dir>/checkpoints/*/pretrained_model``)
with the policy's own training loss (its stage's loss, eval mode) on held-out episodes, and writes
``<run_dir>/selected.json`` = ``{"checkpoint": <best pretrained_model>, "val_loss": ..., "scores": [...]}``.

The held-out episodes are either given (``--episodes='[18,19]'``) or, like lerobot's ``eval_split``, the last
``ceil(n_episodes * eval_split)`` episodes of the dataset (so ``--dataset.eval_split=0.1`` in training and
``--eval_split=0.1`` here hold out the same episodes).

    lerobot-lhi validate --run_dir=outputs/train/s1 --dataset_root=data/manual \\
        --dataset_repo_id=local/manual --episodes='[18,19]'
"""


import json
import logging
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import draccus
import torch

from lerobot_lhi.errors import UserError, check_checkpoint, check_dataset, check_device, in_range, one_of, run_main

logger = logging.getLogger(__name__)


@dataclass
class ValidateConfig:
    # A lerobot-train --output_dir (every checkpoints/*/pretrained_model is scored), or one pretrained_model folder.
    run_dir: str = ""
    # The dataset the run trained on (a local LeRobotDataset folder).
    dataset_root: str = ""
    # Its repo id (LeRobot names the local dataset by it).
    dataset_repo_id: str = "local/lhi"
    # Held-out episode indices, e.g. '[18,19]'; unset: the last ceil(n_episodes * eval_split) episodes.
    episodes: list[int] | None = None
    # Fraction of the episodes held out when --episodes is unset (as lerobot-train's --dataset.eval_split), (0, 1).
    eval_split: float = 0.1
    # Frames per forward pass while scoring.
    batch_size: int = 128
    # Torch device for scoring: cpu | cuda | cuda:<index> | mps.
    device: str = "cpu"
    # Video decoder for video datasets: pyav | torchcodec.
    video_backend: str = "pyav"
    # Write <run_dir>/selected.json (the best checkpoint and every score).
    write_selected: bool = True

    def __post_init__(self) -> None:
        if not self.run_dir or not self.dataset_root:
            raise UserError("--run_dir and --dataset_root are required",
                            fix="e.g. --run_dir=outputs/s1_cnn2 --dataset_root=data/manual")
        if not 0.0 < self.eval_split < 1.0:
            raise UserError("--eval_split", self.eval_split, "a fraction in (0, 1)")
        in_range("--batch_size", self.batch_size, 1, integer=True)
        one_of("--video_backend", self.video_backend, ("pyav", "torchcodec"))
        check_device("--device", self.device)


def checkpoint_dirs(run_dir: str | Path) -> list[Path]:
    """The run's checkpoints (or run_dir itself if it is one), each checked readable; a UserError otherwise."""
    run_dir = Path(run_dir)
    if (run_dir / "model.safetensors").exists():
        cks = [run_dir]
    else:
        ck_root = run_dir / "checkpoints"
        cks = sorted(p / "pretrained_model" for p in (ck_root.iterdir() if ck_root.is_dir() else ())
                     if p.name != "last" and (p / "pretrained_model" / "model.safetensors").exists())
    if not cks:
        raise UserError(f"--run_dir={run_dir} holds no checkpoints (no checkpoints/*/pretrained_model/"
                        "model.safetensors, and it is no pretrained_model folder itself)",
                        fix="point it at a lerobot-train --output_dir, or at one pretrained_model folder")
    for ck in cks:
        check_checkpoint(ck, "--run_dir")
    return cks


def held_out_episodes(n_episodes: int, eval_split: float) -> list[int]:
    n_val = max(1, math.ceil(n_episodes * eval_split))
    return list(range(n_episodes - n_val, n_episodes))


def load_batches(dataset_root, repo_id, episodes, batch_size=128, video_backend="pyav"):
    """The held-out frames, read once (single frames; stage-2 windows come from the feature cache)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

    meta = LeRobotDatasetMetadata(repo_id, root=dataset_root)
    if episodes is None:
        episodes = held_out_episodes(meta.total_episodes, 0.1)
    ds = LeRobotDataset(repo_id, root=dataset_root, episodes=list(episodes), video_backend=video_backend)
    loader = torch.utils.data.DataLoader(ds, batch_size=batch_size, shuffle=False, num_workers=0)
    keep = lambda k: k.startswith("observation.") or k in ("action", "index", "episode_index")  # noqa: E731
    batches = [{k: v for k, v in b.items() if keep(k) and torch.is_tensor(v)} for b in loader]
    return batches, meta, list(episodes)


@torch.no_grad()
def score_checkpoint(checkpoint: str | Path, batches: list[dict], dataset_stats: dict | None = None,
                     device: str = "cpu") -> dict:
    """The stage's training loss over all the held-out frames at once (global RMSEs, not a mean of batch
    losses), plus the policy's logged metrics over the same frames."""
    from lerobot_lhi.policy.modeling_lhi import LHIPolicy

    policy = LHIPolicy.from_pretrained(str(checkpoint), dataset_stats=dataset_stats)
    policy.to(device).eval()
    if policy.config.stage == "recovery" and policy.config.classifier == "lstm":
        policy.build_feature_cache(batches=batches)
    terms: dict[str, list] = {}
    for b in batches:
        b = {k: v.to(device) for k, v in b.items()}
        for k, v in policy.loss_terms(b).items():
            terms.setdefault(k, []).append(v.detach().float().cpu())
    loss, metrics = policy.combine_loss_terms({k: torch.cat(v) for k, v in terms.items()})
    n = sum(len(v) for v in next(iter(terms.values())))
    return {"checkpoint": str(checkpoint), "stage": policy.config.stage, "val_loss": float(loss), "n_frames": n,
            **metrics}


def select_best(run_dir: str | Path, dataset_root: str | Path, repo_id: str, episodes: list[int] | None = None,
                eval_split: float = 0.1, batch_size: int = 128, device: str = "cpu", video_backend: str = "pyav",
                write_selected: bool = True) -> dict:
    """Score all checkpoints of ``run_dir`` and return (and write to selected.json) the best one."""
    n_episodes = check_dataset(dataset_root, "--dataset_root")["total_episodes"]
    cks = checkpoint_dirs(run_dir)
    if episodes is None:
        episodes = held_out_episodes(n_episodes, eval_split)
    bad = [e for e in episodes if not (isinstance(e, int) and 0 <= e < n_episodes)]
    if bad or not episodes:
        raise UserError("--episodes", episodes, f"episode indices in 0..{n_episodes - 1} (the dataset has "
                        f"{n_episodes} episodes)")
    batches, meta, episodes = load_batches(dataset_root, repo_id, episodes, batch_size, video_backend)
    scores = [score_checkpoint(ck, batches, meta.stats, device) for ck in cks]
    for s in scores:
        logger.info("val_loss %.5f  %s", s["val_loss"], s["checkpoint"])
    best = min(reversed(scores), key=lambda s: s["val_loss"])  # ties: the later checkpoint
    result = {"checkpoint": best["checkpoint"], "val_loss": best["val_loss"], "episodes": episodes, "scores": scores}
    if write_selected and not (Path(run_dir) / "model.safetensors").exists():
        (Path(run_dir) / "selected.json").write_text(json.dumps(result, indent=2))
    return result


def main(argv: list[str] | None = None) -> dict:
    """``lerobot-lhi validate``: parse ``argv`` (default: ``sys.argv[1:]``), score, print and return the result."""
    cfg = draccus.parse(ValidateConfig, args=sys.argv[1:] if argv is None else argv, prog="lerobot-lhi validate")
    logging.basicConfig(level=logging.INFO)
    res = select_best(cfg.run_dir, cfg.dataset_root, cfg.dataset_repo_id, cfg.episodes, cfg.eval_split,
                      cfg.batch_size, cfg.device, cfg.video_backend, cfg.write_selected)
    for s in res["scores"]:
        print(f"{s['val_loss']:.5f}  {s['checkpoint']}")
    print(f"selected: {res['checkpoint']}  (val_loss {res['val_loss']:.5f}, episodes {res['episodes']})")
    return res


if __name__ == "__main__":
    run_main("lerobot-lhi validate", main, sys.argv[1:])
