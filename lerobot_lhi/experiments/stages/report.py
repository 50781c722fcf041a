"""The report stage: every finished evaluation read back (``EvalResult``), then results.md / results.json, the
figures and the kept rollout videos, with a header that says how every number was made."""

from __future__ import annotations

import contextlib
import json
import os
import platform
import shutil
from dataclasses import asdict
from datetime import datetime, timezone
from pathlib import Path

from lerobot_lhi.experiments import markdown, plots, study, tables
from lerobot_lhi.experiments.plan import EVAL_SEED, HG_SET, VAL_SEED, WEAK, WEAK_FROM, run_name
from lerobot_lhi.experiments.stages import evaluate, robustness
from lerobot_lhi.experiments.stages.workspace import Workspace
from lerobot_lhi.experiments.stats import BOOTSTRAP_METHOD, EvalResult
from lerobot_lhi.lerobot_compat.hooks import fast_cpu_bf16


def run(ws: Workspace) -> None:
    results = collect(ws)
    clf_path = ws.out / "classifier.json"
    clf = json.loads(clf_path.read_text()) if clf_path.exists() else {}
    built = tables.build_tables(
        results,
        clf.get("accuracy"),
        peers=(*ws.p.peers, *ws.hg_peers()),
        image_size=ws.p.image_size,
        sizes=ws.p.sizes,
    )
    built["curves"] = tables.validation_curves(ws.out / "train")
    built["cost"] = costs(ws)
    extra = []
    if ws.p.study:
        built["study"] = study.study_tables(results, built["curves"], ws.p.stage1_steps * ws.p.batch_size)
        extra = study.study_markdown(built["study"])
        study.plot_budget(built["study"], ws.out / "budget.png")
    extra += robustness.section(ws)
    markdown.write_results(built, results, ws.out, header(ws), extra)
    plots.plot_success(built, ws.out / "success.png")
    plots.plot_curves(built["curves"], ws.out / "curves.png")
    plots.plot_sizes(built["sizes"], ws.out / "size.png")
    if clf.get("trace"):
        t = clf["trace"]
        plots.plot_fig13(t["labels"], t["probabilities"], ws.out / "fig13.png", t.get("episode_starts"))
    _keep_videos(ws)


def collect(ws: Workspace) -> list[EvalResult]:
    results = []
    for ev in ws.evaluations():
        out = ws.out / "eval" / ev.key
        if not (ws.marker(f"eval_{ev.key}").exists() and (out / "eval_info.json").exists()):
            continue  # not run (--only, or a step that failed): the tables leave it out
        successes = ws.successes(ev)
        # only the seeded episodes lerobot-eval counted: a vector env's autoreset runs unseeded extra episodes
        # while the other envs of its batch finish
        outcomes = [
            o
            for o in (
                json.loads(line) for line in (out / "outcomes.jsonl").read_text().splitlines() if line.strip()
            )
            if o.get("seed") is not None
        ]
        outcomes = sorted(outcomes, key=lambda o: o["seed"])[-len(successes) :] if successes else outcomes
        threshold = json.loads((out / "threshold.json").read_text())["threshold"]
        results.append(
            EvalResult(
                ev.variant,
                ev.lighting,
                successes,
                threshold,
                failures=[o.get("failure") for o in outcomes],
                pullbacks=[int(o.get("pullbacks", 0)) for o in outcomes],
                validation=ev.validation,
                key=ev.key,
                replica=ev.replica,
            )
        )
    return results


def costs(ws: Workspace) -> dict[str, dict]:
    """Each evaluated model's training budget and cost: its data, samples seen (steps x batch), the wall time
    of its training step(s) (the CNN² runs' first epoch is the weak model's step) and its inference cost."""
    latency = evaluate.latency(ws)
    branch_of = {v.run: WEAK[c].run for c, v in WEAK_FROM.items()}
    rows = {}
    for run in ws.evaluated_runs():
        cfg_path = ws.out / "train" / run / "checkpoints" / "last" / "pretrained_model" / "train_config.json"
        if not cfg_path.exists():
            continue
        cfg = json.loads(cfg_path.read_text())
        seconds = [
            json.loads(ws.marker(f"train_{r}").read_text())["seconds"]
            for r in (run, branch_of.get(run))
            if r and ws.marker(f"train_{r}").exists()
        ]
        rows[run] = {
            "dataset": Path(cfg["dataset"]["root"]).name,
            "samples": cfg["steps"] * cfg["batch_size"],
            "train_s": sum(seconds) if seconds else None,
            "latency": latency.get(run),
        }
    return rows


