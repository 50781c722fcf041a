"""results.md: the tables (``tables.build_tables``) as markdown, with the sections on the sub-modules, the
validation-loss curves and each model's cost, and results.json beside it."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

from lerobot_lhi.experiments.plan import NAMES, SIZE_MODELS, run_name
from lerobot_lhi.experiments.stats import FAILURES, EvalResult, fmt_rate
from lerobot_lhi.experiments.tables import BASE_OF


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
