"""The whole reproduction, end to end, at the micro preset: record → train (both stages, a LeRobot peer) → eval → tables.

This is the default suite's end-to-end run: real MuJoCo episodes, real LeRobotDataset v3 sets, real lerobot-train
processes and lerobot-eval rollouts in the bundled env. It checks the plumbing and the bookkeeping, not success.
"""

import json

import pytest

from lerobot_lhi.experiments.reproduce import Pipeline, ReproduceConfig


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
        for ok, failure in zip(run["successes"], run["failures"]):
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
    for fig in ("fig13.png", "success.png"):
        assert (out / fig).stat().st_size > 1000
    assert list((out / "videos").glob("*.mp4"))


def test_stage2_starts_from_the_selected_stage1_checkpoint(micro_run):
    log = (micro_run.out / "logs" / "train_proposed+sub.log").read_text().splitlines()[0]
    selected = json.loads((micro_run.out / "train" / "proposed" / "selected.json").read_text())
    assert f"--policy.path={selected['checkpoint']}" in log
    assert len(selected["scores"]) >= 2  # several checkpoints were scored on held-out episodes


def test_a_finished_pipeline_is_not_redone(micro_run):
    before = {p.name: p.stat().st_mtime_ns for p in (micro_run.out / "done").iterdir()}
    Pipeline(micro_run.cfg).run()
    after = {p.name: p.stat().st_mtime_ns for p in (micro_run.out / "done").iterdir()}
    assert before == after
