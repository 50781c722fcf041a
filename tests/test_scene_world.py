"""Scene: randomisation ranges, the moving hole, the wire's posture, lighting and camera, stereo rig, references."""

import dataclasses

import mujoco
import numpy as np
import pytest

from lerobot_lhi.scene import cameras, outcome, world
from lerobot_lhi.scene.world import CONDITIONS, EpisodeParams, WireWorld


def _sample(n, condition, lighting=None, seed=0):
    rng = np.random.default_rng(seed)
    return [EpisodeParams.sample(rng, lighting, condition=condition) for _ in range(n)]


@pytest.mark.parametrize("condition", list(CONDITIONS))
def test_randomisation_ranges(condition):
    c = CONDITIONS[condition]
    ps = _sample(400, condition, "mixed")
    theta = np.degrees([p.theta for p in ps])
    grasp = np.array([p.grasp_offset for p in ps]) * 1e3
    noise = (np.array([p.start for p in ps]) - world.P_HOME_M) * 1e3
    block = np.array([p.block_offset for p in ps]) * 1e3
    tilt = np.degrees([p.tilt for p in ps])
    reach = np.array([p.reach for p in ps]) * 1e3
    bend = np.array([np.linalg.norm(p.tip_load) for p in ps]) - world.TIP_LOAD_N
    assert 0.0 <= theta.min() < 3 and 27 < theta.max() <= 30.0
    assert np.all(np.abs(grasp) <= 5.0) and np.all(np.abs(grasp).max(0) > 4.5)
    assert np.all(np.abs(noise) <= world.P_NOISE_MM + 1e-9)
    assert np.all(np.abs(block) <= world.PLACEMENT_MM + 1e-9) and np.all(
        np.abs(block[:, :2]).max(0) > 0.9 * world.PLACEMENT_MM[:2]
    )
    assert np.all(np.abs(tilt) <= c.tilt_deg) and np.all(np.abs(tilt).max(0) > 0.9 * c.tilt_deg)
    assert np.all(np.abs(reach) <= c.reach_mm) and np.abs(reach).max() > 0.9 * c.reach_mm
    bend_mm = bend * world.TIP_COMPLIANCE_M_PER_N * 1e3
    assert bend_mm.min() >= -1e-9 and 0.9 * c.bend_mm < bend_mm.max() <= c.bend_mm + 1e-9
    assert all(abs(p.tip_load[0]) < 1e-12 for p in ps)  # lateral
    assert {p.lighting for p in ps} == set(world.ROOM_PRESETS)  # "mixed" is the room's three lights
    assert all((len(p.clutter) > 0) == c.clutter for p in ps)
    for p in ps:  # clutter stays off the approach corridor
        x, y = p.clutter[:, 0] * 1e3, p.clutter[:, 1] * 1e3
        (cx0, cx1), half = world.CLUTTER_CORRIDOR_MM
        assert not np.any((cx0 <= x) & (x <= cx1) & (np.abs(y) < half))


def test_sampling_is_seeded_and_start_noise_changes_only_the_start():
    a, b = EpisodeParams.sample(np.random.default_rng(7)), EpisodeParams.sample(np.random.default_rng(7))
    for f in dataclasses.fields(EpisodeParams):
        np.testing.assert_array_equal(getattr(a, f.name), getattr(b, f.name))
    c = EpisodeParams.sample(np.random.default_rng(7), start_noise=False)
    np.testing.assert_array_equal(c.start, world.P_HOME_M)
    assert c.theta == a.theta and np.array_equal(c.tilt, a.tilt) and c.noise_seed == a.noise_seed
    assert EpisodeParams.sample(np.random.default_rng(7)).lighting == "curtain"  # the lab's light by default
    with pytest.raises(ValueError, match="lighting"):
        EpisodeParams.sample(np.random.default_rng(0), "disco")
    with pytest.raises(ValueError, match="condition"):
        EpisodeParams.sample(np.random.default_rng(0), condition="garage")


def test_the_hole_moves_with_theta_about_the_pivot():
    w = WireWorld()
    p = EpisodeParams.sample(np.random.default_rng(3))
    for deg, off in ((0.0, (0, 0, 0)), (30.0, (0, 0, 0)), (17.0, (0.4, -1.2, 0))):
        th = np.radians(deg)
        w.reset(dataclasses.replace(p, theta=th, block_offset=np.array(off) * 1e-3))
        s = w.state()
        d = world.PIVOT_X_M * 1e3
        expect = np.array([d * (1 - np.cos(th)), -d * np.sin(th), 0.0]) + off
        np.testing.assert_allclose(s.hole_pos, expect, atol=1e-9)
        # the pivot itself stays put: the block's point PIVOT_X_M behind the hole is at (PIVOT_X_M, 0, 0) + offset
        pivot = w.data.xpos[w._block] + w.block_rotation() @ [world.PIVOT_X_M, 0, 0]
        np.testing.assert_allclose(pivot * 1e3, np.array([d, 0, 0]) + off, atol=1e-9)
    # at 30 deg the hole has moved 3 mm sideways and 0.8 mm in depth, as the docstring says
    w.reset(dataclasses.replace(p, theta=np.radians(30), block_offset=np.zeros(3)))
    np.testing.assert_allclose(w.state().hole_pos[:2], [0.804, -3.0], atol=1e-3)


