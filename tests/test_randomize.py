"""Training for robustness: ``randomize`` draws the named factors per episode at training ranges (levels 0 .. 2,
never the evaluation's top level), seeded per episode, and passes through the recording's and LeRobot's env flags."""

import dataclasses
import json

import gymnasium as gym
import numpy as np
import pytest

from lerobot_lhi.contract import PERTURBATIONS
from lerobot_lhi.env import GYM_ID
from lerobot_lhi.errors import UserError
from lerobot_lhi.scene import perturbations as P
from lerobot_lhi.scene.world import EpisodeParams

SMALL = dict(image_size=32, render_size=64)


def draws(factor: str, seeds=range(300)) -> list[P.Perturbation]:
    """``randomize``'s draws of ``factor`` for many seeds, without an env (the distractors need an episode's hole)."""
    params = EpisodeParams.sample(np.random.default_rng(0))
    return [P.sample_training(factor, P.training_rng(s, factor), params) for s in seeds]


def test_same_seed_same_episode_and_the_episode_is_the_nominal_one():
    a = gym.make(GYM_ID, randomize="camera_pose,appearance", **SMALL)
    b = gym.make(GYM_ID, randomize=("camera_pose", "appearance"), **SMALL)
    nominal = gym.make(GYM_ID, **SMALL)
    obs_a, info_a = a.reset(seed=7)
    a.reset(seed=3)  # another episode between: the draws are the seed's, not the stream's
    obs_a, info_a = a.reset(seed=7)
    obs_b, info_b = b.reset(seed=7)
    assert info_a["randomized"] == info_b["randomized"]
    for key in obs_a["pixels"]:
        np.testing.assert_array_equal(obs_a["pixels"][key], obs_b["pixels"][key])
    nominal.reset(seed=7)
    got, want = a.unwrapped.world.params, nominal.unwrapped.world.params
    for f in dataclasses.fields(EpisodeParams):
        if f.name != "randomized":
            assert np.array_equal(getattr(got, f.name), getattr(want, f.name)), f.name
    for env in (a, b, nominal):
        env.close()


def test_factors_vary_across_seeds_and_several_apply_at_once():
    env = gym.make(GYM_ID, randomize="camera_pose,appearance", render_images=False)
    nominal = gym.make(GYM_ID, render_images=False)
    nominal.reset(seed=0)
    cam0 = nominal.unwrapped.world.model.cam_pos.copy()
    tex0 = nominal.unwrapped.world.model.tex_data.copy()
    levels, shifts, both = set(), set(), 0
    for seed in range(12):
        _, info = env.reset(seed=seed)
        drawn = {d["factor"]: d for d in info["randomized"]}
        assert set(drawn) == {"camera_pose", "appearance"}
        levels.add(drawn["camera_pose"]["level"])
        shifts.add(tuple(drawn["camera_pose"].get("shift_mm", ())))
        m = env.unwrapped.world.model
        moved = not np.array_equal(m.cam_pos, cam0)
        retextured = not np.array_equal(m.tex_data, tex0)
        assert moved == (drawn["camera_pose"]["level"] > 0)
        assert retextured == (drawn["appearance"]["level"] > 0)
        both += moved and retextured
    assert levels == set(P.TRAIN_LEVELS) and len(shifts) >= 8 and both >= 1
    env.close()
    nominal.close()


