import json
import math

import pytest

from lerobot_lhi.experiments.markdown import render_markdown, write_results
from lerobot_lhi.experiments.plots import plot_fig13, plot_success
from lerobot_lhi.experiments.stats import EvalResult, best_over_thresholds, wilson_interval
from lerobot_lhi.experiments.tables import build_tables


@pytest.mark.parametrize("k,n,lo,hi", [(8, 10, 0.4902, 0.9433), (0, 10, 0.0, 0.2775), (10, 10, 0.7225, 1.0)])
def test_wilson_matches_closed_form_values(k, n, lo, hi):
    got = wilson_interval(k, n)
    assert got == pytest.approx((lo, hi), abs=5e-4)


def test_wilson_rejects_impossible_counts():
    with pytest.raises(ValueError, match="k=11"):
        wilson_interval(11, 10)


def _run(variant, lighting, k, n, threshold=None, failure="outside_hole", pullbacks=0):
    return EvalResult(
        variant,
        lighting,
        [True] * k + [False] * (n - k),
        threshold,
        failures=[None] * k + [failure] * (n - k),
        pullbacks=[pullbacks] * n,
    )


def _known_results():
    res = [
        _run("baseline", "curtain", 6, 10, failure="not_inserted"),
        _run("proposed", "curtain", 9, 10, failure="wire_bent"),
    ]
    res += [_run("baseline+sub", "curtain", k, 10, t) for t, k in ((0.5, 5), (0.6, 7), (0.7, 7), (0.8, 4))]
    res += [
        _run("proposed+sub", "curtain", k, 10, t, pullbacks=1)
        for t, k in ((0.5, 9), (0.6, 10), (0.7, 10), (0.8, 8))
    ]
    for light, (a, b, c) in {"sunny": (5, 8, 9), "cloudy": (6, 8, 10), "night": (4, 9, 9)}.items():
        res += [
            _run("proposed", light, a, 10),
            _run("proposed+ref", light, b, 10),
            _run("proposed+ref+sub", light, c, 10, 0.5),
        ]
    res.append(_run("act", "curtain", 3, 10, failure="timeout"))
    return res


def test_tables_from_known_eval_results(tmp_path):
    res = _known_results()
    clf = {
        "baseline": {"accuracy_pct": 80.0, "correct": 80, "n": 100},
        "proposed": {"accuracy_pct": 90.0, "correct": 90, "n": 100},
    }
    t = build_tables(res, clf, peers=("act",))
    assert t["table1"]["proposed"]["ours"]["k"] == 9 and t["table1"]["baseline"]["ours"]["n"] == 10
    assert t["table1"]["proposed"]["ours"]["ci95"] == pytest.approx([59.6, 98.2], abs=0.1)
    # best of the sweep, lowest threshold on ties
    assert t["table3"]["baseline+sub"]["ours"]["threshold"] == 0.6
    assert t["table3"]["proposed+sub"]["ours"]["k"] == 10
    assert t["table4"]["proposed+ref"]["night"]["ours"]["k"] == 9
    assert t["table4_pooled"]["proposed"]["k"] == 15 and t["table4_pooled"]["proposed"]["n"] == 30
    assert t["table1"]["baseline"]["paper"]["k"] == 27
    assert t["peers"]["act"]["curtain"]["failures"]["timeout"] == 7
    assert t["table3"]["proposed+sub"]["ours"]["recovery_fired"] == 10
    assert "holds" in t["verdicts"]["table1"] and "cannot tell them apart" in t["verdicts"]["table1"]
    assert "holds" in t["verdicts"]["table2"]
    # every failed episode lands in exactly one breakdown column
    for row in (
        t["table1"]["baseline"]["ours"],
        t["table3"]["baseline+sub"]["ours"],
        t["peers"]["act"]["curtain"],
    ):
        assert sum(row["failures"].values()) == row["n"] - row["k"]
    assert t["table1"]["baseline"]["ours"]["failures"]["not_inserted"] == 4
    md, js = write_results(t, res, tmp_path)
    text = md.read_text()
    assert "90.0 % (9/10, 95 % CI 60–98)" in text and "75.0 % (27/36" in text
    assert "| 1 | baseline | curtain | 0 | 0 | 4 | 0 | 0 | 0 | 0 | 0 |" in text
    assert json.loads(js.read_text())["tables"]["table1"]["proposed"]["ours"]["k"] == 9
    assert plot_success(t, tmp_path / "s.png").stat().st_size > 1000


