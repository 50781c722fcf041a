"""The reproduction's experiment matrix: presets, the paper's models (variants), the evaluations the tables need,
the seeds, and the training schedule every model shares. Pure data: nothing here runs a command.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from lerobot_lhi.contract import CONDITION_NAMES, PERTURBATIONS, ROOM_LIGHTING

# Algorithm 3's settings an evaluation may set for a model with sub-modules: lerobot-eval's --policy.<name> of
# LHIConfig, in the order every command writes them (a done/ marker stamps the flags as written)
RECOVERY_OPTIONS = ("recovery_threshold", "trigger_min_frames", "trigger_refractory_steps")


def recovery_flags(**values) -> tuple[str, ...]:
    """lerobot-eval's flags of the Algorithm 3 settings given (``RECOVERY_OPTIONS``; a None value is left unset)."""
    if unknown := set(values) - set(RECOVERY_OPTIONS):
        raise TypeError(f"not an Algorithm 3 setting: {sorted(unknown)}")
    return tuple(f"--policy.{n}={values[n]}" for n in RECOVERY_OPTIONS if values.get(n) is not None)


TABLE4 = ROOM_LIGHTING  # Table 4's lightings (§4.6)
EVAL_SEED = 100_000  # evaluation seeds start here; recording seeds start at the preset's seed (far below)
VAL_SEED = 200_000  # validation seeds: every threshold is chosen on these, never on the evaluation seeds
CONDITIONS = CONDITION_NAMES  # §4.3-4.5 (Tables 1-3) and §4.6 (Table 4); each records its own demonstrations
HG_SET = "hg_lab"  # the lab's manual set + the intervention frames of its LHI set (LeRobot's HG-DAgger route)
HG_SUFFIX = "+hg"  # a peer trained on it: "act+hg"
EVERY_RUN = ("latency", "report")  # steps run by every invocation, after everything else
# every model's learning rate, ours and LeRobot's peers alike: linear warm-up over this fraction of its run, then
# cosine decay to zero at its last step (a constant rate left the last checkpoint wherever the last batches threw it)
WARMUP_FRACTION = 0.05


def sized(name: str, image_size: int) -> str:
    """The run, table and dataset name of ``name`` at another per-eye size: ``baseline_64px``, ``manual_lab_64px``."""
    return f"{name}_{image_size}px"


RAND = "_rand"  # the robustness step's randomized twin of a set, run or model (``Preset.robustness``)


def randomized(name: str) -> str:
    """The name of ``name``'s randomized twin: ``manual_lab_rand``, ``record_lhi_lab_rand``, ``proposed+sub_rand``."""
    return f"{name}{RAND}"


