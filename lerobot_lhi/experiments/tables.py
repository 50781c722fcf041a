"""The paper's Tables 1-4 as plain data, ours beside the paper's figures: each cell pooled over its training replicas
(``stats``), each table's verdict (``verdicts``), the peers' rows, the size curve and the validation-loss curves.

Everything here is a pure function of what the pipeline measured (``EvalResult`` per variant × lighting ×
threshold, classifier predictions on the LHI test split); nothing is simulated or trained here.
"""

from __future__ import annotations

import json
from pathlib import Path

from lerobot_lhi.experiments.plan import ABLATION, SIZE_MODELS, STAGE1, STAGE2, TABLE4, sized
from lerobot_lhi.experiments.stats import (
    EvalResult,
    _sum_breakdowns,
    best_over_thresholds,
    breakdown,
    pooled_rate,
    rate,
)
from lerobot_lhi.experiments.verdicts import table_verdicts

# The paper's own figures (k, n), beside which ours are printed.
PAPER = {
    "table1": {"baseline": (27, 36), "proposed": (30, 36)},
    "table2": {"baseline": 82.6, "proposed": 85.5},
    "table3": {"baseline+sub": (31, 36), "proposed+sub": (35, 36)},
    "table4": {
        "proposed": {"sunny": (19, 36), "cloudy": (22, 36), "night": (18, 36)},
        "proposed+ref": {"sunny": (29, 36), "cloudy": (31, 36), "night": (33, 36)},
        "proposed+ref+sub": {"sunny": (35, 36), "cloudy": (35, 36), "night": (34, 36)},
    },
}
# the stage-1 model each model with sub-modules is built on: evaluated on the same seeds, it tells which episodes
# needed a recovery at all
BASE_OF = {v.name: v.base.removeprefix("room_") for v in STAGE2}
# the tables' rows, as the plan defines them: Table 1 the lab's stage-1 models (and the parallax ablation), Table 3
# the lab's models with sub-modules
TABLE1 = tuple(v.name for v in (*STAGE1, ABLATION) if v.condition == "lab")
TABLE3 = tuple(v.name for v in STAGE2 if v.condition == "lab")


def sized_variant(variant: str, size: int, image_size: int | None) -> str:
    """The result name of ``variant`` at ``size`` per eye: itself at the run's own image size, else ``sized``."""
    return variant if size == image_size else sized(variant, size)