def test_verdict_says_when_ordering_fails():
    res = [_run("baseline", "curtain", 9, 10), _run("proposed", "curtain", 5, 10)]
    t = build_tables(res)
    assert "does NOT hold" in t["verdicts"]["table1"]
    assert t["verdicts"]["table2"] == "Not measured here."


def test_best_over_thresholds_missing_variant_is_none():
    assert best_over_thresholds([], "proposed", "curtain") is None


def test_fig13_plot(tmp_path):
    p = plot_fig13(
        [0, 0, 1, 1, 0],
        {"baseline": [0.1, 0.6, 0.7, 0.4, 0.2], "proposed": [0, 0.1, 0.9, 0.8, 0.1]},
        tmp_path / "f.png",
        episode_starts=[0, 3],
    )
    assert p.stat().st_size > 1000


def test_false_triggers_and_saves_are_counted_against_the_base_model_on_the_same_seeds():
    from lerobot_lhi.experiments.stats import breakdown

    base = EvalResult(
        "proposed", "curtain", [True, True, False, False], failures=[None, None, "wire_bent", "timeout"]
    )
    sub = EvalResult(
        "proposed+sub",
        "curtain",
        [True, False, True, False],
        0.7,
        failures=[None, "timeout", None, "timeout"],
        pullbacks=[1, 2, 1, 0],
    )
    b = breakdown(sub, base)
    assert b["false_triggers"] == 2  # fired in episodes 0 and 1, which the base model inserted
    assert b["saves"] == 1  # fired in episode 2, which the base model failed, and it succeeded
    assert b["recovery_fired"] == 3 and b["recovery_then_success"] == 2
    assert "false_triggers" not in breakdown(sub)


def test_validation_sweep_runs_are_never_table_cells():
    res = _known_results() + [_run("proposed+sub", "curtain", 10, 10, 0.9)]
    res[-1].validation = True
    t = build_tables(res)
    assert t["table3"]["proposed+sub"]["ours"]["threshold"] != 0.9
    assert [x["threshold"] for x in t["threshold_sweep"]["proposed+sub"]] == [0.9]


def _write_run(train_dir, run, batch, steps_losses, chosen, stage="insertion"):
    """A run folder as lerobot-train and validate leave it: checkpoints/<step>/pretrained_model + selected.json."""
    scores = []
    for step, loss in steps_losses:
        ck = train_dir / run / "checkpoints" / f"{step:06d}" / "pretrained_model"
        ck.mkdir(parents=True)
        (ck / "train_config.json").write_text(json.dumps({"batch_size": batch, "steps": steps_losses[-1][0]}))
        scores.append({"checkpoint": str(ck), "val_loss": loss, **({"stage": stage} if stage else {})})
    (train_dir / run / "selected.json").write_text(
        json.dumps(
            {
                "checkpoint": scores[chosen]["checkpoint"],
                "val_loss": scores[chosen]["val_loss"],
                "scores": scores,
            }
        )
    )


def test_validation_curves_from_the_runs_files(tmp_path):
    from lerobot_lhi.experiments.plots import plot_curves
    from lerobot_lhi.experiments.tables import validation_curves

    train = tmp_path / "train"
    _write_run(train, "proposed", 32, [(100, 0.2), (200, 0.1), (300, 0.12)], chosen=1)
    _write_run(train, "act", 16, [(200, 0.9), (400, 0.5), (600, 0.45)], chosen=2, stage=None)
    _write_run(train, "room_proposed", 32, [(100, 0.3), (200, 0.2)], chosen=1)
    # stage 2: not drawn
    _write_run(train, "proposed+sub", 32, [(100, 1.0), (200, 0.8)], chosen=1, stage="recovery")
    (train / "weak").mkdir()  # no selected.json: never scored, not drawn
    curves = validation_curves(train)
    assert set(curves) == {"act", "proposed", "room_proposed"}
    assert curves["proposed"] == {
        "samples": [3200, 6400, 9600],
        "val_loss": [0.2, 0.1, 0.12],
        "selected": 6400,
    }
    assert curves["act"]["samples"] == [3200, 6400, 9600] and curves["act"]["selected"] == 9600
    md = render_markdown({**build_tables([]), "curves": curves})
    assert (
        "![validation loss against samples seen](curves.png)" in md
        and "divided by its value at the first" in md
    )
    assert "| LeRobot ACT (manual) | 3200, 6400, 9600 | 0.9 → 0.5 → 0.45 | 9600 |" in md
    assert "| Proposed (CNN²), room | 3200, 6400 | 0.3 → 0.2 | 6400 |" in md
    assert plot_curves(curves, tmp_path / "curves.png").stat().st_size > 1000


