"""The whole reproduction, end to end, at the micro preset: record → train (both stages, a LeRobot peer, the peer on
manual + intervention frames) → eval → tables.

This is the default suite's end-to-end run: real MuJoCo episodes, real LeRobotDataset v3 sets, real lerobot-train
processes and lerobot-eval rollouts in the bundled env. It checks the plumbing and the bookkeeping, not success.
"""

import json
from pathlib import Path

import numpy as np
import pytest

from lerobot_lhi.experiments.plan import EVERY_RUN
from lerobot_lhi.experiments.reproduce import Pipeline, ReproduceConfig
from lerobot_lhi.experiments.stages import train as training


@pytest.fixture(scope="module")
def micro_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("micro")
    pipe = Pipeline(ReproduceConfig(preset="micro", output_dir=out))
    pipe.run()
    return pipe


def test_every_table_is_computed_from_the_eval_outputs(micro_run):
    out = micro_run.out
    results = json.loads((out / "results.json").read_text())
    runs = results["runs"]
    assert len(runs) == len(micro_run.evaluations())
    for run in runs:
        info = json.loads((out / "eval" / run["key"] / "eval_info.json").read_text())
        # the tables' k/n are lerobot-eval's own per-episode successes
        assert run["successes"] == [bool(s) for s in info["per_task"][0]["metrics"]["successes"]]
        n = micro_run.p.val_episodes if run["validation"] else micro_run.p.eval_episodes
        assert len(run["failures"]) == len(run["successes"]) == n
        for ok, failure in zip(run["successes"], run["failures"], strict=True):
            assert (failure is None) == ok
    t = results["tables"]
    assert t["table1"]["proposed"]["ours"]["n"] == micro_run.p.eval_episodes
    assert set(t["table4"]["proposed+ref+sub"]) == {"sunny", "cloudy", "night"}
    # Table 3's threshold is the validation sweep's choice
    sweep = {x["threshold"]: x["k"] for x in t["threshold_sweep"]["proposed+sub"]}
    chosen = t["table3"]["proposed+sub"]["ours"]["threshold"]
    assert chosen in sweep and sweep[chosen] == max(sweep.values())
    acc = t["table2"]["proposed"]["ours"]
    assert acc["n"] > 0 and 0 <= acc["correct"] <= acc["n"]
    md = (out / "results.md").read_text()
    for title in ("Table 1", "Table 2", "Table 3", "Table 4", "LeRobot peers", "Failure breakdown"):
        assert title in md
    # the study's section (micro trains one of its models): its cell and the comparison with Table 1's model
    assert t["study"]["cells"]["baseline-nobn"]["n"] == micro_run.p.eval_episodes
    assert (
        "Table 1 under the choices the paper does not make" in md
        and "BatchNorm, baseline: with − without" in md
    )
    for fig in ("fig13.png", "success.png", "curves.png"):
        assert (out / fig).stat().st_size > 1000
    assert list((out / "videos").glob("*.mp4"))


def test_replicas_differ_in_their_training_seed_only(micro_run):
    """A replica is the same command on the same data but for its seed (and its own folder), evaluated on the same
    seeds; Table 1 pools both replicas."""
    out = micro_run.out
    cmd = lambda run: (out / "logs" / f"train_{run}.log").read_text().splitlines()[0].split()  # noqa: E731
    a, b = cmd("baseline"), cmd("baseline_seed1")
    differ = [(x, y) for x, y in zip(a, b, strict=True) if x != y]
    assert len(a) == len(b) and {x.split("=")[0] for x, _ in differ} == {
        "--output_dir",
        "--job_name",
        "--seed",
    }
    assert f"--seed={micro_run.cfg.seed + 1}" in b
    ev = lambda key: (out / "logs" / f"eval_{key}.log").read_text().splitlines()[0].split()  # noqa: E731
    ea, eb = ev("baseline_curtain_None"), ev("baseline_curtain_None_seed1")
    assert {x.split("=")[0] for x, y in zip(ea, eb, strict=True) if x != y} == {
        "--policy.path",
        "--env.outcome_log",
        "--output_dir",
    }
    t1 = json.loads((out / "results.json").read_text())["tables"]["table1"]
    assert (
        t1["baseline"]["ours"]["n"] == 2 * micro_run.p.eval_episodes
        and len(t1["baseline"]["ours"]["runs"]) == 2
    )
    assert len(t1["proposed"]["ours"]["runs"]) == 1


