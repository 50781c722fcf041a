"""`lerobot-lhi robustness`: end to end on a tiny untrained ACT checkpoint and an untrained LHI stage-2 one through
the real lerobot-eval (2 episodes, 1 factor, 1 level, Algorithm 3's flags from the command line), resumed from its
done/ markers; its paired statistics; every bad input one named error."""

import json
import os
import shutil
import sys

import pytest

from lerobot_lhi import cli
from lerobot_lhi.experiments import robustness as R
from lerobot_lhi.experiments.plan import EVAL_SEED

sys.path.insert(0, os.path.dirname(__file__))
from act_fixtures import save_untrained_act  # noqa: E402

SIZE = 32
RECOVERY = ["--policy.recovery_threshold=0.6", "--policy.trigger_min_frames=2"]


def save_untrained_stage2(path, size: int):
    """A small, untrained LHI stage-2 checkpoint (sub-modules on) with its processors, as lerobot-train saves one."""
    import torch
    from lerobot.configs import FeatureType, PolicyFeature

    from lerobot_lhi.policy.configuration_lhi import LEFT, RIGHT, LHIConfig
    from lerobot_lhi.policy.modeling_lhi import LHIPolicy
    from lerobot_lhi.policy.processor_lhi import make_lhi_pre_post_processors

    torch.manual_seed(0)
    img = PolicyFeature(type=FeatureType.VISUAL, shape=(3, size, size))
    cfg = LHIConfig(
        input_features={LEFT: img, RIGHT: img},
        output_features={"action": PolicyFeature(type=FeatureType.ACTION, shape=(3,))},
        stage="recovery",
        extractor="cnn",
        classifier="frame",
        cnn_channels=(8,) * 6,
        feature_dim=16,
        device="cpu",
    )
    for obj in (LHIPolicy(cfg), *make_lhi_pre_post_processors(cfg)):
        obj.save_pretrained(path)
    return path


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """Two training run folders as lerobot-train and `lerobot-lhi validate` leave them (selected.json names the
    checkpoint; else checkpoints/last), an untrained ACT checkpoint and an LHI stage-2 one, and the suite run on
    them once with Algorithm 3's flags."""
    base = tmp_path_factory.mktemp("robustness")
    ckpt = save_untrained_act(base / "train" / "tiny" / "checkpoints" / "000002" / "pretrained_model", SIZE)
    (base / "train" / "tiny" / "selected.json").write_text(json.dumps({"checkpoint": str(ckpt)}))
    save_untrained_stage2(base / "train" / "s2" / "checkpoints" / "last" / "pretrained_model", SIZE)
    out = base / "out"
    argv = [
        f"--policy.path={base / 'train' / 'tiny'}",
        f"--policy.path={base / 'train' / 's2'}",
        *RECOVERY,
        "--factors=camera_pose",
        "--levels=3",
        "--episodes=2",
        "--episode_length=8",
        f"--output_dir={out}",
    ]
    os.environ.setdefault("MUJOCO_GL", "egl")
    R.main(argv)
    return base, ckpt, out, argv


def test_the_files_appear_and_the_paired_counts_add_up(run):
    _, ckpt, out, _ = run
    for name in ("robustness.md", "robustness.json", "robustness.png"):
        assert (out / name).stat().st_size > 0
    res = json.loads((out / "robustness.json").read_text())
    assert res["seeds"] == [EVAL_SEED, EVAL_SEED + 1] and res["levels"] == [0, 3]
    model = res["models"]["tiny"]  # the run's folder name
    assert model["checkpoints"] == [str(ckpt.resolve())]
    nominal, cell = model["nominal"], model["factors"]["camera_pose"]["3"]
    drop = cell["drop"]
    assert nominal["n"] == cell["n"] == drop["pairs"] == 2
    assert nominal["k"] - cell["k"] == drop["lost"] - drop["gained"]
    assert drop["points"] == pytest.approx(50.0 * (nominal["k"] - cell["k"]))
    assert drop["ci_method"] == "mcnemar_exact" and drop["ci95"][0] <= drop["points"] <= drop["ci95"][1]
    assert sum(cell["failures"].values()) == cell["n"] - cell["k"]
    # the cell ran the perturbation on the nominal run's seeds: its outcome log says so, episode by episode
    rows = [
        json.loads(line)
        for line in (out / "eval/tiny/r0/camera_pose_3/outcomes.jsonl").read_text().splitlines()
    ]
    assert [r["seed"] for r in rows] == [EVAL_SEED, EVAL_SEED + 1]
    assert all(r["perturbation"]["factor"] == "camera_pose" and r["perturbation"]["level"] == 3 for r in rows)
    md = (out / "robustness.md").read_text()
    assert "| tiny | nominal | 0 |" in md and "| tiny | camera_pose | 3 |" in md


