"""Progress through a skill's primitive plan, measured on the simulator for any rollout.

Each primitive has a completion check: a condition on what the simulator shows now that holds once the
primitive has done its job and keeps holding while that progress stands ("the can is held", "the can is
held and 10 cm up", "the door is past 80 degrees and the hand has let go"). A check also includes what
its primitive builds on, so it cannot hold before its predecessors have done their part.

The current primitive is the one after the last completed one: scanning the plan backwards, the first
primitive whose check holds marks everything before it done. So progress steps back by itself when it is
undone: an object dropped mid-lift is no longer held, and the current primitive is again grasp (hand
still at the object) or close to (hand elsewhere). The expert ends its primitives with the same checks,
and the env reports `info["primitive_index"]` / `info["primitive"]` from them at every step, whoever acts.
"""
from __future__ import annotations

import numpy as np

from . import grasp, objects as objs
from .skills import DOOR_CLOSED_DEG, DOOR_OPEN_DEG, FALLEN_DEG, LIFT_M, NEAR_M, PUSH_DIRECTIONS, PUSH_M

AT_GRASP_M = 0.012      # close to (grasp): fingertip pads this close to where a grasp holds the object
AT_HANDLE_M = 0.010     # close to (door handle): one finger must go between the post and the panel
BEHIND_M = 0.025        # close to (push): the hand between its start behind the object and the object ...
IN_LINE_M = 0.008       # ... and this close to the object's centre line and the push height (a glue stick is
                        # 2.8 cm wide; pushed higher, a tall thin object spins away instead of sliding)
PUSH_STANDOFF_M = 0.045  # the start is this far behind the object's side
CARRY_LIFT_M = 0.07     # move up (carry): the held object is this far off the table ...
CARRY_CLEAR_M = 0.03    # ... and its bottom this far above every other object's top


def _grasp_point(env, name: str) -> np.ndarray:
    spec = objs.get(name)
    pos, _ = env.object_pose(name)
    return np.array([pos[0], pos[1], pos[2] - spec.height / 2 + grasp.grasp_height(spec)])


def _held(env, name: str) -> bool:
    """The object is pinched between both fingers (still so while they begin to open: not yet released)."""
    return env.fingers_touching(name) == 2


def _let_go(env, name: str) -> bool:
    """Released: the gripper is commanded open and no finger touches the object any more. (The success checks
    ask no more of a release, so progress reaches the last primitive on the frame the skill succeeds.)"""
    return env.gripper_cmd < 0 and not env.touching_gripper(name)


def push_start(env, name: str, direction: str, knock: bool) -> np.ndarray:
    """Where the hand waits to push, for the object where it stands now: behind it w.r.t. the push, low (below
    its centre of mass, so it slides) or, for a knock, near its top (so it tips)."""
    spec = objs.get(name)
    pos, _ = env.object_pose(name)
    d = PUSH_DIRECTIONS[direction]
    bottom = pos[2] - spec.height / 2
    z = bottom + (0.85 * spec.height if knock else max(grasp.PAD_CLEARANCE + 0.006, min(0.03, 0.5 * spec.height)))
    xy = pos[:2] - d * (spec.footprint_radius + PUSH_STANDOFF_M)
    return np.array([xy[0], xy[1], z])


def _behind(env, name: str, direction: str, knock: bool) -> bool:
    """The hand is behind the object, ready to push it or pushing it: in line with it, between its start
    position behind the object and touching it, at the push height (a knock's hand rises as it tips)."""
    d = PUSH_DIRECTIONS[direction]
    rel = env.grip_pos() - push_start(env, name, direction, knock)
    along, across = float(rel[:2] @ d), float(abs(rel[0] * d[1] - rel[1] * d[0]))
    rise = 0.3 * max(along, 0.0) if knock else 0.0  # the knocking hand follows the tipping top up
    return bool(-IN_LINE_M < along < PUSH_STANDOFF_M + BEHIND_M and across < IN_LINE_M
                and -IN_LINE_M < rel[2] < IN_LINE_M + rise)


def completed(env, plan: list, i: int) -> bool:
    """Does primitive `plan[i]` hold as done, on what the simulator shows now?"""
    p, task = plan[i], env.task
    grip = env.grip_pos()
    m = env.measure()
    if p.name == "close to":
        if p.target == "door handle":
            return bool(np.linalg.norm(grip - env.handle_pos()) < AT_HANDLE_M)
        if task.skill == "move_near" and p.target == task.second:  # carrying A over to B
            a, b = m.target, m.second
            return _held(env, task.target) and bool(np.linalg.norm((a.pos - b.pos)[:2]) < NEAR_M)
        push = next((q for q in plan if q.name == "push"), None)
        if push is not None:
            return _behind(env, p.target, push.direction, task.skill == "knock_over")
        return bool(np.linalg.norm(grip - _grasp_point(env, p.target)) < AT_GRASP_M) or _held(env, p.target)
    if p.name == "grasp":
        if p.target == "door handle":
            return env.gripper_cmd > 0 and env.touching_handle()
        return _held(env, p.target)
    if p.name == "move up":
        if not _held(env, p.target):
            return False
        if task.skill == "pick":
            return m.target.pos[2] - m.target.rest_z >= LIFT_M
        bottom = m.target.pos[2] - m.target.rest_z  # height of its bottom above the table
        return bool(bottom >= CARRY_LIFT_M and bottom >= env.tallest_top(exclude=(p.target,)) + CARRY_CLEAR_M)
    if p.name == "move down":
        near_ok = task.skill != "move_near" or bool(np.linalg.norm((m.target.pos - m.second.pos)[:2]) < NEAR_M)
        return _held(env, p.target) and m.target.on_table and near_ok
    if p.name == "release":
        if p.target == "door handle":
            door_done = (m.door_angle_deg > DOOR_OPEN_DEG if task.skill == "open_door"
                         else m.door_angle_deg < DOOR_CLOSED_DEG)
            return door_done and env.gripper_cmd < 0 and not env.touching_handle()
        placed = m.target.on_table and (task.skill != "move_near" or
                                        bool(np.linalg.norm((m.target.pos - m.second.pos)[:2]) < NEAR_M))
        return bool(placed and _let_go(env, p.target))
    if p.name == "push":
        if task.skill == "knock_over":
            return m.target.tilt > FALLEN_DEG
        return float((m.target.pos - m.target.start)[:2] @ PUSH_DIRECTIONS[p.direction]) >= PUSH_M
    if p.name == "open":
        return m.door_angle_deg > DOOR_OPEN_DEG
    if p.name == "close":
        return m.door_angle_deg < DOOR_CLOSED_DEG
    raise ValueError(f"no completion check for primitive {p.name!r}")


def current_index(env, plan: list) -> int:
    """Index of the current primitive: the one after the last completed one (the last when all are done)."""
    for i in range(len(plan) - 1, -1, -1):
        if completed(env, plan, i):
            return min(i + 1, len(plan) - 1)
    return 0
