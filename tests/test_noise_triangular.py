"""Triangular rotation noise: bounded angles, triangle shape, M is a rotation, the label stays clean, determinism."""

import math

import numpy as np
import pytest

from lerobot_lhi.operators.noise import NoiseConfig, RotationNoise, TriangularNoise, rotation_matrix


def _run(cfg, seed, n=2000):
    proc = TriangularNoise(cfg, np.random.default_rng(seed))
    return np.array([proc.step() for _ in range(n)]), proc


def test_angles_stay_within_amplitude_and_events_happen():
    cfg = NoiseConfig(p_occurrence=0.1, amplitude_min_deg=5, amplitude_max_deg=12)
    angles, proc = _run(cfg, 0)
    assert proc.events > 20
    assert np.abs(angles).max() <= math.radians(12) + 1e-12
    assert np.abs(angles).max() > math.radians(5) * 0.8  # peaks come near the drawn amplitude
    assert (angles == 0).any() and (angles != 0).any()


def test_events_are_symmetric_triangles_with_bounded_length():
    cfg = NoiseConfig(p_occurrence=0.2, length_min=4, length_max=10, refractory=3)
    angles, _ = _run(cfg, 1, 3000)
    nz = angles != 0
    # split into non-zero runs; each run is one event (a triangle of L-1 non-zero samples, ends at 0)
    edges = np.flatnonzero(np.diff(np.r_[0, nz.astype(int), 0]))
    # drop a run cut by the end
    runs = [(a, b) for a, b in zip(edges[::2], edges[1::2], strict=True) if b < len(angles)]
    assert len(runs) > 50
    for a, b in runs:
        seg = angles[a:b]
        assert np.all(np.sign(seg) == np.sign(seg[0]))  # one sign per event
        assert 1 <= len(seg) <= cfg.length_max - 1
        np.testing.assert_allclose(seg, seg[::-1], atol=1e-12)  # symmetric
        k = int(np.argmax(np.abs(seg)))
        assert np.all(np.diff(np.abs(seg[: k + 1])) > 0) and np.all(np.diff(np.abs(seg[k:])) <= 1e-12)
    # refractory: at least `refractory` zeros between events (+1 for the closing zero sample)
    gaps = [runs[i + 1][0] - runs[i][1] for i in range(len(runs) - 1)]
    assert min(gaps) >= cfg.refractory + 1


@pytest.mark.parametrize("alpha,beta", [(0.0, 0.0), (0.3, -0.2), (-1.0, 0.7), (math.pi / 6, math.pi / 6)])
def test_M_is_a_rotation(alpha, beta):
    m = rotation_matrix(alpha, beta)
    np.testing.assert_allclose(m @ m.T, np.eye(3), atol=1e-12)
    assert math.isclose(np.linalg.det(m), 1.0, abs_tol=1e-12)
    v = np.array([10.0, -2.0, 3.0])
    assert math.isclose(np.linalg.norm(m @ v), np.linalg.norm(v), rel_tol=1e-12)


def test_M_axes_deflect_insertion_direction():
    ex = np.array([1.0, 0, 0])
    assert (rotation_matrix(0.2, 0.0) @ ex)[1] > 0  # α: yaw towards +y
    assert abs((rotation_matrix(0.0, 0.2) @ ex)[2]) > 0.1  # β: pitch out of the x-y plane
    np.testing.assert_allclose(rotation_matrix(0.0, 0.0), np.eye(3))


def test_apply_keeps_label_clean_and_preserves_speed():
    noise = RotationNoise(NoiseConfig(episode_probability=1.0, p_occurrence=0.3))
    noise.reset(seed=3)
    v = np.array([10.0, 1.0, -0.5], np.float32)
    v_orig = v.copy()
    changed = 0
    for _ in range(200):
        v_exec, (a, b) = noise.apply(v)
        assert v_exec.dtype == np.float32
        np.testing.assert_array_equal(v, v_orig)  # the command (label) is never modified in place
        assert math.isclose(np.linalg.norm(v_exec), np.linalg.norm(v), rel_tol=1e-5)
        np.testing.assert_allclose(v_exec, (rotation_matrix(a, b) @ v).astype(np.float32), atol=1e-5)
        changed += not np.allclose(v_exec, v)
    assert changed > 20


def test_off_switch_and_episode_gating():
    off = RotationNoise(NoiseConfig(enable=False, episode_probability=1.0, p_occurrence=1.0))
    off.reset(seed=0)
    assert not off.noisy_episode
    assert all(off.step() == (0.0, 0.0) for _ in range(100))
    gated = RotationNoise(NoiseConfig(episode_probability=0.5))
    noisy = []
    for s in range(200):
        gated.reset(seed=s)
        noisy.append(gated.noisy_episode)
    assert 60 < sum(noisy) < 140


def test_same_seed_same_noise():
    cfg = NoiseConfig(episode_probability=1.0, p_occurrence=0.2)
    a, b = RotationNoise(cfg), RotationNoise(cfg)
    a.reset(seed=42)
    b.reset(seed=42)
    sa = [a.step() for _ in range(300)]
    assert sa == [b.step() for _ in range(300)]
    b.reset(seed=43)
    assert sa != [b.step() for _ in range(300)]


def test_bad_config_is_rejected():
    with pytest.raises(ValueError, match="amplitude"):
        NoiseConfig(amplitude_min_deg=20, amplitude_max_deg=10)
    with pytest.raises(ValueError, match="length"):
        NoiseConfig(length_min=0)
