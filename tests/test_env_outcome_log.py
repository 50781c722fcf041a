"""The per-episode outcome log that evaluations use for their failure breakdown."""

import json

import numpy as np

from lerobot_lhi.env.gym_env import WireInsertionEnv
from lerobot_lhi.operators.oracle import OracleOperator
from lerobot_lhi.operators.rollout import run_episode


def test_oracle_episode_is_logged_as_success(tmp_path):
    log = tmp_path / "outcomes.jsonl"
    env = WireInsertionEnv(render_images=False, reference_images=False, outcome_log=str(log))
    summary = run_episode(env, OracleOperator(), seed=3)
    env.close()
    (record,) = [json.loads(line) for line in log.read_text().splitlines()]
    assert record["seed"] == 3 and record["success"] == summary["success"] is True
    assert record["failure"] is None and record["pullbacks"] == 0 and record["steps"] == summary["steps"]


def test_pullbacks_count_runs_of_retreat_and_timeout_is_logged(tmp_path):
    log = tmp_path / "outcomes.jsonl"
    env = WireInsertionEnv(render_images=False, reference_images=False, outcome_log=str(log), timeout_steps=12)
    env.reset(seed=0)
    commands = [[5, 0, 0]] * 3 + [[-10, 0, 0]] * 2 + [[0, 0, 0]] + [[-10, 0, 0]] * 3 + [[0, 0, 0]] * 3
    for i, v in enumerate(commands):
        *_, terminated, truncated, info = env.step(np.array(v, np.float32))
        assert not terminated
    assert truncated and info["pullbacks"] == 2
    env.close()
    (record,) = [json.loads(line) for line in log.read_text().splitlines()]
    assert record == {**record, "success": False, "failure": "timeout", "pullbacks": 2, "steps": 12}


def test_step_log_has_the_reset_and_every_step(tmp_path):
    log = tmp_path / "steps.jsonl"
    env = WireInsertionEnv(render_images=False, reference_images=False, step_log=str(log), timeout_steps=5)
    env.reset(seed=4)
    start = env.scene_state()
    for _ in range(5):
        env.step(np.array([-10, 0, 0], np.float32))
    end = env.scene_state()
    env.close()
    records = [json.loads(line) for line in log.read_text().splitlines()]
    assert [r["t"] for r in records] == [0, 1, 2, 3, 4, 5] and {r["seed"] for r in records} == {4}
    assert records[0]["action"] is None and records[1]["action"] == [-10, 0, 0]
    assert np.allclose(records[0]["tip_block_mm"], start.tip_in_block, atol=1e-3)
    assert np.allclose(records[-1]["gripper_mm"], end.gripper_pos, atol=1e-3)
    # 5 steps of -10 mm/s at 20 Hz: the gripper went back 2.5 mm
    assert np.isclose(records[0]["gripper_mm"][0] - records[-1]["gripper_mm"][0], 2.5, atol=1e-3)