@pytest.mark.parametrize("factor", PERTURBATIONS)
def test_training_ranges_stop_below_the_top_level(factor):
    got = draws(factor)
    assert {d.level for d in got} == set(P.TRAIN_LEVELS)  # 0, 1 and 2 all drawn; 3 never
    v = [d.values for d in got if d.active]
    top, train = P.TOP_LEVEL, P.TRAIN_LEVELS[-1]
    if factor == "camera_pose":
        shift = np.abs([x["shift_mm"] for x in v])
        assert shift.max() <= P.CAMERA_SHIFT_MM[train] < P.CAMERA_SHIFT_MM[top]
        assert np.abs([x["turn_deg"] for x in v]).max() <= P.CAMERA_TURN_DEG[train]
    elif factor == "lighting":
        assert max(abs(x["key_azimuth_deg"]) for x in v) <= P.KEY_AZIMUTH_DEG[train] < P.KEY_AZIMUTH_DEG[top]
        gain = np.log([x["intensity"] for x in v])
        assert np.abs(gain).max() <= np.log1p(P.LIGHT_INTENSITY[train]) + 1e-12
    elif factor == "distractors":
        assert max(len(x["parts_mm_deg"]) for x in v) == P.DISTRACTOR_COUNT[train] < P.DISTRACTOR_COUNT[top]
    elif factor == "appearance":
        rgb = np.abs(np.array([x["bench_rgb"] + x["block_rgb"] for x in v]) - 1.0)
        assert rgb.max() <= P.MATERIAL_COLOUR[train] + 1e-12
    else:
        assert max(x["blur_sigma_px"] for x in v) <= P.BLUR_SIGMA_PX[train][1] < P.BLUR_SIGMA_PX[top][0]
        assert min(x["jpeg_quality"] for x in v) >= P.JPEG_QUALITY[train][0] > P.JPEG_QUALITY[top][1]


def test_training_draws_are_not_the_evaluations_of_the_same_seed():
    params = EpisodeParams.sample(np.random.default_rng(0))
    for seed in range(20):
        train = P.sample_training("camera_pose", P.training_rng(seed, "camera_pose"), params)
        if train.level:
            ev = P.sample("camera_pose", train.level, P.factor_rng(seed, "camera_pose"), params)
            assert train.values["shift_mm"] != ev.values["shift_mm"]


@pytest.mark.parametrize(
    "kwargs, named",
    [
        (dict(randomize="nosuch"), "randomize"),
        (dict(randomize="camera_pose,light"), "randomize"),
        (dict(randomize=3), "randomize"),
        (dict(randomize="lighting", perturbation="lighting"), "randomize"),  # one factor two ways
    ],
)
def test_bad_randomize_is_a_named_error(kwargs, named):
    from lerobot_lhi.env.lerobot_env import WireInsertionEnvConfig
    from lerobot_lhi.recording.record import EnvOptions

    with pytest.raises(UserError, match=rf"^{named}: got"):
        gym.make(GYM_ID, render_images=False, **kwargs)
    if isinstance(kwargs["randomize"], str) and "perturbation" not in kwargs:
        with pytest.raises(UserError, match=rf"^--env\.{named}: got"):
            WireInsertionEnvConfig(**kwargs)
        with pytest.raises(UserError, match=rf"^--env\.{named}: got"):
            EnvOptions(**kwargs)


def test_record_and_lerobot_env_flags_pass_randomize_through(tmp_path):
    from lerobot_lhi.env.lerobot_env import WireInsertionEnvConfig
    from lerobot_lhi.recording.record import EnvOptions, RecordConfig
    from lerobot_lhi.recording.sources import make_env

    env = make_env(RecordConfig(env=EnvOptions(image_size=32, randomize="lighting, camera_pose")))
    assert env.unwrapped.randomize == ("lighting", "camera_pose")
    env.close()
    log = tmp_path / "outcomes.jsonl"
    cfg = WireInsertionEnvConfig(randomize="lighting", outcome_log=str(log), episode_length=1, **SMALL)
    assert (
        cfg.gym_kwargs["randomize"] == "lighting" and WireInsertionEnvConfig(randomize="").randomize is None
    )
    env = cfg.make_env()
    env.reset(seed=5)
    env.step(np.zeros(3, np.float32))
    env.close()
    (record,) = [json.loads(line) for line in log.read_text().splitlines()]
    assert [r["factor"] for r in record["randomized"]] == ["lighting"]


def test_timeout_steps_is_gone():
    with pytest.raises(TypeError, match="timeout_steps"):
        gym.make(GYM_ID, render_images=False, timeout_steps=5)
