"""Gym env: registration, check_env, determinism, action validation, termination, info, rendering."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from lerobot_lhi.env import GYM_ID
from lerobot_lhi.env.gym_env import TASK, V_MAX_MM_S, WireInsertionEnv, validate_action
from lerobot_lhi.scene.world import P_END_M


@pytest.fixture(scope="module")
def env():
    e = gym.make(GYM_ID)
    yield e
    e.close()


def test_registered_and_env_checker(env):
    assert env.spec.max_episode_steps == 200
    assert env.metadata["render_fps"] == 20
    assert env.unwrapped.task == TASK and env.unwrapped.task_description == TASK
    with pytest.warns(UserWarning):  # only gymnasium's "use a normalised action space" advice
        check_env(env.unwrapped, skip_render_check=False)


def test_observation_layout(env):
    obs, info = env.reset(seed=0)
    assert set(obs["pixels"]) == {"left", "right", "left_ref", "right_ref"}
    for img in obs["pixels"].values():
        assert img.shape == (128, 128, 3) and img.dtype == np.uint8  # the paper's 128² per eye by default
    assert obs["agent_pos"].dtype == np.float32 and obs["agent_pos"].shape == (3,)
    assert set(info) >= {"is_success", "outside_hole", "wire_bent", "failure"}
    assert env.render().shape == (128, 256, 3)
    e2 = WireInsertionEnv(reference_images=False, image_size=32)
    obs2, _ = e2.reset(seed=0)
    assert set(obs2["pixels"]) == {"left", "right"} and obs2["pixels"]["left"].shape == (32, 32, 3)


def test_same_seed_same_observations(env):
    def roll(seed):
        obs, _ = env.reset(seed=seed)
        out = [obs]
        for _ in range(5):
            out.append(env.step(np.array([10.0, 1.0, -1.0]))[0])
        return out

    a, b, c = roll(5), roll(5), roll(6)
    for oa, ob in zip(a, b, strict=True):
        np.testing.assert_array_equal(oa["agent_pos"], ob["agent_pos"])
        for k in oa["pixels"]:
            np.testing.assert_array_equal(oa["pixels"][k], ob["pixels"][k])
    assert not np.array_equal(a[0]["agent_pos"], c[0]["agent_pos"])


def test_the_eyes_see_the_same_frames_with_or_without_the_no_wire_pair():
    """A recording without the no-wire cameras stores the very left/right frames of one with them (their sensor
    noise is drawn, and dropped, all the same)."""
    frames = {}
    for refs in (True, False):
        e = WireInsertionEnv(reference_images=refs)
        obs, _ = e.reset(seed=3)
        frames[refs] = [obs["pixels"]] + [e.step(np.array([10.0, 1.0, -1.0]))[0]["pixels"] for _ in range(2)]
        e.close()
    for a, b in zip(frames[True], frames[False], strict=True):
        assert set(a) - set(b) == {"left_ref", "right_ref"}
        for k in b:
            np.testing.assert_array_equal(a[k], b[k])


@pytest.mark.parametrize("bad", [[np.nan, 0, 0], [0, np.inf, 0], [0, 0, -np.inf]])
def test_non_finite_action_raises_before_physics(bad):
    e = WireInsertionEnv(render_images=False)
    e.reset(seed=0)
    before = e.world.data.time, e.world.gripper_pos()
    with pytest.raises(ValueError, match="NaN or inf"):
        e.step(np.array(bad))
    assert e.world.data.time == before[0] and np.array_equal(e.world.gripper_pos(), before[1])
    with pytest.raises(ValueError, match="shape"):
        e.step(np.zeros(4))


def test_velocity_is_clipped():
    np.testing.assert_array_equal(validate_action([100.0, -100.0, 3.0]), [V_MAX_MM_S, -V_MAX_MM_S, 3.0])
    e = WireInsertionEnv(render_images=False)
    obs, _ = e.reset(seed=0)
    obs2 = e.step(np.array([1000.0, 0.0, 0.0]))[0]
    # mm per step
    assert obs2["agent_pos"][0] - obs["agent_pos"][0] == pytest.approx(V_MAX_MM_S / 20, abs=1e-3)


def test_episode_ends_at_p_end_and_timeout():
    e = gym.make(GYM_ID, render_images=False, max_episode_steps=30)
    obs, _ = e.reset(
        seed=0,
        options=dict(
            theta_deg=0.0,
            grasp_offset_mm=(0.0, 0.0),
            start_mm=(-50.5, 0.0, 0.0),
            # a straight wire (3 µm of pre-bend) held square in the fingers
            tilt_deg=(0.0, 0.0),
            reach_mm=0.0,
            block_offset_mm=(0.0, 0.0, 0.0),
            tip_load_n=(0.0, 0.003, 0.0),
        ),
    )
    term = trunc = False
    while not (term or trunc):
        # the loop condition of Algorithms 1-3 (float32 obs)
        assert obs["agent_pos"][0] < P_END_M * 1e3 + 1e-3
        obs, reward, term, trunc, info = e.step(np.array([20.0, 0, 0]))
    assert term and obs["agent_pos"][0] >= P_END_M * 1e3
    assert info["is_success"] and info["failure"] is None and reward == 1.0  # straight into the centred hole
    e.reset(seed=0)
    for _ in range(30):
        _, _, term, trunc, info = e.step(np.zeros(3))
    assert trunc and not term and info["failure"] == "timeout" and not info["is_success"]


def test_one_time_limit_the_wrappers():
    """The bare env never truncates (gymnasium's MuJoCo envs leave it to the TimeLimit); gym.make's TimeLimit ends the
    episode and EpisodeOutcome, right after it, names the timeout."""
    from gymnasium.wrappers import TimeLimit

    from lerobot_lhi.env.wrappers import EpisodeOutcome

    bare = WireInsertionEnv(render_images=False)
    bare.reset(seed=0)
    assert not any(bare.step(np.zeros(3))[3] for _ in range(250))  # past MAX_EPISODE_STEPS = 200
    bare.close()
    env = gym.make(GYM_ID, render_images=False, max_episode_steps=7)
    assert isinstance(env, EpisodeOutcome) and isinstance(env.env, TimeLimit)
    env.reset(seed=0)
    truncs = [env.step(np.zeros(3))[3] for _ in range(7)]
    assert truncs == [False] * 6 + [True]
    env.close()
