"""`lerobot-lhi robustness`: how much of its nominal success a policy keeps under each perturbation factor.

    lerobot-lhi robustness --policy.path=baseline=outputs/train/baseline,outputs/train/baseline_seed1 \\
        --policy.path=proposed=outputs/train/proposed,outputs/train/proposed_seed1 \\
        --factors=camera_pose,lighting --levels=1,2 --episodes=36 --output_dir=outputs/robustness
    lerobot-lhi robustness --policy.path=proposed=outputs/train/proposed --policy.recovery_threshold=0.6 \\
        --policy.trigger_min_frames=3 --policy.trigger_refractory_steps=10

``--policy.path`` is LeRobot's flag, given once per model (repeat it for a side-by-side): ``[label=]path[,path...]``,
each path a lerobot-train ``--output_dir`` (its checkpoint is the one ``lerobot-lhi validate`` selected,
``selected.json``, as the reproduction evaluates it; else ``checkpoints/last``) or a ``pretrained_model`` folder.
Several paths are the training replicas of one model, pooled as the reproduction pools them; inside one flag a
``label=`` entry starts the next model (``--policy.path=a=x,y,b=z``). The label defaults to the run's folder name.

``--policy.recovery_threshold``, ``--policy.trigger_min_frames`` and ``--policy.trigger_refractory_steps`` are
lerobot-eval's flags of Algorithm 3 (``LHIConfig``): given, they go to every replica whose checkpoint has sub-modules
(an LHI stage-2 checkpoint, by its config.json); a model without them gets none. Unset, each checkpoint runs with its
own config's value (the reproduction passes the threshold its validation sweep chose and the preset's trigger rule).

Every model replica runs ``lerobot-eval`` (one process per cell, as a user would) on the nominal scene and on each
factor × level (``--env.perturbation``, ``--env.perturbation_level``), always on the reproduction's evaluation seeds
(``plan.EVAL_SEED`` …, never used for recording or any choice) and in its lab set-up (curtain light, start at
p_home), so that every perturbed episode has a nominal twin of the same seed: the scene differs by the factor alone
(``scene/perturbations.py``). Each cell reports the pooled success (Wilson interval for one replica, the
hierarchical bootstrap for several) and the paired drop from nominal in points with its 95 % interval:

- one replica: McNemar's exact test on the seeds whose outcome the factor changed (lost: nominal success, perturbed
  failure; gained: the reverse), and the exact interval that inverts it (Clopper-Pearson on the lost share of the
  changed seeds, conditional on their number: no changed seed gives [0, 0]);
- several: a paired bootstrap that resamples the replicas and then the seeds, the same ones for the nominal and the
  perturbed run (a replica's perturbed run is paired with its own nominal run); the p-value is McNemar's over every
  replica × seed pair, a description, not a test of the replicas.

Output: ``robustness.md``, ``robustness.json``, ``robustness.png`` (success against level, a panel per factor, a line
per model, each replica a dot), the evaluations under ``eval/<label>/r<replica>/<cell>`` and their logs under
``logs/``; both say which ``--policy`` flags each model ran with. Every finished cell leaves a marker under ``done/``
(with its checkpoint, episode count and flags): the same command goes on from there; a cell whose checkpoint, episode
count or flags changed runs again.
"""

from __future__ import annotations

import json
import logging
import math
import re
import shutil
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import draccus
from tqdm import tqdm

from lerobot_lhi.contract import IMAGE_PREFIX, REF_SUFFIX
from lerobot_lhi.errors import UserError, check_checkpoint, check_device, in_range, read_json, run_main
from lerobot_lhi.experiments.plan import EVAL_SEED, RECOVERY_OPTIONS, recovery_flags
from lerobot_lhi.experiments.runner import Runner, resumable
from lerobot_lhi.experiments.stats import BOOTSTRAP_DRAWS, EvalResult, breakdown, mcnemar_exact, pooled_rate
from lerobot_lhi.scene.perturbations import FACTORS, LEVELS

log = logging.getLogger(__name__)

NOMINAL = "nominal"
LABEL = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.+-]*")
PATH_FLAG = "--policy.path"


