"""Language instructions for MiniWave at the paper's four levels.

An instruction is a template (per level, phrasing split and skill) with slots filled by referring expressions:

    level 1  machine-style "verb + noun" with the object's catalogue name ("pick the milk carton");
    level 2  natural sentences that name the target, by name or synonym ("can you take the glue off the table?");
    level 3  the target is never named: only what it is for ("could you please go and grab something to pour on
             my cereal?");
    level 4  the target is never named: appearance, size and location ("take the object that is behind the red can
             and push it forward").

Templates are split into "train" and held-out "test" phrasings (the *phrasing split*; the dataset's demo split is
a different thing) so that generalisation to unseen wording can be measured; no template string is in both.

The referring expressions that fill the slots are `pivot_r.sim.expressions`.
"""
from __future__ import annotations

import re
from typing import Sequence

import numpy as np

from pivot_r.sim.expressions import (
    _DOOR_L2,
    Expression,
    InstructionError,
    SceneObject,
    _index,
    _level,
    _scene_list,
    describe,
    mentions,
    names_of,
    referring_expressions,
)
from pivot_r.sim.intents import CATEGORY_PHRASES, FUNCTION_PHRASES, INTENTS, fits, fitting_objects, phrase_intents
from pivot_r.sim.skills import DOOR_SKILLS, LEVELS, REGISTRY, SKILLS, check_skill
from pivot_r.sim.skills import get as skill_record

PHRASINGS: tuple[str, ...] = ("train", "test")   # the phrasing split: which templates a task may use
DIRECTIONS: tuple[str, ...] = ("left", "right")

# The door is not a SceneObject (there is exactly one, fixed to the table), so its phrases are fixed per
# level; level 3 uses whole intent sentences instead of a door phrase.
DOOR_NAMES: tuple[str, ...] = ("cabinet door", "cupboard door")


def _door_side() -> str | None:
    """Which side of the table the door is on, from the scene's geometry rather than from memory."""
    try:  # scene.py is pure Python (no MuJoCo import), but the wording should not break if it is renamed
        from pivot_r.sim import scene
        centre_y = scene.CAB_HINGE_Y + scene.DOOR_WIDTH / 2
    except (ImportError, AttributeError):
        centre_y = -0.2   # the cabinet was specified at the back right
    return "left" if centre_y > 0.08 else ("right" if centre_y < -0.08 else None)


def door_phrases(level: int) -> tuple[str, ...]:
    """Noun phrases for the cabinet door at levels 2 and 4 (level 1 and 3 templates spell it out)."""
    if level == 2:
        return _DOOR_L2
    if level == 4:
        side = _door_side()
        where = ((f"the brown door on the {side} side of the table", f"the brown door at the back {side}")
                 if side else ("the brown door at the back of the table",
                               "the brown door at the far end of the table"))
        return where + ("the brown door of the cream cabinet", "the brown panel with the silver handle")
    return ()



# ---------------------------------------------------------------------------------------------------------------
# Templates live in each skill's record (`skills.REGISTRY`); this is the view by level and phrasing.
# Slots: {t} target, {b} second object (move_near), {dir} left/right (push_aside), {door} door phrase.
# Level 1/2/4 slots take definite noun phrases ("the red can"); level 3 slots take indefinite intent phrases
# ("something to pour on my cereal"). At levels 3 and 4 an object slot is followed only by punctuation, "and" or
# the end of the sentence, and the sentence refers back with "it": a direction or place written right after a
# description would be read as part of it ("push something to wipe the table clean to the left").

TEMPLATES: dict[int, dict[str, dict[str, tuple[str, ...]]]] = {
    level: {phrasing: {s.name: s.templates[level][phrasing] for s in REGISTRY} for phrasing in PHRASINGS}
    for level in LEVELS}

# Levels whose slots take open-ended descriptions, and what may follow a slot there (see the comment above).
_CLOSED_SLOT_LEVELS = (3, 4)
_SLOT_FOLLOWERS = re.compile(r"(?:$|[.,;:?!]| and )")


def slot_is_closed(template: str, slot: str) -> bool:
    """Is every occurrence of `{slot}` in `template` followed by punctuation, " and " or the end?"""
    marker = "{" + slot + "}"
    starts = [m.end() for m in re.finditer(re.escape(marker), template)]
    return all(_SLOT_FOLLOWERS.match(template, i) for i in starts)


def template_counts(per_skill: bool = False) -> dict:
    """{level: {phrasing: number of templates}}, or {level: {phrasing: {skill: n}}} with per_skill=True."""
    if per_skill:
        return {lv: {sp: {sk: len(t) for sk, t in by.items()} for sp, by in splits.items()}
                for lv, splits in TEMPLATES.items()}
    return {lv: {sp: sum(len(t) for t in by.values()) for sp, by in splits.items()} for lv, splits in TEMPLATES.items()}


