"""Why the sub-modules help or hurt in closed loop: a diagnosis of Algorithm 3 from lerobot-eval outputs.

Reads, per evaluated model, the folder of one ``lerobot-eval`` run made with ``--policy.trace_path=<dir>/trace.jsonl``
(the classifier's p_t, triggers and recovery steps), ``--env.outcome_log=<dir>/outcomes.jsonl`` (each episode's
outcome) and optionally ``--env.step_log=<dir>/steps.jsonl`` (the wire tip in the hole's frame at every step), and
the same seeds' run of the stage-1 model (its ``outcomes.jsonl``: which episodes it inserts). Writes per model:

* triggers per episode, false triggers (fired in an episode the stage-1 model inserts), saves, ruined episodes,
  trigger loops (a timeout with >= 3 pull-backs);
* the per-frame false-positive rate on the frames of the episodes the stage-1 model inserts (the frames Algorithm 3
  decides on: outside recoveries, and each trigger's);
* where the false triggers happen: step, wire tip in the hole's frame (x < 0: in front of the face, z: height above
  the hole centre), bend and face force;
* where a recovery leaves the wire against where the manual demonstrations start (``--manual_seeds``: their starts,
  recomputed from the recording seeds), and how each retry ends;
* a passive sweep: a run with the trigger disabled (``--policy.trigger_min_frames=100000``, longer than any episode:
  p_t is traced, Algorithm 3 never fires, so the episodes are the stage-1 model's) tells for every threshold and minimum run of frames how
  often the rule would fire first in an episode the stage-1 model inserts and in one it fails;
* a closed-loop figure per model (p_t over every episode, the trigger and recovery steps, the outcome).

    python -m lerobot_lhi.experiments.diagnose --out=DIR [--manual_seeds=0-107] NAME=EVAL_DIR[:STAGE1_EVAL_DIR] ...
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lerobot_lhi.errors import UserError, run_main

LOOP_PULLBACKS = 3  # a timeout with at least this many pull-backs is a trigger loop
SWEEP_THRESHOLDS = (0.5, 0.6, 0.7, 0.8, 0.9)
SWEEP_MIN_FRAMES = (1, 2, 3, 5)


@dataclass
class Episode:
    """One evaluation episode: its outcome and, per control step t, what Algorithm 3 saw and did."""

    seed: int
    success: bool
    failure: str | None
    pullbacks: int
    p: np.ndarray  # (T,) classifier probability at step t
    triggered: np.ndarray  # (T,) bool
    recovery: np.ndarray  # (T,) bool: the recovery module acted at step t
    states: dict[int, dict] = field(default_factory=dict)  # t -> the env's step_log record of the state at t

    @property
    def segments(self) -> list[tuple[int, int]]:
        """Recovery segments [start, end): steps start..end-1 acted with the recovery module."""
        return runs_of(self.recovery)

    @property
    def loop(self) -> bool:
        return self.failure == "timeout" and self.pullbacks >= LOOP_PULLBACKS


def runs_of(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) of every run of True in a 1-d boolean array."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    edges = np.flatnonzero(m[1:] != m[:-1])
    return list(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))


def _jsonl(path: Path, what: str) -> list[dict]:
    try:
        lines = path.read_text().splitlines()
    except FileNotFoundError:
        raise UserError(
            f"{what} ({path}) does not exist",
            fix="evaluate with --policy.trace_path and --env.outcome_log into that folder",
        ) from None
    out = []
    for i, line in enumerate(lines, 1):
        if line.strip():
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError as e:
                raise UserError(f"{what} ({path}) line {i} is not JSON ({e})") from None
    return out


def outcomes(eval_dir: Path) -> list[dict]:
    """The seeded episodes of an evaluation's outcomes.jsonl, in the order they ran."""
    return [o for o in _jsonl(Path(eval_dir) / "outcomes.jsonl", "outcome log") if o.get("seed") is not None]