@dataclass
class PolicyOptions:
    # One model per flag, repeated for a side-by-side: [label=]path[,path...] (the paths: its training replicas,
    # each a lerobot-train --output_dir or a pretrained_model folder); see the module's docstring.
    path: list[str] = field(default_factory=list)
    # torch device of every evaluation: cpu | cuda | cuda:<index> | mps
    device: str = "cpu"
    # Algorithm 3, for every model replica with sub-modules (an LHI stage-2 checkpoint); unset: each checkpoint's
    # own. c_th: a recovery starts when the classifier's p exceeds it, in (0, 1)
    recovery_threshold: float | None = None
    # consecutive frames with p > c_th before a recovery starts (>= 1; the paper's rule: 1)
    trigger_min_frames: int | None = None
    # steps after a recovery ends during which none starts (>= 0; the paper's rule: 0)
    trigger_refractory_steps: int | None = None

    def __post_init__(self):
        check_device("--policy.device", self.device)
        c_th = self.recovery_threshold
        if c_th is not None and not (isinstance(c_th, (int, float)) and 0 < c_th < 1):
            # LHIConfig's own bounds: lerobot-eval would refuse the value in every cell
            raise UserError("--policy.recovery_threshold", c_th, "a probability strictly between 0 and 1")
        for name, lo in (("trigger_min_frames", 1), ("trigger_refractory_steps", 0)):
            if getattr(self, name) is not None:
                in_range(f"--policy.{name}", getattr(self, name), lo, integer=True)
                setattr(self, name, int(getattr(self, name)))

    def recovery_flags(self) -> tuple[str, ...]:
        """lerobot-eval's flags of the Algorithm 3 settings given (none unset)."""
        return recovery_flags(**{name: getattr(self, name) for name in RECOVERY_OPTIONS})


@dataclass
class RobustnessConfig:
    policy: PolicyOptions = field(default_factory=PolicyOptions)
    # comma-separated factors of scene/perturbations.py; empty: all of them
    factors: str = ""
    # comma-separated levels 1 .. 3; the nominal scene (level 0) is always measured
    levels: str = "1,2,3"
    # evaluation episodes per cell (seeds 100000 .. 100000 + episodes - 1, the reproduction's)
    episodes: int = 36
    # where the evaluations, logs, done/ markers and the results go; rerunning with the same folder resumes
    output_dir: Path = Path("outputs/robustness")
    # control steps before an episode times out; unset: the env's 200
    episode_length: int | None = None
    # evaluations at once, each with cores / parallel_runs torch threads
    parallel_runs: int = 1

    def __post_init__(self):
        self.factor_list = _names("--factors", self.factors, FACTORS) or FACTORS
        allowed = tuple(str(level) for level in LEVELS)
        chosen = {int(v) for v in _names("--levels", self.levels, allowed)}
        if not chosen - {0}:
            raise UserError("--levels", self.levels, "at least one of " + ", ".join(allowed[1:]))
        self.level_list = tuple(sorted(chosen - {0}))
        in_range("--episodes", self.episodes, 1, integer=True)
        in_range("--parallel_runs", self.parallel_runs, 1, integer=True)
        if self.episode_length is not None:
            in_range("--episode_length", self.episode_length, 1, integer=True)
        self.output_dir = Path(self.output_dir)
        if self.output_dir.exists() and not self.output_dir.is_dir():
            raise UserError(
                f"--output_dir={self.output_dir} is a file", fix="choose a folder (it is created)"
            )


def _names(flag: str, value: str, allowed: tuple[str, ...]) -> tuple[str, ...]:
    names = tuple(dict.fromkeys(v.strip() for v in str(value).split(",") if v.strip()))
    for name in names:
        if name not in allowed:
            raise UserError(flag, value, "comma-separated, among " + ", ".join(allowed))
    return names


@dataclass(frozen=True)
class Model:
    label: str
    checkpoints: tuple[Path, ...]  # one per training replica
    # per replica, lerobot-eval's further --policy flags of a replica with sub-modules: the reproduction's (a
    # threshold chosen on validation seeds and the preset's trigger rule) or the command line's recovery flags
    policy_args: tuple[tuple[str, ...], ...] = ()


@dataclass(frozen=True)
class Cell:
    """One lerobot-eval run: a model replica on the nominal scene (factor None) or one factor at one level."""

    model: str
    replica: int
    checkpoint: Path
    factor: str | None = None
    level: int = 0
    policy_args: tuple[str, ...] = ()

    @property
    def name(self) -> str:
        return NOMINAL if self.factor is None else f"{self.factor}_{self.level}"

    @property
    def key(self) -> str:
        return f"{self.model}/r{self.replica}/{self.name}"


