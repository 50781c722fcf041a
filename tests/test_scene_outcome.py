"""Failure detectors, each tested by forcing its failure."""

import numpy as np

from lerobot_lhi.contract import Failure
from lerobot_lhi.env.gym_env import WireInsertionEnv
from lerobot_lhi.scene import outcome

# a straight wire at its nominal reach in a block at its nominal place: only theta / grasp / start vary below
STRAIGHT = dict(
    tilt_deg=(0.0, 0.0), reach_mm=0.0, block_offset_mm=(0.0, 0.0, 0.0), tip_load_n=(0.0, 0.003, 0.0)
)


def _push(env, options, v=(10.0, 0.0, 0.0), steps=60):
    env.reset(seed=0, options={**STRAIGHT, **options})
    info = {}
    for _ in range(steps):
        _, _, term, trunc, info = env.step(np.array(v))
        if term or trunc:
            break
    return info


def test_pure_detectors():
    assert outcome.in_chamber(np.array([4e-3, -1e-3, 0.0]))
    assert not outcome.in_chamber(np.array([1e-3, 0.0, 0.0]))  # still in the plate
    assert outcome.outside_hole(np.array([1e-3, 6e-3, 0.0])) and outcome.outside_hole(
        np.array([0.0, 0.0, 5e-3])
    )
    assert not outcome.outside_hole(np.array([-2e-3, 7e-3, 0.0]))  # beside, but not past the face yet
    straight = np.stack([np.linspace(0, 0.035, 11), np.zeros(11), np.zeros(11)], 1)
    assert outcome.bend_angle_deg(straight) < 1e-6
    kinked = straight.copy()
    kinked[-1] = kinked[-2] + [0.0035 * np.cos(0.3), 0.0035 * np.sin(0.3), 0]
    assert abs(outcome.bend_angle_deg(kinked) - np.degrees(0.3)) < 1e-6
    # tunnelling through solid plate vs passing through the hole
    assert outcome.crossed_plate_outside_hole(np.array([-1e-4, 2e-3, 0]), np.array([1e-4, 2e-3, 0]))
    assert not outcome.crossed_plate_outside_hole(np.array([-1e-4, 3e-4, 0]), np.array([1e-4, 3e-4, 0]))


def test_forced_outside_hole():
    env = WireInsertionEnv(render_images=False)
    info = _push(env, dict(theta_deg=0.0, grasp_offset_mm=(5.0, 0.0), start_mm=(-50.5, 1.0, 0.0)))
    assert info["ever_outside_hole"] and not info["is_success"] and info["failure"] == "outside_hole"


def test_forced_wire_bent_on_face():
    env = WireInsertionEnv(render_images=False)
    info = _push(env, dict(theta_deg=5.0, grasp_offset_mm=(2.5, 2.5), start_mm=(-50.5, 0.0, 0.0)))
    assert info["ever_wire_bent"] and not info["is_success"] and info["failure"] == "wire_bent"


def test_failure_events_do_not_end_the_episode():
    env = WireInsertionEnv(render_images=False)
    env.reset(
        seed=0, options=dict(STRAIGHT, theta_deg=5.0, grasp_offset_mm=(2.5, 2.5), start_mm=(-50.5, 0.0, 0.0))
    )
    for _ in range(40):
        _, _, term, trunc, info = env.step(np.array([10.0, 0, 0]))
        if info["wire_bent"]:
            break
    assert info["wire_bent"] and not (term or trunc)
    for _ in range(10):  # pulling back straightens the wire again: recovery is possible
        _, _, term, trunc, info = env.step(np.array([-20.0, 0, 0]))
    assert not (term or trunc) and env.scene_state().bend_deg < 2.0


def test_penetration_guard_ends_the_episode():
    env = WireInsertionEnv(render_images=False)
    env.reset(
        seed=0, options=dict(STRAIGHT, theta_deg=0.0, grasp_offset_mm=(2.5, 0.0), start_mm=(-39.7, 0.0, 0.0))
    )
    w = env.world
    # the tip starts 0.3 mm in front of the face; teleport the wire 2 mm forward: its centre jumps into the plate
    w.model.body_pos[w._wire_root, 0] += 2.0e-3
    _, _, term, _, info = env.step(np.zeros(3))
    assert term and info["failure"] in (Failure.PENETRATION, Failure.UNSTABLE) and not info["is_success"]
    assert type(info["failure"]) is Failure  # the contract's member, not a look-alike string
