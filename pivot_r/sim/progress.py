"""Progress through a skill's primitive plan, measured on the simulator for any rollout.

Each primitive has a completion check: a condition on what the simulator shows now that holds once the
primitive has done its job and keeps holding while that progress stands ("the can is held", "the can is
held and 10 cm up", "the door is past 80 degrees and the hand has let go"). A check also includes what
its primitive builds on, so it cannot hold before its predecessors have done their part. The last primitive
of a plan is done when the skill's success check holds.

The current primitive is the one after the last completed one: scanning the plan backwards, the first
primitive whose check holds marks everything before it done. So progress steps back by itself when it is
undone: an object dropped mid-lift is no longer held, and the current primitive is again grasp (hand
still at the object) or close to (hand elsewhere). The expert ends its primitives with the same checks,
and the env reports `info["primitive_index"]` / `info["primitive"]` from them at every step, whoever acts.
"""
from __future__ import annotations

import numpy as np

from pivot_r.sim import grasp, objects as objs
from pivot_r.sim import skills
from pivot_r.sim.skills import DOOR_CLOSED_DEG, DOOR_OPEN_DEG, NEAR_M, PUSH_DIRECTIONS, PUSH_M

AT_GRASP_M = 0.012      # close to (grasp): fingertip pads this close to where a grasp holds the object
AT_HANDLE_M = 0.010     # close to (door handle): one finger must go between the post and the panel
BEHIND_M = 0.025        # close to (push): the hand between its start behind the object and the object ...
IN_LINE_M = 0.008       # ... and this close to the object's centre line and the push height (a glue stick is
                        # 2.8 cm wide; pushed higher, a tall thin object spins away instead of sliding)
PUSH_STANDOFF_M = 0.045  # the start is this far behind the object's side
PUSH_BEGUN_M = 0.01     # the push has begun: the object moved 1 cm the way it is pushed ...
TIP_BEGUN_DEG = 10      # ... or tipped 10 degrees
CARRY_LIFT_M = 0.07     # move up (carry): the held object is this far off the table ...
CARRY_CLEAR_M = 0.03    # ... and its bottom this far above every other object's top;
CARRY_SAG_M = 0.02      # once carried away (CARRIED_M from where it stood) it may sag by this much, as a held
CARRIED_M = 0.02        # object does while the arm moves, and still count as up
BESIDE_GAP_M = 0.012    # move_near sets A down this far from B, footprint to footprint (see beside_m) ...
AT_SPOT_M = 0.005       # ... and "close to B" holds when A is this close to that distance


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


def _behind(env, m, name: str, direction: str, knock: bool) -> bool:
    """The hand is behind the object, ready to push it or pushing it: in line with it, between its start
    position behind the object and touching it, at the push height (a knock's hand rises as it tips).
    Strict before the push (the approach ends here), looser once the object has begun to move or tip: a
    pushed object slides a little sideways, and a tipping one drops its centre."""
    d = PUSH_DIRECTIONS[direction]
    pushing = float((m.target.pos - m.target.start)[:2] @ d) > PUSH_BEGUN_M or m.target.tilt > TIP_BEGUN_DEG
    tol = BEHIND_M if pushing else env.cfg.push_ready_m  # IN_LINE_M unless an evaluation diagnostic loosens it
    rel = env.grip_pos() - push_start(env, name, direction, knock)
    along, across = float(rel[:2] @ d), float(abs(rel[0] * d[1] - rel[1] * d[0]))
    rise = 0.3 * max(along, 0.0) + (0.1 if pushing else 0.0) if knock else 0.0  # the knocking hand follows the top up
    return bool(-tol < along < PUSH_STANDOFF_M + BEHIND_M and across < tol and -tol < rel[2] < tol + rise)


