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

Thresholds are in physical units (m/s, opening fraction per second, seconds) so that the same motion
gives the same waypoints at any control rate; `dt` (seconds per control step, 1 / control_hz) turns
them into per-step values. `dt` defaults to 0.1 s, MiniWave's default 10 Hz, for callers that predate it;
pass the dataset's or env's real dt whenever it can differ.
"""
from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass

import numpy as np

POLICIES: tuple[str, ...] = ("pac+rsc", "pac", "rsc", "next", "interval", "final")
DEFAULT_DT = 0.1  # seconds per control step at MiniWave's default control_hz = 10


@dataclass(frozen=True)
class WaypointThresholds:
    """What counts as a robot-state change, in units that do not depend on the control rate."""
    rest_speed: float = 0.05    # m/s (a quarter of the expert's top speed): slower counts as at rest
    gripper_rate: float = 0.1   # opening fraction per second: faster counts as the gripper moving
    interval_s: float = 0.5     # the "interval" ablation: the frame this many seconds ahead

    def __post_init__(self):
        for name, value in asdict(self).items():
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"WaypointThresholds.{name} must be a positive number, not {value!r}")

    def rest_step(self, dt: float) -> float:
        """Metres per control step under which the hand is at rest."""
        return self.rest_speed * check_dt(dt)

    def gripper_step(self, dt: float) -> float:
        """Change of opening fraction per control step above which the gripper is moving."""
        return self.gripper_rate * check_dt(dt)

    def interval_steps(self, dt: float) -> int:
        """Steps of the "interval" policy; at least one, so the target is always in the future."""
        return max(1, int(round(self.interval_s / check_dt(dt))))

    def to_json(self, dt: float) -> str:
        """The thresholds and the dt they were applied with, as stored in a dataset's attributes."""
        return json.dumps({**asdict(self), "dt": check_dt(dt)}, sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> tuple["WaypointThresholds", float]:
        """Inverse of `to_json`: (thresholds, dt). Raises ValueError on anything malformed."""
        try:
            d = json.loads(text)
            dt = d.pop("dt")
            return cls(**d), check_dt(dt)
        except (TypeError, KeyError, AttributeError, json.JSONDecodeError) as e:
            raise ValueError(f"malformed waypoint thresholds {text!r}: {e}") from e


DEFAULT_THRESHOLDS = WaypointThresholds()


def check_dt(dt: float) -> float:
    """dt must be a positive, finite number of seconds; anything else would give nonsense thresholds."""
    if isinstance(dt, bool) or not isinstance(dt, (int, float, np.floating, np.integer)) \
            or not math.isfinite(dt) or dt <= 0:
        raise ValueError(f"dt (seconds per control step) must be a positive finite number, not {dt!r}")
    return float(dt)


def pac_frames(primitive: np.ndarray) -> np.ndarray:
    """Frames where a primitive has just completed (plus the final frame)."""
    p = np.asarray(primitive)
    T = len(p)
    ends = np.flatnonzero(p[1:] != p[:-1]) + 1  # frame k: action k-1 was the primitive's last
    return np.unique(np.concatenate([ends, [T]])).astype(np.int64)


def rsc_frames(state: np.ndarray, dt: float = DEFAULT_DT,
               thresholds: WaypointThresholds = DEFAULT_THRESHOLDS) -> np.ndarray:
    """Frames where the robot comes to rest or its gripper starts to change (plus the final frame)."""
    s = np.asarray(state, dtype=np.float64)
    T = len(s) - 1
    speed = np.linalg.norm(np.diff(s[:, :3], axis=0), axis=1)        # speed[k-1]: frame k-1 -> k, m/step
    still = speed < thresholds.rest_step(dt)
    comes_to_rest = np.flatnonzero(still[1:] & ~still[:-1]) + 2       # frame k with speed[k-1] small after motion
    moving_gripper = np.abs(np.diff(s[:, 6])) > thresholds.gripper_step(dt)
    gripper_starts = np.flatnonzero(moving_gripper[1:] & ~moving_gripper[:-1]) + 1
    if len(moving_gripper) and moving_gripper[0]:
        gripper_starts = np.concatenate([[0], gripper_starts])
    frames = np.concatenate([comes_to_rest, gripper_starts + 1, [T]])
    return np.unique(frames[(frames > 0) & (frames <= T)]).astype(np.int64)


def _first_after(frames: np.ndarray, T: int) -> np.ndarray:
    idx = np.searchsorted(frames, np.arange(T), side="right")  # first frame strictly greater than t
    return frames[idx]


def label(policy: str, primitive: np.ndarray, state: np.ndarray, dt: float = DEFAULT_DT,
          thresholds: WaypointThresholds = DEFAULT_THRESHOLDS) -> np.ndarray:
    """M_t for t = 0..T-1 under a labelling policy: an int64 array of frame indices in (t, T].

    `dt` is the demo's seconds per control step (1 / control_hz); the default 0.1 is MiniWave's 10 Hz.
    """
    if policy not in POLICIES:
        raise ValueError(f"unknown waypoint policy {policy!r}; choose one of: {', '.join(POLICIES)}")
    check_dt(dt)
    T = len(primitive)
    if len(state) != T + 1:
        raise ValueError(f"state has {len(state)} frames; a demo with {T} actions needs {T + 1}")
    t = np.arange(T)
    if policy == "pac+rsc":
        return _first_after(np.union1d(pac_frames(primitive), rsc_frames(state, dt, thresholds)), T)
    if policy == "pac":
        return _first_after(pac_frames(primitive), T)
    if policy == "rsc":
        return _first_after(rsc_frames(state, dt, thresholds), T)
    if policy == "next":
        return t + 1
    if policy == "interval":
        return np.minimum(t + thresholds.interval_steps(dt), T)
    return np.full(T, T)  # "final"


def label_all(primitive: np.ndarray, state: np.ndarray, dt: float = DEFAULT_DT,
              thresholds: WaypointThresholds = DEFAULT_THRESHOLDS) -> dict[str, np.ndarray]:
    """`label` under every policy, as written to a dataset."""
    return {p: label(p, primitive, state, dt, thresholds) for p in POLICIES}
