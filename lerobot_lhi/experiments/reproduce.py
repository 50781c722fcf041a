"""`lerobot-lhi reproduce`: the paper's Section 4 in the bundled sim, with LeRobot's own commands.

Per condition (the lab of §4.3-4.5 for Tables 1-3, the room of §4.6 for Table 4): record the manual set → stage 1
(lab: baseline CNN, CNN², CNN² fed one eye; room: CNN², CNN² + no-wire images; the weak model is the CNN² run after
one epoch) → LHI set →
stage 2 (lab: one-frame vs LSTM classifier; room: LSTM10 + no-wire). Then LeRobot ACT and Diffusion on the lab's
manual set under the same budget (standard and larger presets), and ACT again on the manual set plus the LHI set's
intervention frames (LeRobot's own HG-DAgger route, ``intervention_set``); thresholds chosen on validation seeds,
and every variant evaluated on held-out seeds → Tables 1-4, Fig. 13, plots.

Training runs `lerobot-train` and evaluation `lerobot-eval` as commands (one process per run, like a user would).
Each step names the steps it reads (``Pipeline.needs``); up to ``--parallel_runs`` steps whose inputs are ready run
at once, the earlier in the plan first. Every finished step leaves a marker under ``<output_dir>/done/``: rerunning
the command skips it. Ctrl-C or SIGTERM stops the commands in progress too (none is left running) and exits 130.
"""

import contextlib
import json
import logging
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import draccus
from tqdm import tqdm

from lerobot_lhi.errors import UserError, check_device, in_range, one_of, run_main
from lerobot_lhi.experiments.intervention_set import build_hg_set
from lerobot_lhi.experiments.peers import PEERS, peer_policy_args
from lerobot_lhi.experiments.plan import (
    ABLATION,
    CONDITIONS,
    EVERY_RUN,
    HG_SET,
    HG_SUFFIX,
    PRESETS,
    ROBUST,
    SIZE_CURVE,
    STAGE1,
    STAGE2,
    STUDY,
    WEAK,
    WEAK_FROM,
    Evaluation,
    Variant,
    lhi_schedule,
    randomized,
    randomized_twin,
    replica_name,
    sized,
)
from lerobot_lhi.experiments.stages import evaluate, record, report, robustness, train, validate
from lerobot_lhi.experiments.stages.workspace import Workspace
from lerobot_lhi.interrupts import raise_on_sigterm

log = logging.getLogger(__name__)


