"""The paper's Tables 1-4 and Fig. 13 from evaluation outputs: numbers with Wilson intervals, plots, plain verdicts.

Everything here is a pure function of what the pipeline measured (``EvalResult`` per variant × lighting ×
threshold, classifier predictions on the LHI test split); nothing is simulated or trained here.
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

from lerobot_lhi.experiments.plan import ABLATION, SIZE_CURVE, STAGE1, STAGE2, TABLE4, sized
from lerobot_lhi.experiments.stats import (
    FAILURES,
    EvalResult,
    _sum_breakdowns,
    best_over_thresholds,
    breakdown,
    difference,
    fmt_rate,
    pooled_rate,
    rate,
)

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
# the tables' names of every model (training-run names for the peers)
NAMES = {
    "baseline": "Baseline (6-layer CNN)",
    "proposed": "Proposed (CNN²)",
    "baseline+sub": "Baseline + sub-modules",
    "proposed+sub": "Proposed + sub-modules (LSTM)",
    "proposed+ref": "Proposed + (L⁻¹, R⁻¹)",
    "proposed+ref+sub": "Proposed + (L⁻¹, R⁻¹) + sub-modules",
    "proposed-mono": "Ablation: CNN² fed one eye (no parallax)",
    "act": "LeRobot ACT (manual)",
    "diffusion": "LeRobot Diffusion (manual)",
    "act+hg": "LeRobot ACT (manual + interventions, HG-DAgger)",
    "diffusion+hg": "LeRobot Diffusion (manual + interventions, HG-DAgger)",
}


def run_name(run: str) -> str:
    """A training run's name in the tables: Table 4's runs are the room's (``room_proposed``)."""
    model = run.removeprefix("room_")
    return NAMES.get(model, model) + (", room" if model != run else "")


# the stage-1 model each model with sub-modules is built on: evaluated on the same seeds, it tells which episodes
# needed a recovery at all
BASE_OF = {v.name: v.base.removeprefix("room_") for v in STAGE2}
# the tables' rows, as the plan defines them: Table 1 the lab's stage-1 models (and the parallax ablation), Table 3
# the lab's models with sub-modules
TABLE1 = tuple(v.name for v in (*STAGE1, ABLATION) if v.condition == "lab")
TABLE3 = tuple(v.name for v in STAGE2 if v.condition == "lab")


def _verdict(ours_hi: dict, ours_lo: dict, hi_name: str, lo_name: str) -> str:
    """Does the paper's ordering hi_name > lo_name hold here, and does the 95 % interval of the difference (over
    training replicas and evaluation seeds, ``difference``) exclude zero? Without per-run outcomes (pooled Table 4
    rows), whether the two Wilson intervals overlap."""
    if not ours_hi["n"] or not ours_lo["n"]:
        return f"Not measured here: {hi_name} vs {lo_name}."
    diff = difference(ours_hi, ours_lo)
    if diff is not None:
        d, lo, hi = diff
        n_hi, n_lo = len(ours_hi["runs"]), len(ours_lo["runs"])
        reps = (
            f"{n_hi} + {n_lo} training replicas"
            if max(n_hi, n_lo) > 1
            else "one training run each: training noise is not covered"
        )
        gap = f"difference {d:+.1f} points, 95 % CI {lo:+.1f} to {hi:+.1f} ({reps})"
        if d > 0:
            sig = (
                "the interval excludes zero"
                if lo > 0
                else "the interval covers zero, so this sample cannot tell them apart"
            )
            return (
                f"The paper's ordering holds: {hi_name} {ours_hi['pct']:.1f} % > {lo_name} {ours_lo['pct']:.1f} %, "
                f"{gap}: {sig}."
            )
        if d == 0:
            return (
                f"The paper's ordering does not show here: {hi_name} and {lo_name} tie at {ours_hi['pct']:.1f} % "
                f"({gap})."
            )
        sig = (
            "the interval excludes zero"
            if hi < 0
            else "the interval covers zero, so this sample cannot tell them apart"
        )
        return (
            f"The paper's ordering does NOT hold here: {hi_name} {ours_hi['pct']:.1f} % < {lo_name} "
            f"{ours_lo['pct']:.1f} %, {gap}: {sig}."
        )
    if ours_hi["pct"] > ours_lo["pct"]:
        sig = (
            "and the 95 % intervals do not overlap"
            if ours_hi["ci95"][0] > ours_lo["ci95"][1]
            else ("but the 95 % intervals overlap, so this sample cannot tell them apart")
        )
        return f"The paper's ordering holds: {hi_name} {ours_hi['pct']:.1f} % > {lo_name} {ours_lo['pct']:.1f} %, {sig}."
    if ours_hi["pct"] == ours_lo["pct"]:
        return (
            f"The paper's ordering does not show here: {hi_name} and {lo_name} tie at {ours_hi['pct']:.1f} %."
        )
    return (
        f"The paper's ordering does NOT hold here: {hi_name} {ours_hi['pct']:.1f} % < "
        f"{lo_name} {ours_lo['pct']:.1f} %."
    )


