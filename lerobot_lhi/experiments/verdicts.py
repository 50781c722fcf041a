"""The tables' plain-language verdicts: does the paper's ordering of two models hold here, and can this sample tell
them apart (the interval of the difference, ``stats.difference``)?"""

from __future__ import annotations

from lerobot_lhi.experiments.plan import NAMES, SIZE_MODELS
from lerobot_lhi.experiments.stats import difference


def verdict(ours_hi: dict, ours_lo: dict, hi_name: str, lo_name: str) -> str:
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


def size_verdict(sizes: dict) -> str:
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


def table_verdicts(t1: dict, t2: dict, t3: dict, t4_pooled: dict, curve: dict) -> dict[str, str]:
    """Each table's verdict (``build_tables``' cells): Table 1 with the parallax ablation, Table 2's accuracies,
    Table 3, Table 4's two steps, the size curve."""
    acc = {v: t2[v]["ours"].get("accuracy_pct") for v in t2}
    return {
        "table1": verdict(t1["proposed"]["ours"], t1["baseline"]["ours"], "CNN²", "the baseline CNN")
        + (
            ""
            if not t1["proposed-mono"]["ours"]["n"]
            else " Parallax ablation (not in the paper; the expected "
            "ordering is stereo > one eye): "
            + verdict(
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
        "table3": verdict(
            t3["proposed+sub"]["ours"],
            t3["baseline+sub"]["ours"],
            "CNN² + LSTM sub-modules",
            "the baseline with sub-modules",
        ),
        "table4": " ".join(
            [
                verdict(t4_pooled["proposed+ref"], t4_pooled["proposed"], "no-wire images", "without them"),
                verdict(
                    t4_pooled["proposed+ref+sub"],
                    t4_pooled["proposed+ref"],
                    "with sub-modules",
                    "without them",
                ),
            ]
        ),
        "sizes": size_verdict(curve),
    }