@dataclass
class ReproduceConfig:
    # micro (the test suite's end-to-end run) | quick (128² per eye, no peers) | standard (the fair comparison:
    # quick + the parallax ablation + LeRobot's ACT, Diffusion, ACT + interventions at the same budget + the size
    # curve) | full (standard + the room's Table 4) | long (full at 2x the data and 2.7x the budget) | budget (Table
    # 1 under the choices the paper does not make: normalisation, CNN² as its authors built it, one eye, 4 800 / 28 800
    # samples) | robust (quick + the robustness step: Table 1's models and CNN² + LSTM sub-modules, 3 replicas each,
    # trained again on demonstrations with every perturbation factor randomized, both through the robustness suite
    # at levels 1 and 2; standard and full have it too) | paper (the paper's scale: 600 + 300 demonstrations, 50
    # epochs; for a GPU, --device=cuda); times: the README's preset table
    preset: str = "quick"
    # where every dataset, checkpoint, log, evaluation and results.md go; rerunning with the same folder resumes
    output_dir: Path = Path("outputs/reproduce")
    # recording seed of the first manual episode; training seeds; evaluation seeds are fixed (100000+, validation 200000+)
    seed: int = 0
    # training replicas of each replicated model (training seeds seed .. seed + N - 1); unset: the preset's
    train_seeds: int | None = None
    # comma-separated table names of the models to replicate (e.g. `baseline,proposed,baseline+sub,proposed+sub`);
    # unset: the preset's. Into a finished run's folder it adds the new replicas only
    replicated: str | None = None
    # torch device for training and evaluation: cpu | cuda | cuda:<index> | mps
    device: str = "cpu"
    # dataloader workers for lerobot-train (0 = main process; fastest on 2 cores with image storage)
    num_workers: int = 0
    # steps at once (recordings, training runs, evaluations whose inputs are done), each with cores / parallel_runs
    # torch threads: on a 2-core CPU with native bf16 two one-thread training runs finished ~1.6x sooner than one
    # after another, on a 2-core AVX2-only EPYC (fp32) about as soon; two evaluations side by side ~1.9x sooner
    parallel_runs: int = 2
    # comma-separated: run only the steps whose names contain one of these (a step's whole name selects that step
    # alone: `record_manual_lab` not also `record_manual_lab_64px`), then the report (which leaves out what has not
    # run); e.g. after a quick run, `--preset=standard --only=hg,px` into a copy of its folder adds the HG-DAgger
    # peer and the size curve. What the chosen steps build on must be done already.
    only: str = ""

    def __post_init__(self):
        one_of("--preset", self.preset, PRESETS)
        in_range("--seed", self.seed, 0, 2**31 - 1, integer=True)
        if self.train_seeds is not None:
            in_range("--train_seeds", self.train_seeds, 1, 100, integer=True)
        if self.replicated is not None:
            names = (
                {v.name for v in (*STAGE1, ABLATION, *STAGE2, *STUDY)}
                | set(PEERS)
                | {f"{p}{HG_SUFFIX}" for p in PEERS}
            )
            for name in (n.strip() for n in self.replicated.split(",") if n.strip()):
                one_of("--replicated", name, sorted(names))
        check_device("--device", self.device)
        in_range("--num_workers", self.num_workers, 0, integer=True)
        in_range("--parallel_runs", self.parallel_runs, 1, integer=True)
        self.output_dir = Path(self.output_dir)
        if self.output_dir.exists() and not self.output_dir.is_dir():
            raise UserError(
                f"--output_dir={self.output_dir} is a file", fix="choose a folder (it is created)"
            )