def test_size_curve_table_verdict_and_plot(tmp_path):
    from lerobot_lhi.experiments.plots import plot_sizes

    res = [
        _run("baseline", "curtain", 6, 10),
        _run("proposed", "curtain", 9, 10),  # the run's own 128²
        _run("baseline_64px", "curtain", 8, 10),
        _run("proposed_64px", "curtain", 7, 10),
        _run("baseline_96px", "curtain", 7, 10),
        _run("proposed_96px", "curtain", 8, 10, failure="wire_bent"),
    ]
    t = build_tables(res, image_size=128, sizes=(64, 96))
    assert list(t["sizes"]) == [64, 96, 128]
    assert [(t["sizes"][s]["baseline"]["k"], t["sizes"][s]["proposed"]["k"]) for s in (64, 96, 128)] == [
        (8, 7),
        (7, 8),
        (6, 9),
    ]
    assert t["sizes"][96]["proposed"]["failures"]["wire_bent"] == 2
    assert (
        "64²: -10.0 points" in t["verdicts"]["sizes"]
        and "grows with the image size at every step" in t["verdicts"]["sizes"]
    )
    md = render_markdown(t)
    assert "## Success against image size" in md and "| 64² | 80.0 % (8/10" in md
    assert plot_sizes(t["sizes"], tmp_path / "size.png").stat().st_size > 1000
    # a gap that shrinks is said plainly; no size results: no section, no plot
    res[-1] = _run("proposed_96px", "curtain", 5, 10)
    assert "does NOT grow" in build_tables(res, image_size=128, sizes=(64, 96))["verdicts"]["sizes"]
    none = build_tables(res[:2], image_size=128, sizes=(64, 96))
    assert none["sizes"] == {} and "image size" not in render_markdown(none)
    assert plot_sizes({}, tmp_path / "none.png") is None and not (tmp_path / "none.png").exists()


def _replicas(variant: str, ks: list[int], n: int = 36) -> list[EvalResult]:
    return [EvalResult(variant, "curtain", [i < k for i in range(n)], replica=r) for r, k in enumerate(ks)]


def test_an_ordering_that_one_replica_carries_is_not_stated():
    """CNN² replicas 36, 36, 18 of 36 against the baseline's 22, 22, 22: pooled 83 % > 61 %, and Wilson intervals over
    the 108 pooled episodes would not overlap, but one retrain halves CNN²'s rate: the interval over replicas and
    seeds covers zero."""
    t = build_tables(_replicas("proposed", [36, 36, 18]) + _replicas("baseline", [22, 22, 22]))
    cnn2 = t["table1"]["proposed"]["ours"]
    assert (cnn2["k"], cnn2["n"]) == (90, 108) and cnn2["replicas"] == pytest.approx([100, 100, 50])
    assert wilson_interval(90, 108)[0] > wilson_interval(66, 108)[1]  # the pooled-Wilson view would call it
    assert cnn2["ci95"][0] < 60  # the interval over replicas reaches far below the two good ones
    assert "3 × 36; replicas 50–100 %" in render_markdown(t)
    v = t["verdicts"]["table1"]
    assert "holds" in v and "covers zero" in v and "3 + 3 training replicas" in v