def test_stage2_starts_from_the_selected_stage1_checkpoint(micro_run):
    log = (micro_run.out / "logs" / "train_proposed+sub.log").read_text().splitlines()[0]
    selected = json.loads((micro_run.out / "train" / "proposed" / "selected.json").read_text())
    assert f"--policy.path={selected['checkpoint']}" in log
    assert len(selected["scores"]) >= 2  # several checkpoints were scored on held-out episodes


def test_every_model_is_selected_by_validation_loss(micro_run):
    """One checkpoint rule: ours and LeRobot's peers (the HG-DAgger one too) are each evaluated at their best."""
    curves = json.loads((micro_run.out / "results.json").read_text())["tables"]["curves"]
    for run in ("baseline", "proposed", "act", "act+hg"):
        selected = json.loads((micro_run.out / "train" / run / "selected.json").read_text())
        assert len(selected["scores"]) >= 2 and selected["val_loss"] == min(
            s["val_loss"] for s in selected["scores"]
        )
        assert curves[run]["val_loss"] == [s["val_loss"] for s in selected["scores"]]
        assert micro_run.checkpoint(run) == Path(selected["checkpoint"])  # what lerobot-eval was given
        assert (micro_run.out / "eval" / f"{run}_curtain_None" / "eval_info.json").exists()
    # the peers trained and were evaluated on the two eyes + the gripper position
    for run in (
        "act",
        "act+hg",
    ):
        config = json.loads((micro_run.checkpoint(run) / "config.json").read_text())
        assert set(config["input_features"]) == {
            "observation.images.left",
            "observation.images.right",
            "observation.state",
        }
    assert "ACT (manual + interventions, HG-DAgger)" in (micro_run.out / "results.md").read_text()


def test_the_hg_set_is_the_manual_set_plus_the_lhi_intervention_frames(micro_run):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    data = micro_run.out / "data"
    lhi = LeRobotDataset("local/lhi_lhi_lab", root=data / "lhi_lab", video_backend="pyav")
    *_, l_test = micro_run.split(micro_run.p.lhi_episodes, 0.1, 0.1)
    labels = np.asarray(lhi.hf_dataset.data.column("observation.intervention").to_pylist()).reshape(-1)
    episodes = np.asarray(lhi.hf_dataset.data.column("episode_index").to_pylist())
    n_interventions = int(((labels == 1.0) & ~np.isin(episodes, l_test)).sum())
    assert n_interventions > 0  # the weak model needed help: the set is not the manual set alone
    manual = LeRobotDataset("local/lhi_manual_lab", root=data / "manual_lab", video_backend="pyav")
    hg = LeRobotDataset("local/lhi_hg_lab", root=data / "hg_lab", video_backend="pyav")
    assert hg.meta.total_frames == manual.meta.total_frames + n_interventions


def test_a_finished_pipeline_is_not_redone(micro_run):
    def stamps():
        return {
            p.name: p.stat().st_mtime_ns
            for p in (*(micro_run.out / "done").iterdir(), micro_run.out / "latency.json")
            if p.name not in EVERY_RUN
        }

    before = stamps()
    Pipeline(micro_run.cfg).run()
    assert stamps() == before  # nothing retrained, re-evaluated or re-measured (latency.json untouched)
    # only the report is rebuilt
    assert (micro_run.out / "results.md").stat().st_mtime_ns > max(before.values())