def _pick(rng: np.random.Generator, items: Sequence):
    return items[int(rng.integers(len(items)))]


def _pick_expression(rng: np.random.Generator, exprs: list[Expression]) -> str:
    # Choose the kind of description first, then a wording: otherwise relations (anchor phrases x relation
    # words) would outnumber everything else and level 4 would be mostly "the object behind ...".
    kinds = list(dict.fromkeys(e.kind for e in exprs))
    kind = _pick(rng, kinds)
    return _pick(rng, [e.text for e in exprs if e.kind == kind])


def _finish(text: str, level: int) -> str:
    text = re.sub(r"\s+", " ", text).strip()
    # Level 1 stays lower-case like a machine command; natural levels start with a capital.
    return text if level == 1 else text[:1].upper() + text[1:]


def make_instruction(level: int, skill: str, objects: Sequence[SceneObject], rng: np.random.Generator,
                     phrasing: str = "train", target: str | None = None, second: str | None = None,
                     direction: str | None = None) -> str:
    """One instruction. phrasing: 'train' (default) or held-out 'test' templates; target: object name (None for
    door skills); second: object B for move_near;
    direction: 'left'|'right' for push_aside (must appear in the text). Raises InstructionError with a
    clear message for: unknown skill/level (use check_skill/check_level), a target or second object not in
    `objects` (message names the missing object and lists the scene's objects), missing target/second/direction
    where the skill needs one, and when no expression at this level identifies the target uniquely."""
    level = _level(level)
    try:
        skill = check_skill(skill)
    except ValueError as e:
        raise InstructionError(str(e)) from None
    if phrasing not in PHRASINGS:
        raise InstructionError(f"phrasing split must be one of {PHRASINGS}, not {phrasing!r}")
    # Arguments a skill does not use are refused rather than ignored: they usually mean a mixed-up call.
    record = skill_record(skill)
    if second is not None and not record.needs_second:
        raise InstructionError(f"{skill!r} takes no second object (got {second!r}); only move_near does")
    if direction is not None and not record.needs_direction:
        raise InstructionError(f"{skill!r} takes no direction (got {direction!r}); only push_aside does")
    template = _pick(rng, TEMPLATES[level][phrasing][skill])

    if skill in DOOR_SKILLS:
        if target is not None:
            raise InstructionError(f"{skill!r} acts on the cabinet door; pass target=None, not {target!r}")
        phrases = door_phrases(level)
        return _finish(template.format(door=_pick(rng, phrases) if phrases else ""), level)

    if target is None:
        raise InstructionError(f"{skill!r} needs a target object; the scene has: {_scene_list(objects)}")
    _index(objects, target)
    slots: dict[str, str] = {}
    if record.needs_second:
        if second is None:
            raise InstructionError(f"move_near needs a second object to move {target!r} near; "
                                   f"the scene has: {_scene_list(objects)}")
        if second == target:
            raise InstructionError(f"move_near needs two different objects, got {target!r} twice")
        _index(objects, second, "second")
    if record.needs_direction:
        if direction not in DIRECTIONS:
            raise InstructionError(f"push_aside needs direction 'left' or 'right', got {direction!r}")
        slots["dir"] = direction

    # a target held in the gripper has no place on the table to describe
    exprs = describe(level, target, objects, spatial=not record.starts_held, exclude_anchor=second)
    if not exprs:
        raise InstructionError(f"no level-{level} expression identifies {target!r} uniquely among: "
                               f"{_scene_list(objects)}")
    slots["t"] = _pick_expression(rng, exprs)
    if record.needs_second:
        # B's description must not begin with A's or the other way round: "something to drink" and "something
        # to drink hot chocolate from" read as the same object until the last words.
        b_exprs = [e for e in describe(level, second, objects, exclude_anchor=target)
                   if not (e.text.startswith(slots["t"]) or slots["t"].startswith(e.text))]
        if not b_exprs:
            raise InstructionError(f"no level-{level} expression identifies the second object {second!r} "
                                   f"uniquely among: {_scene_list(objects)}")
        slots["b"] = _pick_expression(rng, b_exprs)
    return _finish(template.format(**slots), level)


__all__ = ["InstructionError", "SceneObject", "Expression", "TEMPLATES", "PHRASINGS", "DIRECTIONS",
           "INTENTS", "FUNCTION_PHRASES", "CATEGORY_PHRASES", "phrase_intents", "fits", "fitting_objects",
           "DOOR_NAMES", "door_phrases", "describe", "referring_expressions", "make_instruction", "template_counts",
           "slot_is_closed", "names_of", "mentions", "LEVELS", "SKILLS"]