SIZE_MODELS = tuple(v.name for v in SIZE_CURVE)  # the size curve: Table 1's two models at other per-eye sizes


def sized_variant(variant: str, size: int, image_size: int | None) -> str:
    """The result name of ``variant`` at ``size`` per eye: itself at the run's own image size, else ``sized``."""
    return variant if size == image_size else sized(variant, size)


def _size_verdict(sizes: dict) -> str:
    gaps = {
        s: by["proposed"]["pct"] - by["baseline"]["pct"]
        for s, by in sizes.items()
        if by["proposed"]["n"] and by["baseline"]["n"]
    }
    if len(gaps) < 2:
        return "Not measured here."
    text = "; ".join(
        f"{NAMES[v]}: " + " → ".join(f"{by[v]['pct']:.0f} %" for by in sizes.values()) for v in SIZE_MODELS
    )
    text += f" (at {' → '.join(f'{s}²' for s in sizes)}). "
    text += (
        "CNN² minus the baseline CNN: " + ", ".join(f"{s}²: {g:+.1f} points" for s, g in gaps.items()) + ". "
    )
    ordered = [gaps[s] for s in sorted(gaps)]
    if all(b > a for a, b in zip(ordered, ordered[1:], strict=False)):
        return (
            text + "The gap grows with the image size at every step, as 'parallax needs resolution' predicts."
        )
    return (
        text
        + "The gap does NOT grow with the image size at every step: 'parallax needs resolution' does not hold here."
    )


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
    acc = {v: t2[v]["ours"].get("accuracy_pct") for v in t2}
    verdicts = {
        "table1": _verdict(t1["proposed"]["ours"], t1["baseline"]["ours"], "CNN²", "the baseline CNN")
        + (
            ""
            if not t1["proposed-mono"]["ours"]["n"]
            else " Parallax ablation (not in the paper; the expected "
            "ordering is stereo > one eye): "
            + _verdict(
                t1["proposed"]["ours"],
                t1["proposed-mono"]["ours"],
                "CNN² on the stereo pair",
                "CNN² fed one eye",
            ).replace("The paper's ordering", "The ordering")
        ),
        "table2": (
            "Not measured here."
            if None in acc.values()
            else (
                f"The paper's ordering holds: LSTM classifier {acc['proposed']:.1f} % > one-frame {acc['baseline']:.1f} %."
                if acc["proposed"] > acc["baseline"]
                else f"The paper's ordering does NOT hold here: LSTM classifier {acc['proposed']:.1f} % ≤ one-frame "
                f"{acc['baseline']:.1f} %."
            )
        ),
        "table3": _verdict(
            t3["proposed+sub"]["ours"],
            t3["baseline+sub"]["ours"],
            "CNN² + LSTM sub-modules",
            "the baseline with sub-modules",
        ),
        "table4": " ".join(
            [
                _verdict(t4_pooled["proposed+ref"], t4_pooled["proposed"], "no-wire images", "without them"),
                _verdict(
                    t4_pooled["proposed+ref+sub"],
                    t4_pooled["proposed+ref"],
                    "with sub-modules",
                    "without them",
                ),
            ]
        ),
        "sizes": _size_verdict(curve),
    }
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