def test_posture_draws_change_the_tip_pose():
    w = WireWorld()
    base = dataclasses.replace(
        EpisodeParams.sample(np.random.default_rng(3)), tilt=np.zeros(2), reach=0.0, tip_load=np.zeros(3)
    )
    w.reset(base)
    s0 = w.state()
    expect = (base.start + np.array([world.WIRE_REACH_M, *base.grasp_offset])) * 1e3  # straight wire
    np.testing.assert_allclose(s0.tip_pos, expect, atol=1e-6)
    np.testing.assert_allclose(s0.tip_dir, [1, 0, 0], atol=1e-9)
    w.reset(dataclasses.replace(base, tilt=np.radians([0.0, 4.0])))  # about z: the tip swings in y
    s = w.state()
    assert s.tip_pos[1] - s0.tip_pos[1] == pytest.approx(
        world.WIRE_REACH_M * 1e3 * np.sin(np.radians(4)), rel=1e-3
    )
    assert np.degrees(np.arccos(s.tip_dir[0])) == pytest.approx(4.0, abs=0.05)
    w.reset(dataclasses.replace(base, reach=1.5e-3))
    assert w.state().tip_pos[0] - s0.tip_pos[0] == pytest.approx(1.5, abs=1e-6)
    # pre-bend: a lateral tip load deflects the settled wire by the documented compliance, and it stays at rest
    load = 0.8e-3 / world.TIP_COMPLIANCE_M_PER_N
    w.reset(dataclasses.replace(base, tip_load=np.array([0.0, 0.0, load])))
    s = w.state()
    assert s.tip_pos[2] - s0.tip_pos[2] == pytest.approx(0.8, rel=0.03)
    assert 0.5 < s.bend_deg < outcome.BEND_DEG
    before = w.tip_pos().copy()
    w.step(np.zeros(3))
    np.testing.assert_allclose(w.tip_pos(), before, atol=1e-6)  # settled: no ringing


def test_lighting_differs_between_presets():
    w = WireWorld()
    w.reset(EpisodeParams.sample(np.random.default_rng(3), "sunny"))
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


def test_sensor_model_is_seeded_and_noisy():
    img = np.full((8, 8, 3), 100, np.uint8)
    a = cameras.SensorModel(1.5, np.array([1.0, 1.0, 0.9]), 2.0, np.random.default_rng(5)).capture(img)
    b = cameras.SensorModel(1.5, np.array([1.0, 1.0, 0.9]), 2.0, np.random.default_rng(5)).capture(img)
    np.testing.assert_array_equal(a, b)
    assert abs(a[..., 0].mean() - 150) < 2 and abs(a[..., 2].mean() - 135) < 2  # exposure x white balance
    assert 1.5 < a[..., 0].std() < 4.5  # noise scales with the gain: 2 levels x 1.5
    assert cameras.SensorModel(1.0, np.ones(3), 0.0, None).capture(img).std() == 0


def test_lighting_presets_change_what_the_camera_sees():
    """Brightness, the wire's contrast against the same scene without it, and frame-to-frame noise differ per preset."""
    from lerobot_lhi.env.gym_env import WireInsertionEnv

    stats = {}
    for preset in world.PRESETS:
        env = WireInsertionEnv(image_size=64, render_size=128, lighting=preset, condition="room")
        contrast, bright, noise = [], [], []
        for seed in range(3):
            obs, _ = env.reset(seed=seed, options={"start_mm": [-42.0, 0.0, 0.0]})
            img, ref = (obs["pixels"][k].astype(float) for k in ("left", "left_ref"))
            d = np.abs(img - ref).sum(-1)
            contrast.append(d[d > 40].mean())
            bright.append(img.mean())
            # the wire is at rest: what changes from frame to frame is the sensor noise
            a = env.step(np.zeros(3))[0]["pixels"]["left"].astype(float)
            noise.append(np.abs(a - env.step(np.zeros(3))[0]["pixels"]["left"]).mean())
        env.close()
        stats[preset] = (np.mean(contrast), np.mean(bright), np.mean(noise))
    c = {k: v[0] for k, v in stats.items()}
    b = {k: v[1] for k, v in stats.items()}
    n = {k: v[2] for k, v in stats.items()}
    assert b["night"] < b["curtain"] < b["cloudy"] < b["sunny"]
    assert c["sunny"] > 1.3 * max(c["curtain"], c["cloudy"])  # sunlight glints on the copper
    # the night gain amplifies sensor noise
    assert n["night"] > 2 * max(n["curtain"], n["cloudy"], n["sunny"]) > 0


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