def test_an_ordering_every_replica_agrees_on_is_stated():
    t = build_tables(_replicas("proposed", [33, 34, 33]) + _replicas("baseline", [20, 21, 19]))
    v = t["verdicts"]["table1"]
    assert "holds" in v and "excludes zero" in v
    t = build_tables(_replicas("proposed", [20, 21, 19]) + _replicas("baseline", [33, 34, 33]))
    assert "does NOT hold" in t["verdicts"]["table1"] and "excludes zero" in t["verdicts"]["table1"]


def test_one_run_each_says_training_noise_is_not_covered():
    t = build_tables(_replicas("proposed", [30]) + _replicas("baseline", [20]))
    assert "training noise is not covered" in t["verdicts"]["table1"]


def test_sub_modules_against_their_own_stage1_replica_paired_on_the_seeds():
    """Replica 0's sub-modules rescue 7 episodes and ruin 1 of its stage-1 model's; replica 1's loop in 3 episodes
    (timeouts after >= 3 pull-backs) its stage-1 replica inserted: counted per replica, tested on the pooled pairs."""
    n = 12
    base = [
        EvalResult("baseline", "curtain", [i >= 7 for i in range(n)], replica=0),
        EvalResult("baseline", "curtain", [True] * n, replica=1),
    ]
    sub0 = [i != 7 for i in range(n)]  # rescues 0..6, ruins 7
    sub1 = [i >= 3 for i in range(n)]  # ruins 0..2, each a trigger loop
    subs = [
        EvalResult(
            "baseline+sub",
            "curtain",
            sub0,
            0.8,
            failures=[None if s else "outside_hole" for s in sub0],
            pullbacks=[1 if i < 7 else 0 for i in range(n)],
            replica=0,
        ),
        EvalResult(
            "baseline+sub",
            "curtain",
            sub1,
            0.8,
            failures=[None if s else "timeout" for s in sub1],
            pullbacks=[5 if i < 3 else 0 for i in range(n)],
            replica=1,
        ),
    ]
    t = build_tables(base + subs)
    r = t["table3"]["baseline+sub"]["ours"]
    assert (r["rescued"], r["ruined"], r["loops"]) == (7, 4, 3)
    assert r["mcnemar_p"] == pytest.approx(2 * sum(math.comb(11, i) for i in range(5)) / 2**11)
    assert r["false_triggers"] == 3 and r["saves"] == 7
    md = render_markdown(t)
    assert "## Sub-modules against their own stage-1 model" in md and "| 20/24 | 17/24 | 7 | 4 |" in md


def _drawn_success(monkeypatch, tmp_path, tables):
    """plot_success's figure, caught as it is saved: {tick label: what is drawn there}, and the legend's texts."""
    import matplotlib.container as mcontainer

    from lerobot_lhi.experiments import plots

    figs = []
    save = plots.save
    monkeypatch.setattr(plots, "save", lambda plt, fig, path: (figs.append(fig), save(plt, fig, path))[1])
    assert plot_success(tables, tmp_path / "success.png").stat().st_size > 1000
    (ax,) = figs[0].axes
    ticks = dict(zip(ax.get_xticks(), (t.get_text() for t in ax.get_xticklabels()), strict=True))

    def label_at(x):
        tick = min(ticks, key=lambda t: abs(t - x))
        assert abs(tick - x) < 0.5, f"a mark at x={x} beside no tick"
        return ticks[tick]

    drawn = {label: {"ours": [], "paper": [], "ci": [], "dots": []} for label in ticks.values()}
    for c in ax.containers:
        if isinstance(c, mcontainer.BarContainer):
            side = "paper" if "paper" in str(c.get_label()) else "ours"
            for p in c.patches:
                drawn[label_at(p.get_x() + p.get_width() / 2)][side].append(p.get_height())
        elif isinstance(c, mcontainer.ErrorbarContainer):
            for segment in c.lines[2][0].get_segments():
                (x, lo), (_, hi) = segment
                drawn[label_at(x)]["ci"].append((min(lo, hi), max(lo, hi), str(c.get_label())))
    caps = {
        id(cap) for c in ax.containers if isinstance(c, mcontainer.ErrorbarContainer) for cap in c.lines[1]
    }
    for line in ax.lines:
        if id(line) not in caps and line.get_marker() not in (None, "None", "", " "):
            for x, y in zip(line.get_xdata(), line.get_ydata(), strict=True):
                drawn[label_at(x)]["dots"].append(y)
    legend = [t.get_text() for t in ax.get_legend().get_texts()] if ax.get_legend() else []
    return drawn, legend


