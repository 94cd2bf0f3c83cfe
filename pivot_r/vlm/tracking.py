"""Progress through a plan from observations only: the grounded parser's `ProgressTracker`.

Which primitive of a plan is current, from what a robot could know: the end effector's position and gripper
opening (`obs.state`, with its history) and the objects' positions (`obs.objects`). It never reads the
simulator's progress (`info["primitive"]`, `primitive_index`, `plan`, `success`, `target`) nor contacts:
"close to" is done when the hand has reached the object, "grasp" when the fingers have closed on something
of the object's width there, "move up" when the object has risen with the hand, and so on.

The checks are the env's own (`pivot_r.sim.progress`) seen from outside, and share their thresholds and
arithmetic: every distance and angle that both use is imported from `sim.progress` / `sim.skills`, the
push start is `progress.push_start`, the spot beside B `progress.beside_m`, "on the table" and "pushed" are
`skills.ObjectState.on_table` and `skills.pushed` on a `skills.Measurement` of the observed positions. So the
parser and the env cannot drift apart (`tests/test_vlm_tracking.py`). The constants below are only what the
robot must judge differently, because it does not observe it: contacts become finger gaps and positions, an
object's tilt a drop of its centre, the door's angle the hand that turned it.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from pivot_r.sim import grasp as grasp_geometry
from pivot_r.sim import objects as catalogue
from pivot_r.sim import progress, scene, skills
from pivot_r.sim.progress import (AT_GRASP_M, AT_HANDLE_M, AT_SPOT_M, BEHIND_M, CARRIED_M, CARRY_CLEAR_M,
                                  CARRY_LIFT_M, CARRY_SAG_M, IN_LINE_M, PUSH_BEGUN_M, PUSH_STANDOFF_M)
from pivot_r.sim.skills import DOOR_CLOSED_DEG, DOOR_OPEN_DEG, LIFT_M, NEAR_M, PUSH_DIRECTIONS, PUSH_M
from pivot_r.vlm.base import TaskPlan

FINGER_GAP_M = 0.08        # the gripper opening is reported as a fraction of this gap (twice env.FINGER_OPEN)
AT_FINGERS_M = 0.035       # held (no contacts seen): the object's grip point this close to the hand ...
HOLD_SLACK = 0.012         # ... and the finger gap at most this wider than the object at the grip ...
HOLD_SQUEEZE = 0.02        # ... and at most this narrower (the fingers press in)
LET_GO_OPEN = 0.9          # the fingers this far open (fraction) hold nothing
HANDLE_CLOSED = 0.35       # grasp (door handle): the fingers closed this far (fraction open) are on its post
HANDLE_Z = scene.HANDLE_TOP - 0.025   # where the fingers hold the handle's post
ON_ARC_M = 0.03            # the hand this close to the handle's arc around the hinge turns the door
TIPPED_M = 0.01            # a push has begun once the object's centre dropped this far: it tips (tilt is not seen)
DOOR_START_OPEN_DEG = 88.0  # "close the door" presupposes an open door: about square to the cabinet
UNKNOWN_HALF_HEIGHT_M = 0.06  # an object the catalogue does not know: its top this far above its centre
_UPRIGHT = np.array([0.0, 0.0, 1.0])   # `ObjectState.up` for an object whose tilt is not observed


class _Observed:
    """What `progress.push_start` reads of the env (`object_pose`), answered with observed positions: the
    hand waits for a push where the env's check has it wait, by the same code."""

    def __init__(self, positions: dict[str, np.ndarray]):
        self.positions = positions

    def object_pose(self, name: str) -> tuple[np.ndarray, None]:
        return self.positions[name], None