def checkpoint_of(path: str | Path) -> Path:
    """The checkpoint a path means: a training run's selected one (``selected.json``), else its last; a
    ``pretrained_model`` folder itself."""
    path = Path(path)
    if (path / "selected.json").is_file():
        return Path(read_json(path / "selected.json", f"{PATH_FLAG}: selected.json")["checkpoint"])
    last = path / "checkpoints" / "last" / "pretrained_model"
    return last if last.is_dir() else path


def default_label(path: str | Path) -> str:
    """A run's folder name: the folder above ``checkpoints`` when the path is a checkpoint inside a run."""
    parts = Path(path).resolve().parts
    return parts[parts.index("checkpoints") - 1] if "checkpoints" in parts[1:] else parts[-1]


def parse_models(flags: list[str], recovery_flags: tuple[str, ...] = ()) -> list[Model]:
    """The models of the ``--policy.path`` flags, each checkpoint checked; a bad one is a UserError naming it. Each
    replica with sub-modules gets ``recovery_flags`` (``PolicyOptions.recovery_flags``)."""
    if not flags:
        raise UserError(
            f"{PATH_FLAG}: none given", fix="name at least one model: --policy.path=[label=]path[,path...]"
        )
    specs: list[tuple[str | None, list[str]]] = []
    for flag in flags:
        entries = [e.strip() for e in flag.split(",") if e.strip()]
        if not entries:
            raise UserError(PATH_FLAG, flag, "[label=]path[,path...]")
        for i, entry in enumerate(entries):
            label, sep, path = entry.partition("=")
            if sep and not LABEL.fullmatch(label):
                raise UserError(
                    PATH_FLAG, flag, f"a label of letters, digits and _.+- before '=', not {label!r}"
                )
            if sep or i == 0:
                specs.append((label if sep else None, []))
            specs[-1][1].append(path if sep else entry)
    models = []
    for label, paths in specs:
        if not paths or not all(paths):
            raise UserError(PATH_FLAG, label, "a label followed by the model's paths: label=path[,path...]")
        ckpts = []
        for p in paths:
            ckpt = checkpoint_of(p)
            check_checkpoint(ckpt, f"{PATH_FLAG} ({p})")
            ckpts.append(ckpt.resolve())
        args = tuple(tuple(recovery_flags) if has_submodules(c) else () for c in ckpts)
        models.append(Model(label or default_label(paths[0]), tuple(ckpts), args))
    labels = [m.label for m in models]
    if len(set(labels)) < len(labels):
        raise UserError(
            PATH_FLAG, labels, "a different label per model", "name them: --policy.path=label=path,..."
        )
    return models


def checkpoint_config(checkpoint: Path) -> dict:
    """A checkpoint's config.json, parsed (``check_checkpoint`` has checked it)."""
    return json.loads((Path(checkpoint) / "config.json").read_text())


def has_submodules(checkpoint: Path) -> bool:
    """Whether lerobot-eval runs the checkpoint's sub-modules (Algorithm 3's recovery): an LHI stage-2 one, unless
    its config turns them off."""
    from lerobot_lhi.policy.configuration_lhi import uses_submodules

    cfg = checkpoint_config(checkpoint)
    return cfg.get("type") == "lhi" and uses_submodules(cfg.get("stage"), cfg.get("use_submodules"))


def env_flags(checkpoint: Path) -> list[str]:
    """The env flags a checkpoint needs: its image size and whether it reads the no-wire pair."""
    cfg = checkpoint_config(checkpoint)
    images = {k: v for k, v in cfg.get("input_features", {}).items() if k.startswith(IMAGE_PREFIX)}
    if not images:
        raise UserError(
            f"{PATH_FLAG}: {checkpoint / 'config.json'} has no image inputs", fix="a policy of this env"
        )
    size = int(next(iter(images.values()))["shape"][-1])
    refs = any(k.endswith(REF_SUFFIX) for k in images)
    return [f"--env.image_size={size}", f"--env.reference_images={str(refs).lower()}"]