@dataclass
class Preset:
    """Sizes of one reproduction. Episode counts are per set and condition; steps are optimizer steps at batch_size.

    The budget rule, the same for every model trained on a manual set (ours and LeRobot's peers, the HG-DAgger peers
    included): the same samples seen, ``stage1_steps * batch_size``; a peer with a smaller batch gets proportionally
    more steps (``peer_steps``). The checkpoint rule, the same for every model: of its ``checkpoints`` saved
    checkpoints, the one with the smallest validation loss on the held-out episodes is evaluated (its own training
    loss in eval mode, lerobot_lhi.policy.validate; a HG-DAgger peer's held-out episodes are the manual ones plus the
    intervention segments of the LHI validation episodes).
    """

    manual_episodes: int
    lhi_episodes: int
    image_size: int
    stage1_steps: int
    stage2_steps: int
    eval_episodes: int
    val_episodes: int  # validation episodes per threshold of the sweep
    batch_size: int = 32
    peer_batch_size: int = 16  # ACT / Diffusion run a ResNet-18 per camera: 4-6x our per-sample cost on a CPU
    thresholds: tuple[float, ...] = (0.5, 0.6, 0.7, 0.8)
    table4_threshold: float = 0.5  # §4.6 used 0.5
    # Algorithm 3's trigger rule for every model with sub-modules (the baseline's and CNN²'s alike): fire after this
    # many consecutive frames above the threshold, never in the first steps after a recovery ends. The paper's rule
    # is (1, 0); (3, 10) was chosen on the validation seeds of quick's models, where it ended the baseline's trigger
    # loops (5/12 -> 12/12 at c_th 0.5) and never did worse on either model (docs/results/
    # submodules-diagnosis-2026-12-20.md)
    trigger_min_frames: int = 3
    trigger_refractory_steps: int = 10
    peers: tuple[str, ...] = ("act", "diffusion")
    # LeRobot's HG-DAgger route: each of these peers (if in ``peers``) is trained again on the manual set plus the
    # LHI set's intervention frames. Not Diffusion: its sampler drops the last horizon - n_action_steps frames of
    # every episode, most of a few-frame intervention segment.
    hg_peers: tuple[str, ...] = ("act",)
    ablation: bool = True  # CNN² fed one eye: what stereo parallax buys
    conditions: tuple[str, ...] = CONDITIONS  # lab: Tables 1-3; room: Table 4
    checkpoints: int = 6  # checkpoints kept per run; the one with the smallest validation loss is evaluated
    # training replicas: each run named in ``replicated`` (a table name: "baseline", "proposed+sub", "act") is trained
    # ``train_seeds`` times on the same data with training seeds seed, seed + 1, ... (initialisation, batch order),
    # a stage-2 replica on its stage-1 replica; every replica is evaluated on the same seeds, its threshold chosen
    # on the validation seeds, and the tables pool them. The rest train once.
    train_seeds: int = 1
    replicated: tuple[str, ...] = ()
    # the conditions whose models ``replicated`` replicates: quick replicates the lab's Table 1 and trains the room's
    # Table 4 models once (one set of the room's demonstrations, one weak model, one LHI set either way)
    replicated_conditions: tuple[str, ...] = CONDITIONS
    videos: int = 2  # rollout videos kept per evaluated variant
    eval_episode_length: int | None = None  # control steps before a timeout (None: the env's 200 = 10 s)
    # success against image size: the lab's manual set recorded again at each of these per-eye sizes (the same seeds,
    # so the same episodes, rendered at the same render size and area-averaged to each), the baseline CNN and CNN²
    # trained on each under the same budget and checkpoint rule and evaluated on the same seeds as at image_size
    sizes: tuple[int, ...] = ()
    # the LHI set and everything trained on it (the weak model, the sub-modules, Tables 2-3, the HG-DAgger peers)
    submodules: bool = True
    # Table 1 under the choices the paper does not make: the names of the ``STUDY`` models to train (each on the lab's
    # manual set, evaluated on Table 1's seeds, replicated like Table 1's models where ``replicated`` names them)
    study: tuple[str, ...] = ()
    # the robustness step: Table 1's and Table 3's models (``ROBUST``) trained again on sets recorded with these
    # factors randomized (``--env.randomize``: each drawn per episode at levels 0-2, the training ranges, on the
    # nominal sets' own recording seeds, so that only the factors differ), under the same budget, checkpoint rule,
    # threshold sweep and replicas as their nominal twins; then every replica of both twins through the robustness
    # suite (``experiments.robustness``) on the evaluation seeds: the nominal scene and each of these factors at
    # each of ``robustness_levels``. Empty: no robustness step
    robustness: tuple[str, ...] = ()
    robustness_levels: tuple[int, ...] = (1, 2)

    @property
    def peer_steps(self) -> int:
        # same samples seen, rounded up
        return -(-self.stage1_steps * self.batch_size // self.peer_batch_size)


STUDY_NAMES = (
    "baseline-nobn",
    "proposed-nobn",
    "baseline@4800",
    "proposed@4800",
    "proposed-authors",
    "baseline-mono",
    "baseline@28800",
    "proposed@28800",
)

# the tables' models of ours (not LeRobot's peers, not the size curve's points): what the larger presets replicate
OURS = (
    "baseline",
    "proposed",
    "proposed-mono",
    "baseline+sub",
    "proposed+sub",
    "proposed+ref",
    "proposed+ref+sub",
)

# the fair comparison: quick's lab data and budget + the parallax ablation, LeRobot's ACT, Diffusion and ACT +
# interventions (HG-DAgger), every model at quick's 9 600 samples and checkpoint rule, and success against image
# size (64², 96², 128²)
_STANDARD = Preset(
    manual_episodes=120,
    lhi_episodes=40,
    image_size=128,
    stage1_steps=300,
    stage2_steps=300,
    eval_episodes=36,
    val_episodes=12,
    conditions=("lab",),
    sizes=(64, 96),
    train_seeds=3,
    replicated=OURS,
    robustness=PERTURBATIONS,
)
# every table at quick's scale, in one command: standard + the room (Table 4)
_FULL = replace(_STANDARD, conditions=CONDITIONS)

PRESETS: dict[str, Preset] = {
    # the default suite's end-to-end run: every step, a handful of everything
    "micro": Preset(
        manual_episodes=4,
        lhi_episodes=4,
        image_size=48,
        stage1_steps=4,
        stage2_steps=4,
        eval_episodes=1,
        val_episodes=1,
        batch_size=4,
        peer_batch_size=4,
        thresholds=(0.5, 0.7),
        peers=("act",),
        checkpoints=2,
        videos=1,
        eval_episode_length=40,
        train_seeds=2,
        replicated=("baseline",),
        study=("baseline-nobn",),
    ),
    # every table of the paper at its 128² per eye and its 36 evaluations per condition (`make reproduce`): the lab's
    # Tables 1-3, Table 1's two models in 3 replicas, and the room's Table 4 (its models once); what it trades for
    # its time: few demonstrations, ~2.5 epochs per model, one replica of everything but Table 1, no parallax
    # ablation and no LeRobot peers (standard, full). Measured times of every preset: the README's preset table.
    "quick": replace(
        _FULL,
        peers=(),
        ablation=False,
        sizes=(),
        replicated=("baseline", "proposed"),
        replicated_conditions=("lab",),
        robustness=(),
    ),
    "standard": _STANDARD,
    "full": _FULL,
    # full at 2x the demonstrations and 2.7x the budget
    "long": replace(
        _FULL, manual_episodes=240, lhi_episodes=80, stage1_steps=800, stage2_steps=500, val_episodes=20
    ),
    # the paper's scale (§4.2-4.6: 600 manual + 300 LHI insertions, 36 trials per condition, 50 epochs), for a GPU
    "paper": replace(
        _FULL,
        manual_episodes=600,
        lhi_episodes=300,
        stage1_steps=60_000,
        stage2_steps=25_000,
        val_episodes=36,
        peer_batch_size=32,
        checkpoints=10,
        videos=4,
        sizes=(),
    ),
}


# Table 1's verdict under the choices the paper does not make, at quick's data and budget: BatchNorm in both networks
# or in neither, CNN² as its authors' code builds it, the baseline fed one eye, and three budgets (4 800, 9 600,
# 28 800 samples); every model 3 replicas, the same schedule and checkpoint rule; no LHI set
PRESETS["budget"] = replace(
    PRESETS["quick"],
    conditions=("lab",),
    submodules=False,
    study=STUDY_NAMES,
    replicated=("baseline", "proposed", *STUDY_NAMES),
)
# the robustness step at quick's data and budget: quick's steps (the same commands), CNN² + LSTM sub-modules
# replicated like Table 1's models, and the robustness step over every factor; no peers
PRESETS["robust"] = replace(
    PRESETS["quick"], replicated=("baseline", "proposed", "proposed+sub"), robustness=PERTURBATIONS
)


@dataclass(frozen=True)
class Variant:
    """One of the paper's models: which extractor, classifier and inputs, where its data comes from, and which
    stage-1 run it builds on."""

    name: str  # the name in the tables
    extractor: str  # "cnn" (the baseline's 6-layer CNN) | "cnn2"
    reference_images: bool = False
    classifier: str | None = None  # None: no sub-modules (stage 1 only) | "frame" | "lstm"
    lstm_window: int = 5
    base: str | None = None  # the stage-1 run a stage-2 variant starts from
    condition: str = "lab"
    stereo: bool = True
    image_size: int | None = None  # None: the preset's; else a point of the size curve (``Preset.sizes``)
    args: tuple[str, ...] = ()  # further --policy flags (the study's settings)
    samples: int | None = None  # samples seen in stage 1; None: the preset's ``stage1_steps * batch_size``

    @property
    def run(self) -> str:
        """Training run / checkpoint name: Table 4's models are trained on the room's data under their own names,
        a size-curve point under ``<name>_<size>px`` (``sized``)."""
        name = self.name if self.image_size is None else sized(self.name, self.image_size)
        return name if self.condition == "lab" else f"room_{name}"

    def policy_args(self) -> list[str]:
        args = [
            f"--policy.extractor={self.extractor}",
            f"--policy.use_reference_images={str(self.reference_images).lower()}",
        ]
        if not self.stereo:
            args.append("--policy.stereo=false")
        if self.classifier:
            args += [f"--policy.classifier={self.classifier}", f"--policy.lstm_window={self.lstm_window}"]
        return [*args, *self.args]

    def steps(self, preset: Preset) -> int:
        """Stage-1 optimizer steps: the preset's, or ``samples`` at the preset's batch size."""
        return preset.stage1_steps if self.samples is None else -(-self.samples // preset.batch_size)


STAGE1 = (
    Variant("baseline", "cnn"),
    Variant("proposed", "cnn2"),
    Variant("proposed", "cnn2", condition="room"),
    Variant("proposed+ref", "cnn2", reference_images=True, condition="room"),
)
ABLATION = Variant("proposed-mono", "cnn2", stereo=False)  # both pathways see the left eye
STAGE2 = (
    Variant("baseline+sub", "cnn", classifier="frame", base="baseline"),
    Variant("proposed+sub", "cnn2", classifier="lstm", lstm_window=5, base="proposed"),
    # §4.6: sequence length 10 with the no-wire images
    Variant(
        "proposed+ref+sub",
        "cnn2",
        reference_images=True,
        classifier="lstm",
        lstm_window=10,
        base="room_proposed+ref",
        condition="room",
    ),
)
WEAK = {c: Variant("weak", "cnn2", condition=c) for c in CONDITIONS}
WEAK_FROM = {v.condition: v for v in STAGE1 if v.name == "proposed"}  # the CNN² run whose first epoch it is
SIZE_CURVE = STAGE1[:2]  # the baseline CNN and CNN² in the lab: does parallax need resolution?
SIZE_MODELS = tuple(v.name for v in SIZE_CURVE)  # the size curve: Table 1's two models at other per-eye sizes
# the robustness step's model groups (``Preset.robustness``), each a robustness.md of its own: Table 1's two models
# and Table 3's CNN² + LSTM sub-modules, the paper's proposed system
ROBUST = {"table1": ("baseline", "proposed"), "table3": ("proposed+sub",)}


def randomized_twin(v: Variant) -> Variant:
    """``v`` trained on the randomized sets: the same model and budget under its twin's name, built on its stage-1
    model's twin."""
    return replace(v, name=randomized(v.name), base=v.base and randomized(v.base))


# the tables' names of every model (training-run names for the peers)
NAMES = {
    "baseline": "Baseline (6-layer CNN)",
    "proposed": "Proposed (CNN²)",
    "baseline+sub": "Baseline + sub-modules",
    "proposed+sub": "Proposed + sub-modules (LSTM)",
    "proposed+ref": "Proposed + (L⁻¹, R⁻¹)",
    "proposed+ref+sub": "Proposed + (L⁻¹, R⁻¹) + sub-modules",
    "proposed-mono": "Ablation: CNN² fed one eye (no parallax)",
    "act": "LeRobot ACT (manual)",
    "diffusion": "LeRobot Diffusion (manual)",
    "act+hg": "LeRobot ACT (manual + interventions, HG-DAgger)",
    "diffusion+hg": "LeRobot Diffusion (manual + interventions, HG-DAgger)",
}


def run_name(run: str) -> str:
    """A training run's name in the tables: Table 4's runs are the room's (``room_proposed``), a randomized twin's
    are the randomized sets' (``proposed_rand``)."""
    model = run.removeprefix("room_")
    nominal = model.removesuffix(RAND)
    return (
        NAMES.get(nominal, model)
        + (", room" if model != run else "")
        + (", randomized demonstrations" if nominal != model and nominal in NAMES else "")
    )


NO_BN = ("--policy.batchnorm=false",)
# Table 1's models (BatchNorm in both, at the preset's budget) against the choices the paper does not make, in the
# order the budget preset trains them: BatchNorm in neither network, two other budgets, CNN² as its authors' code
# builds it (the parallax difference at the input only, dropout 0.5 before the dense layer), the baseline fed one eye
STUDY = (
    Variant("baseline-nobn", "cnn", args=NO_BN),
    Variant("proposed-nobn", "cnn2", args=NO_BN),
    Variant("baseline@4800", "cnn", samples=4800),
    Variant("proposed@4800", "cnn2", samples=4800),
    Variant(
        "proposed-authors", "cnn2", args=("--policy.cnn2_diff_every_layer=false", "--policy.dropout=0.5")
    ),
    Variant("baseline-mono", "cnn", stereo=False),
    Variant("baseline@28800", "cnn", samples=28800),
    Variant("proposed@28800", "cnn2", samples=28800),
)
assert tuple(v.name for v in STUDY) == STUDY_NAMES


def reads_references(condition: str) -> bool:
    """Whether a model trained on this condition's data reads the no-wire reference images."""
    return any(v.reference_images for v in (*STAGE1, *STAGE2) if v.condition == condition)


@dataclass(frozen=True)
class Evaluation:
    """One lerobot-eval run: a trained run under one lighting; threshold "selected" = the validation sweep's pick."""

    variant: str  # table name
    run: str  # training run
    condition: str
    lighting: str
    threshold: float | str | None = None
    validation: bool = False  # on the validation seeds (threshold sweep)
    image_size: int | None = None  # None: the preset's (a size-curve point otherwise)
    replica: int = 0  # the training replica (``Preset.train_seeds``) whose run this evaluates

    @property
    def key(self) -> str:
        key = f"{'val_' if self.validation else ''}{self.variant}_{self.lighting}_{self.threshold}"
        return replica_name(key, self.replica)


def replica_name(name: str, replica: int) -> str:
    """A run's or evaluation's name for training replica ``replica``: replica 0 keeps the unreplicated name."""
    return name if replica == 0 else f"{name}_seed{replica}"


def warmup_steps(steps: int) -> int:
    """The learning rate's warm-up of a run of ``steps`` steps, for every model (``WARMUP_FRACTION``)."""
    return max(1, round(steps * WARMUP_FRACTION))


def lhi_schedule(steps: int) -> list[str]:
    """Our policy's flags for the common schedule over a run of ``steps``: the horizon pinned, so that a run
    stopped on the way and resumed follows the unbroken run's curve (``policy.schedule``)."""
    return [
        "--policy.lr_schedule=cosine",
        f"--policy.lr_warmup_steps={warmup_steps(steps)}",
        f"--policy.lr_decay_steps={steps}",
    ]
