"""What every stage of the reproduction reads: its folder (where each dataset, run, log and done marker lives), the
preset's plan as this run applies it (replicas, the evaluations the tables need) and the command runner."""

from __future__ import annotations

import json
import sys
import threading
from dataclasses import replace
from pathlib import Path
from typing import NamedTuple

from lerobot_lhi.experiments.plan import (
    ABLATION,
    CONDITIONS,
    HG_SUFFIX,
    PRESETS,
    RAND,
    ROBUST,
    SIZE_CURVE,
    STAGE1,
    STAGE2,
    STUDY,
    TABLE4,
    Evaluation,
    Preset,
    Variant,
    randomized,
    replica_name,
    sized,
)
from lerobot_lhi.experiments.robustness import NOMINAL
from lerobot_lhi.experiments.runner import Runner
from lerobot_lhi.lerobot_compat.reading import READING_PATCHES_ENV

STAGE2_NAMES = {v.name for v in STAGE2}  # the models with sub-modules: a threshold chosen on validation seeds


class RobustCell(NamedTuple):
    """One cell of the robustness step (``Preset.robustness``): a model replica (``label``: a model or its randomized
    twin) on the nominal scene (``factor`` None) or one factor at one level, in the suite of ``group``."""

    group: str
    label: str
    replica: int
    factor: str | None = None
    level: int = 0

    @property
    def step(self) -> str:
        cell = NOMINAL if self.factor is None else f"{self.factor}_{self.level}"
        return f"robust_{replica_name(f'{self.label}_{cell}', self.replica)}"