# --- statistics ------------------------------------------------------------------------------------------------
def clopper_pearson(k: int, n: int, alpha: float = 0.05) -> tuple[float, float]:
    """The exact (Clopper-Pearson) interval of a binomial proportion, by bisection on the binomial tails."""

    def cdf(j: int, p: float) -> float:  # P(X <= j)
        return sum(math.comb(n, i) * p**i * (1 - p) ** (n - i) for i in range(j + 1))

    def root(f) -> float:  # f rises from negative to positive on [0, 1]
        lo, hi = 0.0, 1.0
        for _ in range(60):
            mid = (lo + hi) / 2
            lo, hi = (mid, hi) if f(mid) < 0 else (lo, mid)
        return (lo + hi) / 2

    lower = 0.0 if k == 0 else root(lambda p: (1 - cdf(k - 1, p)) - alpha / 2)
    upper = 1.0 if k == n else root(lambda p: alpha / 2 - cdf(k, p))
    return lower, upper


def paired_drop(nominal: list[list[bool]], perturbed: list[list[bool]], seed: int = 0) -> dict:
    """Nominal minus perturbed success, in points, over replicas × seeds paired one to one (``nominal[r][s]`` and
    ``perturbed[r][s]``: replica r on seed s), with its 95 % interval (the module's docstring says which)."""
    import numpy as np

    a, b = np.asarray(nominal, bool), np.asarray(perturbed, bool)
    if a.shape != b.shape or a.size == 0:
        raise ValueError(f"unpaired runs: nominal {a.shape}, perturbed {b.shape}")
    lost, gained = int(np.sum(a & ~b)), int(np.sum(~a & b))
    drop = 100.0 * (lost - gained) / a.size
    out = {
        "points": drop,
        "lost": lost,
        "gained": gained,
        "pairs": int(a.size),
        "p": mcnemar_exact(gained, lost),
    }
    if a.shape[0] == 1:
        changed = lost + gained
        lo, hi = clopper_pearson(lost, changed) if changed else (0.5, 0.5)
        scale = 100.0 * changed / a.size
        out |= {"ci95": [scale * (2 * lo - 1), scale * (2 * hi - 1)], "ci_method": "mcnemar_exact"}
    else:
        rng = np.random.default_rng(seed)
        d = a.astype(float) - b.astype(float)
        reps = rng.integers(0, d.shape[0], (BOOTSTRAP_DRAWS, d.shape[0]))
        seeds = rng.integers(0, d.shape[1], (BOOTSTRAP_DRAWS, d.shape[1]))
        draws = 100.0 * d[reps[:, :, None], seeds[:, None, :]].mean(axis=(1, 2))
        out |= {"ci95": [float(np.quantile(draws, 0.025)), float(np.quantile(draws, 0.975))]}
        out["ci_method"] = "paired_bootstrap"
    return out