def test_every_evaluated_model_has_its_budget_and_inference_cost(micro_run):
    pipe = micro_run
    latency = json.loads((micro_run.out / "latency.json").read_text())
    runs = pipe.evaluated_runs(replica=0)  # a replica costs what its model costs: measured once
    assert {"baseline", "proposed+sub", "room_proposed+ref+sub", "act", "act+hg"} <= set(runs)
    assert set(latency) == set(runs) and "baseline_seed1" in pipe.evaluated_runs()
    for run in runs:  # measured on the very checkpoint the tables evaluate, one thread
        assert latency[run]["checkpoint"] == str(pipe.checkpoint(run)) and latency[run]["threads"] == 1
        assert 0 < latency[run]["median_ms"] <= latency[run]["max_ms"]
    cost = json.loads((micro_run.out / "results.json").read_text())["tables"]["cost"]
    p = micro_run.p
    assert cost["baseline"]["samples"] == cost["act"]["samples"] == p.stage1_steps * p.batch_size
    assert cost["proposed+sub"]["samples"] == p.stage2_steps * p.batch_size
    assert cost["act+hg"]["dataset"] == "hg_lab" and cost["proposed+sub"]["dataset"] == "lhi_lab"
    assert all(c["train_s"] > 0 for c in cost.values())
    md = (micro_run.out / "results.md").read_text()
    assert (
        "## Training budget and inference cost" in md
        and "| LeRobot ACT (manual + interventions, HG-DAgger) | hg_lab |" in md
    )


def _weights(ckpt: Path) -> dict:
    from safetensors.torch import load_file

    return load_file(ckpt / "pretrained_model" / "model.safetensors")


def test_a_run_kept_on_the_way_is_the_run_it_would_have_been(micro_run):
    """The weak model is the CNN² run's weights after one epoch, kept on the way: the run stops there and resumes.
    Both must be the runs they would have been on their own (LeRobot's resume is sample-exact, our schedule's
    horizon pinned at the run's end), and the resumed run keeps exactly the unbroken run's checkpoints."""
    import torch

    from lerobot_lhi.experiments.plan import lhi_schedule

    pipe, p = micro_run, micro_run.p
    m_train, m_val, _ = pipe.split(p.manual_episodes, 0.1)
    policy = ["--policy.type=lhi", "--policy.stage=insertion", "--policy.extractor=cnn2"]
    steps, at = 6, 2  # save_freq 6 // 2 checkpoints = 3: step 2 is not one of the unbroken run's checkpoints
    training.run(
        pipe,
        "k_main",
        "manual_lab",
        m_train,
        steps,
        [*policy, *lhi_schedule(steps)],
        m_val,
        branch=("k_kept", lambda: at),
    )
    training.run(pipe, "k_unbroken", "manual_lab", m_train, steps, [*policy, *lhi_schedule(steps)], m_val)
    training.run(pipe, "k_alone", "manual_lab", m_train, at, [*policy, *lhi_schedule(steps)])
    train = pipe.out / "train"
    names = lambda run: sorted(c.name for c in (train / run / "checkpoints").iterdir())  # noqa: E731
    assert names("k_main") == names("k_unbroken") == ["000003", "000006", "last"]
    assert (
        names("k_kept") == ["000002", "last"] and pipe.checkpoint("k_kept").resolve().parent.name == "000002"
    )
    for a, b in (
        (train / "k_main/checkpoints/000006", train / "k_unbroken/checkpoints/000006"),
        (train / "k_kept/checkpoints/000002", train / "k_alone/checkpoints/000002"),
    ):
        wa, wb = _weights(a), _weights(b)
        assert wa.keys() == wb.keys()
        for k in wa:
            torch.testing.assert_close(wa[k], wb[k], rtol=1e-5, atol=1e-6, msg=k)
    # the kept run's log is its own; the resumed run selected its checkpoint among the unbroken run's
    assert (pipe.out / "logs" / f"train_k_main_to_{at}.log").exists()
    sel = json.loads((train / "k_main" / "selected.json").read_text())
    assert [Path(s["checkpoint"]).parent.name for s in sel["scores"]] == ["000003", "000006"]


def test_the_weak_model_is_the_cnn2_runs_first_epoch(micro_run):
    """micro's epoch is longer than its whole stage-1 run, so its weak model trains as a run of its own for one epoch;
    either way record_lhi reads ``train/weak``."""
    pipe = micro_run
    m_train, _, _ = pipe.split(pipe.p.manual_episodes, 0.1)
    epoch = training.epoch_steps(pipe, "manual_lab", m_train)
    step = json.loads((pipe.checkpoint("weak").parent / "training_state" / "training_step.json").read_text())[
        "step"
    ]
    assert step == epoch
    assert (
        f"--policy.path={pipe.checkpoint('weak')}" in (pipe.out / "logs" / "record_lhi_lab.log").read_text()
    )