def hand_offset(env) -> tuple[float, float, float] | None:
    """Where the hand is w.r.t. the task's target (metres), for telling how a rollout failed.

    For a push (front, aside, knock over): from where the push starts (`push_start`), in the push's frame:
    (along the push, across it with the push's left positive, up). A hand on the wrong side of the object
    has `across` or `along` near twice the object's radius plus the standoff; a stalled approach has all
    three small but not within the close-to tolerances. Otherwise the hand minus the object, world (x, y, z).
    None when the target is the door."""
    task = env.task
    if task.target == "door":
        return None
    skill = skills.get(task.skill)
    if skill.push_direction is None:
        rel = env.grip_pos() - env.object_pose(task.target)[0]
        return float(rel[0]), float(rel[1]), float(rel[2])
    direction = skill.push_direction(task.direction)
    d = PUSH_DIRECTIONS[direction]
    rel = env.grip_pos() - push_start(env, task.target, direction, skill.push_high)
    return float(rel[:2] @ d), float(d[0] * rel[1] - d[1] * rel[0]), float(rel[2])


def _carried_high(env, name: str, m) -> bool:
    """High enough to carry over every other object (a little lower will do once carried away: it sags)."""
    bottom = m.target.pos[2] - m.target.rest_z  # height of its bottom above the table
    carried = float(np.linalg.norm((m.target.pos - m.target.start)[:2])) > CARRIED_M
    need = max(CARRY_LIFT_M, env.tallest_top(exclude=(name,)) + CARRY_CLEAR_M) - (CARRY_SAG_M if carried else 0.0)
    return bool(bottom >= need)


def beside_m(a: str, b: str) -> float:
    """How far apart (centre to centre) object a is set down beside object b: their footprints plus a gap.
    At most 8.7 cm for the pairs move_near draws, inside its 10 cm success distance."""
    return max(0.075, objs.get(a).footprint_radius + objs.get(b).footprint_radius + BESIDE_GAP_M)


def completed(env, plan: list, i: int, m=None) -> bool:
    """Does primitive `plan[i]` hold as done, on what the simulator shows now (`m`: env.measure(), if taken)?"""
    p, task, skill = plan[i], env.task, skills.get(env.task.skill)
    m = env.measure() if m is None else m
    if i == len(plan) - 1:  # the last primitive is done when the skill is: lifted, placed, pushed, opened ...
        return skill.success(m)
    grip = env.grip_pos()
    if p.name == "close to":
        if p.target == "door handle":
            return bool(np.linalg.norm(grip - env.handle_pos()) < AT_HANDLE_M)
        if p.target == task.second:  # carrying A over to B: A held above its spot beside B; once A is lowered
            gap = float(np.linalg.norm((m.target.pos - m.second.pos)[:2]))  # below carrying height, near B will do
            lowered = not _carried_high(env, task.target, m)
            return _held(env, task.target) and gap < (NEAR_M if lowered else beside_m(task.target, task.second) + AT_SPOT_M)
        push = next((q for q in plan if q.name == "push"), None)
        if push is not None:
            return _behind(env, m, p.target, push.direction, skill.push_high)
        return bool(np.linalg.norm(grip - _grasp_point(env, p.target)) < AT_GRASP_M) or _held(env, p.target)
    if p.name == "grasp":
        if p.target == "door handle":
            return env.gripper_cmd > 0 and env.touching_handle()
        return _held(env, p.target)
    if p.name == "move up":
        return _held(env, p.target) and _carried_high(env, p.target, m)
    if p.name == "move down":
        near_b = m.second is None or bool(np.linalg.norm((m.target.pos - m.second.pos)[:2]) < NEAR_M)
        return _held(env, p.target) and m.target.on_table and near_b
    if p.name == "release":
        return m.target.on_table and _let_go(env, p.target)
    if p.name == "push":
        return skills.pushed(m, p.direction) >= PUSH_M
    if p.name == "open":
        return m.door_angle_deg > DOOR_OPEN_DEG
    if p.name == "close":
        return m.door_angle_deg < DOOR_CLOSED_DEG
    raise ValueError(f"no completion check for primitive {p.name!r}")


def current_index(env, plan: list, m=None) -> int:
    """Index of the current primitive: the one after the last completed one (the last when all are done)."""
    m = env.measure() if m is None else m  # one measurement for every check of this step
    for i in range(len(plan) - 1, -1, -1):
        if completed(env, plan, i, m):
            return min(i + 1, len(plan) - 1)
    return 0