def test_resume_skips_done_cells_and_reruns_a_missing_one(run, monkeypatch):
    _, _, out, argv = run
    ran = []
    original = R.Runner.run

    def counting(self, step, cmd, log_path):
        ran.append(step)
        return original(self, step, cmd, log_path)

    monkeypatch.setattr(R.Runner, "run", counting)
    R.main(argv)
    assert ran == []
    (out / "done" / "tiny__r0__camera_pose_3.json").unlink()
    R.main(argv)
    assert ran == ["tiny/r0/camera_pose_3"]


def _error(argv, capsys) -> str:
    with pytest.raises(SystemExit) as exc:
        cli.main(["robustness", *argv])
    assert exc.value.code == 2
    return capsys.readouterr().err.strip()


@pytest.mark.parametrize(
    "args, message",
    [
        (
            ["--factors=camera_pose,wind"],
            "--factors: got 'camera_pose,wind'; expected comma-separated, among",
        ),
        (["--levels=1,4"], "--levels: got '1,4'; expected comma-separated, among 0, 1, 2, 3"),
        (["--levels=0"], "--levels: got '0'; expected at least one of 1, 2, 3"),
        (["--episodes=0"], "--episodes: got 0"),
        (
            ["--policy.recovery_threshold=1"],
            "--policy.recovery_threshold: got 1.0; expected a probability strictly between 0 and 1",
        ),
        (["--policy.recovery_threshold=0"], "--policy.recovery_threshold: got 0.0; expected a probability"),
        (["--policy.trigger_min_frames=0"], "--policy.trigger_min_frames: got 0; expected an integer >= 1"),
        (
            ["--policy.trigger_refractory_steps=-1"],
            "--policy.trigger_refractory_steps: got -1; expected an integer >= 0",
        ),
    ],
)
def test_bad_factor_level_count_or_recovery_flag_is_a_named_error(run, args, message, tmp_path, capsys):
    base = run[0]
    err = _error(
        [f"--policy.path={base / 'train' / 'tiny'}", f"--output_dir={tmp_path / 'o'}", *args], capsys
    )
    assert err.startswith(f"lerobot-lhi robustness: error: {message}"), err
    assert not (tmp_path / "o").exists()


def test_bad_policy_paths_are_named_errors(run, tmp_path, capsys):
    base, ckpt, _, _ = run
    out = f"--output_dir={tmp_path / 'o'}"
    err = _error([f"--policy.path={tmp_path / 'nowhere'}", out], capsys)
    assert "--policy.path" in err and "nowhere" in err and "is not a folder" in err
    assert "--policy.path: none given. Name at least one model" in _error([out], capsys)
    twice = [f"--policy.path={ckpt}", f"--policy.path={base / 'train' / 'tiny'}", out]
    assert "a different label per model" in _error(twice, capsys)
    assert "a label of letters" in _error([f"--policy.path=a b={ckpt}", out], capsys)
    assert not (tmp_path / "o").exists()


def _commands(suite) -> dict[str, list[str]]:
    return {cell.key: suite.command(cell) for cell in suite.cells()}


def _recovery(cmd: list[str]) -> list[str]:
    return [a for a in cmd if a.split("=")[0].removeprefix("--policy.") in R.RECOVERY_OPTIONS]