def render_markdown(tables: dict, header: str = "") -> str:
    L = [header] if header else []
    L += [
        "## Table 1 — success without sub-modules (curtain)",
        "",
        "| policy | ours | paper |",
        "|---|---|---|",
    ]
    names = NAMES
    for v, r in tables["table1"].items():
        if r["ours"]["n"]:
            L.append(f"| {names[v]} | {fmt_rate(r['ours'])} | {fmt_rate(r['paper'])} |")
    L += [
        "",
        tables["verdicts"]["table1"],
        "",
        "## Table 2 — recovery-classifier accuracy on the LHI test split (threshold 0.5)",
        "",
        "| classifier | ours | paper |",
        "|---|---|---|",
    ]
    for v, r in tables["table2"].items():
        o = r["ours"]
        ours = f"{o['accuracy_pct']:.1f} % ({o['correct']}/{o['n']} frames)" if o else "–"
        L.append(
            f"| {'one-frame (baseline)' if v == 'baseline' else 'LSTM (proposed)'} | {ours} | {r['paper_accuracy_pct']:.1f} % |"
        )
    L += [
        "",
        tables["verdicts"]["table2"],
        "",
        "## Table 3 — success with sub-modules (curtain; threshold chosen on validation seeds)",
        "",
        "| policy | threshold | ours | paper (best of its sweep) |",
        "|---|---|---|---|",
    ]
    for v, r in tables["table3"].items():
        L.append(
            f"| {names[v]} | {r['ours']['threshold']} | {fmt_rate(r['ours'])} | {fmt_rate(r['paper'])} |"
        )
    L += [
        "",
        tables["verdicts"]["table3"],
        "",
        "Validation sweep (validation seeds, never the evaluation seeds):",
        "",
        "| policy | "
        + " | ".join(str(x["threshold"]) for x in next(iter(tables["threshold_sweep"].values()), []))
        + " |",
        "|---|" + "---|" * len(next(iter(tables["threshold_sweep"].values()), [])),
    ]
    for v, rows in tables["threshold_sweep"].items():
        model, _, replica = v.partition(" (")
        L.append(
            f"| {names[model]}{' (' + replica if replica else ''} | "
            + " | ".join(f"{x['k']}/{x['n']}" for x in rows)
            + " |"
        )
    L += [
        "",
        "## Table 4 — lighting × no-wire images × sub-modules",
        "",
        "| policy | lighting | ours | paper |",
        "|---|---|---|---|",
    ]
    if not any(r["ours"]["n"] for by in tables["table4"].values() for r in by.values()):
        L.append(
            "| (not run: Table 4 needs the room's own demonstrations; see the standard and paper presets) | | | |"
        )
    for v, by_light in tables["table4"].items():
        for light, r in by_light.items():
            if r["ours"]["n"] or any(x["ours"]["n"] for by in tables["table4"].values() for x in by.values()):
                L.append(f"| {names[v]} | {light} | {fmt_rate(r['ours'])} | {fmt_rate(r['paper'])} |")
    L += ["", tables["verdicts"]["table4"], ""]
    if tables["peers"]:
        L += ["## LeRobot peers on the same seeds", "", "| policy | lighting | success |", "|---|---|---|"]
        for p, by_light in tables["peers"].items():
            for light, r in by_light.items():
                L.append(f"| {names.get(p, p)} | {light} | {fmt_rate(r)} |")
        L.append("")
    if tables.get("sizes"):
        L += [
            "## Success against image size (lab, stage 1, curtain)",
            "",
            "The same demonstrations (the same seeds, rendered at the same size and area-averaged to each), the same "
            "budget and checkpoint rule and the same evaluation seeds at every size.",
            "",
            "| per-eye size | " + " | ".join(NAMES[v] for v in SIZE_MODELS) + " |",
            "|---|" + "---|" * len(SIZE_MODELS),
        ]
        for size, by in tables["sizes"].items():
            L.append(f"| {size}² | " + " | ".join(fmt_rate(by[v]) for v in SIZE_MODELS) + " |")
        L += ["", tables["verdicts"]["sizes"], ""]
    if tables.get("curves"):
        L += curves_markdown(tables["curves"])
    if tables.get("cost"):
        L += cost_markdown(tables["cost"])
    L += submodules_markdown(tables)
    L += [
        "## Failure breakdown",
        "",
        "False triggers: recovery fired in an episode the same model without sub-modules inserted on the same seed; "
        "saves: it fired where that model failed, and the episode succeeded.",
        "",
        "| table | policy | lighting | "
        + " | ".join(f.replace("_", " ") for f in FAILURES)
        + " | recovery fired | recovered → success | false triggers | saves |",
        "|---|---|---|" + "---|" * (len(FAILURES) + 4),
    ]
    for tname, rows in _breakdown_rows(tables):
        for label, light, r in rows:
            if "failures" in r:
                cells = " | ".join(str(r["failures"].get(f, 0)) for f in FAILURES)
                extra = " | ".join(str(r.get(k, "–")) for k in ("false_triggers", "saves"))
                L.append(
                    f"| {tname} | {label} | {light} | {cells} | {r['recovery_fired']} | {r['recovery_then_success']} "
                    f"| {extra} |"
                )
    return "\n".join(L) + "\n"


