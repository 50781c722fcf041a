"""The reproduction's robustness step end to end at a micro scale: the lab's manual set recorded nominal and with
``camera_pose`` randomized on the same seeds, Table 1's two models trained on each, every replica of both through the
robustness suite (nominal + camera_pose at level 2) in real lerobot-eval processes, robustness.md and results.md's
section. The plan of the full step (Table 3's model, replicas, every factor) is tests/test_reproduce_plan.py's."""

import json
from dataclasses import replace

import numpy as np
import pytest

from lerobot_lhi.experiments.plan import EVAL_SEED, PRESETS
from lerobot_lhi.experiments.reproduce import Pipeline, ReproduceConfig
from lerobot_lhi.scene import perturbations as P

# micro's sizes, the lab only, Table 1's models only (no LHI set), one replica, one factor at one level
TINY = replace(
    PRESETS["micro"],
    conditions=("lab",),
    submodules=False,
    ablation=False,
    peers=(),
    study=(),
    replicated=(),
    train_seeds=1,
    eval_episodes=2,
    robustness=("camera_pose",),
    robustness_levels=(2,),
)


@pytest.fixture(scope="module")
def robust_run(tmp_path_factory):
    pipe = Pipeline(ReproduceConfig(preset="micro", output_dir=tmp_path_factory.mktemp("robust")), TINY)
    pipe.run()
    return pipe


