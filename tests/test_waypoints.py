"""Waypoint labelling on hand-built trajectories whose waypoints are known."""
from __future__ import annotations

import numpy as np
import pytest

from pivot_r.dataset import waypoints as wp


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


def resample(state: np.ndarray, factor: int) -> np.ndarray:
    """The same motion observed `factor` times as often (linear interpolation between frames)."""
    T = len(state) - 1
    fine = np.linspace(0, T, T * factor + 1)
    return np.stack([np.interp(fine, np.arange(T + 1), state[:, j]) for j in range(state.shape[1])], axis=1)


def test_thresholds_are_per_second_not_per_step():
    # a hand that moves at 0.1 m/s for 1 s, stops for 1 s, then the gripper closes at 0.3 /s for 1 s
    dt10 = 0.1
    pos = np.concatenate([np.linspace(0, 0.1, 11), np.full(10, 0.1), np.full(10, 0.1)])
    grip = np.concatenate([np.ones(21), np.linspace(1.0, 0.7, 11)[1:]])
    state10 = np.zeros((31, 7))
    state10[:, 0], state10[:, 6] = pos, grip
    state30 = resample(state10, 3)
    rest10, rest30 = wp.rsc_frames(state10, dt10), wp.rsc_frames(state30, dt10 / 3)
    # the same instants in seconds: at rest at 1.1 s (first still step ends), gripper starts at 2.1 s
    assert np.allclose(rest10 * dt10, rest30 * dt10 / 3, atol=dt10)
    assert len(rest10) == len(rest30) == 3, (rest10, rest30)
    # per-step thresholds (what labelling 30 Hz data as if it were 10 Hz amounts to) would call the moving 30 Hz
    # hand (3.3 mm/step < 5 mm/step) at rest from the start
    assert wp.rsc_frames(state30, dt10).tolist() != rest30.tolist()


def test_interval_is_half_a_second():
    T = 40
    primitive, state = np.zeros(T, int), np.zeros((T + 1, 7))
    assert wp.label("interval", primitive, state, dt=0.1)[0] == 5
    assert wp.label("interval", primitive, state, dt=1 / 30)[0] == 15
    assert wp.label("interval", primitive, state, dt=2.0)[0] == 1  # never the current frame


def test_thresholds_round_trip_and_validate():
    th = wp.WaypointThresholds(rest_speed=0.04)
    assert wp.WaypointThresholds.from_json(th.to_json(1 / 30)) == (th, 1 / 30)
    for bad in ("{", '{"rest_speed": 0.05}', '["dt"]', '{"dt": 0.1, "colour": 1}', '{"dt": -1}'):
        with pytest.raises(ValueError):
            wp.WaypointThresholds.from_json(bad)
    with pytest.raises(ValueError, match="positive"):
        wp.WaypointThresholds(gripper_rate=0.0)
    with pytest.raises(ValueError, match="dt"):
        wp.label("pac", *trajectory(), dt=0)
    with pytest.raises(ValueError, match="dt"):
        wp.rsc_frames(trajectory()[1], dt=float("nan"))
