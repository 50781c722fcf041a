"""The robustness stage (``Preset.robustness``): the robustness suite (``experiments.robustness``) over the models
``ROBUST`` names, each beside its twin trained on the randomized sets.

Each cell is a step of the pipeline, run by the suite's own ``Suite.evaluate`` (its command, outcome check and
done/ marker) as the pipeline runs every command (``Workspace.execute``: its lanes, its stop, its logs/): a cell
starts as soon as its model replica is trained (and its threshold chosen), a rerun skips it by the pipeline's
done/ marker, and a replay of the plan (benchmarks/estimate_preset.py) times each. Once a group's cells are
done, its robustness.md / .json / .png go to ``robustness/<group>/`` (the suite's files, which
``lerobot-lhi robustness`` reads back too); results.md gets a section comparing each model with its twin.
"""

from __future__ import annotations

import json

from lerobot_lhi.experiments.plan import EVAL_SEED, RAND, STAGE2, randomized, replica_name, run_name
from lerobot_lhi.experiments.robustness import (
    Cell,
    Model,
    PolicyOptions,
    RobustnessConfig,
    Suite,
    fmt_cell,
    paired_drop,
)
from lerobot_lhi.experiments.stages import evaluate, validate
from lerobot_lhi.experiments.stages.workspace import STAGE2_NAMES, RobustCell, Workspace
from lerobot_lhi.experiments.stats import BOOTSTRAP_METHOD, difference, drop_difference


def suite(ws: Workspace, group: str, models: list[Model] | None = None, step: str = "") -> Suite:
    """The suite of ``group`` as the preset sets it: its factors and levels, the preset's evaluation episodes and
    episode length, under ``robustness/<group>/``; its commands run as the pipeline's step ``step``."""
    p = ws.p
    cfg = RobustnessConfig(
        policy=PolicyOptions(device=ws.cfg.device),
        factors=",".join(p.robustness),
        levels=",".join(map(str, p.robustness_levels)),
        episodes=p.eval_episodes,
        output_dir=ws.out / "robustness" / group,
        episode_length=p.eval_episode_length,
    )
    return Suite(cfg, models or [], execute=lambda cell, cmd: ws.execute(step, cmd))


def policy_args(ws: Workspace, label: str, replica: int) -> tuple[str, ...]:
    """A model with sub-modules runs as Table 3 evaluates it: the threshold its replica's validation sweep chose
    (read when the cell runs) and the preset's trigger rule."""
    if label.removesuffix(RAND) not in STAGE2_NAMES:
        return ()
    return tuple(evaluate.recovery_flags(ws, validate.selected_threshold(ws, label, replica)))


def run_cell(ws: Workspace, cell: RobustCell) -> None:
    checkpoint = ws.checkpoint(replica_name(cell.label, cell.replica)).resolve()
    args = policy_args(ws, cell.label, cell.replica)
    suite(ws, cell.group, step=cell.step).evaluate(
        Cell(cell.label, cell.replica, checkpoint, cell.factor, cell.level, args)
    )


def report(ws: Workspace, group: str) -> None:
    """The group's robustness.md / .json / .png, from its finished cells."""
    models = [
        Model(
            label,
            tuple(ws.checkpoint(replica_name(label, r)).resolve() for r in ws.replicas(label)),
            tuple(policy_args(ws, label, r) for r in ws.replicas(label)),
        )
        for label in ws.robust_models()[group]
    ]
    suite(ws, group, models).report()


def section(ws: Workspace) -> list[str]:
    """results.md's section on the robustness step: per group (of those whose tables are written), each model
    beside its randomized twin, cell by cell, and the difference with its 95 % interval (``BOOTSTRAP_METHOD``)."""
    done = {
        group: json.loads(path.read_text())
        for group in ws.robust_models()
        if (path := ws.out / "robustness" / group / "robustness.json").exists()
    }
    if not done:
        return []
    p = ws.p
    L = [
        "## Robustness: trained on nominal against randomized demonstrations",
        "",
        "Each model was trained twice under the same budget, checkpoint rule, threshold sweep and training "
        "replicas: on the sets above and on sets recorded on the same seeds with "
        f"{', '.join(f'`{f}`' for f in p.robustness)} randomized (`--env.randomize`: each factor drawn per "
        "episode at level 0, 1 or 2, level 3 never; its checkpoint chosen on that set's held-out episodes, its "
        "threshold on the nominal validation seeds). Every replica of both then ran the robustness suite on the "
        f"evaluation seeds {EVAL_SEED}…{EVAL_SEED + p.eval_episodes - 1} (never used for recording or for any "
        f"choice): the nominal scene and each factor at level{'s' * (len(p.robustness_levels) > 1)} "
        f"{', '.join(map(str, p.robustness_levels))}. The "
        f"difference's interval is {BOOTSTRAP_METHOD}. Each group's paired drops from nominal, failure counts "
        "and figure: its robustness.md.",
        "",
    ]
    for group, res in done.items():
        nominal = [label for label in res["models"] if not label.endswith(RAND)]
        L += [
            f"### {', '.join(run_name(m) for m in nominal)} "
            f"([robustness/{group}/robustness.md](robustness/{group}/robustness.md))",
            "",
            "| model | factor | level | trained on nominal | trained on randomized | randomized − nominal, "
            "points (95 % CI) |",
            "|---|---|---|---|---|---|",
        ]
        for label in nominal:
            twin = _cells(res["models"][randomized(label)])
            for (factor, level, x), (_, _, y) in zip(_cells(res["models"][label]), twin, strict=True):
                d = difference(y, x)
                diff = "–" if d is None else f"{d[0]:+.1f} ({d[1]:+.1f} … {d[2]:+.1f})"
                L.append(f"| {label} | {factor} | {level} | {fmt_cell(x)} | {fmt_cell(y)} | {diff} |")
        L.append("")
    models = {label: m for res in done.values() for label, m in res["models"].items()}
    return L + drops_compared(models) + rescues(models)


