"""The `grounded` parser: the paper's VLM stage without a VLM and without privileged progress (docs/design.md §10).

Three steps, each from what a robot could know:
  1. *Read the instruction* (`reading.read`, on the noun phrases of `phrases.chunk`): the skill from verb and
     direction cues ("knock over", "push ... to the left", "put ... next to ..."), with the bundled MiniLM
     comparing the instruction with each skill's description (`Skill.does`) where the cues say nothing.
  2. *Ground the noun phrases* (`grounding.resolve`) on the object list, `info["objects"]` -- perfect
     perception: every number this parser produces assumes it. The skill's plan comes from the skill registry.
  3. *Track progress* (`tracking.ProgressTracker`) through the plan from observations only: the robot state
     and the objects' positions, never the simulator's progress fields nor contacts.

This module joins the three: `ground` reads and grounds an instruction into a `TaskPlan` (what "it" and
"that" refer back to, what the gripper already holds, a wish read again when its phrase names nothing, what
the instruction says not to act on: "do not pick up the apple, ...", "anything except the mug"), and
`GroundedParser` makes that plan once per episode and asks the tracker for the current primitive each step.
Instructions outside the skills (a danger at the table's edge, "move X to the left" with no push) come out of
`read` as a learned skill or a `NEW_TASK` composed of learned primitives, with the reason in `Parse.note`.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from pivot_r.core.primitives import Primitive
from pivot_r.sim import skills
from pivot_r.vlm import grounding
from pivot_r.vlm.base import NoMatchingObject, Observation, Parse, PrimitiveParser, TaskPlan
from pivot_r.vlm.lexicon import CLAUSE_OPENERS, GENERIC_NOUNS, INDEFINITE, STOPWORDS, tokens
from pivot_r.vlm.reading import NEW_TASK, Reading, read
from pivot_r.vlm.things import Thing, names_of, things
from pivot_r.vlm.tracking import ProgressTracker

WISH_MIN = 0.5   # cosine a whole instruction read as a wish needs, after its noun phrase named nothing there
# Words that refer back to the rest of the instruction ("something for *that*", "*its* toy").
_ANAPHORS = frozenset({"it", "its", "that", "this", "their", "his", "her", "them", "these", "those", "one"})


def ground(instruction: str, objects: Sequence[dict]) -> tuple[Reading, TaskPlan]:
    """Read and ground an instruction on the env's object list: the skill and its plan. Raises NoMatchingObject."""
    scene_things = things(objects)
    held = [t.name for t in scene_things if t.held]
    r = read(instruction, held)
    if r.skill in skills.DOOR_SKILLS:
        return r, TaskPlan(r.skill, "door", None, None, tuple(skills.plan(r.skill, "door")))
    excluded = _excluded(r.excluded, scene_things)
    try:
        target = _ground_target(instruction, r, scene_things, held if r.skill == "place" else [], excluded)
    except NoMatchingObject as e:
        if not r.wish or isinstance(e, _Settled):
            raise
        # a second reading after a failed one must be clearly meant
        target = grounding.resolve(f"something {r.wish}", scene_things, exclude=excluded, meaning_min=WISH_MIN)
    second = None
    if r.skill == "move_near":
        second = grounding.resolve(r.second_phrase, scene_things, exclude=(target, *excluded))
    if r.skill == NEW_TASK:
        plan = tuple(Primitive(p, target, d) for p, _, d in r.plan_names)
        return r, TaskPlan(NEW_TASK, target, None, r.direction, plan)
    direction = r.direction
    if r.skill == "push_aside" and direction not in ("left", "right"):
        raise NoMatchingObject(f"{instruction!r}: push it aside, but to which side?")
    return r, TaskPlan(r.skill, target, second, direction, tuple(skills.plan(r.skill, target, second, direction)))


class _Settled(NoMatchingObject):
    """A final answer about what is excluded: no second reading of the instruction as a wish changes it."""


# Words of a phrase that names no object in particular ("anything", "any object", "everything else").
_ANY = INDEFINITE | GENERIC_NOUNS | frozenset({"everything", "else", "other", "others", "them", "objects", "things",
                                              "items", "of", "the", "one", "ones"})


def _excluded(phrases: Sequence[str], scene_things: list[Thing]) -> tuple[str, ...]:
    """The objects the instruction says not to act on: each phrase resolved (all the objects an ambiguous one
    fits); a phrase that names nothing here excludes nothing."""
    out: list[str] = []
    for phrase in phrases:
        try:
            out.append(grounding.resolve(phrase, scene_things))
        except grounding.Ambiguous as e:
            out += e.names
        except NoMatchingObject:
            pass
    return tuple(dict.fromkeys(out))