def load_episodes(eval_dir: Path) -> list[Episode]:
    """An evaluation's episodes: trace episode i is the i-th seeded outcome (one env per batch, as the pipeline
    evaluates); the step log's records are matched by seed."""
    eval_dir = Path(eval_dir)
    trace = _jsonl(eval_dir / "trace.jsonl", "policy trace")
    outs = outcomes(eval_dir)
    by_ep: dict[int, list[dict]] = {}
    for rec in trace:
        if len(rec["p"]) != 1:
            raise UserError(
                f"policy trace ({eval_dir / 'trace.jsonl'})",
                f"{len(rec['p'])} envs per step",
                "one env per batch",
                "evaluate with --eval.batch_size=1",
            )
        by_ep.setdefault(rec["episode"], []).append(rec)
    if len(by_ep) != len(outs):
        raise UserError(
            f"{eval_dir}: the trace has {len(by_ep)} episodes, the outcome log {len(outs)}",
            fix="evaluate into an empty folder (both files are appended to)",
        )
    steps: dict[int, dict[int, dict]] = {}
    if (eval_dir / "steps.jsonl").exists():
        for rec in _jsonl(eval_dir / "steps.jsonl", "step log"):
            steps.setdefault(rec["seed"], {})[rec["t"]] = rec
    episodes = []
    for (_, recs), o in zip(sorted(by_ep.items()), outs, strict=True):
        recs = sorted(recs, key=lambda r: r["t"])
        p, fired, rec = (np.array([r[key][0] for r in recs]) for key in ("p", "triggered", "recovery"))
        episodes.append(
            Episode(
                o["seed"],
                bool(o["success"]),
                o.get("failure"),
                int(o.get("pullbacks", 0)),
                p.astype(float),
                fired.astype(bool),
                rec.astype(bool),
                steps.get(o["seed"], {}),
            )
        )
    return episodes


def manual_starts(seeds: list[int], condition: str = "lab") -> np.ndarray:
    """The wire tip in the hole's frame (mm) where the manual demonstrations of these recording seeds start
    (p_home + p_noise; the scene is reset without rendering)."""
    from lerobot_lhi.env.gym_env import WireInsertionEnv

    env = WireInsertionEnv(render_images=False, reference_images=False, condition=condition, start_noise=True)
    try:
        out = []
        for s in seeds:
            env.reset(seed=s)
            out.append(env.scene_state().tip_in_block)
        return np.array(out)
    finally:
        env.close()


def _where(ep: Episode, t: int) -> dict:
    """The state step t acted on: step, tip in the hole's frame, bend, face force (those the step log has)."""
    s = ep.states.get(t)
    out = {"seed": ep.seed, "t": t, "p": round(float(ep.p[t]), 3)}
    if s:
        out |= {
            "tip_block_mm": s["tip_block_mm"],
            "bend_deg": s["bend_deg"],
            "face_force_n": s["face_force_n"],
        }
    return out


def _retry(ep: Episode, end: int, next_trigger: int | None) -> str:
    """How the approach after a recovery that ended at step ``end`` ended."""
    if next_trigger is not None:
        return "re-triggered"
    if ep.success:
        return "inserted"
    return ep.failure or "failed"


def _stats(xs: list[float]) -> dict | None:
    return (
        {
            "median": round(statistics.median(xs), 2),
            "min": round(min(xs), 2),
            "max": round(max(xs), 2),
            "n": len(xs),
        }
        if xs
        else None
    )