class Workspace:
    """One reproduction's folder and plan; ``cfg`` is the command's ``ReproduceConfig``."""

    def __init__(self, cfg, preset: Preset | None = None):
        self.cfg = cfg
        self.p = preset or PRESETS[cfg.preset]
        if cfg.train_seeds is not None:
            self.p = replace(self.p, train_seeds=cfg.train_seeds)
        if cfg.replicated is not None:
            self.p = replace(
                self.p, replicated=tuple(n.strip() for n in cfg.replicated.split(",") if n.strip())
            )
        self.out = Path(cfg.output_dir).resolve()
        folders = [self.out / sub for sub in ("data", "train", "eval", "logs", "done")]
        # what this run creates: removed again when it stops on a bad --only before running anything
        self._created = [p for p in (*reversed(self.out.parents), self.out, *folders) if not p.exists()]
        for folder in folders:
            folder.mkdir(parents=True, exist_ok=True)
        self.bin = Path(sys.executable).parent
        # its lerobot-train runs, ours and the peers', read our image datasets as fast as each other (opt-in patches)
        self.runner = Runner(cfg.parallel_runs, env={READING_PATCHES_ENV: "1"})
        self.scoring = threading.Lock()
        # record step -> (its dataset, the episodes it records)
        self.recorded: dict[str, tuple[Path, int]] = {}

    # ---------------------------------------------------------------- the folder and the runner
    def marker(self, step: str) -> Path:
        """The done marker of a step: written when it finished and its output checked out."""
        return self.out / "done" / step.replace("/", "_")

    def execute(self, step: str, cmd: list[str]) -> None:
        """Run one command, its output to logs/<step>.log (``Runner.run``)."""
        self.runner.run(step, cmd, self.out / "logs" / f"{step}.log")

    def stop(self, grace_s: float = 30.0) -> None:
        """End the commands in progress and start no more (``Runner.stop``)."""
        self.runner.stop(grace_s)

    @property
    def lane(self) -> threading.local:
        return self.runner.lane

    def dataset(self, name: str) -> Path:
        return self.out / "data" / name

    def checkpoint(self, run: str) -> Path:
        """The evaluated checkpoint of a training run (the best by validation loss, see `select`)."""
        chosen = self.out / "train" / run / "selected.json"
        if chosen.exists():
            return Path(json.loads(chosen.read_text())["checkpoint"])
        return self.out / "train" / run / "checkpoints" / "last" / "pretrained_model"

    def successes(self, ev: Evaluation) -> list[bool]:
        """lerobot-eval's per-episode successes of a finished evaluation."""
        info = json.loads((self.out / "eval" / ev.key / "eval_info.json").read_text())
        per_ep = info["per_task"][0]["metrics"] if info.get("per_task") else None
        return [bool(s) for s in (per_ep["successes"] if per_ep else [])]

    # ---------------------------------------------------------------- the plan, as this preset applies it
    @staticmethod
    def split(n: int, val_frac: float, test_frac: float = 0.0) -> tuple[list[int], list[int], list[int]]:
        """Held-out episodes: the last ones are test, the ones before them validation (recording is seeded per episode)."""
        n_test = max(1 if test_frac else 0, round(n * test_frac))
        n_val = max(1, round(n * val_frac))
        if n - n_test - n_val < 1:
            raise ValueError(f"{n} episodes cannot be split into train/val/test")
        idx = list(range(n))
        return idx[: n - n_val - n_test], idx[n - n_val - n_test : n - n_test], idx[n - n_test :]

    def manual_seed(self, condition: str) -> int:
        """Recording seed of a condition's first manual episode: the room's demonstrations are other episodes than
        the lab's; the size curve records the lab's again."""
        return self.cfg.seed + 10_000 * CONDITIONS.index(condition)

    def stage1_variants(self) -> tuple[Variant, ...]:
        return STAGE1 + ((ABLATION,) if self.p.ablation else ())

    def study_variants(self) -> tuple[Variant, ...]:
        return tuple(v for v in STUDY if v.name in self.p.study)

    def replicas(self, name: str, condition: str = "lab") -> range:
        """The training replicas of the table model ``name`` in ``condition`` (``Preset.train_seeds`` where it is
        replicated there); a randomized twin has its nominal twin's."""
        replicated = (
            name.removesuffix(RAND) in self.p.replicated and condition in self.p.replicated_conditions
        )
        return range(self.p.train_seeds if replicated else 1)

    def base_run(self, v: Variant, replica: int) -> str:
        """The stage-1 run a stage-2 replica builds on: the stage-1 replica of the same seed, else replica 0."""
        base = v.base.removeprefix("room_")
        return replica_name(v.base, replica if replica in self.replicas(base, v.condition) else 0)

    def hg_peers(self) -> tuple[str, ...]:
        """The HG-DAgger peers' run and table names (``act+hg``): ``hg_peers`` that this preset trains at all."""
        return tuple(
            f"{peer}{HG_SUFFIX}" for peer in self.p.hg_peers if peer in self.p.peers and self.p.submodules
        )

    def evaluations(self) -> list[Evaluation]:
        """Every run the tables need, validation sweeps before the evaluations that use their choice."""
        p = self.p
        runs = [Evaluation(v, v, "lab", "curtain") for v in ("baseline", "proposed")]
        if p.ablation:
            runs.append(Evaluation(ABLATION.name, ABLATION.run, "lab", "curtain"))
        runs += [Evaluation(v.name, v.run, "lab", "curtain") for v in self.study_variants()]
        # Table 3: the threshold is chosen on validation seeds
        for v in ("baseline+sub", "proposed+sub") if p.submodules else ():
            runs += [Evaluation(v, v, "lab", "curtain", t, validation=True) for t in p.thresholds]
            runs.append(Evaluation(v, v, "lab", "curtain", "selected"))
        if "room" in p.conditions:
            for v in ("proposed", "proposed+ref"):
                runs += [Evaluation(v, f"room_{v}", "room", light) for light in TABLE4]
            runs += [
                Evaluation("proposed+ref+sub", "room_proposed+ref+sub", "room", light, p.table4_threshold)
                for light in TABLE4
            ]
        runs += [Evaluation(peer, peer, "lab", "curtain") for peer in (*p.peers, *self.hg_peers())]
        runs += [
            Evaluation(sized(v.name, size), sized(v.name, size), "lab", "curtain", image_size=size)
            for size in p.sizes
            for v in SIZE_CURVE
        ]
        # the robustness step's randomized models with sub-modules: their threshold is chosen as their nominal
        # twins' is, on the validation seeds of the nominal scene (the suite then measures them)
        for v in (randomized(m) for m in self.robust_labels() if m in STAGE2_NAMES):
            runs += [Evaluation(v, v, "lab", "curtain", t, validation=True) for t in p.thresholds]
        # every replica on the same seeds, replica 0's first
        return [
            replace(ev, run=replica_name(ev.run, r), replica=r)
            for r in range(p.train_seeds)
            for ev in runs
            if r in self.replicas(ev.variant, ev.condition)
        ]

    def robust_models(self) -> dict[str, tuple[str, ...]]:
        """The robustness step's groups (``ROBUST``) of the models this preset trains, each model beside its
        randomized twin: ``{"table1": ("baseline", "baseline_rand", "proposed", "proposed_rand"), ...}``; none
        without ``Preset.robustness``."""
        if not self.p.robustness:
            return {}
        trained = {v.name for v in self.stage1_variants() if v.condition == "lab"}
        if self.p.submodules:
            trained |= {v.name for v in STAGE2 if v.condition == "lab"}
        groups = {g: [m for m in models if m in trained] for g, models in ROBUST.items()}
        return {
            g: tuple(n for m in models for n in (m, randomized(m))) for g, models in groups.items() if models
        }

    def robust_labels(self) -> list[str]:
        return [label for labels in self.robust_models().values() for label in labels]

    def robust_cells(self) -> list[RobustCell]:
        """Every cell of the robustness step: per group, each model replica's nominal cell, then each factor × level
        (``robustness.Suite.cells``' order), replica 0's first."""
        p = self.p
        return [
            RobustCell(group, label, r, factor, level)
            for r in range(p.train_seeds)
            for group, labels in self.robust_models().items()
            for label in labels
            if r in self.replicas(label)
            for factor, level in [(None, 0), *((f, lv) for f in p.robustness for lv in p.robustness_levels)]
        ]

    def sweep(self, variant: str, replica: int = 0) -> list[Evaluation]:
        """The validation sweep whose choice ``variant``'s "selected" evaluation (of that replica) uses."""
        return [
            ev
            for ev in self.evaluations()
            if ev.variant == variant and ev.validation and ev.replica == replica
        ]

    def evaluated_runs(self, replica: int | None = None) -> list[str]:
        """The training runs of the tables' cells, in table order (of one training replica, or of every one)."""
        return list(
            dict.fromkeys(
                ev.run for ev in self.evaluations() if not ev.validation and replica in (None, ev.replica)
            )
        )
