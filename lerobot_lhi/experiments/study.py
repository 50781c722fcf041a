"""Table 1 under the choices the paper does not make (``plan.STUDY``, the ``budget`` preset): BatchNorm in both
networks or in neither, CNN² as its authors' code builds it, the baseline fed one eye, and Table 1's verdict at
three budgets. Tables, verdicts and a plot as pure functions of what the pipeline measured (``EvalResult`` per
replica, each run's validation-loss curve); nothing is trained or simulated here.
"""

from __future__ import annotations

from pathlib import Path

from lerobot_lhi.experiments.plan import STUDY, replica_name
from lerobot_lhi.experiments.plots import pyplot, save
from lerobot_lhi.experiments.stats import BOOTSTRAP_METHOD, EvalResult, difference, fmt_rate, pooled_rate

TABLE1 = ("baseline", "proposed")
# what each study model changes against Table 1's (BatchNorm in both networks, the preset's budget)
SETTINGS = {
    "baseline": "6-layer CNN, BatchNorm",
    "proposed": "CNN², BatchNorm, difference before every block",
    "baseline-nobn": "6-layer CNN, no normalisation",
    "proposed-nobn": "CNN², no normalisation",
    "baseline@4800": "6-layer CNN, BatchNorm",
    "proposed@4800": "CNN², BatchNorm",
    "baseline@28800": "6-layer CNN, BatchNorm",
    "proposed@28800": "CNN², BatchNorm",
    "proposed-authors": "CNN² as its authors' code: difference at the input only, dropout 0.5, BatchNorm",
    "baseline-mono": "6-layer CNN fed the left eye twice (no parallax), BatchNorm",
}
# (higher, lower, the question the difference answers)
COMPARISONS = (
    ("proposed", "baseline", "Table 1, BatchNorm in both: CNN² − baseline"),
    ("proposed-nobn", "baseline-nobn", "Table 1, normalisation in neither: CNN² − baseline"),
    ("baseline", "baseline-nobn", "BatchNorm, baseline: with − without"),
    ("proposed", "proposed-nobn", "BatchNorm, CNN²: with − without"),
    ("proposed-authors", "proposed", "CNN² as its authors built it − ours"),
    ("baseline", "baseline-mono", "stereo for the baseline: two eyes − one eye"),
)


def _samples(name: str, default: int) -> int:
    v = next((v for v in STUDY if v.name == name), None)
    return v.samples if v is not None and v.samples is not None else default


def _cell(results: list[EvalResult], name: str) -> dict:
    runs = sorted(
        (r for r in results if r.variant == name and r.lighting == "curtain" and not r.validation),
        key=lambda r: r.replica,
    )
    return pooled_rate(runs) | {"replica_ids": [r.replica for r in runs]}


def _val_losses(curves: dict[str, dict], name: str, replicas: list[int]) -> list[float]:
    """The smallest validation loss of each replica's run (the checkpoint that was evaluated)."""
    out = []
    for r in replicas:
        c = curves.get(replica_name(name, r))
        if c:
            out.append(min(c["val_loss"]))
    return out


def study_tables(results: list[EvalResult], curves: dict[str, dict], samples: int) -> dict:
    """Every study cell (pooled success over replicas with their smallest validation losses), the comparisons with
    the paired difference's 95 % interval, the normalisation rule's pick per network and the budget curve;
    ``samples``: the preset's stage-1 budget (Table 1's models)."""
    names = [n for n in (*TABLE1, *(v.name for v in STUDY)) if n in SETTINGS]
    cells = {}
    for name in names:
        c = _cell(results, name)
        if c["n"]:
            c["samples"] = _samples(name, samples)
            c["val_loss"] = _val_losses(curves, name, c["replica_ids"])
            cells[name] = c
    comparisons = []
    for hi, lo, question in COMPARISONS:
        if hi in cells and lo in cells:
            d = difference(cells[hi], cells[lo])
            comparisons.append({"higher": hi, "lower": lo, "question": question, "difference": d})
    # one rule for both networks: the setting whose replicas' smallest validation losses are lower on average
    rule = {}
    for net, (with_bn, without) in {
        "baseline": ("baseline", "baseline-nobn"),
        "proposed": ("proposed", "proposed-nobn"),
    }.items():
        if all(cells.get(k, {}).get("val_loss") for k in (with_bn, without)):
            mean = {k: sum(cells[k]["val_loss"]) / len(cells[k]["val_loss"]) for k in (with_bn, without)}
            rule[net] = {"batchnorm": mean[with_bn] <= mean[without], "mean_val_loss": mean}
    budgets = {}
    for name, c in cells.items():
        if name in SETTINGS and "nobn" not in name and "authors" not in name and "mono" not in name:
            net = name.split("@")[0]
            budgets.setdefault(c["samples"], {})[net] = c
    budgets = {k: budgets[k] for k in sorted(budgets)}
    for row in budgets.values():
        if "baseline" in row and "proposed" in row:
            row["difference"] = difference(row["proposed"], row["baseline"])
    return {"cells": cells, "comparisons": comparisons, "rule": rule, "budgets": budgets}


