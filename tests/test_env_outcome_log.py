"""The per-episode outcome log that evaluations use for their failure breakdown: EpisodeOutcome, after the TimeLimit,
as lerobot-eval's --env.outcome_log builds it."""

import json

import numpy as np

from lerobot_lhi.env.lerobot_env import WireInsertionEnvConfig
from lerobot_lhi.operators.oracle import OracleOperator
from lerobot_lhi.operators.rollout import run_episode

# what the reproduction's report reads, in the order it has always been written
KEYS = [
    "seed",
    "success",
    "failure",
    "pullbacks",
    "steps",
    "lighting",
    "condition",
    "ever_outside_hole",
    "ever_wire_bent",
]


def _env(log, **kw):
    cfg = WireInsertionEnvConfig(reference_images=False, outcome_log=str(log), **kw)
    return cfg, cfg.make_env()


def test_oracle_episode_is_logged_as_success(tmp_path):
    log = tmp_path / "outcomes.jsonl"
    _, env = _env(log, image_size=32)
    summary = run_episode(env, OracleOperator(), seed=3)
    env.close()
    (record,) = [json.loads(line) for line in log.read_text().splitlines()]
    assert list(record) == KEYS and record["condition"] == "lab" and record["lighting"] == "curtain"
    assert record["seed"] == 3 and record["success"] == summary["success"] is True
    assert record["failure"] is None and record["pullbacks"] == 0 and record["steps"] == summary["steps"]


def test_pullbacks_count_runs_of_retreat_and_timeout_is_logged(tmp_path):
    log = tmp_path / "outcomes.jsonl"
    _, env = _env(log, image_size=32, episode_length=12)
    env.reset(seed=0)
    commands = [[5, 0, 0]] * 3 + [[-10, 0, 0]] * 2 + [[0, 0, 0]] + [[-10, 0, 0]] * 3 + [[0, 0, 0]] * 3
    for v in commands:
        *_, terminated, truncated, info = env.step(np.array(v, np.float32))
        assert not terminated
    assert truncated and info["pullbacks"] == 2 and info["failure"] == "timeout"
    env.close()
    (record,) = [json.loads(line) for line in log.read_text().splitlines()]
    assert record == {**record, "success": False, "failure": "timeout", "pullbacks": 2, "steps": 12}


def test_lerobot_eval_envs_log_every_episode(tmp_path):
    """create_envs (what lerobot-eval calls): each env of the vector env logs, through LeRobot's autoreset."""
    log = tmp_path / "outcomes.jsonl"
    cfg, _ = _env(log, image_size=32, episode_length=3)
    vec = cfg.create_envs(n_envs=2)["wire_insertion"][0]
    vec.reset(seed=[5, 6])
    for _ in range(3):
        vec.step(np.zeros((2, 3), np.float32))
    vec.close()
    records = [json.loads(line) for line in log.read_text().splitlines()]
    assert sorted(r["seed"] for r in records) == [5, 6] and {r["failure"] for r in records} == {"timeout"}


def test_step_log_has_the_reset_and_every_step(tmp_path):
    log = tmp_path / "steps.jsonl"
    cfg = WireInsertionEnvConfig(reference_images=False, image_size=32, episode_length=5, step_log=str(log))
    env = cfg.make_env()
    env.reset(seed=4)
    start = env.unwrapped.scene_state()
    for _ in range(5):
        env.step(np.array([-10, 0, 0], np.float32))
    end = env.unwrapped.scene_state()
    env.close()
    records = [json.loads(line) for line in log.read_text().splitlines()]
    assert [r["t"] for r in records] == [0, 1, 2, 3, 4, 5] and {r["seed"] for r in records} == {4}
    assert records[0]["action"] is None and records[1]["action"] == [-10, 0, 0]
    assert np.allclose(records[0]["tip_block_mm"], start.tip_in_block, atol=1e-3)
    assert np.allclose(records[-1]["gripper_mm"], end.gripper_pos, atol=1e-3)
    # 5 steps of -10 mm/s at 20 Hz: the gripper went back 2.5 mm
    assert np.isclose(records[0]["gripper_mm"][0] - records[-1]["gripper_mm"][0], 2.5, atol=1e-3)