SUBMODULES_CAPTION = (
    "Each model with sub-modules against its own stage-1 model (each replica against the stage-1 "
    "replica it was trained from), episode by episode on the same seeds: *rescued*, the stage-1 "
    "model failed and the sub-modules inserted; *ruined*, the reverse; *stage 1 alone* counts the same "
    "pairs (only the stage-1 replicas compared). McNemar's exact test on those "
    "discordant pairs, counted over every replica × seed pair; a *loop* is an episode that ran out of "
    "time after 3 or more pull-backs."
)


def submodules_markdown(tables: dict) -> list[str]:
    """results.md's paired comparison of every model with sub-modules against its stage-1 model."""
    rows = [(v, "curtain", r["ours"]) for v, r in tables["table3"].items()]
    rows += [
        (v, light, r["ours"]) for v, by in tables["table4"].items() if v in BASE_OF for light, r in by.items()
    ]
    rows = [row for row in rows if row[2]["n"] and "rescued" in row[2]]
    if not rows:
        return []
    L = [
        "## Sub-modules against their own stage-1 model (paired on the seeds)",
        "",
        SUBMODULES_CAPTION,
        "",
        "| policy | lighting | with sub-modules | stage 1 alone | rescued | ruined | McNemar exact p | loops | "
        "false triggers | saves |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for v, light, r in rows:
        # the stage-1 runs these pairs compare (not the stage-1 cell, which pools every replica)
        base = r.get("stage1_paired")
        alone = f"{base['k']}/{base['n']}" if base and base["n"] else "–"
        L.append(
            f"| {NAMES[v]} | {light} | {r['k']}/{r['n']} | {alone} | "
            f"{r['rescued']} | {r['ruined']} | {r['mcnemar_p']:.2g} | {r['loops']} | {r['false_triggers']} | "
            f"{r['saves']} |"
        )
    return L + [""]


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


CURVES_CAPTION = (
    "Validation loss of every model trained from scratch (our stage 1 and LeRobot's peers), at each "
    "saved checkpoint, against samples seen (step × batch size). Each model's loss is its own training loss in eval mode on its held-out "
    "episodes (ours: RMSE of the scaled action; ACT: L1 of the action chunk; Diffusion: the denoising "
    "MSE under one fixed noise draw), divided by its value at the first checkpoint so that all share "
    "one axis; the circled point is the checkpoint evaluated (the smallest validation loss)."
)


def curves_markdown(curves: dict[str, dict]) -> list[str]:
    """results.md's section on ``curves.png``: the figure, its caption and the numbers it draws."""
    L = [
        "## Validation-loss curves",
        "",
        "![validation loss against samples seen](curves.png)",
        "",
        CURVES_CAPTION,
        "",
        "| model | samples seen at each checkpoint | validation loss | evaluated at (samples) |",
        "|---|---|---|---|",
    ]
    for run, c in curves.items():
        L.append(
            f"| {run_name(run)} | {', '.join(map(str, c['samples']))} | "
            f"{' → '.join(f'{v:.4g}' for v in c['val_loss'])} | {c['selected']} |"
        )
    return L + [""]


COST_CAPTION = (
    "Training: the set each model learned from (data/<name>), the samples it saw (steps × batch "
    "size) and the wall time of its training step(s), checkpoint scoring included, with up to two steps "
    "at a time on one torch thread each (a CNN² run's first epoch, the weak model's step, counted in). "
    "Inference: one control step as lerobot-eval runs it (preprocessor, select_action, postprocessor) "
    "at batch 1 on one torch thread, measured after every other step had finished; mean and worst of "
    "consecutive steps (a chunking policy pays for a new chunk only when its queue runs dry)."
)


def cost_markdown(cost: dict[str, dict]) -> list[str]:
    """results.md's section on each evaluated model's training budget and inference cost."""
    L = [
        "## Training budget and inference cost",
        "",
        COST_CAPTION,
        "",
        "| model | trained on | samples seen | training wall time | inference, ms per control step (mean / worst) |",
        "|---|---|---|---|---|",
    ]
    for run, c in cost.items():
        wall = f"{c['train_s'] / 60:.1f} min" if c.get("train_s") is not None else "–"
        lat = c.get("latency")
        inf = f"{lat['mean_ms']:.1f} / {lat['max_ms']:.1f}" if lat else "–"
        L.append(f"| {run_name(run)} | {c['dataset']} | {c['samples']} | {wall} | {inf} |")
    return L + [""]


def _pyplot():
    """matplotlib's pyplot on the file-only Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(plt, fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)


def plot_curves(curves: dict[str, dict], path: Path) -> Path:
    """``curves.png``: each model's validation loss / its first, against samples seen (see CURVES_CAPTION)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4))
    for run, c in curves.items():
        rel = [v / c["val_loss"][0] if c["val_loss"][0] else float("nan") for v in c["val_loss"]]
        (line,) = ax.plot(c["samples"], rel, marker=".", lw=1, label=run_name(run))
        i = c["samples"].index(c["selected"])
        ax.plot([c["selected"]], [rel[i]], "o", mfc="none", ms=9, color=line.get_color())
    ax.set_xlabel("samples seen (step × batch size)")
    ax.set_ylabel("validation loss / loss at the first checkpoint")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    return _save(plt, fig, path)


def _breakdown_rows(tables: dict):
    yield "1", [(v, "curtain", r["ours"]) for v, r in tables["table1"].items()]
    yield "3", [(v, "curtain", r["ours"]) for v, r in tables["table3"].items()]
    yield "4", [(v, light, r["ours"]) for v, by in tables["table4"].items() for light, r in by.items()]
    yield "peers", [(p, light, r) for p, by in tables["peers"].items() for light, r in by.items()]
    yield (
        "size",
        [
            (f"{v} {size}²", "curtain", r)
            for size, by in tables.get("sizes", {}).items()
            for v, r in by.items()
        ],
    )


def write_results(
    tables: dict, results: list[EvalResult], out_dir: Path, header: str = "", extra: list[str] = ()
) -> tuple[Path, Path]:
    """results.md (the tables, then ``extra``: further sections' lines) and results.json."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    md = out_dir / "results.md"
    md.write_text(render_markdown(tables, header) + "".join(f"{line}\n" for line in extra))
    js = out_dir / "results.json"
    js.write_text(json.dumps({"tables": tables, "runs": [asdict(r) for r in results]}, indent=2))
    return md, js


CI_LEGEND = {
    "bootstrap": "95 % CI: hierarchical bootstrap over training replicas and seeds",
    "wilson": "95 % CI: Wilson",
}


def _legend_rank(label: str) -> int:
    return next(i for i, word in enumerate(("ours", "paper", "bootstrap", "Wilson", "")) if word in label)


def plot_success(tables: dict, path: Path) -> Path:
    """A bar chart of every measured success rate in the tables (a cell with no episodes gets no bar), ours beside
    the paper's; each error bar is the interval the table prints for that cell (``ci_method``: the hierarchical
    bootstrap for a replicated cell, Wilson otherwise), each training replica of a cell a dot."""
    plt = _pyplot()
    cells = [(f"T1 {v}", r["ours"], r["paper"]) for v, r in tables["table1"].items()]
    cells += [(f"T3 {v}", r["ours"], r["paper"]) for v, r in tables["table3"].items()]
    cells += [
        (f"T4 {v} {light}", r["ours"], r["paper"])
        for v, by in tables["table4"].items()
        for light, r in by.items()
    ]
    cells += [(f"{p} {light}", r, None) for p, by in tables["peers"].items() for light, r in by.items()]
    cells = [(label, o, p if p and p["n"] else None) for label, o, p in cells if o["n"]]
    fig, ax = plt.subplots(figsize=(max(8, 0.55 * len(cells)), 4.5))
    # ours left of the paper's where the paper has the cell, else centred on its tick
    x_ours = [x - 0.2 if p else x for x, (_, _, p) in enumerate(cells)]
    if cells:
        ax.bar(x_ours, [o["pct"] for _, o, _ in cells], width=0.4, label="ours (sim)")
    paper = [(x + 0.2, p["pct"]) for x, (_, _, p) in enumerate(cells) if p]
    if paper:
        ax.bar(*zip(*paper, strict=True), width=0.4, label="paper (real robot)", alpha=0.6)
    for method, style in (("bootstrap", {"ecolor": "black"}), ("wilson", {"ecolor": "tab:red"})):
        # a cell built without ``ci_method`` (by rate()) carries the Wilson interval
        marks = [
            (x, o)
            for x, (_, o, _) in zip(x_ours, cells, strict=True)
            if o.get("ci_method", "wilson") == method
        ]
        if not marks:
            continue
        label = CI_LEGEND[method]
        if method == "wilson" and all(len(o.get("replicas", ())) <= 1 for _, o in marks):
            label += " (one training run)"
        ax.errorbar(
            [x for x, _ in marks],
            [o["pct"] for _, o in marks],
            yerr=[
                [max(0.0, o["pct"] - o["ci95"][0]) for _, o in marks],
                [max(0.0, o["ci95"][1] - o["pct"]) for _, o in marks],
            ],
            fmt="none",
            capsize=2,
            label=label,
            **style,
        )
    dots = [(x, y) for x, (_, o, _) in zip(x_ours, cells, strict=True) for y in o.get("replicas", ())]
    if dots:
        ax.plot(*zip(*dots, strict=True), "o", ms=3, color="black", mfc="white", label="one training replica")
    ax.set_xticks(
        list(range(len(cells))), [label for label, _, _ in cells], rotation=60, ha="right", fontsize=7
    )
    ax.set_ylabel("success %")
    ax.set_ylim(0, 105)
    if cells:  # above the axes, where it covers no bar: the bars, the intervals, the replicas
        entries = sorted(zip(*ax.get_legend_handles_labels(), strict=True), key=lambda e: _legend_rank(e[1]))
        ax.legend(
            *zip(*entries, strict=True),
            fontsize=7,
            loc="lower center",
            bbox_to_anchor=(0.5, 1.0),
            ncol=2,
            frameon=False,
        )
    else:
        ax.text(0.5, 0.5, "nothing measured", ha="center", va="center", transform=ax.transAxes)
    return _save(plt, fig, path)


def plot_sizes(sizes: dict, path: Path) -> Path | None:
    """Success against per-eye image size for the baseline CNN and CNN², each point with the interval its table
    prints (Wilson, or the bootstrap over replicas for a replicated point); None without data."""
    if not sizes:
        return None
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5, 3.6))
    xs = list(sizes)
    for i, v in enumerate(SIZE_MODELS):
        pts = [sizes[s][v] for s in xs]
        ys = [p["pct"] for p in pts]
        err = [
            [y - p["ci95"][0] for y, p in zip(ys, pts, strict=True)],
            [p["ci95"][1] - y for y, p in zip(ys, pts, strict=True)],
        ]
        ax.errorbar(
            [x + (i - 0.5) * 1.5 for x in xs], ys, yerr=err, marker="os"[i], capsize=3, label=NAMES[v]
        )
    ax.set_xticks(xs, [f"{s}²" for s in xs])
    ax.set_xlabel("per-eye image size")
    methods = {sizes[s][v].get("ci_method", "wilson") for s in xs for v in SIZE_MODELS}
    ax.set_ylabel(
        "success % (95 % CI: "
        + " / ".join(sorted(m.replace("bootstrap", "bootstrap over replicas") for m in methods))
        + ")"
    )
    ax.set_ylim(0, 105)
    ax.legend(fontsize=8)
    return _save(plt, fig, path)


def plot_fig13(
    labels: list[float],
    probabilities: dict[str, list[float]],
    path: Path,
    episode_starts: list[int] | None = None,
) -> Path:
    """The paper's Fig. 13: each classifier's recovery probability vs the ground-truth label over consecutive test frames."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(10, 3.2))
    xs = list(range(len(labels)))
    ax.plot(xs, labels, color="black", lw=1.2, label="ground truth (1 = recovery)")
    markers = {"baseline": "s", "proposed": "x"}
    for name, probs in probabilities.items():
        ax.plot(
            xs,
            probs,
            marker=markers.get(name, "."),
            ms=3,
            lw=0.7,
            label={
                "baseline": "one-frame classifier (baseline)",
                "proposed": "LSTM classifier (proposed)",
            }.get(name, name),
        )
    for s in episode_starts or []:
        ax.axvline(s, color="grey", lw=0.4, ls=":")
    ax.axhline(0.5, color="red", lw=0.5, ls="--")
    ax.set_xlabel("test frame (consecutive, episodes in order)")
    ax.set_ylabel("recovery probability")
    ax.set_ylim(-0.05, 1.05)
    ax.legend(fontsize=7, loc="upper right")
    return _save(plt, fig, path)
