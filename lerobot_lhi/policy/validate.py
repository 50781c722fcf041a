"""Model selection by validation loss (the paper keeps "the weights with the smallest validation loss").

LeRobot 0.6.1 can log an eval loss during training (``--dataset.eval_split`` + ``--eval_steps``) but never selects
a checkpoint. This scores every saved checkpoint of a lerobot-train run (``<run_dir>/checkpoints/*/pretrained_model``)
on held-out episodes, in eval mode, and writes ``<run_dir>/selected.json`` = ``{"checkpoint": <best
pretrained_model>, "val_loss": ..., "scores": [...]}``. The same rule for every policy:

- ours (``--policy.type=lhi``): its stage's training loss over all the held-out frames at once (global RMSEs);
- any other LeRobot policy (ACT, Diffusion, ...): loaded with LeRobot's own factory, the held-out frames read with the
  ``delta_timestamps`` it trained on (action chunks, observation history), run through its saved
  ``policy_preprocessor``, and scored with ``policy.forward(batch)[0]`` as lerobot-train's eval loss is (a
  frame-weighted mean of the batch losses). ACT in eval mode has no VAE posterior, so its score is the L1 of the
  chunk; Diffusion's loss draws noise and timesteps, so every checkpoint is scored under the same torch seed
  (``seed``): checkpoints are compared on the same draws.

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

from lerobot_lhi.errors import (
    UserError,
    check_checkpoint,
    check_dataset,
    check_device,
    in_range,
    one_of,
    register_policy_types,
    run_main,
)

logger = logging.getLogger(__name__)


@dataclass
class ValidateConfig:
    # A lerobot-train --output_dir (every checkpoints/*/pretrained_model is scored), or one pretrained_model folder;
    # of our policy (its stage's loss) or any LeRobot policy (ACT, Diffusion, ...: its forward() loss).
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
    # Torch seed set before scoring each checkpoint: a loss that draws noise (Diffusion) sees the same draws for all.
    seed: int = 0

    def __post_init__(self) -> None:
        if not self.run_dir or not self.dataset_root:
            raise UserError(
                "--run_dir and --dataset_root are required",
                fix="e.g. --run_dir=outputs/s1_cnn2 --dataset_root=data/manual",
            )
        if not 0.0 < self.eval_split < 1.0:
            raise UserError("--eval_split", self.eval_split, "a fraction in (0, 1)")
        in_range("--batch_size", self.batch_size, 1, integer=True)
        in_range("--seed", self.seed, 0, 2**63 - 1, integer=True)
        one_of("--video_backend", self.video_backend, ("pyav", "torchcodec"))
        check_device("--device", self.device)


def checkpoint_dirs(run_dir: str | Path) -> list[Path]:
    """The run's checkpoints (or run_dir itself if it is one), each checked readable; a UserError otherwise."""
    run_dir = Path(run_dir)
    if (run_dir / "model.safetensors").exists():
        cks = [run_dir]
    else:
        ck_root = run_dir / "checkpoints"
        cks = sorted(
            p / "pretrained_model"
            for p in (ck_root.iterdir() if ck_root.is_dir() else ())
            if p.name != "last" and (p / "pretrained_model" / "model.safetensors").exists()
        )
    if not cks:
        raise UserError(
            f"--run_dir={run_dir} holds no checkpoints (no checkpoints/*/pretrained_model/"
            "model.safetensors, and it is no pretrained_model folder itself)",
            fix="point it at a lerobot-train --output_dir, or at one pretrained_model folder",
        )
    for ck in cks:
        check_checkpoint(ck, "--run_dir")
    return cks


def held_out_episodes(n_episodes: int, eval_split: float) -> list[int]:
    n_val = max(1, math.ceil(n_episodes * eval_split))
    return list(range(n_episodes - n_val, n_episodes))


def policy_type(checkpoint: str | Path) -> str:
    """The ``type`` a checkpoint's config.json names (``lhi``, ``act``, ``diffusion``, ...)."""
    return json.loads((Path(checkpoint) / "config.json").read_text())["type"]


def load_batches(
    dataset_root, repo_id, episodes, batch_size=128, video_backend="pyav", delta_timestamps=None, raw=False
):
    """The held-out frames, read once. By default single frames and only the tensors our policy reads (stage-2
    windows come from the feature cache); ``raw``: every key of the batch, as lerobot-train's dataloader hands it to
    the preprocessor, read with ``delta_timestamps`` (a LeRobot policy's action chunks and observation history)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

    meta = LeRobotDatasetMetadata(repo_id, root=dataset_root)
    if episodes is None:
        episodes = held_out_episodes(meta.total_episodes, 0.1)
    ds = LeRobotDataset(
        repo_id,
        root=dataset_root,
        episodes=list(episodes),
        video_backend=video_backend,
        delta_timestamps=delta_timestamps,
    )
    loader = torch.utils.data.DataLoader(ds, batch_size=batch_size, shuffle=False, num_workers=0)
    if raw:
        return list(loader), meta, list(episodes)
    keep = lambda k: k.startswith("observation.") or k in ("action", "index", "episode_index")  # noqa: E731
    batches = [{k: v for k, v in b.items() if keep(k) and torch.is_tensor(v)} for b in loader]
    return batches, meta, list(episodes)


@torch.no_grad()
def score_checkpoint(
    checkpoint: str | Path, batches: list[dict], dataset_stats: dict | None = None, device: str = "cpu"
) -> dict:
    """Our policy: the stage's training loss over all the held-out frames at once (global RMSEs, not a mean of batch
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
    return {
        "checkpoint": str(checkpoint),
        "stage": policy.config.stage,
        "val_loss": float(loss),
        "n_frames": n,
        **metrics,
    }


