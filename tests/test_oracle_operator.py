"""Oracle operator: success on a sample, human-like mode, blind failures, LHI watch mode."""

import numpy as np
import pytest

from lerobot_lhi.env.gym_env import WireInsertionEnv
from lerobot_lhi.operators.base import OperatorCommand
from lerobot_lhi.operators.oracle import OracleOperator
from lerobot_lhi.operators.rollout import run_episode


def test_oracle_succeeds_on_a_sample():
    env = WireInsertionEnv(render_images=False, lighting="mixed")
    results = [run_episode(env, OracleOperator(), seed=s) for s in range(10)]
    assert all(r["success"] for r in results), results
    assert all(r["intervention_steps"] == 0 for r in results)


def test_human_like_mode_differs_and_succeeds():
    env = WireInsertionEnv(render_images=False)
    human, exact = OracleOperator(human_like=True), OracleOperator()
    results = [run_episode(env, human, seed=s) for s in range(6)]
    assert sum(r["success"] for r in results) >= 5
    obs, _ = env.reset(seed=1)
    human.reset(1)
    exact.reset(1)
    a, b = human.act(obs, env.scene_state()), exact.act(obs, env.scene_state())
    assert isinstance(a, OperatorCommand) and a.velocity.dtype == np.float32
    assert not np.allclose(a.velocity, b.velocity)


def test_blind_oracle_fails_with_both_patterns():
    env = WireInsertionEnv(render_images=False)
    failures = {run_episode(env, OracleOperator(blind=True), seed=s)["failure"] for s in range(12)}
    assert {"outside_hole", "wire_bent"} <= failures


@pytest.mark.parametrize("human_like", [False, True])
def test_watch_mode_intervenes_pulls_back_and_releases(human_like):
    """A blind 'weak policy' drives; the watching oracle presses, pulls back, and releases when safe."""
    env = WireInsertionEnv(render_images=False)
    weak, watch = OracleOperator(blind=True), OracleOperator(watch=True, human_like=human_like)
    obs, _ = env.reset(
        seed=0, options=dict(theta_deg=10.0, grasp_offset_mm=(2.5, 2.0), start_mm=(-50.5, 0, 0))
    )
    weak.reset(0)
    watch.reset(0)
    pressed, released, pulled_back = [], False, False
    for _ in range(80):
        s = env.scene_state()
        w, o = weak.act(obs, s), watch.act(obs, s)
        if o.intervention:
            pulled_back |= bool(o.velocity[0] < 0)
        released |= bool(pressed and pressed[-1] and not o.intervention)
        pressed.append(o.intervention)
        obs, _, term, trunc, info = env.step(o.velocity if o.intervention else w.velocity)
        assert not info["ever_outside_hole"]  # it pressed before the wire got past the face
        if term or trunc:
            break
    assert any(pressed) and pulled_back and released


def test_watch_mode_reports_insertion_command_when_not_pressed():
    env = WireInsertionEnv(render_images=False)
    obs, _ = env.reset(seed=2)
    watch, manual = OracleOperator(watch=True), OracleOperator()
    watch.reset(2)
    manual.reset(2)
    a, b = watch.act(obs, env.scene_state()), manual.act(obs, env.scene_state())
    assert not a.intervention and np.allclose(a.velocity, b.velocity)


def test_aim_error_gives_a_mixed_weak_stand_in():
    env = WireInsertionEnv(render_images=False)
    results = [run_episode(env, OracleOperator(aim_error_mm=1.0), seed=s)["success"] for s in range(12)]
    assert 0 < sum(results) < len(results)