# --- the runs --------------------------------------------------------------------------------------------------
class Suite:
    """The cells of ``models`` and their tables under ``cfg.output_dir``. ``execute(cell, cmd)`` runs a cell's
    command (the reproduction's: as a step of its own, its log with the pipeline's); unset: on this suite's
    ``cfg.parallel_runs`` lanes, its log under ``logs/``."""

    def __init__(
        self,
        cfg: RobustnessConfig,
        models: list[Model],
        execute: Callable[[Cell, list[str]], None] | None = None,
    ):
        self.cfg, self.models = cfg, models
        self.out = Path(cfg.output_dir).resolve()
        for sub in ("eval", "logs", "done"):
            (self.out / sub).mkdir(parents=True, exist_ok=True)
        self.bin = Path(sys.executable).parent
        self.runner = Runner(cfg.parallel_runs)
        self.execute = execute or self._run_logged
        self.seeds = list(range(EVAL_SEED, EVAL_SEED + cfg.episodes))

    def _run_logged(self, cell: Cell, cmd: list[str]) -> None:
        self.runner.run(cell.key, cmd, self.out / "logs" / f"{cell.key.replace('/', '__')}.log")

    def cells(self) -> list[Cell]:
        """Every model replica's nominal run first, then each factor × level."""
        out = []
        for m in self.models:
            for r, ckpt in enumerate(m.checkpoints):
                args = m.policy_args[r] if m.policy_args else ()
                out += [
                    Cell(m.label, r, ckpt, f, lv, args)
                    for f, lv in [
                        (None, 0),
                        *((f, lv) for f in self.cfg.factor_list for lv in self.cfg.level_list),
                    ]
                ]
        return out

    def _folder(self, cell: Cell) -> Path:
        return self.out / "eval" / cell.key

    def _marker(self, cell: Cell) -> Path:
        return self.out / "done" / (cell.key.replace("/", "__") + ".json")

    def _stamp(self, cell: Cell) -> dict:
        stamp = {"checkpoint": str(cell.checkpoint), "episodes": self.cfg.episodes, "seed": EVAL_SEED}
        return stamp | ({"policy_args": list(cell.policy_args)} if cell.policy_args else {})

    def done(self, cell: Cell) -> bool:
        marker = self._marker(cell)
        if not marker.exists():
            return False
        stamp = {"policy_args": []} | json.loads(marker.read_text())  # a cell without flags stamps none
        want = self._stamp(cell) | {"policy_args": list(cell.policy_args)}
        return all(stamp.get(k) == v for k, v in want.items())

    def command(self, cell: Cell) -> list[str]:
        folder = self._folder(cell)
        cmd = [
            str(self.bin / "lerobot-eval"),
            f"--policy.path={cell.checkpoint}",
            f"--policy.device={self.cfg.policy.device}",
            "--env.type=wire_insertion",
            "--env.condition=lab",
            "--env.lighting=curtain",
            *env_flags(cell.checkpoint),
            f"--env.outcome_log={folder / 'outcomes.jsonl'}",
            "--env.start_noise=false",  # Algorithm 3 starts at p_home, as the reproduction evaluates
            f"--eval.n_episodes={self.cfg.episodes}",
            # one env per batch: a batched forward rounds differently, so an episode would depend on its partner
            "--eval.batch_size=1",
            "--eval.use_async_envs=false",
            f"--seed={EVAL_SEED}",
            f"--output_dir={folder}",
        ]
        cmd += cell.policy_args
        if cell.factor is not None:
            cmd += [f"--env.perturbation={cell.factor}", f"--env.perturbation_level={cell.level}"]
        if self.cfg.episode_length:
            cmd.append(f"--env.episode_length={self.cfg.episode_length}")
        return cmd

    def evaluate(self, cell: Cell) -> None:
        folder = self._folder(cell)
        if folder.exists():  # a killed earlier try
            shutil.rmtree(folder)
        folder.parent.mkdir(parents=True, exist_ok=True)
        t0 = time.time()
        self.execute(cell, self.command(cell))
        self.outcomes(cell)  # every seed there, or no marker
        self._marker(cell).write_text(json.dumps(self._stamp(cell) | {"seconds": round(time.time() - t0, 1)}))

    def outcomes(self, cell: Cell) -> list[dict]:
        """The cell's episodes in seed order, from its outcome log (one line per episode, with its seed)."""
        path = self._folder(cell) / "outcomes.jsonl"
        by_seed = {}
        for line in path.read_text().splitlines() if path.exists() else ():
            if line.strip():
                o = json.loads(line)
                by_seed[o.get("seed")] = o
        missing = [s for s in self.seeds if s not in by_seed]
        if missing:
            raise RuntimeError(f"{cell.key}: no outcome for seeds {missing[:5]}... in {path}")
        return [by_seed[s] for s in self.seeds]

    def run(self) -> Path:
        cells = self.cells()
        todo = [c for c in cells if not self.done(c)]
        log.info("%d of %d evaluations to do (%s)", len(todo), len(cells), self.out)
        bar = tqdm(total=len(cells), initial=len(cells) - len(todo), desc="robustness", unit="eval")
        steps = [(c.key, lambda c=c: self.evaluate(c)) for c in todo]
        self.runner.schedule(
            steps,
            {c.key: () for c in todo},
            lambda running: (bar.set_postfix_str(" + ".join(running)), bar.update()),
        )
        bar.close()
        print(f"results: {self.report()}")
        return self.out / "robustness.md"

    def report(self) -> Path:
        """robustness.md, .json and .png from the finished cells' outcome logs."""
        write_outputs(self.results(), self.out)
        return self.out / "robustness.md"

    # --- the tables ------------------------------------------------------------------------------------------
    def results(self) -> dict:
        runs = {}
        for cell in self.cells():
            outcomes = self.outcomes(cell)
            runs[cell.key] = EvalResult(
                cell.model,
                "curtain",
                [bool(o["success"]) for o in outcomes],
                failures=[o.get("failure") for o in outcomes],
                key=cell.key,
                replica=cell.replica,
            )
        models = {}
        for m in self.models:
            reps = range(len(m.checkpoints))
            nominal = [runs[f"{m.label}/r{r}/{NOMINAL}"] for r in reps]
            factors = {}
            for f in self.cfg.factor_list:
                factors[f] = {}
                for lv in self.cfg.level_list:
                    perturbed = [runs[f"{m.label}/r{r}/{f}_{lv}"] for r in reps]
                    cell = pooled_rate(perturbed)
                    cell["failures"] = _failures(perturbed)
                    cell["drop"] = paired_drop(
                        [r.successes for r in nominal], [r.successes for r in perturbed]
                    )
                    base = pooled_rate(nominal)["pct"]
                    cell["kept_pct"] = 100.0 * cell["pct"] / base if base else None
                    factors[f][lv] = cell
            models[m.label] = {
                "checkpoints": [str(c) for c in m.checkpoints],
                # per replica, lerobot-eval's --policy flags beyond the checkpoint's own config
                "policy_args": [list(m.policy_args[r]) if m.policy_args else [] for r in reps],
                "nominal": pooled_rate(nominal) | {"failures": _failures(nominal)},
                "factors": factors,
            }
        return {
            "episodes": self.cfg.episodes,
            "seeds": [self.seeds[0], self.seeds[-1]],
            "factors": list(self.cfg.factor_list),
            "levels": [0, *self.cfg.level_list],
            "episode_length": self.cfg.episode_length,
            "device": self.cfg.policy.device,
            "models": models,
        }