def diagnose(
    episodes: list[Episode],
    stage1: dict[int, bool] | None = None,
    threshold: float = 0.5,
    starts: np.ndarray | None = None,
) -> dict:
    """The closed-loop table of one model (see the module doc). ``stage1``: seed -> whether the stage-1 model
    inserted that episode; ``starts``: manual demonstrations' start tips (``manual_starts``)."""
    n = len(episodes)
    triggers = [int(ep.triggered.sum()) for ep in episodes]
    out: dict = {
        "episodes": n,
        "successes": sum(ep.success for ep in episodes),
        "timeouts": sum(ep.failure == "timeout" for ep in episodes),
        "trigger_loops": sum(bool(ep.loop) for ep in episodes),
        "episodes_with_trigger": sum(t > 0 for t in triggers),
        "triggers_per_episode": round(sum(triggers) / max(n, 1), 2),
        "failures": {
            f: sum(ep.failure == f for ep in episodes)
            for f in sorted({ep.failure for ep in episodes if ep.failure})
        },
    }
    if stage1 is not None:
        missing = [ep.seed for ep in episodes if ep.seed not in stage1]
        if missing:
            raise UserError(
                "stage-1 evaluation", f"no episode of seeds {missing}", "the same seeds as the model's"
            )
        good = [ep for ep in episodes if stage1[ep.seed]]
        bad = [ep for ep in episodes if not stage1[ep.seed]]
        # the frames Algorithm 3 decided on (k = 0): outside recoveries, and the frame of each trigger
        neg = np.concatenate([ep.p[~ep.recovery | ep.triggered] for ep in good]) if good else np.zeros(0)
        out |= {
            "stage1_successes": len(good),
            "false_triggers": sum(bool(ep.triggered.any()) for ep in good),
            "saves": sum(ep.success for ep in bad),
            "ruined": sum(not ep.success for ep in good),
            "frame_fp_rate": round(float((neg > threshold).mean()), 4) if neg.size else None,
            "frames_of_inserted_episodes": int(neg.size),
        }
        false_first = [_where(ep, int(np.flatnonzero(ep.triggered)[0])) for ep in good if ep.triggered.any()]
        out["false_trigger_at"] = false_first
        out["false_trigger_step"] = _stats([w["t"] for w in false_first])
        tips = [w["tip_block_mm"] for w in false_first if "tip_block_mm" in w]
        if tips:
            tips = np.array(tips)
            out["false_trigger_tip_x_mm"] = _stats(tips[:, 0].tolist())  # < 0: in front of the face plate
            out["false_trigger_tip_z_mm"] = _stats(tips[:, 2].tolist())
            out["false_trigger_face_force_n"] = _stats([w["face_force_n"] for w in false_first])
    # recoveries: where each leaves the wire (the state its last action led to) and how the retry ends
    ends, retries = [], []
    for ep in episodes:
        fired = np.flatnonzero(ep.triggered)
        for _, end in ep.segments:
            nxt = next((int(t) for t in fired if t >= end), None)
            retries.append(_retry(ep, end, nxt))
            s = ep.states.get(end)
            if s:
                ends.append(
                    {
                        "seed": ep.seed,
                        "t": end,
                        "tip_block_mm": s["tip_block_mm"],
                        "steps_to_next_trigger": None if nxt is None else nxt - end,
                    }
                )
    out["recoveries"] = len(retries)
    out["retry_outcomes"] = {r: retries.count(r) for r in sorted(set(retries))}
    gaps = [e["steps_to_next_trigger"] for e in ends if e["steps_to_next_trigger"] is not None]
    out["steps_to_next_trigger"] = _stats(gaps)
    if ends:
        tips = np.array([e["tip_block_mm"] for e in ends])
        out["recovery_end_tip_mm"] = {ax: _stats(tips[:, i].tolist()) for i, ax in enumerate("xyz")}
        if starts is not None and len(starts):
            lo, hi = starts.min(0), starts.max(0)
            inside = np.all((tips >= lo) & (tips <= hi), axis=1)
            out["manual_start_tip_mm"] = {ax: _stats(starts[:, i].tolist()) for i, ax in enumerate("xyz")}
            out["recovery_ends_inside_manual_start_box"] = f"{int(inside.sum())}/{len(tips)}"
            # how far in front of the manual starts a retry begins: 0 = as far back as the nearest start
            out["recovery_end_x_ahead_of_manual_starts_mm"] = _stats((tips[:, 0] - hi[0]).tolist())
    return out


def passive_sweep(
    episodes: list[Episode], thresholds=SWEEP_THRESHOLDS, min_frames=SWEEP_MIN_FRAMES
) -> list[dict]:
    """From a run with the trigger disabled (p_t traced along the stage-1 model's own episodes): for each rule
    (threshold, minimum run of frames above it), the share of the episodes the stage-1 model inserts in which the
    rule would fire (a false trigger), the share of its failed ones in which it would fire (a chance to save them),
    and the per-frame false-positive rate on the inserted episodes."""
    if any(ep.triggered.any() for ep in episodes):
        raise UserError(
            "passive sweep",
            "a run whose trigger fired",
            "a run evaluated with the trigger disabled",
            "evaluate with --policy.trigger_min_frames=100000 (p_t is traced, Algorithm 3 never fires)",
        )
    good = [ep for ep in episodes if ep.success]
    bad = [ep for ep in episodes if not ep.success]
    neg = np.concatenate([ep.p for ep in good]) if good else np.zeros(0)

    def fires(ep: Episode, th: float, m: int) -> bool:
        return any(e - s >= m for s, e in runs_of(ep.p > th))

    rows = []
    for th in thresholds:
        for m in min_frames:
            rows.append(
                {
                    "threshold": th,
                    "min_frames": m,
                    "fires_in_inserted": f"{sum(fires(ep, th, m) for ep in good)}/{len(good)}",
                    "fires_in_failed": f"{sum(fires(ep, th, m) for ep in bad)}/{len(bad)}",
                    "frame_fp_rate": round(float((neg > th).mean()), 4) if neg.size else None,
                }
            )
    return rows


