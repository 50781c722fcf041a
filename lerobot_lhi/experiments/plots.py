"""The figures beside results.md: success rates with their intervals (``success.png``), the validation-loss curves,
success against image size and the paper's Fig. 13. matplotlib on the file-only Agg backend."""

from __future__ import annotations

from pathlib import Path

from lerobot_lhi.experiments.plan import NAMES, SIZE_MODELS, run_name


def pyplot():
    """matplotlib's pyplot on the file-only Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save(plt, fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)


def plot_curves(curves: dict[str, dict], path: Path) -> Path:
    """``curves.png``: each model's validation loss / its first, against samples seen (see CURVES_CAPTION)."""
    plt = pyplot()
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
    return save(plt, fig, path)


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
    plt = pyplot()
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
    return save(plt, fig, path)


def plot_sizes(sizes: dict, path: Path) -> Path | None:
    """Success against per-eye image size for the baseline CNN and CNN², each point with the interval its table
    prints (Wilson, or the bootstrap over replicas for a replicated point); None without data."""
    if not sizes:
        return None
    plt = pyplot()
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
    return save(plt, fig, path)


def plot_fig13(
    labels: list[float],
    probabilities: dict[str, list[float]],
    path: Path,
    episode_starts: list[int] | None = None,
) -> Path:
    """The paper's Fig. 13: each classifier's recovery probability vs the ground-truth label over consecutive test frames."""
    plt = pyplot()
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
    return save(plt, fig, path)