def _failures(runs: list[EvalResult]) -> dict[str, int]:
    """The failure reasons of the replicas' episodes, counted together (the reasons that occurred)."""
    counts = [breakdown(r)["failures"] for r in runs]
    return {reason: n for reason in counts[0] if (n := sum(c[reason] for c in counts))}


# --- the outputs -----------------------------------------------------------------------------------------------
METHOD = (
    "Every cell ran the same evaluation seeds as the nominal scene, so each perturbed episode has a nominal twin. "
    "Success: pooled k/n, the 95 % Wilson interval for one training replica, the hierarchical bootstrap over "
    "replicas and seeds for several. Kept: perturbed success / nominal success. Drop: nominal minus perturbed, in "
    "points, with its 95 % interval: for one replica the exact interval of McNemar's test on the seeds the factor "
    "changed (lost: nominal success turned failure; gained: the reverse), for several the paired bootstrap over "
    "replicas and seeds; p: McNemar's exact test over every replica × seed pair."
)


def fmt_cell(r: dict) -> str:
    """A cell's success: pooled k/n, the replicas' range and its 95 % interval."""
    reps = r.get("replicas", ())
    spread = f"; replicas {min(reps):.0f}–{max(reps):.0f} %" if len(reps) > 1 else ""
    return f"{r['pct']:.0f} % ({r['k']}/{r['n']}{spread}; CI {r['ci95'][0]:.0f}–{r['ci95'][1]:.0f})"


