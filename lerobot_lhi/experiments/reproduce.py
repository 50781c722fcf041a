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
import os
import platform
import shutil
import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from datetime import datetime, timezone
from pathlib import Path

import draccus
from tqdm import tqdm

from lerobot_lhi.errors import UserError, check_device, in_range, one_of, run_main
from lerobot_lhi.experiments import report, stats, study
from lerobot_lhi.experiments.intervention_set import build_hg_set
from lerobot_lhi.experiments.peers import PEERS, peer_policy_args
from lerobot_lhi.experiments.plan import (
    ABLATION,
    CONDITIONS,
    EVAL_SEED,
    EVERY_RUN,
    HG_SET,
    HG_SUFFIX,
    PRESETS,
    SIZE_CURVE,
    STAGE1,
    STAGE2,
    STUDY,
    TABLE4,
    VAL_SEED,
    WEAK,
    WEAK_FROM,
    Evaluation,
    Preset,
    Variant,
    lhi_schedule,
    reads_references,
    replica_name,
    sized,
)
from lerobot_lhi.experiments.runner import Runner
from lerobot_lhi.interrupts import raise_on_sigterm
from lerobot_lhi.lerobot_compat import READING_PATCHES_ENV

log = logging.getLogger(__name__)


@dataclass
class ReproduceConfig:
    # micro (the test suite's end-to-end run) | quick (128² per eye, no peers) | standard (the fair comparison:
    # quick + the parallax ablation + LeRobot's ACT, Diffusion, ACT + interventions at the same budget + the size
    # curve) | full (standard + the room's Table 4) | long (full at 2x the data and 2.7x the budget) | budget (Table
    # 1 under the choices the paper does not make: normalisation, CNN² as its authors built it, one eye, 4 800 / 28 800
    # samples) | paper (the paper's scale: 600 + 300 demonstrations, 50 epochs; for a GPU, --device=cuda); times: the
    # README's preset table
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