def _cells(model: dict) -> list[tuple[str, str, dict]]:
    """A model's suite cells of robustness.json: (factor, level, cell), the nominal scene first."""
    return [("nominal", "0", model["nominal"])] + [
        (f, lv, c) for f, by in model["factors"].items() for lv, c in by.items()
    ]


def drops_compared(models: dict[str, dict], a: str = "baseline", b: str = "proposed") -> list[str]:
    """Whether CNN²'s parallax pathways lose less than the baseline's stacked eyes: each model's paired drop from
    nominal in every cell, and the baseline's minus CNN²'s with its interval; the randomized twins likewise.
    ``models``: robustness.json's models of every group, by label."""
    pairs = [(x, y) for x, y in ((a, b), (a + RAND, b + RAND)) if x in models and y in models]
    if not pairs:
        return []
    L = [
        f"### Does {run_name(b)} lose less than {run_name(a)}?",
        "",
        "Each model's drop from its own nominal success (points, paired on the seeds), and the first model's drop "
        f"minus the second's: positive, {run_name(b)} kept more. Interval: {BOOTSTRAP_METHOD}, each episode's drop "
        "kept with its seed.",
        "",
        "| models | factor | level | drop, first | drop, second | first − second, points (95 % CI) |",
        "|---|---|---|---|---|---|",
    ]
    for x, y in pairs:
        nx, ny = models[x]["nominal"]["runs"], models[y]["nominal"]["runs"]
        for (f, lv, cx), (_, _, cy) in zip(_cells(models[x])[1:], _cells(models[y])[1:], strict=True):
            d = drop_difference((nx, cx["runs"]), (ny, cy["runs"]))
            L.append(
                f"| {x} / {y} | {f} | {lv} | {cx['drop']['points']:+.1f} | {cy['drop']['points']:+.1f} | "
                f"{d[0]:+.1f} ({d[1]:+.1f} … {d[2]:+.1f}) |"
            )
    L.append("")
    return L


def rescues(models: dict[str, dict]) -> list[str]:
    """What the recovery sub-modules did under each factor: every model with sub-modules against the stage-1
    model it was built on (replica r on replica r), episode by episode on the same seeds, in every suite cell
    (``paired_drop`` with the stage-1 run as the reference: its gained pairs are rescues, its lost ones ruins)."""
    bases = {v.name: v.base for v in STAGE2}
    pairs = [
        (label, base)
        for label in models
        if (base := bases.get(label.removesuffix(RAND))) is not None
        and (base := base + RAND * label.endswith(RAND)) in models
    ]
    if not pairs:
        return []
    L = [
        "### What the recovery sub-modules rescue and ruin under each factor",
        "",
        "Each model with sub-modules against the stage-1 model it was built on (replica r on replica r), episode by "
        "episode on the same evaluation seeds: *rescued*, the stage-1 model failed and the sub-modules' run "
        "succeeded; *ruined*, the reverse; McNemar's exact test on those pairs, over every replica.",
        "",
        "| model | stage 1 | factor | level | with sub-modules | stage 1 alone | rescued | ruined | McNemar exact p |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for label, base in pairs:
        stage1 = {(f, lv): c for f, lv, c in _cells(models[base])}
        for factor, level, cell in _cells(models[label]):
            if (b := stage1.get((factor, level))) is None or len(b["runs"]) != len(cell["runs"]):
                continue
            d = paired_drop(b["runs"], cell["runs"])
            L.append(
                f"| {label} | {base} | {factor} | {level} | {fmt_cell(cell)} | {fmt_cell(b)} | {d['gained']} | "
                f"{d['lost']} | {d['p']:.2g} |"
            )
    L.append("")
    return L
