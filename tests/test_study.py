"""The budget preset's report (``experiments.study``): cells, paired comparisons, the normalisation rule, the budget
curve, from hand-made evaluation results and validation curves."""

import pytest

from lerobot_lhi.experiments.plan import replica_name
from lerobot_lhi.experiments.stats import EvalResult
from lerobot_lhi.experiments.study import plot_budget, study_markdown, study_tables


def _replicas(variant: str, ks: list[int], n: int = 36) -> list[EvalResult]:
    return [EvalResult(variant, "curtain", [i < k for i in range(n)], replica=r) for r, k in enumerate(ks)]


def _curves(variant: str, losses: list[float]) -> dict:
    return {
        replica_name(variant, r): {"samples": [1600, 3200], "val_loss": [0.3, v], "selected": 3200}
        for r, v in enumerate(losses)
    }


def test_the_study_compares_paired_cells_and_picks_normalisation_by_validation_loss(tmp_path):
    results = (
        _replicas("baseline", [35, 35, 34])
        + _replicas("proposed", [36, 35, 36])
        + _replicas("baseline-nobn", [30, 28, 31])
        + _replicas("proposed-nobn", [29, 33, 33])
        + _replicas("baseline@4800", [20, 22, 21])
        + _replicas("proposed@4800", [26, 25, 27])
    )
    curves = (
        _curves("baseline", [0.094, 0.095, 0.092])
        | _curves("baseline-nobn", [0.090, 0.091, 0.089])  # lower without: the rule must say so
        | _curves("proposed", [0.087, 0.085, 0.085])
        | _curves("proposed-nobn", [0.11, 0.10, 0.113])
    )
    s = study_tables(results, curves, 9600)
    assert s["cells"]["baseline"]["val_loss"] == pytest.approx([0.094, 0.095, 0.092])
    assert s["cells"]["baseline@4800"]["samples"] == 4800 and "val_loss" in s["cells"]["baseline@4800"]
    assert s["rule"]["baseline"]["batchnorm"] is False and s["rule"]["proposed"]["batchnorm"] is True
    comp = {c["question"]: c["difference"] for c in s["comparisons"]}
    d, lo, hi = comp["Table 1, BatchNorm in both: CNN² − baseline"]
    assert d == pytest.approx(100 * (107 - 104) / 108) and lo <= d <= hi
    d, lo, hi = comp["BatchNorm, baseline: with − without"]
    assert d > 0 and lo > 0  # 104 vs 89 of 108, every replica ahead
    assert "CNN² as its authors built it − ours" not in comp  # not measured: no row
    assert list(s["budgets"]) == [4800, 9600]
    row = s["budgets"][4800]
    assert row["difference"][0] == pytest.approx(100 * (78 - 63) / 108)
    md = "\n".join(study_markdown(s))
    assert "| 4800 |" in md and "| 9600 |" in md and "baseline: none" in md and "proposed: BatchNorm" in md
    assert "28800" not in md  # unmeasured budgets are not drawn
    assert plot_budget(s, tmp_path / "budget.png").stat().st_size > 0


def test_an_empty_study_writes_nothing(tmp_path):
    s = study_tables([], {}, 9600)
    assert study_markdown(s) == [] and plot_budget(s, tmp_path / "b.png") is None
