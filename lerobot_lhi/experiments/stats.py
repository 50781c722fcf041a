"""The statistics of an evaluation: one run's outcomes (``EvalResult``), success rates with Wilson intervals, the
hierarchical bootstrap over training replicas and seeds, paired differences, McNemar's exact test and the failure
breakdown. Pure functions of what was measured; the tables, verdicts and plots are built on them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from lerobot_lhi.contract import Failure

# every failure reason the env reports, in the breakdown's column order
FAILURES = tuple(Failure)


@dataclass
class EvalResult:
    """One lerobot-eval run: a variant under one lighting preset (and threshold, for models with sub-modules)."""

    variant: str
    lighting: str
    successes: list[bool]
    threshold: float | None = None
    # per episode: the failure reason the env reported (None on success) and how many pull-backs happened
    failures: list[str | None] = field(default_factory=list)
    pullbacks: list[int] = field(default_factory=list)
    validation: bool = False  # a threshold-sweep run on the validation seeds (never a table cell)
    key: str = ""  # the evaluation's folder name
    replica: int = 0  # the training replica evaluated (every replica of a model runs the same seeds)

    def __post_init__(self):
        # one entry per episode; left out (a result built without its outcome log): none known, no pull-back
        n = len(self.successes)
        self.failures = list(self.failures) or [None] * n
        self.pullbacks = list(self.pullbacks) or [0] * n
        if len(self.failures) != n or len(self.pullbacks) != n:
            raise ValueError(
                f"{self.key or self.variant}: {n} successes but {len(self.failures)} failures and "
                f"{len(self.pullbacks)} pull-back counts (one of each per episode)"
            )

    @property
    def k(self) -> int:
        return int(sum(bool(s) for s in self.successes))

    @property
    def n(self) -> int:
        return len(self.successes)


def wilson_interval(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion (95 % by default); (0, 1) when n = 0."""
    if n == 0:
        return 0.0, 1.0
    if not 0 <= k <= n:
        raise ValueError(f"successes k={k} must lie in [0, n={n}]")
    p = k / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def rate(k: int, n: int) -> dict:
    lo, hi = wilson_interval(k, n)
    return {"k": k, "n": n, "pct": 100.0 * k / n if n else float("nan"), "ci95": [100.0 * lo, 100.0 * hi]}


def fmt_rate(r: dict) -> str:
    if not r["n"]:
        return "–"
    if len(r.get("replicas", ())) > 1:
        reps = r["replicas"]
        return (
            f"{r['pct']:.1f} % ({r['k']}/{r['n']} = {len(reps)} × {r['n'] // len(reps)}; replicas "
            f"{min(reps):.0f}–{max(reps):.0f} %; 95 % CI {r['ci95'][0]:.0f}–{r['ci95'][1]:.0f})"
        )
    return f"{r['pct']:.1f} % ({r['k']}/{r['n']}, 95 % CI {r['ci95'][0]:.0f}–{r['ci95'][1]:.0f})"


BOOTSTRAP_DRAWS = 10_000
BOOTSTRAP_METHOD = (
    "a hierarchical bootstrap: each draw resamples the training replicas of each model, then the "
    f"evaluation seeds (the same seeds for both models of a comparison: paired), {BOOTSTRAP_DRAWS} "
    "draws, seeded; with one replica a model's training noise is not covered"
)


def _bootstrap(groups: list[list[list[bool]]], draws: int = BOOTSTRAP_DRAWS, seed: int = 0):
    """Draws of each model's pooled success rate: ``groups[m]`` holds model m's replicas' per-seed outcomes.
    Replicas are resampled per model, seeds jointly for every model when all runs share the seeds."""
    import numpy as np

    rng = np.random.default_rng(seed)
    arrays = [np.asarray(g, dtype=float) for g in groups]  # (replicas, seeds) each
    paired = len({a.shape[1] for a in arrays}) == 1
    shared = rng.integers(0, arrays[0].shape[1], (draws, arrays[0].shape[1])) if paired else None
    out = np.empty((len(arrays), draws))
    for m, a in enumerate(arrays):
        reps = rng.integers(0, a.shape[0], (draws, a.shape[0]))
        seeds = shared if paired else rng.integers(0, a.shape[1], (draws, a.shape[1]))
        out[m] = a[reps[:, :, None], seeds[:, None, :]].mean(axis=(1, 2))
    return out


def pooled_rate(runs: list[EvalResult]) -> dict:
    """The cell of one model over its training replicas (each on the same seeds): pooled k/n; with several
    replicas, their rates and a 95 % interval of the pooled rate that covers training noise (``BOOTSTRAP_METHOD``),
    else the Wilson interval of the one run."""
    runs = [r for r in runs if r.n]
    out = rate(sum(r.k for r in runs), sum(r.n for r in runs))
    out["runs"] = [[bool(s) for s in r.successes] for r in runs]
    out["ci_method"] = "wilson"  # which interval ``ci95`` is: the plots say so
    if len(runs) > 1:
        out["replicas"] = [100.0 * r.k / r.n for r in runs]
        if len({r.n for r in runs}) == 1:
            lo, hi = (100.0 * q for q in _quantiles(_bootstrap([out["runs"]])[0]))
            out["ci95"] = [lo, hi]
            out["ci_method"] = "bootstrap"
    return out