def load_policy(checkpoint: str | Path, device: str = "cpu"):
    """Any LeRobot policy (ours included) from a checkpoint folder, in eval mode, with its saved pre- and
    post-processors: ``(policy, preprocessor, postprocessor)``."""
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    register_policy_types()
    policy = get_policy_class(policy_type(checkpoint)).from_pretrained(str(checkpoint))
    policy.to(device).eval()
    pre, post = make_pre_post_processors(
        policy.config,
        pretrained_path=str(checkpoint),
        preprocessor_overrides={"device_processor": {"device": device}},
    )
    return policy, pre, post


@torch.no_grad()
def score_lerobot_checkpoint(
    checkpoint: str | Path, batches: list[dict], device: str = "cpu", seed: int = 0
) -> dict:
    """Any LeRobot policy: ``policy.forward(preprocessor(batch))[0]`` in eval mode, the frame-weighted mean over
    the held-out batches (built with the policy's ``delta_timestamps``). The torch ``seed`` is set before the first
    batch: a loss that draws noise (Diffusion) sees the same draws for every checkpoint of a run."""
    policy, preprocessor, _ = load_policy(checkpoint, device)
    total, n = 0.0, 0
    torch.manual_seed(seed)
    for b in batches:
        loss, _ = policy.forward(preprocessor(dict(b)))
        size = len(b["index"])
        total, n = total + float(loss) * size, n + size
    return {
        "checkpoint": str(checkpoint),
        "type": policy.config.type,
        "val_loss": total / n,
        "n_frames": n,
        "seed": seed,
    }


def select_best(
    run_dir: str | Path,
    dataset_root: str | Path,
    repo_id: str,
    episodes: list[int] | None = None,
    eval_split: float = 0.1,
    batch_size: int = 128,
    device: str = "cpu",
    video_backend: str = "pyav",
    write_selected: bool = True,
    seed: int = 0,
) -> dict:
    """Score all checkpoints of ``run_dir`` (ours or any LeRobot policy) and return (and write to selected.json)
    the best one."""
    n_episodes = check_dataset(dataset_root, "--dataset_root")["total_episodes"]
    cks = checkpoint_dirs(run_dir)
    if episodes is None:
        episodes = held_out_episodes(n_episodes, eval_split)
    bad = [e for e in episodes if not (isinstance(e, int) and 0 <= e < n_episodes)]
    if bad or not episodes:
        raise UserError(
            "--episodes",
            episodes,
            f"episode indices in 0..{n_episodes - 1} (the dataset has {n_episodes} episodes)",
        )
    if policy_type(cks[0]) == "lhi":
        batches, meta, episodes = load_batches(dataset_root, repo_id, episodes, batch_size, video_backend)
        scores = [score_checkpoint(ck, batches, meta.stats, device) for ck in cks]
    else:
        from lerobot.configs.policies import PreTrainedConfig
        from lerobot.datasets.factory import resolve_delta_timestamps
        from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

        register_policy_types()  # before the config is parsed: its `type` must be known

        # every checkpoint of a run shares its config's chunk and history sizes, so the frames are read once
        delta = resolve_delta_timestamps(
            PreTrainedConfig.from_pretrained(str(cks[0])), LeRobotDatasetMetadata(repo_id, root=dataset_root)
        )
        batches, meta, episodes = load_batches(
            dataset_root, repo_id, episodes, batch_size, video_backend, delta_timestamps=delta, raw=True
        )
        scores = [score_lerobot_checkpoint(ck, batches, device, seed) for ck in cks]
    for s in scores:
        logger.info("val_loss %.5f  %s", s["val_loss"], s["checkpoint"])
    best = min(reversed(scores), key=lambda s: s["val_loss"])  # ties: the later checkpoint
    result = {
        "checkpoint": best["checkpoint"],
        "val_loss": best["val_loss"],
        "episodes": episodes,
        "scores": scores,
    }
    if write_selected and not (Path(run_dir) / "model.safetensors").exists():
        (Path(run_dir) / "selected.json").write_text(json.dumps(result, indent=2))
    return result


def main(argv: list[str] | None = None) -> dict:
    """``lerobot-lhi validate``: parse ``argv`` (default: ``sys.argv[1:]``), score, print and return the result."""
    cfg = draccus.parse(
        ValidateConfig, args=sys.argv[1:] if argv is None else argv, prog="lerobot-lhi validate"
    )
    logging.basicConfig(level=logging.INFO)
    res = select_best(
        cfg.run_dir,
        cfg.dataset_root,
        cfg.dataset_repo_id,
        cfg.episodes,
        cfg.eval_split,
        cfg.batch_size,
        cfg.device,
        cfg.video_backend,
        cfg.write_selected,
        cfg.seed,
    )
    for s in res["scores"]:
        print(f"{s['val_loss']:.5f}  {s['checkpoint']}")
    print(f"selected: {res['checkpoint']}  (val_loss {res['val_loss']:.5f}, episodes {res['episodes']})")
    return res


if __name__ == "__main__":
    run_main("lerobot-lhi validate", main, sys.argv[1:])