def _val(c: dict) -> str:
    return ", ".join(f"{v:.4f}" for v in c.get("val_loss", [])) or "—"


def _diff(d) -> str:
    if d is None:
        return "—"
    m, lo, hi = d
    side = "excludes zero" if lo > 0 or hi < 0 else "covers zero"
    return f"{m:+.1f} points, 95 % CI {lo:+.1f} to {hi:+.1f} ({side})"


def study_markdown(study: dict) -> list[str]:
    """results.md's section on the study: its cells, comparisons, the normalisation rule's pick, the budget curve."""
    if not study["cells"]:
        return []
    L = [
        "## Table 1 under the choices the paper does not make",
        "",
        "Every model on the lab's manual set, the same schedule rule (5 % warm-up, cosine to zero at the run's own "
        "last step) and checkpoint rule (smallest validation loss), evaluated on Table 1's seeds. Intervals: "
        + BOOTSTRAP_METHOD
        + ".",
        "",
        "| model | settings | samples | success | smallest validation loss per replica |",
        "|---|---|---|---|---|",
    ]
    for name, c in study["cells"].items():
        L.append(f"| `{name}` | {SETTINGS[name]} | {c['samples']} | {fmt_rate(c)} | {_val(c)} |")
    L += ["", "| comparison | difference |", "|---|---|"]
    L += [f"| {c['question']} | {_diff(c['difference'])} |" for c in study["comparisons"]]
    if study["rule"]:
        L += [
            "",
            "Normalisation, one rule for both networks (the setting with the lower mean of its replicas' smallest "
            "validation losses): "
            + "; ".join(
                f"{net}: {'BatchNorm' if r['batchnorm'] else 'none'} "
                f"({' vs '.join(f'{k} {v:.4f}' for k, v in r['mean_val_loss'].items())})"
                for net, r in study["rule"].items()
            )
            + ".",
        ]
    if study["budgets"]:
        L += [
            "",
            "### Table 1's verdict across budgets",
            "",
            "![success against samples seen](budget.png)",
            "",
            "| samples | baseline | CNN² | CNN² − baseline |",
            "|---|---|---|---|",
        ]
        for n, row in study["budgets"].items():
            b, p = row.get("baseline"), row.get("proposed")
            L.append(
                f"| {n} | {fmt_rate(b) if b else '—'} | {fmt_rate(p) if p else '—'} | "
                f"{_diff(row.get('difference'))} |"
            )
    return L + [""]


def plot_budget(study: dict, path: Path) -> Path | None:
    """Success against samples seen, a line per network through its pooled rates, every replica a point."""
    if not study["budgets"]:
        return None
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 4))
    for net, label in (("baseline", "baseline CNN"), ("proposed", "CNN²")):
        pts = [(n, row[net]) for n, row in study["budgets"].items() if net in row]
        if not pts:
            continue
        line = ax.plot([n for n, _ in pts], [c["pct"] for _, c in pts], marker="o", label=f"{label} (pooled)")
        for n, c in pts:
            reps = c.get("replicas", [c["pct"]])
            ax.scatter([n] * len(reps), reps, color=line[0].get_color(), alpha=0.4, s=14)
    ax.set_xscale("log")
    ax.set_xlabel("samples seen in stage 1")
    ax.set_ylabel("success % (36 evaluation seeds per replica)")
    ax.set_ylim(0, 105)
    ax.legend(fontsize=8)
    return save(plt, fig, path)
