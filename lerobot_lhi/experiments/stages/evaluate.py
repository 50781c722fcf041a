"""The evaluate stage: one ``lerobot-eval`` process per evaluation in the bundled env, on the fixed evaluation (or
validation) seeds, and each evaluated model's inference cost."""

from __future__ import annotations

import json
import shutil
import sys

from lerobot_lhi.experiments import plan
from lerobot_lhi.experiments.plan import EVAL_SEED, VAL_SEED, Evaluation
from lerobot_lhi.experiments.stages import validate
from lerobot_lhi.experiments.stages.workspace import Workspace


def run(ws: Workspace, ev: Evaluation) -> None:
    out = ws.out / "eval" / ev.key
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    threshold = (
        validate.selected_threshold(ws, ev.variant, ev.replica)
        if ev.threshold == "selected"
        else ev.threshold
    )
    (out / "threshold.json").write_text(json.dumps({"threshold": threshold}))
    n = ws.p.val_episodes if ev.validation else ws.p.eval_episodes
    # one env per batch, in the evaluation's own process: lerobot-eval steps every env of a batch until its
    # last episode ends, so a batch of two pays for its longer episode twice (a recovery loop's timeout is 200
    # steps against ~35 for an insertion), and a batched forward rounds differently from a lone one, so an
    # episode would depend on its partner (a validation seed that timed out alone succeeded beside another).
    # Measured on one core: Baseline + sub-modules, 12 validation episodes, 84.9 s alone against 100.2 s in
    # pairs; CNN², 12 episodes, 41.0 s both ways
    cmd = [
        str(ws.bin / "lerobot-eval"),
        f"--policy.path={ws.checkpoint(ev.run)}",
        f"--policy.device={ws.cfg.device}",
        "--env.type=wire_insertion",
        f"--env.condition={ev.condition}",
        f"--env.lighting={ev.lighting}",
        f"--env.image_size={ev.image_size or ws.p.image_size}",
        f"--env.outcome_log={out / 'outcomes.jsonl'}",
        "--env.start_noise=false",  # Algorithm 3 starts at p_home
        f"--eval.n_episodes={n}",
        "--eval.batch_size=1",
        "--eval.use_async_envs=false",
        f"--seed={VAL_SEED if ev.validation else EVAL_SEED}",
        f"--output_dir={out}",
    ]
    if threshold is not None:  # a model with sub-modules
        cmd += recovery_flags(ws, threshold)
    if ws.p.eval_episode_length:
        cmd.append(f"--env.episode_length={ws.p.eval_episode_length}")
    ws.execute(f"eval_{ev.key}", cmd)


def recovery_flags(ws: Workspace, threshold: float) -> list[str]:
    """lerobot-eval's flags for a model with sub-modules: Algorithm 3's threshold and the preset's trigger rule."""
    return list(
        plan.recovery_flags(
            recovery_threshold=threshold,
            trigger_min_frames=ws.p.trigger_min_frames,
            trigger_refractory_steps=ws.p.trigger_refractory_steps,
        )
    )


def measure_latency(ws: Workspace) -> None:
    """Each evaluated model's inference cost (``experiments.latency``: ms per control step, one torch thread),
    in a process of its own once nothing else runs; a model already measured at the same checkpoint is kept."""
    known = latency(ws)
    todo = {
        run: ck
        for run in ws.evaluated_runs(replica=0)
        if ((ck := ws.checkpoint(run)) / "config.json").exists()
        and known.get(run, {}).get("checkpoint") != str(ck)
    }
    if not todo:
        return
    new = ws.out / "logs" / "latency_new.json"
    ws.execute(
        "latency",
        [
            sys.executable,
            "-m",
            "lerobot_lhi.experiments.latency",
            str(new),
            *(f"{run}={ck}" for run, ck in todo.items()),
        ],
    )
    (ws.out / "latency.json").write_text(json.dumps(known | json.loads(new.read_text()), indent=2))


def latency(ws: Workspace) -> dict[str, dict]:
    """latency.json: the models measured so far (``measure_latency``)."""
    path = ws.out / "latency.json"
    return json.loads(path.read_text()) if path.exists() else {}
