"""The 8 SeaWave skills, one `Skill` record each: the single home of what a skill is.

A record says what the skill does (paper, appendix table "skills"), its primitive plan, its success check
on simulator measurements, its time limit, which objects it can use and where its target may stand. The
instruction templates for a skill are in `instructions.TEMPLATES` under the skill's name, and the expert's
controllers for its primitives are in `expert.py`; nothing else knows about individual skills.

Adding a skill: append a `Skill` to REGISTRY (plan from the 10 primitives, success from a `Measurement`),
add its templates to every level and phrasing in `instructions.TEMPLATES`, and teach the expert any new
primitive controller; `tests/test_skills.py` then drives its success check with a real expert rollout.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..primitives import Primitive as P
from . import objects as objs
from . import scene

LEVELS: tuple[int, ...] = (1, 2, 3, 4)
# Where objects may stand (world metres). x is bounded by the Panda's comfortable reach in front and
# by the cabinet behind; the policy camera frames this area.
X_RANGE = (0.36, 0.62)
Y_RANGE = (-0.26, 0.26)


# ----------------------------------------------------------------------------------------------- measurements
@dataclass
class ObjectState:
    pos: np.ndarray        # world centre
    up: np.ndarray         # the object's local z axis in world
    start: np.ndarray      # centre when the episode began
    rest_z: float          # centre height when standing on the table
    touched_by_gripper: bool
    rolls: bool = False    # a sphere: no "upright" for it

    @property
    def tilt(self) -> float:
        return float(np.degrees(np.arccos(np.clip(self.up[2], -1.0, 1.0))))

    @property
    def on_table(self) -> bool:
        return self.pos[2] < self.rest_z + 0.015


@dataclass
class Measurement:
    """What the success checks look at, read off the simulator by the env each step."""
    target: ObjectState | None
    second: ObjectState | None
    door_angle_deg: float
    direction: str | None = None


# Success thresholds (paper's skill table), named so tests can push each one to its edge.
LIFT_M = 0.10            # pick: lifted at least 10 cm
UPRIGHT_DEG = 15         # place: tilt under 15 degrees counts as standing
NEAR_M = 0.10            # move_near: A ends less than 10 cm from B ...
MOVED_M = 0.05           # ... having moved at least 5 cm
DOOR_OPEN_DEG = 80
DOOR_CLOSED_DEG = 10
PUSH_M = 0.10            # push front / aside: 10 cm in the instructed direction
FALLEN_DEG = 60          # knock over: tilted past 60 degrees and lower than standing

PUSH_DIRECTIONS = {"front": np.array([1.0, 0.0]), "back": np.array([-1.0, 0.0]),
                   "left": np.array([0.0, 1.0]), "right": np.array([0.0, -1.0])}


def _pick_success(m: Measurement) -> bool:
    return m.target.pos[2] - m.target.rest_z >= LIFT_M


def _place_success(m: Measurement) -> bool:
    t = m.target
    return bool(t.on_table and (t.tilt < UPRIGHT_DEG or t.rolls) and not t.touched_by_gripper)


def _move_near_success(m: Measurement) -> bool:
    t, b = m.target, m.second
    moved = np.linalg.norm((t.pos - t.start)[:2]) > MOVED_M
    near = np.linalg.norm((t.pos - b.pos)[:2]) < NEAR_M
    return bool(moved and near and t.on_table and not t.touched_by_gripper)


def pushed(m: Measurement, direction: str) -> float:
    """How far (m) the target has moved from its start in a push direction."""
    return float((m.target.pos - m.target.start)[:2] @ PUSH_DIRECTIONS[direction])


def _fallen(m: Measurement) -> bool:
    return m.target.tilt > FALLEN_DEG and m.target.pos[2] < m.target.rest_z


# --------------------------------------------------------------------------------------------------- layout
Region = tuple[tuple[float, float], tuple[float, float]]


def _anywhere(spec: objs.ObjectSpec, direction: str | None) -> Region:
    return X_RANGE, Y_RANGE


def _push_front_region(spec, direction) -> Region:   # 10 cm forward must stay clear of the cabinet
    return (X_RANGE[0], min(X_RANGE[1], 0.52)), Y_RANGE


def _knock_region(spec, direction) -> Region:        # it falls forward: keep its length in front of it free
    return (X_RANGE[0], min(X_RANGE[1], scene.CAB_FRONT_X - spec.height - 0.04)), Y_RANGE


def _push_aside_region(spec, direction) -> Region:   # room on the side it goes to, the hand clear of the door
    return (X_RANGE[0], min(X_RANGE[1], 0.55)), ((-0.12, 0.10) if direction == "left" else (-0.10, 0.12))


def _place_region(spec, direction) -> Region:        # it is lowered from above: stay near the middle
    return (0.40, 0.60), (-0.18, 0.18)


# --------------------------------------------------------------------------------------------------- records
@dataclass(frozen=True)
class Skill:
    name: str
    does: str                                   # what the robot does
    success_text: str                           # when it counts as a success
    plan: Callable[..., list]                   # (target, second, direction) -> [Primitive]
    success: Callable[[Measurement], bool]
    time_limit_s: float                         # truncation; >= 1.5x the longest expert demo (README)
    eligible: Callable[[objs.ObjectSpec], bool] = lambda spec: True
    target_region: Callable[..., Region] = _anywhere
    door: bool = False                          # acts on the cabinet door, not on an object
    needs_second: bool = False                  # move A near B
    needs_direction: bool = False               # push aside: left or right
    push_direction: Callable[[str | None], str] | None = None  # direction of its push primitive
    corridor: float | None = None               # push skills: metres the swept corridor reaches past the target
                                                # (None: the object's height, it falls that far)


REGISTRY: tuple[Skill, ...] = (
    Skill("pick", "grasp the target object and lift it", "the object is lifted at least 10 cm above the table",
          lambda t, b, d: [P("close to", t), P("grasp", t), P("move up", t)], _pick_success, 7.5),
    Skill("place", "put the held object down on the table", "the object stands upright on the table, released",
          lambda t, b, d: [P("move down", t), P("release", t)], _place_success, 3.0, target_region=_place_region),
    Skill("move_near", "grasp A and move it close to B", "A was moved and ends up less than 10 cm from B",
          lambda t, b, d: [P("close to", t), P("grasp", t), P("move up", t), P("close to", b), P("move down", t),
                           P("release", t)], _move_near_success, 14.0, needs_second=True),
    Skill("open_door", "open the cabinet door", "the door is opened more than 80 degrees",
          lambda t, b, d: [P("close to", "door handle"), P("grasp", "door handle"), P("open", "door"),
                           P("release", "door handle")], lambda m: m.door_angle_deg > DOOR_OPEN_DEG, 9.0, door=True),
    Skill("close_door", "close the cabinet door", "the door is closed to less than 10 degrees",
          lambda t, b, d: [P("close to", "door handle"), P("grasp", "door handle"), P("close", "door"),
                           P("release", "door handle")], lambda m: m.door_angle_deg < DOOR_CLOSED_DEG, 9.0, door=True),
    Skill("push_front", "push the target object forward", "the object moves at least 10 cm forward",
          lambda t, b, d: [P("close to", t), P("push", t, "front")], lambda m: pushed(m, "front") >= PUSH_M, 10.0,
          eligible=lambda spec: not spec.rolls, target_region=_push_front_region,
          push_direction=lambda d: "front", corridor=0.16),
    Skill("push_aside", "push the target object to the left or right", "the object moves at least 10 cm that way",
          lambda t, b, d: [P("close to", t), P("push", t, d)], lambda m: pushed(m, m.direction) >= PUSH_M, 11.5,
          eligible=lambda spec: not spec.rolls, target_region=_push_aside_region, needs_direction=True,
          push_direction=lambda d: d, corridor=0.16),
    Skill("knock_over", "knock the target object over", "the object has fallen over on the table",
          lambda t, b, d: [P("close to", t), P("push", t, "front")], _fallen, 6.0,
          eligible=lambda spec: spec.tall, target_region=_knock_region, push_direction=lambda d: "front"),
)
BY_NAME: dict[str, Skill] = {s.name: s for s in REGISTRY}
SKILLS: tuple[str, ...] = tuple(BY_NAME)
DOOR_SKILLS: tuple[str, ...] = tuple(s.name for s in REGISTRY if s.door)
DESCRIPTIONS: dict[str, tuple[str, str]] = {s.name: (s.does, s.success_text) for s in REGISTRY}


def get(skill: str) -> Skill:
    return BY_NAME[check_skill(skill)]


def check_skill(skill: str) -> str:
    if skill not in BY_NAME:
        raise ValueError(f"unknown skill {skill!r}; MiniWave's skills are: {', '.join(BY_NAME)}")
    return skill


def check_level(level: int) -> int:
    if level not in LEVELS:
        raise ValueError(f"unknown instruction level {level!r}; levels are 1 (verb + noun), 2 (natural language), "
                         "3 (function / intent) and 4 (appearance, location, relations)")
    return int(level)


def eligible_targets(skill: str) -> list[str]:
    """Objects that this skill can be demonstrated on (a sphere cannot be knocked over)."""
    s = get(skill)
    return [] if s.door else [o.name for o in objs.CATALOG if s.eligible(o)]


def plan(skill: str, target: str, second: str | None = None, direction: str | None = None) -> list:
    """The fixed primitive plan of a skill (what the expert executes and the env tracks progress through)."""
    s = get(skill)
    if s.needs_direction and direction not in ("left", "right"):
        raise ValueError(f"{skill} needs direction 'left' or 'right', not {direction!r}")
    if s.needs_second and not second:
        raise ValueError(f"{skill} needs a second object (B) to move the target near")
    return s.plan(target, second, direction)


def success(skill: str, m: Measurement) -> bool:
    return bool(get(skill).success(m))