def test_success_plot_draws_only_measured_cells_each_with_the_tables_interval(monkeypatch, tmp_path):
    """The baseline CNN three times (bootstrap interval), CNN² once (Wilson), one Table 4 cell and one peer: four of
    ours, the paper's beside the three it has; no bar for the unmeasured ablation, Table 3 or the other Table 4
    cells, and each error bar is the interval the table prints for that cell."""
    res = _replicas("baseline", [20, 30, 25]) + _replicas("proposed", [30])
    res += [_run("proposed", "sunny", 7, 10), _run("act", "curtain", 3, 10)]
    t = build_tables(res, peers=("act",))
    drawn, legend = _drawn_success(monkeypatch, tmp_path, t)
    cells = {
        "T1 baseline": t["table1"]["baseline"],
        "T1 proposed": t["table1"]["proposed"],
        "T4 proposed sunny": t["table4"]["proposed"]["sunny"],
    }
    assert set(drawn) == {*cells, "act curtain"}
    peer = t["peers"]["act"]["curtain"]
    assert (
        drawn["act curtain"]["ours"] == pytest.approx([peer["pct"]]) and drawn["act curtain"]["paper"] == []
    )
    for label, c in cells.items():
        assert drawn[label]["ours"] == pytest.approx([c["ours"]["pct"]])
        assert drawn[label]["paper"] == pytest.approx([c["paper"]["pct"]])
    # the replicated cell: the hierarchical bootstrap's interval, wider than the pooled episodes' Wilson interval
    boot = t["table1"]["baseline"]["ours"]
    lo_w, hi_w = (100 * x for x in wilson_interval(75, 108))
    assert boot["ci95"][0] < lo_w and boot["ci95"][1] > hi_w
    ((lo, hi, kind),) = drawn["T1 baseline"]["ci"]
    assert (lo, hi) == pytest.approx(boot["ci95"]) and "bootstrap" in kind
    assert sorted(drawn["T1 baseline"]["dots"]) == pytest.approx(sorted(boot["replicas"]))
    for label, c in [
        *((k, v["ours"]) for k, v in cells.items() if k != "T1 baseline"),
        ("act curtain", peer),
    ]:
        ((lo, hi, kind),) = drawn[label]["ci"]
        assert (lo, hi) == pytest.approx(
            [100 * x for x in wilson_interval(c["k"], c["n"])]
        ) and "Wilson" in kind
        assert drawn[label]["dots"] == []
    assert any("bootstrap" in s for s in legend) and any("Wilson" in s for s in legend)
    assert not any("Wilson" in s and "bootstrap" not in s and "ours" in s for s in legend)


def test_success_plot_with_nothing_measured_draws_no_bar(monkeypatch, tmp_path):
    drawn, _ = _drawn_success(monkeypatch, tmp_path, build_tables([]))
    assert drawn == {}


def test_the_paired_table_counts_only_the_stage1_replica_it_compares():
    """One sub-module replica (trained from stage-1 replica 0) against a stage-1 model with three replicas: the
    stage-1 column counts replica 0's 36 pairs (34/36), the rescued / ruined columns' pairs, not all 108."""
    base = _replicas("baseline", [34, 36, 35])
    sub = EvalResult("baseline+sub", "curtain", [True] * 36, 0.7, pullbacks=[0] * 34 + [1, 1], replica=0)
    t = build_tables(base + [sub])
    assert t["table1"]["baseline"]["ours"]["k"] == 105  # Table 1 still pools every replica
    r = t["table3"]["baseline+sub"]["ours"]
    assert (r["rescued"], r["ruined"]) == (2, 0)
    md = render_markdown(t)
    assert "| Baseline + sub-modules | curtain | 36/36 | 34/36 | 2 | 0 |" in md
    assert "105/108 | 2 | 0 |" not in md
