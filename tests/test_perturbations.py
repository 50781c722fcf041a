"""Perturbation factors: each changes what it names and nothing else, levels rise in effect, a seed and a level are
one episode, level 0 is the nominal scene bit for bit, a bad factor or level is one named error."""

import dataclasses
import json

import gymnasium as gym
import numpy as np
import pytest

from lerobot_lhi.contract import PERTURBATIONS
from lerobot_lhi.env import GYM_ID
from lerobot_lhi.errors import UserError
from lerobot_lhi.scene import perturbations
from lerobot_lhi.scene.world import EpisodeParams

SMALL = dict(image_size=32, render_size=64)  # fast: the factors act at render size, the checks need no detail
SEEDS = (0, 1, 2)
ACTION = np.array([10.0, 1.0, -1.0])


def make(factor=None, level=None, **kw):
    return gym.make(GYM_ID, perturbation=factor, perturbation_level=level, **{**SMALL, **kw})


def episode(env, seed, steps=2):
    """Observations (reset + ``steps``), the reset's info, the scene states and the model's factor-facing arrays."""
    obs, info = env.reset(seed=seed)
    frames, states = [obs], [env.unwrapped.scene_state()]
    model = snapshot(env.unwrapped.world)
    for _ in range(steps):
        frames.append(env.step(ACTION)[0])
        states.append(env.unwrapped.scene_state())
    return frames, info, states, model


def snapshot(world) -> dict:
    """What each scene factor may move, read off the MuJoCo model, by factor."""
    m = world.model
    return {
        "camera_pose": np.concatenate([m.cam_pos.ravel(), m.cam_quat.ravel(), m.cam_intrinsic.ravel()]),
        "lighting": np.concatenate(
            [m.light_dir.ravel(), m.light_diffuse.ravel(), m.light_ambient.ravel(), m.light_specular.ravel()]
            + [m.vis.headlight.ambient, m.vis.headlight.diffuse]
        ),
        "distractors": np.concatenate([m.geom_pos.ravel(), m.geom_quat.ravel()]),
        "appearance": np.concatenate([m.tex_data.astype(float), m.mat_texrepeat.ravel(), m.mat_rgba.ravel()]),
    }


def pixels(frames, key="left"):
    return np.stack([f["pixels"][key] for f in frames]).astype(np.float32)


@pytest.fixture(scope="module")
def nominal():
    env = make()
    runs = {s: episode(env, s) for s in SEEDS}
    env.close()
    return runs


@pytest.mark.parametrize("factor", PERTURBATIONS)
def test_level_zero_is_the_nominal_scene(factor, nominal):
    """Bit for bit: the eyes, the no-wire pair and the gripper of perturbation=None, and nothing drawn."""
    env = make(factor, 0)
    frames, info, _, _ = episode(env, SEEDS[0])
    env.close()
    for got, want in zip(frames, nominal[SEEDS[0]][0], strict=True):
        np.testing.assert_array_equal(got["agent_pos"], want["agent_pos"])
        for key in want["pixels"]:
            np.testing.assert_array_equal(got["pixels"][key], want["pixels"][key])
    assert info["perturbation"] == {"factor": factor, "level": 0}


@pytest.mark.parametrize("factor", PERTURBATIONS)
def test_each_factor_changes_what_it_names_and_nothing_else(factor, nominal):
    env = make(factor, 2)
    seed = SEEDS[1]
    frames, info, states, model = episode(env, seed)
    params = env.unwrapped.world.params
    env.close()
    n_frames, _, n_states, n_model = nominal[seed]
    # the episode's own draws are the nominal ones: the hole, the wire's posture, the start, the light preset, ...
    nominal_env = make()
    nominal_env.reset(seed=seed)
    want = nominal_env.unwrapped.world.params
    nominal_env.close()
    for f in dataclasses.fields(EpisodeParams):
        if f.name != "perturbation":
            assert np.array_equal(getattr(params, f.name), getattr(want, f.name)), f.name
    assert params.perturbation.factor == factor and params.perturbation.level == 2
    # ... and so is the physics, step by step
    for got, ref in zip(states, n_states, strict=True):
        for name in ("gripper_pos", "tip_pos", "hole_pos", "tip_in_block"):
            np.testing.assert_array_equal(getattr(got, name), getattr(ref, name))
    for got, ref in zip(frames, n_frames, strict=True):
        np.testing.assert_array_equal(got["agent_pos"], ref["agent_pos"])
    # the model changes where the factor says, nowhere else (image_corruption changes no model array)
    for group in model:
        assert np.array_equal(model[group], n_model[group]) != (group == factor), group
    # and the images differ, in both eyes and in the no-wire pair
    for key in ("left", "right", "left_ref", "right_ref"):
        assert not np.array_equal(pixels(frames, key), pixels(n_frames, key)), key
    assert info["perturbation"]["factor"] == factor and info["perturbation"]["level"] == 2
    json.dumps(info["perturbation"])  # the drawn values are plain numbers (logs, eval files)


@pytest.mark.parametrize("factor", PERTURBATIONS)
def test_levels_rise_in_effect(factor, nominal):
    """Mean absolute pixel difference from the nominal frames (both eyes, the seeds pooled) rises with the level."""
    effect = []
    for level in (1, 2, 3):
        env = make(factor, level)
        diffs = []
        for seed in SEEDS:
            frames = episode(env, seed, steps=0)[0]
            for key in ("left", "right"):
                diffs.append(np.abs(pixels(frames, key) - pixels(nominal[seed][0][:1], key)).mean())
        env.close()
        effect.append(float(np.mean(diffs)))
    assert 0 < effect[0] < effect[1] < effect[2], effect