def _ground_target(instruction: str, r: Reading, scene_things: list[Thing], held: list[str],
                   excluded: tuple[str, ...]) -> str:
    """The target: never an object the instruction says not to act on. "Anything except X" is the one other
    object, when exactly one is left; a phrase that means only an excluded object is a contradiction."""
    phrase = r.target_phrase
    if not excluded:
        return _ground_phrase(phrase, scene_things, held, r.context)
    if phrase and all(w in _ANY or w in STOPWORDS for w in tokens(phrase)):
        rest = [t for t in scene_things if t.name not in excluded]
        if len(rest) == 1:
            return rest[0].name
        raise _Settled(f"{instruction!r}: {phrase!r} other than {', '.join(excluded)} "
                       + (f"fits {names_of(rest)}: say which one" if rest else "leaves nothing on the table"))
    try:
        alone = _ground_phrase(phrase, scene_things, held, r.context)
    except NoMatchingObject:
        alone = None   # e.g. ambiguous on its own: what is excluded may settle it
    if alone is not None and alone not in excluded:
        return alone
    try:
        return _ground_phrase(phrase, scene_things, held, r.context, exclude=excluded)
    except NoMatchingObject:
        if alone is None:
            raise
        raise _Settled(f"{instruction!r} contradicts itself: {phrase!r} is the {alone}, which it also says "
                       "not to act on") from None


def _ground_phrase(phrase: str | None, scene_things: list[Thing], held: list[str], context: str = "",
                   exclude: Sequence[str] = ()) -> str:
    """The object a phrase names: what the gripper holds for "it" (place), else the phrase resolved, with the
    rest of the instruction when the phrase refers back to it; never one of `exclude`."""
    held = [h for h in held if h not in exclude]
    if phrase in (None, "", "it") or (held and phrase in ("them", "that", "this")):
        if len(held) == 1:
            return held[0]
        raise NoMatchingObject(f"the instruction names no object among {names_of(scene_things)}")
    if held:   # place: what is in the hand is the one to put down, if the phrase fits it at all
        try:
            return grounding.resolve(phrase, [t for t in scene_things if t.name in held])
        except NoMatchingObject:
            pass
    words = tokens(phrase)
    anaphoric = context and any(w in _ANAPHORS for w in words[1:] + words[:1])
    if anaphoric:
        # "something for *that*", "its toy": what it refers back to is in the rest of the instruction
        content = [w for w in words if w not in _ANAPHORS and w not in STOPWORDS and w not in GENERIC_NOUNS
                   and w not in INDEFINITE and w not in CLAUSE_OPENERS]
        with_context = f"something {context} {phrase}"
        attempts = ([with_context] if not content else []) + [phrase, with_context]
    else:
        attempts = [phrase]
    error = None
    for text in attempts:
        try:
            return grounding.resolve(text, scene_things, exclude=exclude)
        except NoMatchingObject as e:
            error = error or e
    raise error


# ------------------------------------------------------------------------------------------ the parser
class GroundedParser(PrimitiveParser):
    """Grounds the instruction on the object list (perfect perception) and tracks the plan from the robot
    state; never reads the simulator's progress. `parse` reads `obs.instruction`, `obs.objects`, `obs.state`
    and `obs.history` only."""

    name = "grounded"
    privileged = False
    reads = (("instruction", "the episode's instruction", False),
             ("objects", "info['objects']: every object's true name and position (perfect perception)", True),
             ("state", "proprioception: the end effector's pose and gripper opening", False))

    def reset(self) -> None:
        super().reset()
        self.reading: Reading | None = None
        self.tracker: ProgressTracker | None = None
        self._error: str | None = None

    def resolve_target(self, instruction: str, objects: list[dict]) -> str:
        """The object the instruction refers to ("door" for the door skills); raises NoMatchingObject."""
        return ground(instruction, objects)[1].target

    def plan_for(self, instruction: str, objects: list[dict]) -> TaskPlan:
        """The skill, objects and primitive plan the instruction asks for; raises NoMatchingObject."""
        return ground(instruction, objects)[1]

    def parse(self, obs: Observation) -> Parse:
        # the plan is made once per episode, at its first observation (the objects as they stood then)
        if self.task is None and self._error is None:
            try:
                self.reading, self.task = ground(obs.instruction, obs.objects)
            except NoMatchingObject as e:
                self._error = str(e)
            else:
                self.tracker = ProgressTracker(self.task)
        if self.task is None:
            return Parse(None, None, None, True, f"no matching object: {self._error}")
        if obs.state is None:
            return Parse(self.task.plan[0], self.task, 0, False, "no robot state: the plan's first primitive")
        index = self.tracker.update(np.asarray(obs.state, float), obs.objects)
        return Parse(self.task.plan[index], self.task, index, False, self.reading.note if self.reading else "")


__all__ = ["GroundedParser", "ground", "WISH_MIN"]
