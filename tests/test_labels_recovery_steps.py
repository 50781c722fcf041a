"""Recovery-step labels on synthetic intervention sequences (definition: steps remaining in the segment)."""

import numpy as np

from lerobot_lhi.recording.labels import intervention_segments, recovery_steps, recovery_steps_per_episode


def test_known_sequence():
    c = [0, 0, 1, 1, 1, 0, 1, 0, 0, 1, 1]
    assert intervention_segments(c) == [(2, 5), (6, 7), (9, 11)]
    np.testing.assert_array_equal(recovery_steps(c), [0, 0, 3, 2, 1, 0, 1, 0, 0, 2, 1])
    assert recovery_steps(c).dtype == np.float32


def test_edge_cases():
    assert recovery_steps([]).shape == (0,)
    np.testing.assert_array_equal(recovery_steps([0, 0, 0]), [0, 0, 0])
    np.testing.assert_array_equal(recovery_steps([1, 1, 1, 1]), [4, 3, 2, 1])
    # (T,1) bools
    np.testing.assert_array_equal(recovery_steps(np.array([[True], [False], [True]])), [1, 0, 1])


def test_random_sequences_properties():
    rng = np.random.default_rng(0)
    for _ in range(200):
        c = rng.random(rng.integers(1, 60)) < rng.uniform(0.1, 0.9)
        r = recovery_steps(c)
        assert np.all((r > 0) == c)  # positive exactly on intervention frames
        for s, e in intervention_segments(c):
            assert r[s] == e - s and r[e - 1] == 1  # first = segment length, last = 1
            np.testing.assert_array_equal(np.diff(r[s:e]), -np.ones(e - s - 1))  # counts down by one
        assert r.sum() == sum((e - s) * (e - s + 1) / 2 for s, e in intervention_segments(c))


def test_segments_restart_at_episode_boundaries():
    c = [1, 1, 1, 1, 0, 1]
    ep = [0, 0, 1, 1, 1, 2]
    np.testing.assert_array_equal(recovery_steps_per_episode(c, ep), [2, 1, 2, 1, 0, 1])
