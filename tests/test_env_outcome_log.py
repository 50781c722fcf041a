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