def header(ws: Workspace) -> str:
    """results.md's first paragraphs: the preset, the machine, and how the data, budgets, checkpoints, thresholds
    and seeds were chosen."""
    p = ws.p
    return (
        f"# lerobot-lhi reproduction — preset `{ws.cfg.preset}`\n\n"
        f"{datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC on {platform.node()} ({machine()}, "
        f"device {ws.cfg.device}). "
        f"Preset: {json.dumps(asdict(p))}.\n\n"
        "Simulation, not the paper's real robot: the paper's numbers are printed beside ours for orientation. "
        "Tables 1-3 run in the `lab` condition (§4.3-4.5: curtains, one fixed light, wire attached by hand) "
        "on demonstrations recorded there; Table 4 in the `room` condition (§4.6: sunny / cloudy / night, "
        "automatic picking) on demonstrations recorded in the room, as the paper re-recorded them. "
        "Every model trained on a manual set (ours and LeRobot's) saw "
        f"{p.stage1_steps * p.batch_size} samples, and every model is evaluated at the checkpoint "
        "with the smallest validation loss (its own training loss, eval mode) on held-out episodes "
        "(curves.png). "
        f"{_hg_note(ws)}"
        f"Table 3's threshold is chosen on {p.val_episodes} validation seeds per threshold "
        f"({VAL_SEED}…) from {list(p.thresholds)}, then evaluated on the evaluation seeds; Table 4 uses "
        f"{p.table4_threshold} as §4.6 did. Evaluation seeds {EVAL_SEED}…"
        f"{EVAL_SEED + p.eval_episodes - 1} are never used for recording or for any choice. "
        f"{_replica_note(ws)}\n"
    )


def _hg_note(ws: Workspace) -> str:
    """The header's sentence on the HG-DAgger peers' data, counted from the set the pipeline built."""
    path = ws.dataset(HG_SET) / "hg_set.json"
    if not ws.hg_peers() or not path.exists():
        return ""
    segs = json.loads(path.read_text())["segments"]
    frames = sum(s["stop"] - s["start"] for s in segs)
    names = ", ".join(f"`{p}`" for p in ws.hg_peers())
    return (
        f"{names}: LeRobot's own human-in-the-loop route (HG-DAgger), the peer trained on the manual set plus "
        f"the LHI set's intervention frames (observation.intervention = 1; {frames} frames in {len(segs)} "
        "segments of the LHI training and validation episodes), held out on the manual validation episodes "
        "plus the LHI validation episodes' segments, under the same budget. "
    )


def _replica_note(ws: Workspace) -> str:
    """The header's sentences on training replicas and on how every interval and verdict is computed."""
    first = {}  # each evaluated run's first evaluation: the room's CNN² is not the lab's
    for ev in ws.evaluations():
        if not ev.validation and ev.replica == 0:
            first.setdefault(ev.run, ev)
    counts = {run: len(ws.replicas(ev.variant, ev.condition)) for run, ev in first.items()}
    many = [f"{run_name(run)} × {n}" for run, n in counts.items() if n > 1]
    reps = (
        f"Training replicas (the same command and data, training seeds {ws.cfg.seed}…"
        f"{ws.cfg.seed + ws.p.train_seeds - 1}, every replica on the same evaluation seeds): "
        + ", ".join(many)
        + "; every other model once. "
        if many
        else "Every model was trained once. "
    )
    return (
        reps + "A replicated model's cell is its pooled k/n with the replicas' range; every interval of a "
        "replicated cell and of every verdict is " + BOOTSTRAP_METHOD + "; a one-replica cell's is "
        "its 95 % Wilson interval."
    )


def _keep_videos(ws: Workspace) -> None:
    dest = ws.out / "videos"
    dest.mkdir(exist_ok=True)
    for ev in ws.evaluations():
        if ev.validation:
            continue
        found = sorted((ws.out / "eval" / ev.key).glob("videos/**/*.mp4"))[: ws.p.videos]
        for i, src in enumerate(found):
            shutil.copy(src, dest / f"{ev.variant}_{ev.lighting}_{i}.mp4")


def machine() -> str:
    """The CPU the timings were measured on: model, cores, and whether our policy trains in bf16 there (its
    ``use_amp=auto``: only where the CPU runs bf16 natively, several times faster than fp32)."""
    model = platform.processor() or platform.machine()
    with contextlib.suppress(OSError, StopIteration):
        model = next(
            line.split(":", 1)[1].strip()
            for line in Path("/proc/cpuinfo").read_text().splitlines()
            if line.startswith("model name")
        )
    return f"{model}, {os.cpu_count()} CPUs, {platform.machine()}, bf16 training {'on' if fast_cpu_bf16() else 'off'}"
