"""Waypoint labelling (paper §4.2 and its ablation table).

A waypoint frame is (1) a primitive-action-completion frame (PAC): the observation right after the
last action of a primitive, or (2) a robot-state-change frame (RSC): the end effector comes to rest,
or the gripper starts to open or close. The scene module's training target M_t for step t is the first
waypoint frame strictly after t. Frame indices run 0..T for a demo with T actions (frame k is the
observation after action k-1); the final frame T is always a waypoint, so every step has a target.

    actions   a0  a1  a2  a3  a4  a5
    primitive  0   0   0   1   1   2          (close to, close to, close to, grasp, grasp, move up)
    frames   0   1   2   3   4   5   6
    PAC                  ^3      ^5  ^6       -> M_0 = M_1 = M_2 = 3, M_3 = M_4 = 5, M_5 = 6
"""
from __future__ import annotations

import numpy as np

POLICIES: tuple[str, ...] = ("pac+rsc", "pac", "rsc", "next", "interval", "final")
INTERVAL = 5          # the "interval" ablation: the frame 5 steps ahead
REST_SPEED = 0.005    # metres per step (a quarter of the top speed) under which the hand counts as at rest
GRIPPER_DELTA = 0.01  # change of opening fraction per step that counts as the gripper moving


def pac_frames(primitive: np.ndarray) -> np.ndarray:
    """Frames where a primitive has just completed (plus the final frame)."""
    p = np.asarray(primitive)
    T = len(p)
    ends = np.flatnonzero(p[1:] != p[:-1]) + 1  # frame k: action k-1 was the primitive's last
    return np.unique(np.concatenate([ends, [T]])).astype(np.int64)


def rsc_frames(state: np.ndarray) -> np.ndarray:
    """Frames where the robot comes to rest or its gripper starts to change (plus the final frame)."""
    s = np.asarray(state, dtype=np.float64)
    T = len(s) - 1
    speed = np.linalg.norm(np.diff(s[:, :3], axis=0), axis=1)        # speed[k-1]: frame k-1 -> k
    still = speed < REST_SPEED
    comes_to_rest = np.flatnonzero(still[1:] & ~still[:-1]) + 2       # frame k with speed[k-1] small after motion
    moving_gripper = np.abs(np.diff(s[:, 6])) > GRIPPER_DELTA
    gripper_starts = np.flatnonzero(moving_gripper[1:] & ~moving_gripper[:-1]) + 1
    if len(moving_gripper) and moving_gripper[0]:
        gripper_starts = np.concatenate([[0], gripper_starts])
    frames = np.concatenate([comes_to_rest, gripper_starts + 1, [T]])
    return np.unique(frames[(frames > 0) & (frames <= T)]).astype(np.int64)


def _first_after(frames: np.ndarray, T: int) -> np.ndarray:
    idx = np.searchsorted(frames, np.arange(T), side="right")  # first frame strictly greater than t
    return frames[idx]


def label(policy: str, primitive: np.ndarray, state: np.ndarray) -> np.ndarray:
    """M_t for t = 0..T-1 under a labelling policy: an int64 array of frame indices in (t, T]."""
    T = len(primitive)
    if len(state) != T + 1:
        raise ValueError(f"state has {len(state)} frames; a demo with {T} actions needs {T + 1}")
    t = np.arange(T)
    if policy == "pac+rsc":
        return _first_after(np.union1d(pac_frames(primitive), rsc_frames(state)), T)
    if policy == "pac":
        return _first_after(pac_frames(primitive), T)
    if policy == "rsc":
        return _first_after(rsc_frames(state), T)
    if policy == "next":
        return t + 1
    if policy == "interval":
        return np.minimum(t + INTERVAL, T)
    if policy == "final":
        return np.full(T, T)
    raise ValueError(f"unknown waypoint policy {policy!r}; choose one of: {', '.join(POLICIES)}")


def label_all(primitive: np.ndarray, state: np.ndarray) -> dict[str, np.ndarray]:
    return {p: label(p, primitive, state) for p in POLICIES}
