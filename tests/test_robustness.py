"""`lerobot-lhi robustness`: end to end on a tiny untrained ACT checkpoint through the real lerobot-eval (2 episodes,
1 factor, 1 level), resumed from its done/ markers; its paired statistics; every bad input one named error."""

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


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A training run folder as lerobot-train and `lerobot-lhi validate` leave it (selected.json names the
    checkpoint), with an untrained ACT checkpoint, and the suite run on it once."""
    base = tmp_path_factory.mktemp("robustness")
    ckpt = save_untrained_act(base / "train" / "tiny" / "checkpoints" / "000002" / "pretrained_model", SIZE)
    (base / "train" / "tiny" / "selected.json").write_text(json.dumps({"checkpoint": str(ckpt)}))
    out = base / "out"
    argv = [
        f"--policy.path={base / 'train' / 'tiny'}",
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
    ],
)
def test_bad_factor_level_or_count_is_a_named_error(run, args, message, tmp_path, capsys):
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
