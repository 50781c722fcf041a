"""The contract every layer imports: dependency-free, and the one source of the failure reasons the env reports."""

import json
import subprocess
import sys

import numpy as np

from lerobot_lhi import contract
from lerobot_lhi.contract import Failure


def test_contract_imports_nothing_heavy():
    code = (
        "import sys, lerobot_lhi.contract; "
        "print(sorted(m for m in ('mujoco', 'torch', 'lerobot', 'numpy', 'gymnasium') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.strip() == "[]"


def test_failures_are_strings_for_json_and_comparisons():
    assert Failure.OUTSIDE_HOLE == "outside_hole" and "timeout" in set(Failure)
    assert json.loads(json.dumps({"failure": Failure.WIRE_BENT, Failure.TIMEOUT: 1})) == {
        "failure": "wire_bent",
        "timeout": 1,
    }
    assert f"{Failure.PENETRATION}" == "penetration"


def test_report_columns_are_the_contract_failures():
    from lerobot_lhi.experiments import stats

    assert tuple(Failure) == stats.FAILURES
    counts = stats.breakdown(
        stats.EvalResult("p", "curtain", [False, False], failures=["timeout", "wire_bent"])
    )
    assert list(counts["failures"]) == list(Failure) and counts["failures"]["timeout"] == 1


def test_scene_reports_contract_failures_at_the_end():
    """final_failure's three reasons without physics: a tip past the face beside the block, one short of the face
    (it never got through: bent on the face), one in the plate's hole short of the chamber."""
    from lerobot_lhi.scene.outcome import OutcomeMonitor, final_failure

    tips = {
        Failure.OUTSIDE_HOLE: [1e-3, 6e-3, 0.0],
        Failure.WIRE_BENT: [-3e-3, 0.0, 0.0],
        Failure.NOT_INSERTED: [1e-3, 0.0, 0.0],
    }
    for reason, tip in tips.items():
        got = final_failure(np.array(tip), OutcomeMonitor())
        assert type(got) is Failure and got == reason
    assert final_failure(np.array([4e-3, -1e-3, 0.0]), OutcomeMonitor()) is None  # in the chamber: success


def test_unstable_guard_is_a_contract_failure():
    from lerobot_lhi.scene.outcome import OutcomeMonitor

    monitor = OutcomeMonitor()
    # non-finite vertices: before any contact
    monitor.update(None, None, np.full((4, 3), np.nan), np.zeros(3), 0.0)
    assert type(monitor.guard) is Failure and monitor.guard == Failure.UNSTABLE


def test_env_timeout_is_the_contract_failure():
    import gymnasium as gym

    from lerobot_lhi.env import GYM_ID

    env = gym.make(GYM_ID, render_images=False, max_episode_steps=1)
    env.reset(seed=0)
    _, _, _, truncated, info = env.step(np.zeros(3, np.float32))
    assert truncated and type(info["failure"]) is Failure and info["failure"] == Failure.TIMEOUT
    env.close()


def test_keys_match_lerobot_names():
    from lerobot.utils.constants import ACTION, OBS_IMAGES, OBS_STATE

    assert (contract.IMAGE_PREFIX, contract.STATE, contract.ACTION) == (OBS_IMAGES + ".", OBS_STATE, ACTION)


def test_gym_id_is_the_env_configs():
    from lerobot_lhi.env.lerobot_env import WireInsertionEnvConfig

    cfg = WireInsertionEnvConfig()
    assert cfg.gym_id == contract.GYM_ID and cfg.fps == contract.CONTROL_HZ


def test_condition_names_are_the_scenes():
    from lerobot_lhi.contract import CONDITION_NAMES, ROOM_LIGHTING
    from lerobot_lhi.scene import world

    assert tuple(world.CONDITIONS) == CONDITION_NAMES
    assert set(ROOM_LIGHTING) < set(world.LIGHTING)
