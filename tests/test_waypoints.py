"""Waypoint labelling on hand-built trajectories whose waypoints are known."""
from __future__ import annotations

import numpy as np
import pytest

from pivot_r import waypoints as wp


def trajectory():
    """6 actions, 7 frames. Primitives 0,0,0 | 1,1 | 2. The hand moves, stops at frame 3,
    the gripper closes between frames 3 and 5, then the hand moves up."""
    primitive = np.array([0, 0, 0, 1, 1, 2])
    pos = np.array([[0, 0, 0.3], [0.05, 0, 0.3], [0.1, 0, 0.3], [0.1, 0, 0.3],
                    [0.1, 0, 0.3], [0.1, 0, 0.3], [0.1, 0, 0.35]])
    grip = np.array([1.0, 1.0, 1.0, 1.0, 0.6, 0.3, 0.3])
    state = np.concatenate([pos, np.zeros((7, 3)), grip[:, None]], axis=1)
    return primitive, state


def test_pac_frames_are_primitive_completions():
    primitive, _ = trajectory()
    assert wp.pac_frames(primitive).tolist() == [3, 5, 6]


def test_rsc_frames_are_rest_and_gripper_changes():
    _, state = trajectory()
    # frame 3: the hand has come to rest; frame 4: the gripper started closing; 6: the last frame
    assert wp.rsc_frames(state).tolist() == [3, 4, 6]


@pytest.mark.parametrize("policy, expected", [
    ("pac", [3, 3, 3, 5, 5, 6]),
    ("rsc", [3, 3, 3, 4, 6, 6]),
    ("pac+rsc", [3, 3, 3, 4, 5, 6]),
    ("next", [1, 2, 3, 4, 5, 6]),
    ("interval", [5, 6, 6, 6, 6, 6]),
    ("final", [6, 6, 6, 6, 6, 6]),
])
def test_each_policy_labels_the_known_waypoints(policy, expected):
    primitive, state = trajectory()
    assert wp.label(policy, primitive, state).tolist() == expected


def test_waypoint_is_always_strictly_in_the_future():
    rng = np.random.default_rng(0)
    for _ in range(20):
        T = int(rng.integers(1, 40))
        primitive = np.sort(rng.integers(0, 4, T))
        state = rng.normal(0, 0.01, (T + 1, 7))
        for policy in wp.POLICIES:
            m = wp.label(policy, primitive, state)
            assert m.shape == (T,) and np.all(m > np.arange(T)) and np.all(m <= T), policy


def test_bad_inputs_raise():
    primitive, state = trajectory()
    with pytest.raises(ValueError, match="unknown waypoint policy"):
        wp.label("midpoint", primitive, state)
    with pytest.raises(ValueError, match="frames"):
        wp.label("pac", primitive, state[:-1])