def build_tables(
    results: list[EvalResult],
    classifier: dict[str, dict] | None = None,
    peers: tuple[str, ...] = (),
    image_size: int | None = None,
    sizes: tuple[int, ...] = (),
) -> dict:
    """All four tables (ours beside the paper's), the peers' rows, the size curve (``sizes``: its other per-eye sizes,
    ``image_size``: the per-eye size of the unsuffixed runs) and per-run breakdowns, as plain data."""
    classifier = classifier or {}

    def cell(variant: str, lighting: str, replica: int, best: bool) -> EvalResult | None:
        runs = [x for x in results if x.replica == replica]
        return (
            best_over_thresholds(runs, variant, lighting)
            if best
            else next(
                (x for x in runs if x.variant == variant and x.lighting == lighting and not x.validation),
                None,
            )
        )

    def row(variant: str, lighting: str, best: bool = False) -> dict:
        """One table cell, pooled over the model's training replicas (each paired with its stage-1 replica)."""
        replicas = sorted({x.replica for x in results if x.variant == variant and x.lighting == lighting})
        runs = [r for r in (cell(variant, lighting, i, best) for i in replicas) if r]
        out = pooled_rate(runs)
        thresholds = [r.threshold for r in runs]
        out["threshold"] = thresholds[0] if len(set(thresholds)) <= 1 and thresholds else thresholds
        if runs:
            bases = [
                cell(BASE_OF[variant], lighting, r.replica, False)
                or cell(BASE_OF[variant], lighting, 0, False)
                if variant in BASE_OF
                else None
                for r in runs
            ]
            parts = [breakdown(r, b) for r, b in zip(runs, bases, strict=True)]
            out.update(_sum_breakdowns(parts))
            if "rescued" in out:  # every run paired: the stage-1 runs those pairs compare against, counted
                out["stage1_paired"] = {"k": sum(b.k for b in bases), "n": sum(b.n for b in bases)}
        return out

    t1 = {v: {"ours": row(v, "curtain"), "paper": rate(*PAPER["table1"].get(v, (0, 0)))} for v in TABLE1}
    sweep = {}  # the validation sweep of each replica: its threshold is that replica's own choice
    for v in TABLE3:
        for i in sorted({r.replica for r in results if r.variant == v and r.validation} or {0}):
            sweep[v if i == 0 else f"{v} (replica {i})"] = [
                {"threshold": r.threshold, **rate(r.k, r.n)}
                for r in results
                if r.variant == v and r.validation and r.replica == i
            ]
    t2 = {
        v: {"ours": classifier.get(v, {}), "paper_accuracy_pct": PAPER["table2"][v]}
        for v in ("baseline", "proposed")
    }
    t3 = {v: {"ours": row(v, "curtain", best=True), "paper": rate(*PAPER["table3"][v])} for v in TABLE3}
    t4 = {
        v: {
            light: {"ours": row(v, light, best=v.endswith("+sub")), "paper": rate(*PAPER["table4"][v][light])}
            for light in TABLE4
        }
        for v in PAPER["table4"]
    }
    lightings = ("curtain", *TABLE4)
    peer_rows = {
        p: {
            light: row(p, light)
            for light in lightings
            if any(r.variant == p and r.lighting == light for r in results)
        }
        for p in peers
    }

    def pooled(variant: str) -> dict:
        k = n = 0
        for light in TABLE4:
            r = t4[variant][light]["ours"]
            k, n = k + r["k"], n + r["n"]
        return rate(k, n)

    t4_pooled = {v: pooled(v) for v in PAPER["table4"]}
    names = {r.variant for r in results if not r.validation}
    measured = [s for s in sizes if any(sized(v, s) in names for v in SIZE_MODELS)]
    curve = {
        size: {v: row(sized_variant(v, size, image_size), "curtain") for v in SIZE_MODELS}
        for size in sorted({*measured, *([image_size] if measured and image_size else [])})
    }
    verdicts = table_verdicts(t1, t2, t3, t4_pooled, curve)
    return {
        "table1": t1,
        "table2": t2,
        "table3": t3,
        "threshold_sweep": sweep,
        "table4": t4,
        "table4_pooled": t4_pooled,
        "peers": peer_rows,
        "sizes": curve,
        "verdicts": verdicts,
    }


def validation_curves(train_dir: Path) -> dict[str, dict]:
    """Each stage-1-style run's validation loss at every scored checkpoint, from the files the pipeline wrote: its
    ``selected.json`` (the scores, in checkpoint order) and each checkpoint's ``train_config.json`` (the batch
    size). ``{run: {"samples": [step × batch, ...], "val_loss": [...], "selected": samples of the evaluated one}}``;
    stage-2 runs (another loss on another set) are left out."""
    curves = {}
    for sel in sorted(Path(train_dir).glob("*/selected.json")):
        chosen = json.loads(sel.read_text())
        scores = [s for s in chosen["scores"] if s.get("stage") != "recovery"]
        if not scores:
            continue
        samples = []
        for s in scores:
            step = Path(s["checkpoint"]).parent.name  # checkpoints/<step>/pretrained_model
            cfg = json.loads(
                (sel.parent / "checkpoints" / step / "pretrained_model" / "train_config.json").read_text()
            )
            samples.append(int(step) * int(cfg["batch_size"]))
        pick = next(i for i, s in enumerate(scores) if s["checkpoint"] == chosen["checkpoint"])
        curves[sel.parent.name] = {
            "samples": samples,
            "val_loss": [float(s["val_loss"]) for s in scores],
            "selected": samples[pick],
        }
    return curves