def render_markdown(res: dict) -> str:
    lines = [
        "# Robustness suite",
        "",
        f"{res['episodes']} episodes per cell on evaluation seeds {res['seeds'][0]}…{res['seeds'][1]} (never used "
        "for recording or any choice), the lab set-up (curtain light, start at p_home), device "
        f"{res['device']}. Factors and levels: `lerobot_lhi/scene/perturbations.py`.",
        "",
        flags_line(res),
        "",
        METHOD,
        "",
        "| model | factor | level | success | kept | drop (points, 95 % CI) | lost / gained | p |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for label, m in res["models"].items():
        n = len(m["checkpoints"])
        name = f"{label} (× {n})" if n > 1 else label
        lines.append(f"| {name} | nominal | 0 | {fmt_cell(m['nominal'])} | | | | |")
        for f, by in m["factors"].items():
            for lv, c in by.items():
                d = c["drop"]
                kept = "–" if c["kept_pct"] is None else f"{c['kept_pct']:.0f} %"
                lines.append(
                    f"| {name} | {f} | {lv} | {fmt_cell(c)} | {kept} | {d['points']:+.1f} "
                    f"({d['ci95'][0]:+.1f} … {d['ci95'][1]:+.1f}) | {d['lost']} / {d['gained']} | {d['p']:.3g} |"
                )
    return "\n".join(lines) + "\n"


def flags_line(res: dict) -> str:
    """Which --policy flags each model ran with beyond its checkpoints' config.json (per replica where they
    differ, as the reproduction's chosen thresholds do)."""
    parts = []
    for label, m in res["models"].items():
        args = [" ".join(a) for a in m.get("policy_args", ())]
        if not any(args):
            parts.append(f"{label}: none")
        elif len(set(args)) == 1:
            parts.append(f"{label}: `{args[0]}`")
        else:
            parts.append(
                f"{label}: " + ", ".join(f"r{r} `{a}`" if a else f"r{r} none" for r, a in enumerate(args))
            )
    return "lerobot-eval's `--policy` flags beyond each checkpoint's config.json: " + "; ".join(parts) + "."


def plot(res: dict, path: Path) -> Path:
    """Success against level, one panel per factor, one line per model (its pooled rate and interval), each
    training replica a dot."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    factors = res["factors"]
    fig, axes = plt.subplots(
        1, len(factors), figsize=(3.2 * len(factors) + 0.5, 3.4), squeeze=False, sharey=True
    )
    for ax, f in zip(axes[0], factors, strict=True):
        for i, (label, m) in enumerate(res["models"].items()):
            cells = [(0, m["nominal"]), *((int(lv), c) for lv, c in m["factors"][f].items())]
            x = [lv + 0.06 * (i - (len(res["models"]) - 1) / 2) for lv, _ in cells]
            y = [c["pct"] for _, c in cells]
            err = [[c["pct"] - c["ci95"][0] for _, c in cells], [c["ci95"][1] - c["pct"] for _, c in cells]]
            line = ax.errorbar(x, y, yerr=err, marker="o", ms=4, capsize=2, lw=1.2, label=label)
            dots = [(xi, rep) for xi, (_, c) in zip(x, cells, strict=True) for rep in c.get("replicas", ())]
            if dots:
                ax.plot(*zip(*dots, strict=True), ".", ms=4, color=line[0].get_color(), alpha=0.6)
        ax.set_title(f, fontsize=9)
        ax.set_xticks(res["levels"])
        ax.set_xlabel("level (0 = nominal)")
        ax.set_ylim(-3, 103)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("success %")
    axes[0][-1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)


def write_outputs(res: dict, out: Path) -> None:
    (out / "robustness.json").write_text(json.dumps(res, indent=2))
    (out / "robustness.md").write_text(render_markdown(res))
    plot(res, out / "robustness.png")


# --- the command -----------------------------------------------------------------------------------------------
def split_paths(argv: list[str]) -> tuple[list[str], list[str]]:
    """``--policy.path`` may repeat (draccus keeps the last of a repeated flag): its values, and the other args."""
    paths, rest, it = [], [], iter(argv)
    for arg in it:
        if arg.startswith(PATH_FLAG + "="):
            paths.append(arg.split("=", 1)[1])
        elif arg == PATH_FLAG:
            paths.append(next(it, ""))
        else:
            rest.append(arg)
    return paths, rest


def suite_of(argv: list[str]) -> Suite:
    """The suite a command line means, every input checked before anything runs (a bad one: a UserError)."""
    paths, rest = split_paths(argv)
    cfg = draccus.parse(RobustnessConfig, args=rest, prog="lerobot-lhi robustness")
    cfg.policy.path = paths
    flags = cfg.policy.recovery_flags()
    models = parse_models(paths, flags)
    for m in models:
        for ckpt in m.checkpoints:
            env_flags(ckpt)
    if flags and not any(a for m in models for a in m.policy_args):
        log.warning("%s: no model has sub-modules, none runs with them", " ".join(flags))
    return Suite(cfg, models)


def main(argv: list[str] | None = None) -> Path:
    """``lerobot-lhi robustness``: parse ``argv`` (default: ``sys.argv[1:]``), check every input, run the cells."""
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    suite = suite_of(sys.argv[1:] if argv is None else list(argv))
    return resumable("lerobot-lhi robustness", suite.run, suite.out / "done", "evaluations")


if __name__ == "__main__":
    run_main("lerobot-lhi robustness", main, sys.argv[1:])