def test_recovery_flags_reach_the_stage2_models_commands_and_not_the_stage1_models(run, tmp_path):
    base, _, out, argv = run
    commands = _commands(R.suite_of(argv))
    assert sorted(commands) == [f"{m}/r0/{c}" for m in ("s2", "tiny") for c in ("camera_pose_3", "nominal")]
    for key, cmd in commands.items():
        assert _recovery(cmd) == (RECOVERY if key.startswith("s2/") else []), key
    # unset: each checkpoint's own values, so no flag at all
    unset = [a for a in argv if a not in RECOVERY]
    assert not any(_recovery(cmd) for cmd in _commands(R.suite_of(unset)).values())
    # a stage-2 checkpoint whose config turns its sub-modules off is evaluated without them: no flag either
    s2 = base / "train" / "s2" / "checkpoints" / "last" / "pretrained_model"
    off = tmp_path / "s2_off" / "pretrained_model"
    shutil.copytree(s2, off)
    cfg = json.loads((off / "config.json").read_text())
    (off / "config.json").write_text(json.dumps(cfg | {"use_submodules": False}))
    (model,) = R.parse_models([str(off)], tuple(RECOVERY))
    assert model.policy_args == ((),) and R.has_submodules(s2) and not R.has_submodules(off)
    # the real run: lerobot-eval took the flags (its log prints the config it parsed), and the report says who
    # ran with which
    parsed = (out / "logs" / "s2__r0__nominal.log").read_text()
    assert "'recovery_threshold': 0.6" in parsed and "'trigger_min_frames': 2" in parsed
    res = json.loads((out / "robustness.json").read_text())
    assert res["models"]["s2"]["policy_args"] == [RECOVERY] and res["models"]["tiny"]["policy_args"] == [[]]
    md = (out / "robustness.md").read_text()
    assert f"tiny: none; s2: `{' '.join(RECOVERY)}`." in md and "| s2 | camera_pose | 3 |" in md


def test_a_changed_recovery_flag_reruns_the_stage2_cells_alone(run):
    """The done/ markers stamp the flags: another threshold, or none (the checkpoint's own), is another evaluation;
    the stage-1 model's cells stay done."""
    _, _, _, argv = run
    same = R.suite_of(argv)
    assert all(same.done(c) for c in same.cells())
    for args in (
        [a.replace("=0.6", "=0.7") for a in argv],
        [a for a in argv if not a.startswith("--policy.recovery_threshold")],
        [a for a in argv if a not in RECOVERY],
    ):
        suite = R.suite_of(args)
        assert {c.key: suite.done(c) for c in suite.cells()} == {
            "tiny/r0/nominal": True,
            "tiny/r0/camera_pose_3": True,
            "s2/r0/nominal": False,
            "s2/r0/camera_pose_3": False,
        }, args


def test_policy_path_syntax():
    assert R.split_paths(["--policy.path=a=x,y", "--episodes=2", "--policy.path", "z"]) == (
        ["a=x,y", "z"],
        ["--episodes=2"],
    )


@pytest.fixture
def three_checkpoints(run, tmp_path):
    ckpt = run[1]
    paths = []
    for name in ("x", "y", "z"):
        shutil.copytree(ckpt, tmp_path / name / "checkpoints" / "last" / "pretrained_model")
        paths.append(tmp_path / name)
    return paths


def test_labels_start_models_and_unlabelled_paths_are_replicas(three_checkpoints):
    x, y, z = three_checkpoints
    models = R.parse_models([f"base={x},{y},prop={z}"])
    assert [(m.label, len(m.checkpoints)) for m in models] == [("base", 2), ("prop", 1)]
    models = R.parse_models([f"{x},{y}", str(z)])  # repeated flags: one model each, named by their run folder
    assert [(m.label, len(m.checkpoints)) for m in models] == [("x", 2), ("z", 1)]
    assert models[1].checkpoints[0] == (z / "checkpoints" / "last" / "pretrained_model").resolve()


def test_one_replica_drop_is_mcnemar_exact():
    ten = [[True] * 10]
    d = R.paired_drop(ten, [[False] * 10])
    assert (d["points"], d["lost"], d["gained"]) == (100.0, 10, 0)
    assert d["p"] == pytest.approx(2 / 2**10) and d["ci95"][0] > 0  # excludes no drop, as the test rejects it
    even = R.paired_drop([[True, False] * 5], [[False, True] * 5])
    assert even["points"] == 0.0 and even["p"] == 1.0 and even["ci95"][0] < 0 < even["ci95"][1]
    same = R.paired_drop(ten, ten)
    assert same["ci95"] == [0.0, 0.0] and same["p"] == 1.0
    lo, hi = R.clopper_pearson(0, 10)
    assert lo == 0.0 and hi == pytest.approx(1 - 0.025 ** (1 / 10), abs=1e-9)


def test_several_replicas_drop_is_a_paired_bootstrap():
    nominal = [[True] * 8, [True] * 6 + [False] * 2]
    perturbed = [[True] * 4 + [False] * 4, [True] * 6 + [False] * 2]
    d = R.paired_drop(nominal, perturbed)
    assert d["ci_method"] == "paired_bootstrap" and d["points"] == pytest.approx(25.0)
    assert d["ci95"][0] <= 25.0 <= d["ci95"][1]
    with pytest.raises(ValueError, match="unpaired"):
        R.paired_drop(nominal, [[True] * 8])
