"""The closed-loop diagnosis of Algorithm 3 on small hand-made lerobot-eval outputs (trace, outcomes, step log)."""

import json

import numpy as np
import pytest

from lerobot_lhi.errors import UserError
from lerobot_lhi.experiments import diagnose as dg


def write_eval(folder, episodes):
    """episodes: (seed, success, failure, pullbacks, p list, triggered steps, recovery steps, tips per t or None)."""
    folder.mkdir(parents=True, exist_ok=True)
    with (
        open(folder / "trace.jsonl", "w") as tr,
        open(folder / "outcomes.jsonl", "w") as oc,
        open(folder / "steps.jsonl", "w") as st,
    ):
        for i, (seed, success, failure, pullbacks, ps, fired, rec, tips) in enumerate(episodes):
            for t, p in enumerate(ps):
                tr.write(
                    json.dumps(
                        {
                            "episode": i,
                            "t": t,
                            "p": [p],
                            "k": [0],
                            "k_left": [0],
                            "o_step": [3.0],
                            "triggered": [t in fired],
                            "recovery": [t in rec],
                        }
                    )
                    + "\n"
                )
                if tips is not None:
                    st.write(
                        json.dumps(
                            {
                                "seed": seed,
                                "t": t,
                                "tip_block_mm": tips[t],
                                "bend_deg": 1.0,
                                "face_force_n": 0.5 * t,
                            }
                        )
                        + "\n"
                    )
            oc.write(
                json.dumps({"seed": seed, "success": success, "failure": failure, "pullbacks": pullbacks})
                + "\n"
            )
        # an unseeded autoreset episode: ignored
        oc.write(json.dumps({"seed": None, "success": False}) + "\n")
    return folder


def tips(n, x0=-12.0):
    return [[x0 + t, 0.5, 1.0 + 0.1 * t] for t in range(n)]


@pytest.fixture
def run(tmp_path):
    model = write_eval(
        tmp_path / "sub",
        [
            # stage 1 inserts seed 1; here it fires at t1 (p .9), pulls back t1-t2, fires again at t4: a loop
            (1, False, "timeout", 3, [0.1, 0.9, 0.2, 0.1, 0.8, 0.3], {1, 4}, {1, 2, 4, 5}, tips(6)),
            # stage 1 fails seed 2; here a recovery at t3-t4 saves it
            (2, True, None, 1, [0.1, 0.2, 0.3, 0.7, 0.4, 0.1], {3}, {3, 4}, tips(6, -10.0)),
        ],
    )
    stage1 = write_eval(
        tmp_path / "s1",
        [
            (1, True, None, 0, [0.0], set(), set(), None),
            (2, False, "outside_hole", 0, [0.0], set(), set(), None),
        ],
    )
    return model, stage1


def test_closed_loop_table_counts_false_triggers_saves_and_loops(run):
    model, stage1 = run
    eps = dg.load_episodes(model)
    assert [ep.seed for ep in eps] == [1, 2] and eps[0].segments == [(1, 3), (4, 6)]
    s1 = {o["seed"]: o["success"] for o in dg.outcomes(stage1)}
    d = dg.diagnose(eps, s1, threshold=0.5, starts=np.array([[-14.0, -1.0, -1.0], [-11.0, 1.0, 2.0]]))
    assert d["successes"] == 1 and d["trigger_loops"] == 1 and d["triggers_per_episode"] == 1.5
    assert (d["false_triggers"], d["saves"], d["ruined"], d["stage1_successes"]) == (1, 1, 1, 1)
    # seed 1's frames decided on with k = 0: t0 (.1), t1 (.9, fired), t3 (.1), t4 (.8, fired)
    assert d["frame_fp_rate"] == 0.5 and d["frames_of_inserted_episodes"] == 4
    (first,) = d["false_trigger_at"]
    assert first["t"] == 1 and first["tip_block_mm"] == [-11.0, 0.5, 1.1] and first["face_force_n"] == 0.5
    # seed 1: recovery 1-3 -> re-triggered at t4 (1 step later), recovery 4-6 ends past the log (no state);
    # seed 2: recovery 3-5 -> inserted
    assert d["recoveries"] == 3 and d["retry_outcomes"] == {"inserted": 1, "re-triggered": 1, "timeout": 1}
    assert d["steps_to_next_trigger"]["median"] == 1
    assert d["recovery_end_tip_mm"]["x"]["n"] == 2  # states at t3 (seed 1) and t5 (seed 2)
    # ends at x = -9 and -5: in front of the manual starts' x range, so outside their box
    assert d["recovery_ends_inside_manual_start_box"] == "0/2"
    assert d["recovery_end_x_ahead_of_manual_starts_mm"]["min"] == 2.0


def test_passive_sweep_counts_rules_that_would_fire(tmp_path):
    folder = write_eval(
        tmp_path / "passive",
        [
            (1, True, None, 0, [0.6, 0.6, 0.1, 0.95], set(), set(), None),
            (2, False, "outside_hole", 0, [0.1, 0.75, 0.75, 0.75], set(), set(), None),
        ],
    )
    rows = {
        (r["threshold"], r["min_frames"]): r
        for r in dg.passive_sweep(dg.load_episodes(folder), (0.5, 0.7), (1, 2, 3))
    }
    assert rows[0.5, 2]["fires_in_inserted"] == "1/1" and rows[0.5, 3]["fires_in_inserted"] == "0/1"
    assert rows[0.7, 1]["fires_in_inserted"] == "1/1" and rows[0.7, 2]["fires_in_inserted"] == "0/1"
    assert rows[0.7, 3]["fires_in_failed"] == "1/1" and rows[0.5, 1]["frame_fp_rate"] == 0.75


def test_passive_sweep_refuses_a_run_that_fired(run):
    with pytest.raises(UserError, match="trigger_min_frames=100000"):
        dg.passive_sweep(dg.load_episodes(run[0]))


def test_trace_and_outcomes_of_different_runs_are_named(run, tmp_path):
    model, _ = run
    with open(model / "outcomes.jsonl", "a") as f:
        f.write(json.dumps({"seed": 3, "success": True}) + "\n")
    with pytest.raises(UserError, match="2 episodes, the outcome log 3"):
        dg.load_episodes(model)


def test_cli_writes_table_json_and_figure(run, tmp_path):
    model, stage1 = run
    out = tmp_path / "diag"
    result = dg.main([f"sub={model}:{stage1}", f"--out={out}"])
    assert result["sub"]["false_triggers"] == 1
    assert json.loads((out / "diagnosis.json").read_text())["sub"]["saves"] == 1
    assert "| false_triggers | 1 |" in (out / "diagnosis.md").read_text()
    assert (out / "closed_loop_sub.png").stat().st_size > 0
    with pytest.raises(UserError, match="NAME=EVAL_DIR"):
        dg.main(["sub", f"--out={out}"])
