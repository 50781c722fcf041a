"""Scene: randomisation ranges, lighting presets, stereo rig, reference images."""

import mujoco
import numpy as np
import pytest

from lerobot_lhi.scene import cameras, world
from lerobot_lhi.scene.world import EpisodeParams, WireWorld


def test_randomisation_ranges_and_seed():
    rng = np.random.default_rng(0)
    ps = [EpisodeParams.sample(rng, "mixed") for _ in range(300)]
    theta = np.degrees([p.theta for p in ps])
    grasp = np.array([p.grasp_offset for p in ps]) * 1e3
    noise = (np.array([p.start for p in ps]) - world.P_HOME_M) * 1e3
    assert 0.0 <= theta.min() < 3 and 27 < theta.max() <= 30.0
    assert np.all(np.abs(grasp) <= 5.0) and np.all(np.abs(grasp).max(0) > 4.5)
    assert np.all(np.abs(noise) <= world.P_NOISE_MM + 1e-9)
    assert {p.lighting for p in ps} == set(world.PRESETS)
    a, b = EpisodeParams.sample(np.random.default_rng(7)), EpisodeParams.sample(np.random.default_rng(7))
    assert a.theta == b.theta and np.array_equal(a.grasp_offset, b.grasp_offset) and np.array_equal(a.start, b.start)
    c = EpisodeParams.sample(np.random.default_rng(7), start_noise=False)
    np.testing.assert_array_equal(c.start, world.P_HOME_M)
    assert c.theta == a.theta and np.array_equal(c.grasp_offset, a.grasp_offset)  # same draws otherwise
    with pytest.raises(ValueError, match="lighting"):
        EpisodeParams.sample(rng, "disco")


def test_reset_applies_params():
    w = WireWorld()
    p = EpisodeParams.sample(np.random.default_rng(3), "sunny")
    w.reset(p)
    s = w.state()
    # straight wire: tip = gripper + reach along x + grasp offset
    expect = (p.start + np.array([world.WIRE_REACH_M, *p.grasp_offset])) * 1e3
    np.testing.assert_allclose(s.tip_pos, expect, atol=1e-6)
    np.testing.assert_allclose(s.hole_axis, [np.cos(p.theta), np.sin(p.theta), 0], atol=1e-9)
    assert s.bend_deg < 0.5 and not (s.inserted or s.outside_hole or s.wire_bent)
    # lighting jitter is applied and differs between presets
    key = w.model.light("key").id
    d_sunny = w.model.light_diffuse[key].copy()
    w.reset(EpisodeParams.sample(np.random.default_rng(3), "night"))
    assert d_sunny.sum() > 5 * w.model.light_diffuse[key].sum()


def test_stereo_rig_geometry():
    w = WireWorld()
    m, d = w.model, w.data
    mujoco.mj_forward(m, d)
    left, right = d.cam("left"), d.cam("right")
    assert np.linalg.norm(left.xpos - right.xpos) == pytest.approx(cameras.BASELINE_M, abs=1e-9)
    np.testing.assert_allclose(left.xmat, right.xmat, atol=1e-12)  # parallel optical axes
    # the baseline is horizontal and perpendicular to the optical axis
    base = right.xpos - left.xpos
    assert abs(base[2]) < 1e-9 and abs(np.dot(base, left.xmat.reshape(3, 3)[:, 2])) < 1e-9


def test_reference_images_hide_only_the_wire():
    w = WireWorld()
    w.reset(EpisodeParams.sample(np.random.default_rng(1)))
    cam = cameras.StereoCamera(w.model, image_size=64, render_size=128)
    left, right = cam.render_pair(w.data)
    lref, rref = cam.render_pair(w.data, wire=False)
    assert left.shape == (64, 64, 3) and left.dtype == np.uint8
    diff = np.abs(left.astype(int) - lref.astype(int)).sum(-1) > 30
    assert 5 < diff.sum() < 0.2 * diff.size  # the wire is visible, and only the wire changed
    assert not np.array_equal(left, right)  # parallax
    cam.close()


def test_lighting_presets_look_different():
    w = WireWorld()
    cam = cameras.StereoCamera(w.model, image_size=32, render_size=64)
    mean = {}
    for preset in world.PRESETS:
        w.reset(EpisodeParams.sample(np.random.default_rng(0), preset))
        mean[preset] = cam.render_pair(w.data)[0].mean(axis=(0, 1))
    cam.close()
    brightness = {k: v.mean() for k, v in mean.items()}
    assert brightness["night"] < 0.6 * brightness["curtain"] < 0.6 * brightness["sunny"]
    assert mean["cloudy"][2] > mean["cloudy"][0]  # bluish


def test_dropping_a_camera_does_not_blank_another():
    """GL object ids are per context: a camera freed while another's context is current must not delete its buffers."""
    import gc

    w = WireWorld()
    w.reset(EpisodeParams.sample(np.random.default_rng(1)))
    first = cameras.StereoCamera(w.model, image_size=32, render_size=64)
    reference = first.render_pair(w.data)[0]
    second = cameras.StereoCamera(w.model, image_size=32, render_size=64)
    del first
    gc.collect()
    np.testing.assert_array_equal(second.render_pair(w.data)[0], reference)
    second.close()