def plot_closed_loop(
    episodes: list[Episode],
    path: Path,
    title: str,
    threshold: float = 0.5,
    stage1: dict[int, bool] | None = None,
) -> Path:
    """p_t over every episode, one panel each: threshold, recovery steps shaded, triggers marked, the outcome (and
    the stage-1 model's on the same seed) in the panel's title."""
    from lerobot_lhi.experiments.plots import pyplot, save

    plt = pyplot()
    cols = min(4, max(1, len(episodes)))
    rows = -(-len(episodes) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 1.9 * rows), squeeze=False, sharey=True)
    for ax in axes.flat[len(episodes) :]:
        ax.axis("off")
    for ax, ep in zip(axes.flat, episodes, strict=False):
        t = np.arange(len(ep.p))
        ax.plot(t, ep.p, lw=0.8, color="tab:blue")
        ax.axhline(threshold, color="red", lw=0.5, ls="--")
        for s, e in ep.segments:
            ax.axvspan(s - 0.5, e - 0.5, color="orange", alpha=0.35, lw=0)
        fired = np.flatnonzero(ep.triggered)
        ax.plot(fired, ep.p[fired], "v", color="red", ms=3)
        result = "inserted" if ep.success else (ep.failure or "failed")
        s1 = "" if stage1 is None else f" | stage 1: {'ins' if stage1.get(ep.seed) else 'fail'}"
        ax.set_title(f"seed {ep.seed}: {result}, {int(ep.triggered.sum())} trig{s1}", fontsize=7)
        ax.set_ylim(-0.05, 1.05)
        ax.tick_params(labelsize=6)
    fig.suptitle(
        f"{title}: p_t (blue), c_th (red dashes), triggers (red), recovery steps (orange)", fontsize=8
    )
    fig.supxlabel("control step (20 Hz)", fontsize=7)
    return save(plt, fig, path)


def _fmt(d: dict | None) -> str:
    return "–" if not d else f"{d['median']} [{d['min']}, {d['max']}] (n={d['n']})"


def markdown(name: str, d: dict, sweep: list[dict] | None = None) -> str:
    lines = [f"### {name}", "", "| metric | value |", "|---|---|"]
    for key, val in d.items():
        if key == "false_trigger_at":
            continue
        if isinstance(val, dict) and {"median", "n"} <= set(val):
            val = _fmt(val)
        elif isinstance(val, dict) and val and all(isinstance(v, dict) or v is None for v in val.values()):
            val = "; ".join(f"{k}: {_fmt(v)}" for k, v in val.items())
        lines.append(f"| {key} | {val} |")
    if sweep:
        lines += [
            "",
            "| c_th | min frames | fires in inserted | fires in failed | frame FP rate |",
            "|---|---|---|---|---|",
        ]
        lines += [
            f"| {r['threshold']} | {r['min_frames']} | {r['fires_in_inserted']} | {r['fires_in_failed']} | "
            f"{r['frame_fp_rate']} |"
            for r in sweep
        ]
    return "\n".join(lines) + "\n"


def _seed_range(text: str) -> list[int]:
    try:
        lo, _, hi = text.partition("-")
        seeds = list(range(int(lo), int(hi or lo) + 1))
    except ValueError:
        seeds = []
    if not seeds:
        raise UserError("--manual_seeds", text, "FIRST-LAST recording seeds, e.g. 0-107")
    return seeds


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(
        prog="python -m lerobot_lhi.experiments.diagnose", description=__doc__.split("\n")[0]
    )
    ap.add_argument("runs", nargs="+", help="NAME=EVAL_DIR[:STAGE1_EVAL_DIR]")
    ap.add_argument(
        "--out", type=Path, required=True, help="folder for diagnosis.json, diagnosis.md and figures"
    )
    ap.add_argument(
        "--threshold", type=float, default=0.5, help="c_th of the runs (frame false-positive rate)"
    )
    ap.add_argument(
        "--manual_seeds", default=None, help="recording seeds of the manual training set, FIRST-LAST"
    )
    ap.add_argument("--passive", action="store_true", help="the runs had the trigger disabled: sweep rules")
    args = ap.parse_args(argv)
    starts = manual_starts(_seed_range(args.manual_seeds)) if args.manual_seeds else None
    args.out.mkdir(parents=True, exist_ok=True)
    result, md = {}, []
    for spec in args.runs:
        name, sep, dirs = spec.partition("=")
        if not sep or not name or not dirs:
            raise UserError("run", spec, "NAME=EVAL_DIR[:STAGE1_EVAL_DIR]")
        eval_dir, _, stage1_dir = dirs.partition(":")
        episodes = load_episodes(Path(eval_dir))
        stage1 = {o["seed"]: bool(o["success"]) for o in outcomes(Path(stage1_dir))} if stage1_dir else None
        if args.passive and stage1 is None:
            # a passive run's episodes are the stage-1 model's
            stage1 = {ep.seed: ep.success for ep in episodes}
        d = diagnose(episodes, stage1, args.threshold, starts)
        sweep = passive_sweep(episodes) if args.passive else None
        result[name] = {**d, "sweep": sweep} if sweep else d
        md.append(markdown(name, d, sweep))
        plot_closed_loop(episodes, args.out / f"closed_loop_{name}.png", name, args.threshold, stage1)
    (args.out / "diagnosis.json").write_text(json.dumps(result, indent=2))
    (args.out / "diagnosis.md").write_text("\n".join(md))
    print("\n".join(md))
    return result


if __name__ == "__main__":
    run_main("python -m lerobot_lhi.experiments.diagnose", main, sys.argv[1:])
