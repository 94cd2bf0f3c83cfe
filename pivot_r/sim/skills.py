"""The 8 SeaWave skills, one `Skill` record each: the single home of what a skill is.

A record says what the skill does (paper, appendix table "skills"), its primitive plan, its success check
on simulator measurements, its time limit, which objects it can use, where its target may stand and its
instruction templates per level and phrasing. The expert's controllers for its primitives (`expert.py`) are
the only other place that knows about a skill.

Adding a skill: append a `Skill` to REGISTRY (a plan from the 10 primitives, a success check on a
`Measurement`, a time limit, templates for every level and both phrasings) and teach the expert any
primitive controller it lacks; `tests/test_skills.py` then drives its success check with a real expert
rollout, and `tests/test_instructions.py` checks its templates.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from pivot_r.core.primitives import Primitive as P
from pivot_r.sim import objects as objs
from pivot_r.sim import scene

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


def push_yaw(direction: str) -> float:
    """The hand's yaw (rad) for a push that way: the closed fingers' wide side faces the push."""
    d = PUSH_DIRECTIONS[direction]
    return float(np.arctan2(d[1], d[0]))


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
    push_high: bool = False                     # push near the top, so the object tips instead of sliding
    starts_held: bool = False                   # the episode starts with the target in the closed gripper
    door_starts_open: bool = False              # the episode starts with the door open
    templates: dict | None = None               # {level: {"train" | "test": (template, ...)}}: instructions.py fills the slots
    corridor: float | None = None               # push skills: metres the swept corridor reaches past the target
                                                # (None: the object's height, it falls that far)


REGISTRY: tuple[Skill, ...] = (
    Skill("pick", "grasp the target object and lift it", "the object is lifted at least 10 cm above the table",
          lambda t, b, d: [P("close to", t), P("grasp", t), P("move up", t)], _pick_success, 7.5,
          templates={
              1: {
                  "train": ('pick {t}',
                        'pick up {t}'),
                  "test": ('grasp {t}',),
              },
              2: {
                  "train": ('Can you please take {t} off the table?',
                        'Please pick up {t}.',
                        'Could you grab {t} and lift it up?',
                        "I'd like you to lift {t} off the table."),
                  "test": ('Would you mind picking {t} up for me?',
                        'Go ahead and raise {t} into the air.'),
              },
              3: {
                  "train": ('Could you please go and grab {t}?',
                        "I'm looking for {t}; please pick it up.",
                        'I need {t}. Can you lift it off the table?',
                        'Find {t} and pick it up, please.'),
                  "test": ('I could really use {t}; would you pick it up?',
                        'Would you lift up {t}, please?'),
              },
              4: {
                  "train": ('Retrieve {t}.',
                        'Pick up {t}, please.',
                        'Could you lift up {t}?',
                        'Grab {t} and hold it up.'),
                  "test": ("I'd like you to pick up {t}.",
                        'Raise {t} and hold it above the tabletop.'),
              },
          }),
    Skill("place", "put the held object down on the table", "the object stands upright on the table, released",
          lambda t, b, d: [P("move down", t), P("release", t)], _place_success, 3.0, target_region=_place_region,
          starts_held=True,
          templates={
              1: {
                  "train": ('place {t}',
                        'put down {t}'),
                  "test": ('set down {t}',),
              },
              2: {
                  "train": ('Please put {t} down on the table.',
                        'Could you set {t} back down on the table?',
                        "You're holding {t}; lower it onto the table, please.",
                        'Go ahead and place {t} on the tabletop.'),
                  "test": ('Would you rest {t} on the table for me?',
                        "Let go of {t} once it's sitting on the table."),
              },
              3: {
                  "train": ("You're holding {t}; put it down on the table.",
                        'What you have in your hand is {t}; set it on the table, please.',
                        'In your gripper is {t}. Place it back on the table, please.',
                        'The gripper is holding {t}; rest it on the table.'),
                  "test": ("Since you're carrying {t}, go ahead and set it down on the table.",
                        "You've picked up {t}; now put it back down on the table."),
              },
              4: {
                  "train": ('Now set down {t}.',
                        "You're carrying {t}; put it back on the table.",
                        'Lower {t} and let go of it on the table.',
                        'Release {t} and leave it standing on the tabletop.'),
                  "test": ('Please rest {t}, letting it stand on the table.',
                        'Release {t} and let it stand on the table.'),
              },
          }),
    Skill("move_near", "grasp A and move it close to B", "A was moved, set down on the table and released less than 10 cm from B",
          lambda t, b, d: [P("close to", t), P("grasp", t), P("move up", t), P("close to", b), P("move down", t),
                           P("release", t)], _move_near_success, 14.0, needs_second=True,
          templates={
              1: {
                  "train": ('move {t} near {b}',
                        'put {t} near {b}'),
                  "test": ('place {t} next to {b}',),
              },
              2: {
                  "train": ('Could you move {t} next to {b}?',
                        'Please put {t} close to {b}.',
                        'Bring {t} over beside {b}, please.',
                        "I'd like {t} to end up near {b}."),
                  "test": ('Would you carry {t} over to {b}?',
                        'Set {t} down right by {b}, please.'),
              },
              3: {
                  "train": ('Take {t} and put it close to {b}.',
                        'Please find {t} and move it right beside {b}.',
                        'Pick up {t} and bring it over next to {b}.',
                        'Find {t} and set it down near {b}.'),
                  "test": ('Could you get {t} and make it end up by {b}?',
                        'Grab {t}, carry it over and leave it next to {b}.'),
              },
              4: {
                  "train": ('Take {t} and move it near {b}.',
                        'Pick up {t} and put it right next to {b}.',
                        'Could you grab {t} and place it close to {b}?',
                        'Lift {t} and take it over to {b}.'),
                  "test": ('Bring {t} and set it beside {b}.',
                        'Lift {t}, carry it over and drop it off near {b}.'),
              },
          }),
    Skill("open_door", "open the cabinet door", "the door is opened more than 80 degrees",
          lambda t, b, d: [P("close to", "door handle"), P("grasp", "door handle"), P("open", "door"),
                           P("release", "door handle")], lambda m: m.door_angle_deg > DOOR_OPEN_DEG, 9.0, door=True,
          templates={
              1: {
                  "train": ('open the door',
                        'open the cabinet door'),
                  "test": ('open the cupboard door',),
              },
              2: {
                  "train": ('Could you open {door} for me?',
                        'Please open {door}.',
                        'Swing {door} open, please.',
                        'Can you pull {door} open?'),
                  "test": ('Would you mind opening {door}?',
                        'Go ahead and get {door} open.'),
              },
              3: {
                  "train": ('I need to get something out of the cabinet.',
                        "Could you give me access to what's inside the cabinet?",
                        "I'd like to see what's stored in the cabinet.",
                        'Let me reach inside the cabinet, please.'),
                  "test": ("I have to grab something that's kept inside the cabinet.",
                        'Please make the inside of the cabinet reachable.'),
              },
              4: {
                  "train": ('Open {door}.',
                        'Pull open {door}.',
                        'Could you swing open {door}?',
                        'Please open up {door}.'),
                  "test": ('Go ahead and fully open {door}.',
                        "I'd like you to swing open {door}."),
              },
          }),
    Skill("close_door", "close the cabinet door", "the door is closed to less than 10 degrees",
          lambda t, b, d: [P("close to", "door handle"), P("grasp", "door handle"), P("close", "door"),
                           P("release", "door handle")], lambda m: m.door_angle_deg < DOOR_CLOSED_DEG, 9.0, door=True,
          door_starts_open=True,
          templates={
              1: {
                  "train": ('close the door',
                        'close the cabinet door'),
                  "test": ('shut the door',),
              },
              2: {
                  "train": ('Could you close {door}, please?',
                        'Please shut {door}.',
                        'Push {door} closed, please.',
                        'Can you swing {door} shut?'),
                  "test": ('Would you mind closing {door}?',
                        'Go ahead and get {door} shut.'),
              },
              3: {
                  "train": ('The cabinet has been left open; please shut it.',
                        'Keep the dust out of the cabinet, please.',
                        "I'm done with the cabinet, so close it up.",
                        "Don't leave the cabinet open like that."),
                  "test": ('Someone forgot to close the cabinet; could you take care of it?',
                        'Please make sure nothing can fall out of the cabinet.'),
              },
              4: {
                  "train": ('Close {door}.',
                        'Push shut {door}.',
                        'Could you please shut {door}?',
                        'Please swing shut {door}.'),
                  "test": ('Go ahead and fully close {door}.',
                        "I'd like you to push shut {door}."),
              },
          }),
    Skill("push_front", "push the target object forward", "the object moves at least 10 cm forward",
          lambda t, b, d: [P("close to", t), P("push", t, "front")], lambda m: pushed(m, "front") >= PUSH_M, 10.0,
          eligible=lambda spec: not spec.rolls, target_region=_push_front_region,
          push_direction=lambda d: "front", corridor=0.16,
          templates={
              1: {
                  "train": ('push {t} forward',
                        'push {t} away'),
                  "test": ('shove {t} forward',),
              },
              2: {
                  "train": ('Please push {t} forward.',
                        'Could you push {t} away from you?',
                        'Slide {t} toward the back of the table, please.',
                        'Give {t} a push so it moves farther away.'),
                  "test": ('Would you shove {t} a little further from you?',
                        'Nudge {t} toward the far side of the table.'),
              },
              3: {
                  "train": ('Find {t} and push it forward.',
                        'Find {t} and give it a shove away from you.',
                        'Look for {t} and slide it toward the back.',
                        'Please locate {t} and nudge it farther away from you.'),
                  "test": ('Locate {t} and push it toward the far side of the table.',
                        'Could you locate {t} and push it away from you?'),
              },
              4: {
                  "train": ('Go to {t} and push it forward.',
                        'Take {t} and slide it away from you.',
                        'Push {t}, moving it toward the back of the table.',
                        'Shove {t}; it should end up a bit farther away.'),
                  "test": ('Go over to {t} and nudge it forward, away from the robot.',
                        'Could you take {t} and push it toward the far edge?'),
              },
          }),
    Skill("push_aside", "push the target object to the left or right", "the object moves at least 10 cm that way",
          lambda t, b, d: [P("close to", t), P("push", t, d)], lambda m: pushed(m, m.direction) >= PUSH_M, 13.0,
          eligible=lambda spec: not spec.rolls, target_region=_push_aside_region, needs_direction=True,
          push_direction=lambda d: d, corridor=0.16,
          templates={
              1: {
                  "train": ('push {t} {dir}',
                        'push {t} to the {dir}'),
                  "test": ('slide {t} to the {dir}',),
              },
              2: {
                  "train": ('Please push {t} to the {dir}.',
                        'Could you slide {t} over to the {dir}?',
                        'Nudge {t} toward the {dir}, please.',
                        'Give {t} a push to the {dir}.'),
                  "test": ('Would you shove {t} a bit to the {dir}?',
                        'Move {t} sideways to the {dir} by pushing it.'),
              },
              3: {
                  "train": ('Find {t} and push it to the {dir}.',
                        'Spot {t} and slide it over to the {dir}, please.',
                        "There's {t}; nudge it toward the {dir}.",
                        'Could you find {t} and shove it to the {dir}?'),
                  "test": ('Locate {t} and move it to the {dir} with a push.',
                        'Go to {t} and push it sideways, toward the {dir}.'),
              },
              4: {
                  "train": ('Push {t}. It should go to the {dir}.',
                        'Take {t} and slide it toward the {dir}.',
                        'Find {t} and nudge it over to the {dir}.',
                        'Go to {t} and give it a shove to the {dir}.'),
                  "test": ('Could you take {t} and push it sideways to the {dir}?',
                        'Push {t}, moving it a little to the {dir}.'),
              },
          }),
    Skill("knock_over", "knock the target object over", "the object has fallen over on the table",
          lambda t, b, d: [P("close to", t), P("push", t, "front")], _fallen, 6.0,
          eligible=lambda spec: spec.tall, target_region=_knock_region, push_direction=lambda d: "front",
          push_high=True,
          templates={
              1: {
                  "train": ('knock over {t}',
                        'knock {t} over'),
                  "test": ('topple {t}',),
              },
              2: {
                  "train": ('Please knock {t} over.',
                        'Could you tip {t} over?',
                        'Push {t} so that it falls over.',
                        'Can you topple {t} onto its side?'),
                  "test": ('Would you mind knocking over {t}?',
                        'Make {t} fall over, please.'),
              },
              3: {
                  "train": ('Find {t} and knock it over.',
                        "I don't need {t}; tip it over.",
                        'Could you topple {t}?',
                        'Take {t} and push it hard enough that it falls over.'),
                  "test": ('Locate {t} and make it fall onto its side.',
                        'Please tip over {t}.'),
              },
              4: {
                  "train": ('Knock over {t}.',
                        'Tip over {t}.',
                        'Bump {t} and make it topple over.',
                        'Push {t} and keep pushing until it falls down.'),
                  "test": ('Could you knock over {t}?',
                        'Topple {t}, please.'),
              },
          }),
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