def _frames(root):
    """A recorded set and each of its frames' episode."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset(f"local/lhi_{root.name}", root=root, video_backend="pyav")
    episodes = np.asarray(ds.hf_dataset.data.column("episode_index").to_pylist())
    return ds, episodes


def test_the_randomized_set_is_the_nominal_one_but_for_the_factor(robust_run):
    """The same seeds: the same physical episodes (states and commands bit for bit); the images differ exactly in
    the episodes whose camera_pose draw is above level 0."""
    data = robust_run.out / "data"
    nominal, ep_n = _frames(data / "manual_lab")
    rand, ep_r = _frames(data / "manual_lab_rand")
    assert np.array_equal(ep_n, ep_r)
    for key in ("observation.state", "action"):
        a, b = (np.asarray(d.hf_dataset.data.column(key).to_pylist()) for d in (nominal, rand))
        np.testing.assert_array_equal(a, b, err_msg=key)
    levels = [
        P.sample_training("camera_pose", P.training_rng(seed, "camera_pose"), None).level
        for seed in range(TINY.manual_episodes)  # the recording's seeds: --seed + episode index
    ]
    assert set(levels) != {0}  # the test would not tell the two sets apart
    for ep, level in enumerate(levels):
        i = int(np.flatnonzero(ep_n == ep)[0])
        left_n, left_r = nominal[i]["observation.images.left"], rand[i]["observation.images.left"]
        assert bool((left_n != left_r).any()) == (level > 0), (ep, level)


def test_each_model_and_its_twin_run_the_suite_and_the_report_says_so(robust_run):
    out, p = robust_run.out, robust_run.p
    cfg = json.loads(
        (
            out
            / "train"
            / "baseline_rand"
            / "checkpoints"
            / "last"
            / "pretrained_model"
            / "train_config.json"
        ).read_text()
    )
    assert cfg["dataset"]["root"].endswith("manual_lab_rand") and cfg["steps"] == p.stage1_steps
    selected = json.loads((out / "train" / "baseline_rand" / "selected.json").read_text())
    assert len(selected["scores"]) >= 2  # chosen on the randomized set's held-out episodes
    res = json.loads((out / "robustness" / "table1" / "robustness.json").read_text())
    assert list(res["models"]) == ["baseline", "baseline_rand", "proposed", "proposed_rand"]
    assert res["factors"] == ["camera_pose"] and res["levels"] == [0, 2]
    assert res["seeds"] == [EVAL_SEED, EVAL_SEED + p.eval_episodes - 1]
    for label, m in res["models"].items():
        assert m["checkpoints"] == [str(robust_run.checkpoint(label).resolve())]
        cell = m["factors"]["camera_pose"]["2"]
        assert m["nominal"]["n"] == cell["n"] == cell["drop"]["pairs"] == p.eval_episodes
        log = (out / "logs" / f"robust_{label}_camera_pose_2.log").read_text().splitlines()[0]
        assert "--env.perturbation=camera_pose --env.perturbation_level=2" in log
        rows = (
            (out / "robustness/table1/eval" / label / "r0/camera_pose_2/outcomes.jsonl")
            .read_text()
            .splitlines()
        )
        assert [json.loads(r)["perturbation"]["level"] for r in rows] == [2] * p.eval_episodes
    for name in ("robustness.md", "robustness.png"):
        assert (out / "robustness" / "table1" / name).stat().st_size > 0
    md = (out / "results.md").read_text()
    assert "## Robustness: trained on nominal against randomized demonstrations" in md
    assert "(robustness/table1/robustness.md)" in md and "| baseline | camera_pose | 2 |" in md


def test_a_finished_robustness_step_is_not_redone(robust_run):
    steps = [n for n, _ in robust_run.steps() if n.startswith(("robust", "record_manual_lab_rand", "train_"))]
    before = {n: robust_run.marker(n).stat().st_mtime_ns for n in steps}
    Pipeline(robust_run.cfg, TINY).run()
    assert {n: robust_run.marker(n).stat().st_mtime_ns for n in steps} == before


def _model(nominal_runs, camera_runs):
    def cell(runs):
        k = sum(map(sum, runs))
        n = sum(map(len, runs))
        return {"k": k, "n": n, "pct": 100.0 * k / n, "ci95": [0.0, 100.0], "runs": runs}

    return {"nominal": cell(nominal_runs), "factors": {"camera_pose": {"1": cell(camera_runs)}}}


def test_rescues_pair_each_submodule_replica_with_the_stage1_replica_it_was_built_on():
    """Replica r of proposed+sub against replica r of proposed (another group's file), seed by seed; the twin
    against the twin; a model whose stage-1 model was not measured is left out."""
    from lerobot_lhi.experiments.stages.robustness import rescues

    T, F = True, False
    done = {
        "table1": {
            "models": {
                "proposed": _model([[T, T, F], [T, F, F]], [[F, F, F], [T, T, F]]),
                "proposed_rand": _model([[T, T, T], [T, T, T]], [[T, T, T], [T, T, T]]),
            }
        },
        "table3": {
            "models": {
                # nominal: r0 rescues seed 2, r1 ruins seed 0 and rescues seeds 1-2; camera_pose: r0 rescues 0-1
                "proposed+sub": _model([[T, T, T], [F, T, T]], [[T, T, F], [T, T, F]]),
                "proposed+sub_rand": _model([[T, F, T], [T, T, T]], [[T, T, T], [T, T, F]]),
                "baseline+sub": _model([[T]], [[T]]),  # its baseline is not in the suite
            }
        },
    }
    models = {label: m for res in done.values() for label, m in res["models"].items()}
    rows = [r for r in rescues(models) if r.startswith("| proposed")]
    cols = [[c.strip() for c in r.strip("|").split("|")] for r in rows]
    by = {(c[0], c[2]): (c[1], int(c[6]), int(c[7])) for c in cols}
    assert by == {
        ("proposed+sub", "nominal"): ("proposed", 3, 1),
        ("proposed+sub", "camera_pose"): ("proposed", 2, 0),
        ("proposed+sub_rand", "nominal"): ("proposed_rand", 0, 1),
        ("proposed+sub_rand", "camera_pose"): ("proposed_rand", 0, 1),
    }
    assert not any(r.startswith("| baseline+sub") for r in rescues(models))
    assert rescues(done["table1"]["models"]) == []


def test_drops_compared_is_each_models_paired_drop_and_their_difference():
    """The baseline loses seeds 0-1 under camera_pose (-50 points), CNN² seed 3 (-25): +25 in CNN²'s favour, its
    interval around it; the same drops in both models: zero, and nothing to resample."""
    from lerobot_lhi.experiments.stages.robustness import drops_compared
    from lerobot_lhi.experiments.stats import drop_difference

    T, F = True, False
    base, cnn2 = _model([[T, T, T, T]], [[F, F, T, T]]), _model([[T, T, T, T]], [[T, T, T, F]])
    for m in (base, cnn2):
        cell = m["factors"]["camera_pose"]["1"]
        cell["drop"] = {"points": 100.0 * (m["nominal"]["k"] - cell["k"]) / cell["n"]}
    rows = drops_compared({"baseline": base, "proposed": cnn2})
    cols = [c.strip() for c in rows[-2].strip("|").split("|")]
    assert cols[:5] == ["baseline / proposed", "camera_pose", "1", "+50.0", "+25.0"]
    assert cols[5].startswith("+25.0 (")
    point, lo, hi = drop_difference(([[T, T, T, T]], [[F, F, T, T]]), ([[T, T, T, T]], [[T, T, T, F]]))
    assert point == 25.0 and lo < 0 < point < hi  # four seeds: not told apart
    assert drop_difference(([[T, T]], [[F, T]]), ([[T, T]], [[F, T]])) == (0.0, 0.0, 0.0)
    assert drops_compared({"baseline": base}) == []
