"""Table 2 and Fig. 13: the recovery classifiers on the LHI test split, frame by frame in recording order."""

from __future__ import annotations

import json
from pathlib import Path

import torch
from tqdm import tqdm

from lerobot_lhi.contract import INTERVENTION_LABEL


@torch.no_grad()
def classifier_trace(
    checkpoint: Path, dataset, device: str = "cpu"
) -> tuple[list[float], list[float], list[int]]:
    """Recovery probability of one stage-2 checkpoint over every frame of ``dataset`` in order.

    The classifier's history is cleared at each episode start, as ``reset()`` does in an evaluation; no recovery
    action is taken, so the LSTM sees the recorded frames unbroken (the paper fed its test data "in order").
    Returns (probabilities, labels, episode start indices).
    """
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_lhi.policy.modeling_lhi import LHIPolicy

    policy = LHIPolicy.from_pretrained(str(checkpoint))
    policy.to(device).eval()
    pre, _ = make_pre_post_processors(
        policy.config,
        pretrained_path=str(checkpoint),
        preprocessor_overrides={"device_processor": {"device": device}},
    )
    probs, labels, starts = [], [], []
    last_ep = None
    for i in tqdm(range(len(dataset)), desc=f"classifier {Path(checkpoint).parents[2].name}", leave=False):
        item = dataset[i]
        ep = int(item["episode_index"])
        if ep != last_ep:
            policy.reset()
            starts.append(i)
            last_ep = ep
        batch = {
            k: v.unsqueeze(0) for k, v in item.items() if k.startswith("observation.") and torch.is_tensor(v)
        }
        batch = pre(batch)
        probs.append(float(policy.recovery_probability(batch)[0]))
        labels.append(float(item[INTERVENTION_LABEL].reshape(-1)[-1]))
    return probs, labels, starts


def accuracy(probs: list[float], labels: list[float], threshold: float = 0.5) -> dict:
    correct = sum(int((p > threshold) == (y > 0.5)) for p, y in zip(probs, labels, strict=True))
    n = len(labels)
    return {
        "accuracy_pct": 100.0 * correct / n if n else float("nan"),
        "correct": correct,
        "n": n,
        "threshold": threshold,
    }


def evaluate_classifiers(
    checkpoints: dict[str, Path],
    dataset_root: Path,
    repo_id: str,
    episodes: list[int],
    out_path: Path,
    device: str = "cpu",
) -> dict:
    """Accuracy at 0.5 (Table 2) and the probability traces (Fig. 13) of each named stage-2 checkpoint."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset(repo_id, root=dataset_root, episodes=episodes, video_backend="pyav")
    result = {"accuracy": {}, "trace": {"probabilities": {}}, "episodes": episodes}
    for name, ckpt in checkpoints.items():
        probs, labels, starts = classifier_trace(ckpt, ds, device)
        result["accuracy"][name] = accuracy(probs, labels)
        result["trace"]["probabilities"][name] = probs
        result["trace"]["labels"] = labels
        result["trace"]["episode_starts"] = starts
    Path(out_path).write_text(json.dumps(result))
    return result