class Pipeline(Workspace):
    """The plan of one preset as steps (record, train, validate, evaluate, report: ``experiments.stages``), each
    naming the steps whose outputs it reads, run under those needs and marked done."""

    def __init__(self, cfg: ReproduceConfig, preset=None):
        super().__init__(cfg, preset)
        # step -> the steps whose outputs it reads; a step not named here reads everything before it (the report)
        self.needs: dict[str, tuple[str, ...]] = {}

    def steps(self) -> list[tuple[str, Callable]]:
        """The plan, in priority order; ``self.needs`` gets each step's inputs."""
        p = self.p
        splits = (*self.split(p.manual_episodes, 0.1)[:2], *self.split(p.lhi_episodes, 0.1, 0.1))
        steps: list[tuple[str, Callable]] = []
        self.needs = {}

        def add(name: str, fn: Callable, needs: tuple[str, ...] = ()) -> None:
            steps.append((name, fn))
            self.needs[name] = needs

        # every condition's first replica before the lab's other replicas: the room's steps are one long chain
        # (its sets, the weak model, the no-wire models, Table 4's sub-modules), started beside the lab's, not after
        conditions = [c for c in CONDITIONS if c in p.conditions]
        for replicas in (range(1), range(1, p.train_seeds)):
            for cond in conditions:
                self._condition_steps(add, cond, splits, replicas=replicas)
        self._study_steps(add, splits[0], splits[1])
        self._peer_steps(add, splits)
        self._size_steps(add, splits[0], splits[1])
        if p.robustness:
            self._condition_steps(add, "lab", splits, range(p.train_seeds), twin=True)
        if p.submodules:
            add(
                "classifier",
                lambda: validate.classifier_accuracy(self, splits[4]),
                ("record_lhi_lab", "train_baseline+sub", "train_proposed+sub"),
            )
        for ev in (ev for ev in self.evaluations() if f"eval_{ev.key}" not in self.needs):
            sweep = (
                tuple(f"eval_{e.key}" for e in self.sweep(ev.variant, ev.replica))
                if ev.threshold == "selected"
                else ()
            )
            add(f"eval_{ev.key}", lambda ev=ev: evaluate.run(self, ev), (f"train_{ev.run}", *sweep))
        # an evaluation that reads one training run alone runs as soon as that run is trained (the runner starts the
        # earliest ready step), so that a run stopped on the way has whole cells, not trained models without scores
        for name, fn in [st for st in steps if st[0].startswith("eval_")]:
            (trained,) = self.needs[name] if len(self.needs[name]) == 1 else (None,)
            if trained is not None and trained.startswith("train_"):
                steps.remove((name, fn))
                steps.insert(next(i for i, st in enumerate(steps) if st[0] == trained) + 1, (name, fn))
        self._robustness_steps(add)
        # both read everything before them and run again every time (latency: only models not measured yet)
        steps += [("latency", lambda: evaluate.measure_latency(self)), ("report", lambda: report.run(self))]
        return steps

    def _stage1_args(self, v: Variant) -> list[str]:
        return [
            "--policy.type=lhi",
            "--policy.stage=insertion",
            *v.policy_args(),
            *lhi_schedule(v.steps(self.p)),
        ]

    def _stage2_args(self, v: Variant, base: str) -> list[str]:
        """Stage 2 of ``v`` from the evaluated checkpoint of its stage-1 run ``base`` (read when the step runs)."""
        return [
            f"--policy.path={self.checkpoint(base)}",
            "--policy.stage=recovery",
            *v.policy_args(),
            *lhi_schedule(self.p.stage2_steps),
        ]

    def _condition_steps(
        self,
        add: Callable,
        cond: str,
        splits: tuple[list[int], ...],
        replicas: range,
        twin: bool = False,
    ) -> None:
        """One condition's steps of the training replicas ``replicas``: its manual set, the weak model and the LHI
        set (with replica 0), stage 1, stage 2. ``twin``: their randomized twin for the robustness step
        (``Preset.robustness``): both sets recorded again on the same seeds with the factors randomized, the weak
        model and the models ``ROBUST`` names trained on them as their nominal twins are, every name
        ``randomized``."""
        p, (m_train, m_val, l_train, l_val, _) = self.p, splits
        robust = {m for models in ROBUST.values() for m in models}

        def chosen(variants) -> list[Variant]:
            return [randomized_twin(v) for v in variants if v.name in robust] if twin else list(variants)

        def named(name: str) -> str:
            return randomized(name) if twin else name

        seed, randomize = self.manual_seed(cond), p.robustness if twin else ()
        manual, manual_set = named(f"record_manual_{cond}"), named(f"manual_{cond}")
        lhi, lhi_set = named(f"record_lhi_{cond}"), named(f"lhi_{cond}")
        first = 0 in replicas
        if first:
            add(
                manual, lambda: record.run(self, "manual", cond, p.manual_episodes, seed, randomize=randomize)
            )
        # the weak model: the extractor and insertion module after one epoch on the manual set (§3.4), i.e. the
        # CNN² run's weights after its first epoch: a step of its own, so that the LHI set is recorded while the
        # CNN² run goes on (see `train.run`)
        weak, cnn2 = WEAK[cond], WEAK_FROM[cond]
        weak, cnn2 = (randomized_twin(weak), randomized_twin(cnn2)) if twin else (weak, cnn2)
        branch = (weak.run, lambda: train.epoch_steps(self, manual_set, m_train))
        if p.submodules and first:
            add(
                f"train_{weak.run}",
                lambda: train.run_branch(
                    self, cnn2.run, manual_set, m_train, p.stage1_steps, self._stage1_args(cnn2), branch
                ),
                (manual,),
            )
        # replica 0 of every model first (its tables are whole early), then the other replicas
        for r in replicas:
            for v in (
                v
                for v in chosen(self.stage1_variants())
                if v.condition == cond and r in self.replicas(v.name, cond)
            ):
                b = branch if v == cnn2 and r == 0 and p.submodules else None
                run = replica_name(v.run, r)
                add(
                    f"train_{run}",
                    lambda v=v, b=b, r=r, run=run: train.run(
                        self,
                        run,
                        manual_set,
                        m_train,
                        v.steps(p),
                        self._stage1_args(v),
                        m_val,
                        branch=b,
                        replica=r,
                    ),
                    (f"train_{weak.run}",) if b else (manual,),
                )
            if r == 0 and p.submodules:
                add(
                    lhi,
                    lambda: record.run(
                        self,
                        "lhi",
                        cond,
                        p.lhi_episodes,
                        seed + 50_000,
                        policy_path=self.checkpoint(weak.run),
                        randomize=randomize,
                    ),
                    (f"train_{weak.run}",),
                )
            for v in (
                v
                for v in chosen(STAGE2)
                if p.submodules and v.condition == cond and r in self.replicas(v.name, cond)
            ):
                run, base = replica_name(v.run, r), self.base_run(v, r)
                add(
                    f"train_{run}",
                    lambda v=v, r=r, run=run, base=base: train.run(
                        self,
                        run,
                        lhi_set,
                        l_train,
                        p.stage2_steps,
                        self._stage2_args(v, base),
                        l_val,
                        replica=r,
                    ),
                    (lhi, f"train_{base}"),
                )

    def _study_steps(self, add: Callable, m_train: list[int], m_val: list[int]) -> None:
        """The study (``Preset.study``): a model's replicas one after another, each evaluated as soon as it is
        trained, so that a run stopped on the way has whole cells."""
        for v in self.study_variants():
            for r in self.replicas(v.name):
                run = replica_name(v.run, r)
                add(
                    f"train_{run}",
                    lambda v=v, r=r, run=run: train.run(
                        self,
                        run,
                        "manual_lab",
                        m_train,
                        v.steps(self.p),
                        self._stage1_args(v),
                        m_val,
                        replica=r,
                    ),
                    ("record_manual_lab",),
                )
                ev = Evaluation(v.name, run, "lab", "curtain", replica=r)
                add(f"eval_{ev.key}", lambda ev=ev: evaluate.run(self, ev), (f"train_{run}",))

    def _peer_steps(self, add: Callable, splits: tuple[list[int], ...]) -> None:
        """LeRobot's peers under the budget rule (the same samples seen as stage 1, the same checkpoint rule), then
        the HG-DAgger peers on the manual set plus the LHI set's intervention frames."""
        p, (m_train, m_val, l_train, l_val, _) = self.p, splits
        for peer in p.peers:
            for r in self.replicas(peer):
                add(
                    f"train_{replica_name(peer, r)}",
                    lambda peer=peer, r=r: train.run(
                        self,
                        replica_name(peer, r),
                        "manual_lab",
                        m_train,
                        p.peer_steps,
                        peer_policy_args(peer, p.image_size, p.peer_steps),
                        m_val,
                        batch_size=p.peer_batch_size,
                        replica=r,
                    ),
                    ("record_manual_lab",),
                )
        if not self.hg_peers():
            return
        add(
            f"build_{HG_SET}",
            lambda: build_hg_set(
                self.dataset("manual_lab"),
                "local/lhi_manual_lab",
                self.dataset("lhi_lab"),
                "local/lhi_lhi_lab",
                l_train + l_val,
                self.dataset(HG_SET),
                f"local/lhi_{HG_SET}",
            ),
            ("record_manual_lab", "record_lhi_lab"),
        )
        for peer in self.hg_peers():
            add(
                f"train_{peer}",
                lambda peer=peer: train.run(
                    self,
                    peer,
                    HG_SET,
                    *train.hg_args(self, m_train, m_val, l_train, l_val, peer),
                    batch_size=p.peer_batch_size,
                ),
                (f"build_{HG_SET}",),
            )

    def _size_steps(self, add: Callable, m_train: list[int], m_val: list[int]) -> None:
        """The size curve: the same episodes at another image size (the lab's manual seeds again), the baseline CNN
        and CNN² trained on each."""
        p = self.p
        for size in p.sizes:
            data = sized("manual_lab", size)
            add(
                f"record_{data}",
                lambda s=size: record.run(
                    self, "manual", "lab", p.manual_episodes, self.manual_seed("lab"), image_size=s
                ),
            )
            for v in (replace(v, image_size=size) for v in SIZE_CURVE):
                add(
                    f"train_{v.run}",
                    lambda v=v, d=data: train.run(
                        self, v.run, d, m_train, p.stage1_steps, self._stage1_args(v), m_val
                    ),
                    (f"record_{data}",),
                )

    def _robustness_steps(self, add: Callable) -> None:
        """The robustness suite's cells, each a step as soon as its model replica is trained (and its threshold
        chosen), then each group's robustness.md / .json / .png once its cells are done."""
        for cell in self.robust_cells():
            trained = f"train_{replica_name(cell.label, cell.replica)}"
            sweep = tuple(f"eval_{e.key}" for e in self.sweep(cell.label, cell.replica))
            add(cell.step, lambda cell=cell: robustness.run_cell(self, cell), (trained, *sweep))
        for group in self.robust_models():
            cells = tuple(c.step for c in self.robust_cells() if c.group == group)
            add(f"robustness_{group}", lambda group=group: robustness.report(self, group), cells)

    def _step(self, name: str, fn: Callable) -> Callable[[], None]:
        """``fn`` timed, leaving the step's done marker when it returns and its output checks out."""

        def step() -> None:
            t0 = time.time()
            fn()
            if problem := record.unfinished_output(self, name):
                raise RuntimeError(f"step {name!r} ended without its output ({problem}); not marked done")
            self.marker(name).write_text(json.dumps({"seconds": round(time.time() - t0, 1)}))

        return step

    def run(self) -> Path:
        steps = self.steps()
        # the report is rebuilt every run (1-2 s, from files the steps wrote): a preset run into a folder another
        # preset finished (standard after quick) reports every table, not the first preset's
        todo = [(n, f) for n, f in steps if n in EVERY_RUN or not self.marker(n).exists()]
        if self.cfg.only:
            todo = self._only(steps, todo)
        log.info("%d of %d steps to do (%s)", len(todo), len(steps), self.out)
        bar = tqdm(total=len(steps), initial=len(steps) - len(todo), desc="reproduce", unit="step")
        self.schedule(todo, lambda names: (bar.set_postfix_str(" + ".join(names)), bar.update()))
        bar.close()
        timing = {
            n: json.loads(self.marker(n).read_text())["seconds"] for n, _ in steps if self.marker(n).exists()
        }
        (self.out / "timing.json").write_text(json.dumps(timing, indent=2))
        print(f"results: {self.out / 'results.md'}")
        return self.out / "results.md"

    def _only(self, steps: list[tuple[str, Callable]], todo: list[tuple[str, Callable]]) -> list:
        """``--only``: the steps of ``todo`` it names (and those every run does); a name that selects no step
        stops the run before it created anything."""
        keys = [k.strip() for k in self.cfg.only.split(",") if k.strip()]
        if not any(k in n for n, _ in steps for k in keys):
            for folder in reversed(self._created):
                with contextlib.suppress(OSError):  # only empty ones
                    folder.rmdir()
            raise UserError(
                "--only",
                self.cfg.only,
                "part of a step's name (comma-separated)",
                f"--preset={self.cfg.preset} runs: " + ", ".join(n for n, _ in steps),
            )
        names = {n for n, _ in steps}
        return [
            (n, f) for n, f in todo if n in EVERY_RUN or any(k == n if k in names else k in n for k in keys)
        ]

    def schedule(
        self, todo: list[tuple[str, Callable]], on_finish: Callable[[list[str]], object] = print
    ) -> None:
        """Run ``todo`` under the plan's ``needs`` (``Runner.schedule``), each finished step marked done."""
        self.runner.schedule([(n, self._step(n, f)) for n, f in todo], self.needs, on_finish)


def main(argv: list[str] | None = None) -> Path:
    """``lerobot-lhi reproduce``: parse ``argv`` (default: ``sys.argv[1:]``) and run the pipeline."""
    cfg = draccus.parse(
        ReproduceConfig, args=sys.argv[1:] if argv is None else argv, prog="lerobot-lhi reproduce"
    )
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    pipe = Pipeline(cfg)
    previous = raise_on_sigterm()  # a kill stops like Ctrl-C
    try:
        return pipe.run()
    except KeyboardInterrupt:
        done = sum(1 for _ in (pipe.out / "done").iterdir())
        print(
            f"lerobot-lhi reproduce: interrupted; {done} steps done under {pipe.out}/done. The same command goes on "
            "from there (an interrupted lerobot-train run from its last checkpoint)",
            file=sys.stderr,
        )
        sys.exit(130)
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    run_main("lerobot-lhi reproduce", main, sys.argv[1:])