def test_drawn_magnitudes_rise_with_the_level_seed_by_seed():
    """One seed's draw points the same way at every level and goes further at each (paired levels)."""
    params = EpisodeParams.sample(np.random.default_rng(0))

    def draw(factor, level, seed):
        return perturbations.sample(factor, level, perturbations.factor_rng(seed, factor), params).values

    for seed in range(20):
        cam = [draw("camera_pose", k, seed) for k in (1, 2, 3)]
        light = [draw("lighting", k, seed) for k in (1, 2, 3)]
        corr = [draw("image_corruption", k, seed) for k in (1, 2, 3)]
        parts = [draw("distractors", k, seed)["parts_mm_deg"] for k in (1, 2, 3)]
        for lo, hi in zip((0, 1), (1, 2), strict=True):
            for key in ("shift_mm", "turn_deg"):
                a, b = np.abs(cam[lo][key]), np.abs(cam[hi][key])
                assert np.all(b > a) and np.array_equal(np.sign(cam[lo][key]), np.sign(cam[hi][key]))
            assert abs(light[hi]["key_azimuth_deg"]) > abs(light[lo]["key_azimuth_deg"])
            assert abs(np.log(light[hi]["intensity"])) > abs(np.log(light[lo]["intensity"]))
            assert corr[hi]["blur_sigma_px"] > corr[lo]["blur_sigma_px"]
            assert corr[hi]["noise_std"] > corr[lo]["noise_std"]
            assert corr[hi]["jpeg_quality"] < corr[lo]["jpeg_quality"]
            assert len(parts[hi]) > len(parts[lo])
        top = cam[2]
        assert np.all(np.abs(top["shift_mm"]) <= 3.0) and np.all(np.abs(top["turn_deg"]) <= 1.5)


@pytest.mark.parametrize("factor", ["distractors", "image_corruption"])
def test_same_seed_and_level_same_episode(factor):
    """The distractors' places and the corruption's per-frame noise are the seed's; another seed draws anew."""
    env = make(factor, 3)
    a, b, c = (pixels(episode(env, s)[0]) for s in (5, 5, 6))
    env.close()
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_pairing_holds_after_unseeded_resets():
    """Unseeded resets continue the factor's stream beside the episode's, as np_random does: the second episode is
    still the nominal second one, under the same perturbation draws as a fresh env's."""
    nominal, perturbed, again = make(render_images=False), make("camera_pose", 1), make("camera_pose", 1)
    for env in (nominal, perturbed, again):
        env.reset(seed=3)
    _, info = perturbed.reset()
    _, info_again = again.reset()
    nominal.reset()
    want, got = nominal.unwrapped.world.params, perturbed.unwrapped.world.params
    for name in ("theta", "block_offset", "grasp_offset", "tilt", "reach", "start", "tip_load", "noise_seed"):
        assert np.array_equal(getattr(want, name), getattr(got, name)), name
    assert info["perturbation"] == info_again["perturbation"]
    for env in (nominal, perturbed, again):
        env.close()


def test_corruption_gives_the_same_eyes_with_or_without_the_no_wire_pair():
    with_refs, without = make("image_corruption", 2), make("image_corruption", 2, reference_images=False)
    a, b = pixels(episode(with_refs, 7)[0]), pixels(episode(without, 7)[0])
    with_refs.close()
    without.close()
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize(
    ("factor", "level", "named"),
    [
        ("camera", 1, "perturbation"),  # not a factor
        ("lighting", 4, "perturbation_level"),  # above the top level
        ("lighting", -1, "perturbation_level"),
        ("lighting", 1.5, "perturbation_level"),
        ("lighting", True, "perturbation_level"),
        (None, 2, "perturbation_level"),  # a level without a factor would silently measure the nominal scene
    ],
)
def test_bad_factor_or_level_is_a_named_error(factor, level, named):
    from lerobot_lhi.env.lerobot_env import WireInsertionEnvConfig

    with pytest.raises(UserError, match=rf"^{named}: got"):
        gym.make(GYM_ID, render_images=False, perturbation=factor, perturbation_level=level)
    with pytest.raises(UserError, match=rf"^--env\.{named}: got"):
        WireInsertionEnvConfig(perturbation=factor, perturbation_level=level)


def test_env_config_passes_the_factor_through(tmp_path):
    from lerobot_lhi.env.lerobot_env import WireInsertionEnvConfig

    assert WireInsertionEnvConfig().gym_kwargs["perturbation"] is None
    log = tmp_path / "outcomes.jsonl"
    cfg = WireInsertionEnvConfig(perturbation="camera_pose", outcome_log=str(log), episode_length=1, **SMALL)
    assert (cfg.gym_kwargs["perturbation"], cfg.gym_kwargs["perturbation_level"]) == ("camera_pose", 1)
    assert WireInsertionEnvConfig(perturbation="", perturbation_level=None).gym_kwargs["perturbation"] is None
    env = cfg.make_env()
    assert (env.unwrapped.perturbation, env.unwrapped.perturbation_level) == ("camera_pose", 1)
    env.reset(seed=0)
    env.step(np.zeros(3, np.float32))
    env.close()
    (record,) = [json.loads(line) for line in log.read_text().splitlines()]
    assert record["perturbation"]["factor"] == "camera_pose" and len(record["perturbation"]["shift_mm"]) == 3