def _quantiles(x) -> tuple[float, float]:
    import numpy as np

    return float(np.quantile(x, 0.025)), float(np.quantile(x, 0.975))


def difference(hi: dict, lo: dict) -> tuple[float, float, float] | None:
    """The pooled success difference hi - lo in points with its 95 % interval (``BOOTSTRAP_METHOD``), from the
    per-replica outcomes ``pooled_rate`` keeps; None when either side lacks them."""
    if not hi.get("runs") or not lo.get("runs"):
        return None
    draws = _bootstrap([hi["runs"], lo["runs"]])
    a, b = _quantiles(draws[0] - draws[1])
    return hi["pct"] - lo["pct"], 100.0 * a, 100.0 * b


def drop_difference(a: tuple[list, list], b: tuple[list, list]) -> tuple[float, float, float]:
    """Model a's paired drop from nominal minus model b's, in points, with its 95 % interval: ``a`` and ``b`` each
    (nominal, perturbed) per-replica outcomes on the same seeds; the bootstrap (``BOOTSTRAP_METHOD``) resamples each
    model's replicas and the seeds, every episode's drop (nominal − perturbed, -1 … 1) kept with its seed."""
    import numpy as np

    drops = [np.asarray(nom, float) - np.asarray(pert, float) for nom, pert in (a, b)]
    draws = _bootstrap(drops)
    lo, hi = _quantiles(draws[0] - draws[1])
    return 100.0 * float(drops[0].mean() - drops[1].mean()), 100.0 * lo, 100.0 * hi


def best_over_thresholds(results: list[EvalResult], variant: str, lighting: str) -> EvalResult | None:
    """The paper reports the best of its threshold sweep (§4.5); ties go to the lower threshold."""
    runs = [r for r in results if r.variant == variant and r.lighting == lighting and not r.validation]
    if not runs:
        return None
    return max(runs, key=lambda r: (r.k / max(r.n, 1), -(r.threshold or 0.0)))


def breakdown(r: EvalResult, base: EvalResult | None = None) -> dict:
    """Failure causes and recovery counts of one run (the paper's §4.5 narrative, counted).

    With ``base`` (the same seeds without sub-modules): ``false_triggers`` = recovery fired in an episode the base
    model inserted without it; ``saves`` = recovery fired where the base model failed, and the episode succeeded.
    """
    counts = {name: 0 for name in FAILURES}
    for reason in r.failures:
        if reason is not None:
            counts[reason] = counts.get(reason, 0) + 1
    fired = sum(1 for p in r.pullbacks if p > 0)
    recovered = sum(1 for p, s in zip(r.pullbacks, r.successes, strict=True) if p > 0 and s)
    out = {"failures": counts, "recovery_fired": fired, "recovery_then_success": recovered}
    # a trigger loop: the episode ran out of time after 3 or more pull-backs
    out["loops"] = sum(
        1 for p, f in zip(r.pullbacks, r.failures, strict=True) if p >= 3 and f == Failure.TIMEOUT
    )
    if base is not None and base.n == r.n:
        out["false_triggers"] = sum(
            1 for p, b in zip(r.pullbacks, base.successes, strict=True) if p > 0 and b
        )
        out["saves"] = sum(
            1
            for p, b, s in zip(r.pullbacks, base.successes, r.successes, strict=True)
            if p > 0 and not b and s
        )
        # paired on the seeds: episodes the sub-modules turned into a success, and into a failure
        out["rescued"] = sum(1 for b, s in zip(base.successes, r.successes, strict=True) if s and not b)
        out["ruined"] = sum(1 for b, s in zip(base.successes, r.successes, strict=True) if b and not s)
    return out


def mcnemar_exact(rescued: int, ruined: int) -> float:
    """McNemar's exact test (two-sided) of a paired comparison from its discordant pairs: the binomial probability
    of a split at least this uneven under no effect."""
    n = rescued + ruined
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(min(rescued, ruined) + 1)) / 2**n
    return min(1.0, 2 * tail)


def _sum_breakdowns(parts: list[dict]) -> dict:
    """``breakdown`` of several replicas, counted together."""
    out = {"failures": {name: sum(p["failures"].get(name, 0) for p in parts) for name in FAILURES}}
    for key in (
        "recovery_fired",
        "recovery_then_success",
        "loops",
        "false_triggers",
        "saves",
        "rescued",
        "ruined",
    ):
        if all(key in p for p in parts):
            out[key] = sum(p[key] for p in parts)
    if "rescued" in out:  # over every replica × seed pair
        out["mcnemar_p"] = mcnemar_exact(out["rescued"], out["ruined"])
    return out
