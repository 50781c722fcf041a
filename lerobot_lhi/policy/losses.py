"""The two training stages' losses (docs/MODEL.md §4), from the network's outputs and the batch's labels.

Each stage's loss is computed in two steps, so that it can be taken over more than one batch exactly:

    terms = insertion_terms(...) | recovery_terms(...)     # per-sample ingredients, (B,) each
    loss, metrics = combine_loss_terms(terms, config)       # global RMSEs and BCE over every sample given

Concatenating the terms of several batches and combining them once gives the loss over their union (the RMSEs are
global, not batch means): ``validate`` scores a checkpoint on a whole held-out split that way, and ``total`` (a sum
over the data-parallel processes, :func:`~lerobot_lhi.policy.parallel.sum_over_ranks`) makes them the global batch's.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
import torch.nn.functional as F  # noqa: N812
from torch import Tensor

from .configuration_lhi import ACTION, INTERVENTION, RECOVERY_STEPS, LHIConfig


def pos_weight(config: LHIConfig, stats: dict | None) -> float:
    """The BCE's weight of the recovery frames: ``config.pos_weight``, else N_neg / N_pos from the dataset
    statistics of the intervention label (between 1 and ``max_pos_weight``; 1 without statistics)."""
    if config.pos_weight is not None:
        return float(config.pos_weight)
    p = None
    if stats and INTERVENTION in stats and "mean" in stats[INTERVENTION]:
        p = float(torch.as_tensor(stats[INTERVENTION]["mean"]).flatten()[0])
    if p is None or p <= 0:
        return 1.0
    return float(min(max((1 - p) / p, 1.0), config.max_pos_weight))


def current(x: Tensor) -> Tensor:
    """Label of the current frame: (B,), (B,1) or windowed (B,T,1) -> (B,)."""
    if x.ndim == 3:
        x = x[:, -1]
    return x.reshape(x.shape[0], -1)[:, 0].float()


def action_target(batch: dict[str, Tensor], v_max: float) -> Tensor:
    """The operator's command of the current frame in the network's units, (B, 3)."""
    a = batch[ACTION]
    if a.ndim == 3:
        a = a[:, 0]
    return a.float() / v_max


def check_recovery_labels(batch: dict[str, Tensor]) -> None:
    for key in (INTERVENTION, RECOVERY_STEPS):
        if key not in batch:
            raise KeyError(
                f"LHI policy stage='recovery': label '{key}' did not reach forward() "
                "(is the dataset recorded in LHI mode?)"
            )


def insertion_terms(v_ins: Tensor, batch: dict[str, Tensor], config: LHIConfig) -> dict[str, Tensor]:
    """Stage 1 from the insertion module's output ``v_ins`` (B, 3): its squared error on the frames the operator
    did not intervene on."""
    v = v_ins.float()
    target = action_target(batch, config.v_max)
    if INTERVENTION in batch:
        mask = (current(batch[INTERVENTION]) < 0.5).float()
    else:
        mask = torch.ones(v.shape[0], device=v.device)
    return {"se_ins": ((v - target) ** 2).sum(-1), "mask_ins": mask}


def recovery_terms(
    out: dict[str, Tensor], batch: dict[str, Tensor], config: LHIConfig, pos_weight: float
) -> dict[str, Tensor]:
    """Stage 2 from the heads' outputs ``out``: ``logit`` (B,) of the configured classifier, ``o_rec`` (B, 3),
    ``o_step`` (B,) and the frozen insertion module's ``o_ins`` (B, 3, logged only)."""
    cfg = config
    logit = out["logit"]
    y = current(batch[INTERVENTION])
    k = current(batch[RECOVERY_STEPS])
    target = action_target(batch, cfg.v_max)
    pos = (y > 0.5).float()
    pw = torch.tensor(pos_weight, device=logit.device)
    bce_each = F.binary_cross_entropy_with_logits(logit, pos, pos_weight=pw, reduction="none")
    k_t = k / cfg.recovery_steps_scale
    thr_logit = math.log(cfg.recovery_threshold / (1 - cfg.recovery_threshold))
    return {
        "se_rec": ((out["o_rec"] - target) ** 2).sum(-1),
        "se_k": (out["o_step"] - k_t) ** 2,
        "bce": bce_each,
        "pos": pos,
        "se_ins": ((out["o_ins"] - target) ** 2).sum(-1).detach(),
        "correct": ((logit > thr_logit).float() == pos).detach(),
    }


def _totals(total: Callable[[Tensor], Tensor] | None, **parts: Tensor) -> dict[str, Tensor]:
    """Each part summed over its rows, then through ``total`` (one all-reduce for all of them) when given."""
    v = torch.stack([p.float().sum() for p in parts.values()])
    return dict(zip(parts, (total(v) if total is not None else v).unbind(), strict=True))


def _rmse(se: Tensor, n: Tensor) -> Tensor:
    """sqrt(se / n) from a sum of squared errors over n values (0 if there is none)."""
    if n.item() == 0:
        return se * 0.0
    return torch.sqrt(se / n + 1e-8)


def combine_loss_terms(
    t: dict[str, Tensor], config: LHIConfig, total: Callable[[Tensor], Tensor] | None = None
) -> tuple[Tensor, dict]:
    """The loss and logged metrics of this stage from its terms, through sums of the terms (``total``: see the
    module's docstring)."""
    cfg = config
    if cfg.stage == "insertion":
        s = _totals(total, se=t["se_ins"] * t["mask_ins"], n=t["mask_ins"] * 3)
        loss = _rmse(s["se"], s["n"])
        return loss, {"rmse_ins": loss.item(), "rmse_ins_mm_s": loss.item() * cfg.v_max}
    pos, neg = t["pos"], 1 - t["pos"]
    s = _totals(
        total,
        se_rec=t["se_rec"] * pos,
        se_k=t["se_k"] * pos,
        se_ins=t["se_ins"] * neg,
        n_pos=pos,
        n_neg=neg,
        bce=t["bce"],
        correct=t["correct"],
        n=torch.ones_like(pos),
    )
    rmse_rec, rmse_k = _rmse(s["se_rec"], s["n_pos"] * 3), _rmse(s["se_k"], s["n_pos"])
    bce = s["bce"] / s["n"]
    loss = (
        cfg.recovery_loss_weight * rmse_rec + cfg.classifier_loss_weight * bce + cfg.step_loss_weight * rmse_k
    )
    return loss, {
        "bce": bce.item(),
        "rmse_rec": rmse_rec.item(),
        "rmse_k": rmse_k.item(),
        "acc": (s["correct"] / s["n"]).item(),
        "frac_rec": (s["n_pos"] / s["n"]).item(),
        "rmse_ins": _rmse(s["se_ins"], s["n_neg"] * 3).item(),
        "labels_seen": 1.0,
    }


def per_sample_loss(t: dict[str, Tensor], config: LHIConfig) -> Tensor:
    """Per-sample (squared-error) losses (B,), for LeRobot's sample weighting (``forward(reduction="none")``)."""
    cfg = config
    if cfg.stage == "insertion":
        return t["se_ins"] / 3 * t["mask_ins"]
    return (
        cfg.recovery_loss_weight * t["se_rec"] / 3 * t["pos"]
        + cfg.classifier_loss_weight * t["bce"]
        + cfg.step_loss_weight * t["se_k"] * t["pos"]
    )