class Pipeline:
    def __init__(self, cfg: ReproduceConfig, preset: Preset | None = None):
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
        # step -> the steps whose outputs it reads; a step not named here reads everything before it (the report)
        self.needs: dict[str, tuple[str, ...]] = {}
        # its lerobot-train runs, ours and the peers', read our image datasets as fast as each other (opt-in patches)
        self.runner = Runner(cfg.parallel_runs, env={READING_PATCHES_ENV: "1"})
        self._scoring = threading.Lock()
        # record step -> (its dataset, the episodes it records)
        self._recorded: dict[str, tuple[Path, int]] = {}

    # ---------------------------------------------------------------- plumbing
    def _done(self, step: str) -> Path:
        return self.out / "done" / step.replace("/", "_")

    def _run(self, step: str, cmd: list[str]) -> None:
        """Run one command, its output to logs/<step>.log (``Runner.run``)."""
        self.runner.run(step, cmd, self.out / "logs" / f"{step}.log")

    def stop(self, grace_s: float = 30.0) -> None:
        """End the commands in progress and start no more (``Runner.stop``)."""
        self.runner.stop(grace_s)

    @property
    def _lane(self) -> threading.local:
        return self.runner.lane

    def dataset(self, name: str) -> Path:
        return self.out / "data" / name

    def checkpoint(self, run: str) -> Path:
        """The evaluated checkpoint of a training run (the best by validation loss, see `select`)."""
        chosen = self.out / "train" / run / "selected.json"
        if chosen.exists():
            return Path(json.loads(chosen.read_text())["checkpoint"])
        return self.out / "train" / run / "checkpoints" / "last" / "pretrained_model"

    def split(
        self, n: int, val_frac: float, test_frac: float = 0.0
    ) -> tuple[list[int], list[int], list[int]]:
        """Held-out episodes: the last ones are test, the ones before them validation (recording is seeded per episode)."""
        n_test = max(1 if test_frac else 0, round(n * test_frac))
        n_val = max(1, round(n * val_frac))
        if n - n_test - n_val < 1:
            raise ValueError(f"{n} episodes cannot be split into train/val/test")
        idx = list(range(n))
        return idx[: n - n_val - n_test], idx[n - n_val - n_test : n - n_test], idx[n - n_test :]

    # ---------------------------------------------------------------- steps
    def record(
        self,
        mode: str,
        condition: str,
        episodes: int,
        seed: int,
        policy_path: Path | None = None,
        image_size: int | None = None,
    ) -> None:
        name = f"{mode}_{condition}" if image_size is None else sized(f"{mode}_{condition}", image_size)
        cmd = [
            str(self.bin / "lerobot-lhi"),
            "record",
            f"--mode={mode}",
            f"--episodes={episodes}",
            f"--seed={seed}",
            f"--dataset.repo_id=local/lhi_{name}",
            f"--dataset.root={self.dataset(name)}",
            f"--env.image_size={image_size or self.p.image_size}",
            f"--env.condition={condition}",
            # PNG frames in parquet: ~10x faster to read back than video, and reading is what bounds training here
            "--dataset.storage=image",
            # PNG encoding on a second core while the scene steps; image statistics on 2x-subsampled frames (our
            # policy does not normalise images; the peers' mean/std agree to ~0.01): 17 -> 10 s per 6 episodes
            "--dataset.image_writer_threads=2",
            "--dataset.fast_image_stats=true",
            # the no-wire pair only where a model reads it (Table 4's room models): in the lab it would double the
            # PNGs written and decoded per frame; the eyes' frames are the same either way
            f"--env.reference_images={str(reads_references(condition)).lower()}",
        ]
        if policy_path is not None:
            cmd += [f"--policy.path={policy_path}", f"--policy.device={self.cfg.device}"]
        if self.dataset(name).exists():  # a killed earlier try: record it again from scratch
            shutil.rmtree(self.dataset(name))
        self._recorded[f"record_{name}"] = (self.dataset(name), episodes)
        self._run(f"record_{name}", cmd)

    def _unfinished_output(self, step: str) -> str | None:
        """What is missing of a finished step's output (a recording: every episode asked for), else None."""
        if step not in self._recorded:
            return None
        root, episodes = self._recorded[step]
        try:
            saved = json.loads((root / "meta" / "info.json").read_text())["total_episodes"]
        except (OSError, ValueError, KeyError, TypeError):
            return f"no readable {root / 'meta' / 'info.json'}"
        return None if saved == episodes else f"{root} holds {saved} of its {episodes} episodes"

    def train(
        self,
        run: str,
        dataset: str,
        episodes: list[int],
        steps: int,
        policy: list[str],
        val_episodes: list[int] | None = None,
        batch_size: int | None = None,
        branch: tuple[str, Callable[[], int]] | None = None,
        replica: int = 0,
    ) -> None:
        """One lerobot-train run; with ``val_episodes``, the checkpoint with the smallest validation loss is kept.

        ``branch=(name, at)``: the run's weights after ``at()`` steps (read when the step runs) are also kept as the
        training run ``name`` (`train_branch`, run first if it has not): the run stops there, that checkpoint is
        copied to ``train/<name>``, and the run resumes to ``steps``. LeRobot's resume is sample-exact (the data
        order is a function of seed and epoch, the optimizer, scheduler and RNG states are restored) and our
        schedule's horizon is pinned at ``steps`` (``lhi_schedule``), so both are the runs they would have been on
        their own (tested) and the run keeps the checkpoints of an unbroken one. With ``at() >= steps`` ``name`` is a
        run of its own and this one trains unbroken. ``replica``: the training seed is the run's seed + replica."""
        out = self.out / "train" / run
        at = branch[1]() if branch else None
        if branch and at < steps:
            kept = out / "checkpoints" / f"{at:06d}"
            if not (kept / "pretrained_model" / "train_config.json").exists():
                self.train_branch(run, dataset, episodes, steps, policy, branch, batch_size)
            for later in (
                c for c in (out / "checkpoints").iterdir() if c.name.isdigit() and int(c.name) > at
            ):
                shutil.rmtree(later)  # an interrupted resume: LeRobot's resume starts from `kept` again
            self._run(f"train_{run}", self._resume_cmd(kept, steps))
            # not one of the unbroken run's checkpoints: only the kept copy stays
            if at % self._save_freq(steps):
                shutil.rmtree(kept)
        elif not self._finished(out, steps):  # a finished run whose scoring failed is only scored again
            # an interrupted run: LeRobot's resume goes on from its last save
            if last := self._last_checkpoint(out):
                self._run(f"train_{run}", self._resume_cmd(last, steps))
            else:
                if out.exists():
                    # killed before its first save: lerobot-train refuses an existing output_dir
                    shutil.rmtree(out)
                self._run(
                    f"train_{run}",
                    self._train_cmd(run, dataset, episodes, steps, steps, policy, batch_size, replica),
                )
        if val_episodes:
            from lerobot_lhi.policy.validate import select_best

            # one at a time: scoring seeds torch's global generator (Diffusion's noise draws)
            with self._scoring:
                select_best(
                    out, self.dataset(dataset), f"local/lhi_{dataset}", val_episodes, device=self.cfg.device
                )

    def train_branch(
        self,
        run: str,
        dataset: str,
        episodes: list[int],
        steps: int,
        policy: list[str],
        branch: tuple[str, Callable[[], int]],
        batch_size: int | None = None,
    ) -> None:
        """The first ``at()`` steps of the run ``run`` (``train``'s ``branch``), kept as the run ``name``; with
        ``at() >= steps``, ``name`` trains as a run of its own for ``at()`` steps."""
        name, at = branch[0], branch[1]()
        if at >= steps:
            return self.train(name, dataset, episodes, at, policy, batch_size=batch_size)
        out = self.out / "train" / run
        if out.exists():
            shutil.rmtree(out)
        self._run(
            f"train_{run}_to_{at}", self._train_cmd(run, dataset, episodes, at, steps, policy, batch_size)
        )
        kept, dest = out / "checkpoints" / f"{at:06d}", self.out / "train" / name / "checkpoints"
        if dest.parent.exists():
            shutil.rmtree(dest.parent)
        dest.mkdir(parents=True)
        shutil.copytree(kept, dest / kept.name)
        (dest / "last").symlink_to(kept.name)

    @staticmethod
    def _complete(ckpt: Path) -> bool:
        """lerobot-train finished saving this checkpoint (its training state is written after the weights)."""
        return (ckpt / "training_state" / "training_step.json").exists()

    def _finished(self, out: Path, steps: int) -> bool:
        """lerobot-train saved the run's last checkpoint."""
        return self._complete(out / "checkpoints" / f"{steps:06d}")

    def _last_checkpoint(self, out: Path) -> Path | None:
        """The run's latest complete checkpoint; a later one a kill cut short (no training state yet) is removed,
        since LeRobot's resume would refuse or overwrite it."""
        ckpts = sorted(
            (c for c in (out / "checkpoints").glob("[0-9]*") if c.name.isdigit()), key=lambda c: int(c.name)
        )
        while ckpts and not self._complete(ckpts[-1]):
            shutil.rmtree(ckpts.pop())
        return ckpts[-1] if ckpts else None

    def _resume_cmd(self, ckpt: Path, steps: int) -> list[str]:
        """LeRobot's resume of the run that saved ``ckpt``, on to ``steps``: its data order, optimizer and RNG states
        are restored from ``ckpt``."""
        return [
            str(self.bin / "lerobot-train"),
            "--resume=true",
            f"--steps={steps}",
            f"--config_path={ckpt / 'pretrained_model' / 'train_config.json'}",
        ]

    def _save_freq(self, steps: int) -> int:
        return max(1, steps // max(1, self.p.checkpoints))

    def _train_cmd(
        self,
        run: str,
        dataset: str,
        episodes: list[int],
        stop: int,
        steps: int,
        policy: list[str],
        batch_size: int | None,
        replica: int = 0,
    ) -> list[str]:
        """lerobot-train for a run of ``steps`` steps, stopped after ``stop``: checkpoint and log frequencies are
        the whole run's, so a stopped run resumes into the unbroken one."""
        return [
            str(self.bin / "lerobot-train"),
            *policy,
            f"--dataset.repo_id=local/lhi_{dataset}",
            f"--dataset.root={self.dataset(dataset)}",
            f"--dataset.episodes={json.dumps(episodes)}",
            "--dataset.video_backend=pyav",
            "--dataset.use_imagenet_stats=false",
            f"--output_dir={self.out / 'train' / run}",
            f"--job_name={run}",
            f"--steps={stop}",
            f"--batch_size={batch_size or self.p.batch_size}",
            f"--save_freq={self._save_freq(steps)}",
            f"--log_freq={max(1, steps // 10)}",
            f"--num_workers={self.cfg.num_workers}",
            f"--seed={self.cfg.seed + replica}",
            f"--policy.device={self.cfg.device}",
            "--policy.push_to_hub=false",
            "--wandb.enable=false",
        ]

    def manual_seed(self, condition: str) -> int:
        """Recording seed of a condition's first manual episode: the room's demonstrations are other episodes than
        the lab's; the size curve records the lab's again."""
        return self.cfg.seed + 10_000 * CONDITIONS.index(condition)

    def stage1_variants(self) -> tuple[Variant, ...]:
        return STAGE1 + ((ABLATION,) if self.p.ablation else ())

    def study_variants(self) -> tuple[Variant, ...]:
        return tuple(v for v in STUDY if v.name in self.p.study)

    def steps(self) -> list[tuple[str, Callable]]:
        """The plan, in priority order; ``self.needs`` gets each step's inputs."""
        p = self.p
        m_train, m_val, _ = self.split(p.manual_episodes, 0.1)
        l_train, l_val, l_test = self.split(p.lhi_episodes, 0.1, 0.1)

        def stage1(v) -> list[str]:
            return [
                "--policy.type=lhi",
                "--policy.stage=insertion",
                *v.policy_args(),
                *lhi_schedule(v.steps(p)),
            ]

        steps: list[tuple[str, Callable]] = []
        self.needs = {}

        def add(name: str, fn: Callable, needs: tuple[str, ...] = ()) -> None:
            steps.append((name, fn))
            self.needs[name] = needs

        for cond in CONDITIONS:
            if cond not in p.conditions:
                continue
            seed, manual = self.manual_seed(cond), f"record_manual_{cond}"
            add(manual, lambda c=cond, s=seed: self.record("manual", c, p.manual_episodes, s))
            # the weak model: the extractor and insertion module after one epoch on the manual set (§3.4), i.e. the
            # CNN² run's weights after its first epoch: a step of its own, so that the LHI set is recorded while the
            # CNN² run goes on (see `train`)
            weak, cnn2 = WEAK[cond], WEAK_FROM[cond]
            branch = (weak.run, lambda c=cond: self._epoch_steps(f"manual_{c}", m_train))
            if p.submodules:
                add(
                    f"train_{weak.run}",
                    lambda v=cnn2, c=cond, b=branch: self.train_branch(
                        v.run, f"manual_{c}", m_train, p.stage1_steps, stage1(v), b
                    ),
                    (manual,),
                )
            # replica 0 of every model first (its tables are whole early), then the other replicas
            for r in range(p.train_seeds):
                for v in (
                    v for v in self.stage1_variants() if v.condition == cond and r in self.replicas(v.name)
                ):
                    b = branch if v == cnn2 and r == 0 and p.submodules else None
                    run = replica_name(v.run, r)
                    add(
                        f"train_{run}",
                        lambda v=v, c=cond, b=b, r=r, run=run: self.train(
                            run, f"manual_{c}", m_train, v.steps(p), stage1(v), m_val, branch=b, replica=r
                        ),
                        (f"train_{weak.run}",) if b else (manual,),
                    )
                if r == 0 and p.submodules:
                    add(
                        f"record_lhi_{cond}",
                        lambda w=weak, c=cond, s=seed: self.record(
                            "lhi", c, p.lhi_episodes, s + 50_000, policy_path=self.checkpoint(w.run)
                        ),
                        (f"train_{weak.run}",),
                    )
                for v in (
                    v for v in STAGE2 if p.submodules and v.condition == cond and r in self.replicas(v.name)
                ):
                    run, base = replica_name(v.run, r), self.base_run(v, r)
                    add(
                        f"train_{run}",
                        lambda v=v, c=cond, r=r, run=run, base=base: self.train(
                            run,
                            f"lhi_{c}",
                            l_train,
                            p.stage2_steps,
                            [
                                f"--policy.path={self.checkpoint(base)}",
                                "--policy.stage=recovery",
                                *v.policy_args(),
                                *lhi_schedule(p.stage2_steps),
                            ],
                            l_val,
                            replica=r,
                        ),
                        (f"record_lhi_{cond}", f"train_{base}"),
                    )
        # the study (``Preset.study``): a model's replicas one after another, each evaluated as soon as it is trained,
        # so that a run stopped on the way has whole cells
        for v in self.study_variants():
            for r in self.replicas(v.name):
                run = replica_name(v.run, r)
                add(
                    f"train_{run}",
                    lambda v=v, r=r, run=run: self.train(
                        run, "manual_lab", m_train, v.steps(p), stage1(v), m_val, replica=r
                    ),
                    ("record_manual_lab",),
                )
                ev = Evaluation(v.name, run, "lab", "curtain", replica=r)
                add(f"eval_{ev.key}", lambda ev=ev: self.evaluate(ev), (f"train_{run}",))
        # the budget rule: the same samples seen as stage 1, and the same checkpoint rule
        for peer in p.peers:
            for r in self.replicas(peer):
                add(
                    f"train_{replica_name(peer, r)}",
                    lambda peer=peer, r=r: self.train(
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
        if self.hg_peers():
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
                    lambda peer=peer: self.train(
                        peer,
                        HG_SET,
                        *self.hg_train_args(m_train, m_val, l_train, l_val, peer),
                        batch_size=p.peer_batch_size,
                    ),
                    (f"build_{HG_SET}",),
                )
        for size in p.sizes:  # the same episodes at another image size: the lab's manual seeds again
            data = sized("manual_lab", size)
            add(
                f"record_{data}",
                lambda s=size: self.record(
                    "manual", "lab", p.manual_episodes, self.manual_seed("lab"), image_size=s
                ),
            )
            for v in (replace(v, image_size=size) for v in SIZE_CURVE):
                add(
                    f"train_{v.run}",
                    lambda v=v, d=data: self.train(v.run, d, m_train, p.stage1_steps, stage1(v), m_val),
                    (f"record_{data}",),
                )
        if p.submodules:
            add(
                "classifier",
                lambda: self.classifier_accuracy(l_test),
                ("record_lhi_lab", "train_baseline+sub", "train_proposed+sub"),
            )
        for ev in (ev for ev in self.evaluations() if f"eval_{ev.key}" not in self.needs):
            sweep = (
                tuple(f"eval_{e.key}" for e in self.sweep(ev.variant, ev.replica))
                if ev.threshold == "selected"
                else ()
            )
            add(f"eval_{ev.key}", lambda ev=ev: self.evaluate(ev), (f"train_{ev.run}", *sweep))
        # an evaluation that reads one training run alone runs as soon as that run is trained (the runner starts the
        # earliest ready step), so that a run stopped on the way has whole cells, not trained models without scores
        for name, fn in [st for st in steps if st[0].startswith("eval_")]:
            (train,) = self.needs[name] if len(self.needs[name]) == 1 else (None,)
            if train is not None and train.startswith("train_"):
                steps.remove((name, fn))
                steps.insert(next(i for i, st in enumerate(steps) if st[0] == train) + 1, (name, fn))
        # both read everything before them and run again every time (latency: only models not measured yet)
        steps += [("latency", self.measure_latency), ("report", self.report)]
        return steps

    def replicas(self, name: str) -> range:
        """The training replicas of the table model ``name`` (``Preset.train_seeds`` where it is replicated)."""
        return range(self.p.train_seeds if name in self.p.replicated else 1)

    def base_run(self, v: Variant, replica: int) -> str:
        """The stage-1 run a stage-2 replica builds on: the stage-1 replica of the same seed, else replica 0."""
        return replica_name(v.base, replica if replica in self.replicas(v.base.removeprefix("room_")) else 0)

    def hg_peers(self) -> tuple[str, ...]:
        """The HG-DAgger peers' run and table names (``act+hg``): ``hg_peers`` that this preset trains at all."""
        return tuple(
            f"{peer}{HG_SUFFIX}" for peer in self.p.hg_peers if peer in self.p.peers and self.p.submodules
        )

    def hg_train_args(
        self, m_train: list[int], m_val: list[int], l_train: list[int], l_val: list[int], peer: str
    ) -> tuple[list[int], int, list[str], list[int]]:
        """A HG-DAgger peer's ``train`` arguments (read when the step runs): training episodes, steps, policy,
        validation episodes. Its episodes are the manual split, then the intervention segments of the LHI training
        (or validation) episodes; the LHI test split is never used."""
        info = json.loads((self.dataset(HG_SET) / "hg_set.json").read_text())
        n, segs = info["manual_episodes"], info["segments"]
        pick = lambda eps: [n + i for i, s in enumerate(segs) if s["episode"] in eps]  # noqa: E731
        return (
            m_train + pick(l_train),
            self.p.peer_steps,
            peer_policy_args(peer.removesuffix(HG_SUFFIX), self.p.image_size, self.p.peer_steps),
            m_val + pick(l_val),
        )

    def _hg_note(self) -> str:
        """The header's sentence on the HG-DAgger peers' data, counted from the set the pipeline built."""
        path = self.dataset(HG_SET) / "hg_set.json"
        if not self.hg_peers() or not path.exists():
            return ""
        segs = json.loads(path.read_text())["segments"]
        frames = sum(s["stop"] - s["start"] for s in segs)
        names = ", ".join(f"`{p}`" for p in self.hg_peers())
        return (
            f"{names}: LeRobot's own human-in-the-loop route (HG-DAgger), the peer trained on the manual set plus "
            f"the LHI set's intervention frames (observation.intervention = 1; {frames} frames in {len(segs)} "
            "segments of the LHI training and validation episodes), held out on the manual validation episodes "
            "plus the LHI validation episodes' segments, under the same budget. "
        )

    def _epoch_steps(self, dataset: str, episodes: list[int]) -> int:
        """Optimizer steps in one epoch over ``episodes`` of a recorded set (read when the step runs)."""
        from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

        meta = LeRobotDatasetMetadata(f"local/lhi_{dataset}", root=self.dataset(dataset))
        lengths = meta.episodes["length"]
        return max(1, int(sum(lengths[i] for i in episodes)) // self.p.batch_size)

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
        # every replica on the same seeds, replica 0's first
        return [
            replace(ev, run=replica_name(ev.run, r), replica=r)
            for r in range(p.train_seeds)
            for ev in runs
            if r in self.replicas(ev.variant)
        ]

    def sweep(self, variant: str, replica: int = 0) -> list[Evaluation]:
        """The validation sweep whose choice ``variant``'s "selected" evaluation (of that replica) uses."""
        return [
            ev
            for ev in self.evaluations()
            if ev.variant == variant and ev.validation and ev.replica == replica
        ]

    def selected_threshold(self, variant: str, replica: int = 0) -> float:
        """The threshold of the replica's validation sweep with the most successes (ties: the lower threshold)."""
        scores = [
            (sum(self._successes(ev)), -float(ev.threshold), float(ev.threshold))
            for ev in self.sweep(variant, replica)
        ]
        return max(scores)[2]

    def evaluate(self, ev: Evaluation) -> None:
        out = self.out / "eval" / ev.key
        if out.exists():
            shutil.rmtree(out)
        out.mkdir(parents=True)
        threshold = (
            self.selected_threshold(ev.variant, ev.replica) if ev.threshold == "selected" else ev.threshold
        )
        (out / "threshold.json").write_text(json.dumps({"threshold": threshold}))
        n = self.p.val_episodes if ev.validation else self.p.eval_episodes
        # one env per batch, in the evaluation's own process: lerobot-eval steps every env of a batch until its
        # last episode ends, so a batch of two pays for its longer episode twice (a recovery loop's timeout is 200
        # steps against ~35 for an insertion), and a batched forward rounds differently from a lone one, so an
        # episode would depend on its partner (a validation seed that timed out alone succeeded beside another).
        # Measured on one core: Baseline + sub-modules, 12 validation episodes, 84.9 s alone against 100.2 s in
        # pairs; CNN², 12 episodes, 41.0 s both ways
        cmd = [
            str(self.bin / "lerobot-eval"),
            f"--policy.path={self.checkpoint(ev.run)}",
            f"--policy.device={self.cfg.device}",
            "--env.type=wire_insertion",
            f"--env.condition={ev.condition}",
            f"--env.lighting={ev.lighting}",
            f"--env.image_size={ev.image_size or self.p.image_size}",
            f"--env.outcome_log={out / 'outcomes.jsonl'}",
            "--env.start_noise=false",  # Algorithm 3 starts at p_home
            f"--eval.n_episodes={n}",
            "--eval.batch_size=1",
            "--eval.use_async_envs=false",
            f"--seed={VAL_SEED if ev.validation else EVAL_SEED}",
            f"--output_dir={out}",
        ]
        if threshold is not None:  # a model with sub-modules: Algorithm 3's threshold and trigger rule
            cmd += [
                f"--policy.recovery_threshold={threshold}",
                f"--policy.trigger_min_frames={self.p.trigger_min_frames}",
                f"--policy.trigger_refractory_steps={self.p.trigger_refractory_steps}",
            ]
        if self.p.eval_episode_length:
            cmd.append(f"--env.episode_length={self.p.eval_episode_length}")
        self._run(f"eval_{ev.key}", cmd)

    def classifier_accuracy(self, test_episodes: list[int]) -> None:
        from lerobot_lhi.experiments.classifier import evaluate_classifiers

        evaluate_classifiers(
            {"baseline": self.checkpoint("baseline+sub"), "proposed": self.checkpoint("proposed+sub")},
            dataset_root=self.dataset("lhi_lab"),
            repo_id="local/lhi_lhi_lab",
            episodes=test_episodes,
            out_path=self.out / "classifier.json",
            device=self.cfg.device,
        )

    def evaluated_runs(self, replica: int | None = None) -> list[str]:
        """The training runs of the tables' cells, in table order (of one training replica, or of every one)."""
        return list(
            dict.fromkeys(
                ev.run for ev in self.evaluations() if not ev.validation and replica in (None, ev.replica)
            )
        )

    def measure_latency(self) -> None:
        """Each evaluated model's inference cost (``experiments.latency``: ms per control step, one torch thread),
        in a process of its own once nothing else runs; a model already measured at the same checkpoint is kept."""
        known = self._latency()
        todo = {
            run: ck
            for run in self.evaluated_runs(replica=0)
            if ((ck := self.checkpoint(run)) / "config.json").exists()
            and known.get(run, {}).get("checkpoint") != str(ck)
        }
        if not todo:
            return
        new = self.out / "logs" / "latency_new.json"
        self._run(
            "latency",
            [
                sys.executable,
                "-m",
                "lerobot_lhi.experiments.latency",
                str(new),
                *(f"{run}={ck}" for run, ck in todo.items()),
            ],
        )
        (self.out / "latency.json").write_text(json.dumps(known | json.loads(new.read_text()), indent=2))

    def _latency(self) -> dict[str, dict]:
        """latency.json: the models measured so far (``measure_latency``)."""
        path = self.out / "latency.json"
        return json.loads(path.read_text()) if path.exists() else {}

    def costs(self) -> dict[str, dict]:
        """Each evaluated model's training budget and cost: its data, samples seen (steps x batch), the wall time
        of its training step(s) (the CNN² runs' first epoch is the weak model's step) and its inference cost."""
        latency = self._latency()
        branch_of = {v.run: WEAK[c].run for c, v in WEAK_FROM.items()}
        rows = {}
        for run in self.evaluated_runs():
            cfg_path = (
                self.out / "train" / run / "checkpoints" / "last" / "pretrained_model" / "train_config.json"
            )
            if not cfg_path.exists():
                continue
            cfg = json.loads(cfg_path.read_text())
            seconds = [
                json.loads(self._done(f"train_{r}").read_text())["seconds"]
                for r in (run, branch_of.get(run))
                if r and self._done(f"train_{r}").exists()
            ]
            rows[run] = {
                "dataset": Path(cfg["dataset"]["root"]).name,
                "samples": cfg["steps"] * cfg["batch_size"],
                "train_s": sum(seconds) if seconds else None,
                "latency": latency.get(run),
            }
        return rows

    def _successes(self, ev: Evaluation) -> list[bool]:
        info = json.loads((self.out / "eval" / ev.key / "eval_info.json").read_text())
        per_ep = info["per_task"][0]["metrics"] if info.get("per_task") else None
        return [bool(s) for s in (per_ep["successes"] if per_ep else [])]

    def collect(self) -> list[stats.EvalResult]:
        results = []
        for ev in self.evaluations():
            out = self.out / "eval" / ev.key
            if not (self._done(f"eval_{ev.key}").exists() and (out / "eval_info.json").exists()):
                continue  # not run (--only, or a step that failed): the tables leave it out
            successes = self._successes(ev)
            # only the seeded episodes lerobot-eval counted: a vector env's autoreset runs unseeded extra episodes
            # while the other envs of its batch finish
            outcomes = [
                o
                for o in (
                    json.loads(line)
                    for line in (out / "outcomes.jsonl").read_text().splitlines()
                    if line.strip()
                )
                if o.get("seed") is not None
            ]
            outcomes = sorted(outcomes, key=lambda o: o["seed"])[-len(successes) :] if successes else outcomes
            threshold = json.loads((out / "threshold.json").read_text())["threshold"]
            results.append(
                stats.EvalResult(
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

    def report(self) -> None:
        results = self.collect()
        clf_path = self.out / "classifier.json"
        clf = json.loads(clf_path.read_text()) if clf_path.exists() else {}
        tables = report.build_tables(
            results,
            clf.get("accuracy"),
            peers=(*self.p.peers, *self.hg_peers()),
            image_size=self.p.image_size,
            sizes=self.p.sizes,
        )
        tables["curves"] = report.validation_curves(self.out / "train")
        tables["cost"] = self.costs()
        header = (
            f"# lerobot-lhi reproduction — preset `{self.cfg.preset}`\n\n"
            f"{datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC on {platform.node()} ({machine()}, "
            f"device {self.cfg.device}). "
            f"Preset: {json.dumps(asdict(self.p))}.\n\n"
            "Simulation, not the paper's real robot: the paper's numbers are printed beside ours for orientation. "
            "Tables 1-3 run in the `lab` condition (§4.3-4.5: curtains, one fixed light, wire attached by hand) "
            "on demonstrations recorded there; Table 4 in the `room` condition (§4.6: sunny / cloudy / night, "
            "automatic picking) on demonstrations recorded in the room, as the paper re-recorded them. "
            "Every model trained on a manual set (ours and LeRobot's) saw "
            f"{self.p.stage1_steps * self.p.batch_size} samples, and every model is evaluated at the checkpoint "
            "with the smallest validation loss (its own training loss, eval mode) on held-out episodes "
            "(curves.png). "
            f"{self._hg_note()}"
            f"Table 3's threshold is chosen on {self.p.val_episodes} validation seeds per threshold "
            f"({VAL_SEED}…) from {list(self.p.thresholds)}, then evaluated on the evaluation seeds; Table 4 uses "
            f"{self.p.table4_threshold} as §4.6 did. Evaluation seeds {EVAL_SEED}…"
            f"{EVAL_SEED + self.p.eval_episodes - 1} are never used for recording or for any choice. "
            f"{self._replica_note()}\n"
        )
        extra = []
        if self.p.study:
            tables["study"] = study.study_tables(
                results, tables["curves"], self.p.stage1_steps * self.p.batch_size
            )
            extra = study.study_markdown(tables["study"])
            study.plot_budget(tables["study"], self.out / "budget.png")
        report.write_results(tables, results, self.out, header, extra)
        report.plot_success(tables, self.out / "success.png")
        report.plot_curves(tables["curves"], self.out / "curves.png")
        report.plot_sizes(tables["sizes"], self.out / "size.png")
        if clf.get("trace"):
            t = clf["trace"]
            report.plot_fig13(
                t["labels"], t["probabilities"], self.out / "fig13.png", t.get("episode_starts")
            )
        self._keep_videos()

    def _replica_note(self) -> str:
        """The header's sentences on training replicas and on how every interval and verdict is computed."""
        runs = [ev.variant for ev in self.evaluations() if not ev.validation and ev.replica == 0]
        counts = {v: len(self.replicas(v)) for v in dict.fromkeys(runs)}
        many = [f"{report.NAMES.get(v, v)} × {n}" for v, n in counts.items() if n > 1]
        reps = (
            f"Training replicas (the same command and data, training seeds {self.cfg.seed}…"
            f"{self.cfg.seed + self.p.train_seeds - 1}, every replica on the same evaluation seeds): "
            + ", ".join(many)
            + "; every other model once. "
            if many
            else "Every model was trained once. "
        )
        return (
            reps
            + "A replicated model's cell is its pooled k/n with the replicas' range; every interval of a "
            "replicated cell and of every verdict is " + stats.BOOTSTRAP_METHOD + "; a one-replica cell's is "
            "its 95 % Wilson interval."
        )

    def _keep_videos(self) -> None:
        dest = self.out / "videos"
        dest.mkdir(exist_ok=True)
        for ev in self.evaluations():
            if ev.validation:
                continue
            found = sorted((self.out / "eval" / ev.key).glob("videos/**/*.mp4"))[: self.p.videos]
            for i, src in enumerate(found):
                shutil.copy(src, dest / f"{ev.variant}_{ev.lighting}_{i}.mp4")

    def _step(self, name: str, fn: Callable) -> Callable[[], None]:
        """``fn`` timed, leaving the step's done marker when it returns and its output checks out."""

        def step() -> None:
            t0 = time.time()
            fn()
            if problem := self._unfinished_output(name):
                raise RuntimeError(f"step {name!r} ended without its output ({problem}); not marked done")
            self._done(name).write_text(json.dumps({"seconds": round(time.time() - t0, 1)}))

        return step

    def run(self) -> Path:
        steps = self.steps()
        # the report is rebuilt every run (1-2 s, from files the steps wrote): a preset run into a folder another
        # preset finished (standard after quick) reports every table, not the first preset's
        todo = [(n, f) for n, f in steps if n in EVERY_RUN or not self._done(n).exists()]
        if self.cfg.only:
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
            todo = [
                (n, f)
                for n, f in todo
                if n in EVERY_RUN or any(k == n if k in names else k in n for k in keys)
            ]
        log.info("%d of %d steps to do (%s)", len(todo), len(steps), self.out)
        bar = tqdm(total=len(steps), initial=len(steps) - len(todo), desc="reproduce", unit="step")
        self.schedule(todo, lambda names: (bar.set_postfix_str(" + ".join(names)), bar.update()))
        bar.close()
        timing = {
            n: json.loads(self._done(n).read_text())["seconds"] for n, _ in steps if self._done(n).exists()
        }
        (self.out / "timing.json").write_text(json.dumps(timing, indent=2))
        print(f"results: {self.out / 'results.md'}")
        return self.out / "results.md"

    def schedule(
        self, todo: list[tuple[str, Callable]], on_finish: Callable[[list[str]], object] = print
    ) -> None:
        """Run ``todo`` under the plan's ``needs`` (``Runner.schedule``), each finished step marked done."""
        self.runner.schedule([(n, self._step(n, f)) for n, f in todo], self.needs, on_finish)


def machine() -> str:
    """The CPU the timings were measured on: model, cores, and whether our policy trains in bf16 there (its
    ``use_amp=auto``: only where the CPU runs bf16 natively, several times faster than fp32)."""
    from lerobot_lhi.policy.configuration_lhi import fast_cpu_bf16

    model = platform.processor() or platform.machine()
    with contextlib.suppress(OSError, StopIteration):
        model = next(
            line.split(":", 1)[1].strip()
            for line in Path("/proc/cpuinfo").read_text().splitlines()
            if line.startswith("model name")
        )
    return f"{model}, {os.cpu_count()} CPUs, {platform.machine()}, bf16 training {'on' if fast_cpu_bf16() else 'off'}"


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
