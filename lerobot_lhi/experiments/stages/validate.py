"""The validate stage: every choice made on held-out data, never on the evaluation seeds. A run's checkpoint with the
smallest validation loss, a model's recovery threshold from its validation sweep, and the classifiers' accuracy on
the LHI set's test split (Table 2)."""

from __future__ import annotations

from pathlib import Path

from lerobot_lhi.experiments.stages.workspace import Workspace


def select_checkpoint(ws: Workspace, run_dir: Path, dataset: str, episodes: list[int]) -> None:
    """Keep the run's checkpoint with the smallest validation loss on ``episodes`` (``policy.validate``)."""
    from lerobot_lhi.policy.validate import select_best

    # one at a time: scoring seeds torch's global generator (Diffusion's noise draws)
    with ws.scoring:
        select_best(run_dir, ws.dataset(dataset), f"local/lhi_{dataset}", episodes, device=ws.cfg.device)


def selected_threshold(ws: Workspace, variant: str, replica: int = 0) -> float:
    """The threshold of the replica's validation sweep with the most successes (ties: the lower threshold)."""
    scores = [
        (sum(ws.successes(ev)), -float(ev.threshold), float(ev.threshold))
        for ev in ws.sweep(variant, replica)
    ]
    return max(scores)[2]


def classifier_accuracy(ws: Workspace, test_episodes: list[int]) -> None:
    from lerobot_lhi.experiments.classifier import evaluate_classifiers

    evaluate_classifiers(
        {"baseline": ws.checkpoint("baseline+sub"), "proposed": ws.checkpoint("proposed+sub")},
        dataset_root=ws.dataset("lhi_lab"),
        repo_id="local/lhi_lhi_lab",
        episodes=test_episodes,
        out_path=ws.out / "classifier.json",
        device=ws.cfg.device,
    )