class ProgressTracker:
    """Which primitive of a plan is current, from observations: scanning the plan backwards, the first
    primitive whose completion is observed marks everything before it done (as the env's own progress checks
    do, but from the robot state and object positions only). It remembers where objects started and the door
    angle it last saw the hand move it to."""

    def __init__(self, task: TaskPlan):
        self.task = task
        self.plan = list(task.plan)
        self.start: dict[str, np.ndarray] = {}
        self.door_deg: float | None = None
        self.knock = task.skill in skills.SKILLS and skills.get(task.skill).push_high

    # -- what the env measures, from observed positions and the catalogue's sizes: no simulator state
    def _state(self, name: str | None, objects: dict[str, np.ndarray]) -> skills.ObjectState | None:
        """An object as the env's checks measure it. Tilt and contacts are not observed: `up` stays upright and
        `touched_by_gripper` False, and nothing here reads them. None for the door, an object not seen, or one
        the catalogue does not know (its size and grip are unknown, so no check on it can hold)."""
        spec = catalogue.BY_NAME.get(name)
        if spec is None or name not in objects:
            return None
        pos = objects[name]
        return skills.ObjectState(pos, _UPRIGHT, self.start.get(name, pos), scene.TABLE_TOP + spec.height / 2, False)

    def _measure(self, objects: dict[str, np.ndarray]) -> skills.Measurement:
        t = self.task
        door = self.door_deg if self.door_deg is not None else float("nan")   # a plan without the door: never read
        return skills.Measurement(self._state(t.target, objects), self._state(t.second, objects), door, t.direction)

    @staticmethod
    def _grip_point(name: str, pos: np.ndarray) -> np.ndarray:
        spec = catalogue.BY_NAME.get(name)
        if spec is None:
            return pos
        return np.array([pos[0], pos[1], pos[2] - spec.height / 2 + grasp_geometry.grasp_height(spec)])

    def _held(self, name: str, hand: np.ndarray, opening: float, pos: np.ndarray) -> bool:
        """The fingers are closed to about the object's width, with the object between them."""
        width = catalogue.get(name).grip_width
        gap = opening * FINGER_GAP_M
        at = np.linalg.norm(self._grip_point(name, pos) - hand) < AT_FINGERS_M
        return bool(at and width - HOLD_SQUEEZE < gap < width + HOLD_SLACK)

    @staticmethod
    def _carried_high(name: str, t: skills.ObjectState, objects: dict[str, np.ndarray]) -> bool:
        """High enough to carry over every other object (as `sim.progress` has it, tops from the catalogue)."""
        bottom = t.pos[2] - t.rest_z
        tops = [p[2] + (catalogue.BY_NAME[n].height / 2 if n in catalogue.BY_NAME else UNKNOWN_HALF_HEIGHT_M)
                for n, p in objects.items() if n != name]
        carried = float(np.linalg.norm((t.pos - t.start)[:2])) > CARRIED_M
        need = max(CARRY_LIFT_M, max(tops, default=0.0) + CARRY_CLEAR_M) - (CARRY_SAG_M if carried else 0.0)
        return bool(bottom >= need)

    def _behind(self, m: skills.Measurement, hand: np.ndarray, direction: str) -> bool:
        """The hand behind the target, ready to push it or pushing it (`sim.progress._behind`, with a drop of
        the object's centre standing in for the tilt the robot does not see)."""
        d = PUSH_DIRECTIONS[direction]
        t = m.target
        pushing = skills.pushed(m, direction) > PUSH_BEGUN_M or t.pos[2] < t.rest_z - TIPPED_M
        tol = BEHIND_M if pushing else IN_LINE_M
        start = progress.push_start(_Observed({self.task.target: t.pos}), self.task.target, direction, self.knock)
        rel = hand - start
        along, across = float(rel[:2] @ d), float(abs(rel[0] * d[1] - rel[1] * d[0]))
        rise = (0.3 * max(along, 0.0) + (0.1 if pushing else 0.0)) if self.knock else 0.0
        return bool(-tol < along < PUSH_STANDOFF_M + BEHIND_M and across < tol and -tol < rel[2] < tol + rise)

    # -- the door: its angle is not observed, only the hand that holds its handle
    @staticmethod
    def _door_angle_at(hand: np.ndarray) -> float:
        """The door angle (degrees) whose handle is where the hand is: the hand holding the handle turns the door."""
        rel = hand[:2] - np.array([scene.CAB_FRONT_X, scene.CAB_HINGE_Y])
        hx, hy = scene.HANDLE_OFFSET
        raw = float(np.degrees(np.arctan2(rel[1], rel[0]) - np.arctan2(hy, hx)))
        return (raw + 180.0) % 360.0 - 180.0

    def _at_handle(self, hand: np.ndarray) -> bool:
        """On the handle's arc around the hinge at the handle's height, where a door closed or open would put it."""
        rel = hand[:2] - np.array([scene.CAB_FRONT_X, scene.CAB_HINGE_Y])
        radius = float(np.hypot(*scene.HANDLE_OFFSET))
        off_arc = abs(float(np.linalg.norm(rel)) - radius)
        off_height = abs(hand[2] - HANDLE_Z)
        angle = self._door_angle_at(hand)
        return bool(np.hypot(off_arc, off_height) < AT_HANDLE_M and -15.0 < angle < 110.0)

    def _door_moved(self, closing: bool) -> bool:
        """The door has swung from where it started (so the hand got there and took hold)."""
        if self.door_deg is None:
            return False
        return self.door_deg < 75.0 if closing else self.door_deg > 15.0

    def _follow_door(self, hand: np.ndarray, opening: float) -> None:
        """The door starts as the instruction presupposes (closed to be opened, open to be closed) and then
        moves only with the hand that holds its handle: follow the hand while the fingers are closed on the
        handle's arc around the hinge."""
        if self.door_deg is None:
            self.door_deg = 0.0 if any(q.name == "open" for q in self.plan) else DOOR_START_OPEN_DEG
        from_hinge = float(np.linalg.norm(hand[:2] - np.array([scene.CAB_FRONT_X, scene.CAB_HINGE_Y])))
        if opening < LET_GO_OPEN and abs(from_hinge - float(np.hypot(*scene.HANDLE_OFFSET))) < ON_ARC_M:
            self.door_deg = self._door_angle_at(hand)

    # -- completion of one primitive, observed
    def _done(self, i: int, hand: np.ndarray, opening: float, m: skills.Measurement,
              objects: dict[str, np.ndarray]) -> bool:
        p, task = self.plan[i], self.task
        if i == len(self.plan) - 1:
            return False   # the last primitive stays current to the end: the skill's success is not observed here
        if p.target in ("door handle", "door"):
            closing = any(q.name == "close" for q in self.plan)
            if p.name == "close to":
                return self._at_handle(hand) or self._door_moved(closing)
            if p.name == "grasp":
                return (self._at_handle(hand) and opening < HANDLE_CLOSED) or self._door_moved(closing)
            if p.name == "open":
                return m.door_angle_deg > DOOR_OPEN_DEG
            if p.name == "close":
                return m.door_angle_deg < DOOR_CLOSED_DEG
            return False
        t = m.target
        if t is None:
            return False
        held = self._held(task.target, hand, opening, t.pos)
        if p.name == "close to":
            push = next((q for q in self.plan if q.name == "push"), None)
            if p.target == task.second and m.second is not None:
                # carried over B's side: A held where it would stand beside B, footprints a finger apart
                gap = float(np.linalg.norm((t.pos - m.second.pos)[:2]))
                lowered = not self._carried_high(task.target, t, objects)
                return held and gap < (NEAR_M if lowered else progress.beside_m(task.target, task.second) + AT_SPOT_M)
            if push is not None and not any(q.name == "grasp" for q in self.plan):
                return self._behind(m, hand, push.direction)
            return held or bool(np.linalg.norm(hand - self._grip_point(p.target, t.pos)) < AT_GRASP_M)
        if p.name == "grasp":
            return held
        if p.name == "move up":
            if task.skill == "move_near" or any(q.name == "close to" and q.target == task.second
                                                for q in self.plan if task.second):
                return held and self._carried_high(task.target, t, objects)
            return held and t.pos[2] - t.rest_z >= LIFT_M
        if p.name == "push":      # in a new task, pushing the held object: it moved that way as a push skill does
            return skills.pushed(m, p.direction) >= PUSH_M
        if p.name == "move down":
            near_b = m.second is None or float(np.linalg.norm((t.pos - m.second.pos)[:2])) < NEAR_M
            return held and t.on_table and near_b
        if p.name == "release":
            return t.on_table and not held and opening > LET_GO_OPEN
        return False

    def update(self, state: np.ndarray, objects: Sequence[dict]) -> int:
        """The index of the current primitive after this observation (state: the env's 7-vector; objects: its
        `info["objects"]`). Call once per step, in order: the tracker remembers what it has seen."""
        hand = np.asarray(state[:3], float)
        opening = float(state[6])
        pos = {str(o["name"]): np.asarray(o["position"], float) for o in objects}
        for n, p in pos.items():
            self.start.setdefault(n, p.copy())
        if any(q.target in ("door", "door handle") for q in self.plan):
            self._follow_door(hand, opening)
        m = self._measure(pos)
        for i in range(len(self.plan) - 1, -1, -1):
            if self._done(i, hand, opening, m, pos):
                return min(i + 1, len(self.plan) - 1)
        return 0


__all__ = ["ProgressTracker"]
