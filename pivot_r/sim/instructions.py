"""Language instructions for MiniWave at the paper's four levels.

An instruction is a template (per level, split and skill) with slots filled by referring expressions:

    level 1  machine-style "verb + noun" with the object's catalogue name ("pick the milk carton");
    level 2  natural sentences that name the target, by name or synonym ("can you take the glue off the table?");
    level 3  the target is never named: only what it is for ("could you grab something to pour on my cereal?");
    level 4  the target is never named: appearance, size and location ("push the object behind the red can").

Referring expressions are generated from the scene, never written per scene, and each one is kept only if it
picks out the target alone among the scene's objects; every comparison has a clarity margin so the expression
also stays true when a human would look at the picture (an object 1 cm further left is not "the leftmost").
Templates are split into "train" and held-out "test" phrasings so that generalisation to unseen wording can be
measured; no template string is used by both splits.

Spatial frame. Positions are world (x, y[, z]) in metres; the policy camera looks over the robot's shoulder, so
as seen in the policy image: left = +y, right = -y, "far"/"behind"/"at the back" = +x (farther from the robot
and camera), "near"/"in front"/"closest to the robot" = -x.

`describe` returns structured `Expression`s (text plus what they assert), so tests can re-check every claim
independently; `referring_expressions` is the plain-text view of it.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .objects import ObjectSpec
from .skills import DOOR_SKILLS, LEVELS, SKILLS, check_level, check_skill

SPLITS: tuple[str, ...] = ("train", "test")
DIRECTIONS: tuple[str, ...] = ("left", "right")


class InstructionError(ValueError):
    """No valid instruction can be written (bad arguments, or nothing identifies the target uniquely)."""


@dataclass(frozen=True)
class SceneObject:
    spec: ObjectSpec
    position: np.ndarray   # (x, y, z) world metres


@dataclass(frozen=True)
class Expression:
    """A noun phrase and the claim it makes, so the claim can be verified separately from the wording.

    kind / key:
      name          (noun,)                         level 1-2: the catalogue name or a synonym
      function      (phrase,)                       level 3: the object's own intent phrase
      category      (categories...)                 level 3: "something to drink" etc., one such object present
      appearance    (phrase,)                       level 4: catalogue appearance phrase
      colour        (colour,)                       only object of that colour
      colour_shape  (colour, shape)                 only object with both
      colour_size   (colour, size word)             only object with both
      shape         (shape,)                        only object of that shape
      size          (attr, group_kind, group_value) attr in tall/short/big/small/thin, extreme in the group
      size_abs      ("tall" | "short",)             "the tall one": clearly taller/shorter than all others
      spatial       (side, group_kind, group_value) side in left/right/back/front, extreme in the group
      middle        ()                              middle one of three, left to right
      relation      (rel, anchor name)              rel in behind/front/left/right/near, relative to the anchor
    group_kind is "all", "colour" or "shape" (the objects the superlative ranges over).
    """
    text: str
    kind: str
    key: tuple = ()


# ---------------------------------------------------------------------------------------------------------------
# Clarity margins (metres unless noted). Chosen so a person looking at a 224 px image would agree: 4 cm is
# about a third of a patch at the table's distance and wider than the pose noise of a settled object.

SUPERLATIVE_MARGIN = 0.04   # "leftmost" needs a 4 cm lead over the runner-up
MIDDLE_MARGIN = 0.04        # "the middle one" needs 4 cm to each neighbour
RELATION_MIN = 0.06         # "A behind B": A at least 6 cm behind B ...
RELATION_CONE = 0.7         # ... and at most 0.7x as far sideways (within ~35 degrees of straight behind)
LOOSE_MIN = 0.0             # no other object may even arguably be behind B: nothing behind it at all ...
LOOSE_CONE = 1.5            # ... within ~56 degrees of straight behind
NEAREST_RATIO = 1.5         # "the object closest to B": the runner-up is 1.5x as far ...
NEAREST_GAP = 0.05          # ... and 5 cm further
HEIGHT_MARGIN = 0.025       # "the tallest": 2.5 cm taller than the runner-up
WIDTH_MARGIN = 0.015        # "the thinnest": 1.5 cm narrower
VOLUME_RATIO = 1.3          # "the biggest": 30 % more volume
ABS_HEIGHT_RATIO = 1.6      # "the tall one": 1.6x the height of every other object
SIZE_WORD_GAP = 0.04        # "the large white object": 4 cm of height from every other object of that colour

_SIDES = {"left": np.array([0.0, 1.0]), "right": np.array([0.0, -1.0]),
          "back": np.array([1.0, 0.0]), "front": np.array([-1.0, 0.0])}

# Superlatives ("-most") for groups of three or more, comparatives for pairs: "the red one on the left"
# reads naturally when there are only two red things, "the leftmost red one" when there are more.
_SPATIAL_WORDS = {
    "left": (("the {n} on the left", "the {n} further to the left"),
             ("the leftmost {n}", "the {n} furthest to the left", "the {n} on the far left")),
    "right": (("the {n} on the right", "the {n} further to the right"),
              ("the rightmost {n}", "the {n} furthest to the right", "the {n} on the far right")),
    "back": (("the {n} at the back", "the {n} further from you"),
             ("the {n} furthest back", "the {n} farthest from you", "the {n} at the very back")),
    "front": (("the {n} in front", "the {n} closer to you"),
              ("the {n} closest to you", "the {n} nearest the robot", "the frontmost {n}")),
}
_SIZE_WORDS = {
    "tall": (("taller",), ("tallest",)),
    "short": (("shorter",), ("shortest",)),
    "big": (("bigger", "larger"), ("biggest", "largest")),
    "small": (("smaller",), ("smallest", "tiniest")),
    "thin": (("thinner", "slimmer"), ("thinnest", "slimmest")),
}
_SHAPE_NOUNS = {"box": ("box", "box-shaped object"), "cylinder": ("cylinder", "cylindrical object"),
                "sphere": ("round object", "sphere")}
_ONLY_SHAPE = {"box": ("the only box", "the box-shaped object"),
               "cylinder": ("the only cylinder", "the cylindrical object"),
               "sphere": ("the only round thing", "the object that could roll away")}
_REL_WORDS = {
    "behind": ("the object behind {a}", "the one right behind {a}", "the thing located behind {a}"),
    "front": ("the object in front of {a}", "the one just in front of {a}", "the thing sitting in front of {a}"),
    "left": ("the object to the left of {a}", "the one just left of {a}", "the thing on the left side of {a}"),
    "right": ("the object to the right of {a}", "the one just right of {a}", "the thing on the right side of {a}"),
    "near": ("the object closest to {a}", "the one right next to {a}", "the thing nearest to {a}"),
}
_REL_SIDE = {"behind": "back", "front": "front", "left": "left", "right": "right"}

# Level-3 category intents: the categories each phrase could mean. A snack phrase covers fruit too, because
# a person asked for "something to eat" would happily bring the apple, so the apple makes it ambiguous.
CATEGORY_INTENTS: tuple[tuple[frozenset, tuple[str, ...]], ...] = (
    (frozenset({"drink"}), ("something to drink", "a refreshing beverage", "a cold drink")),
    (frozenset({"snack", "fruit"}), ("something to eat", "a bite to eat", "a little snack")),
    (frozenset({"toy"}), ("something to play with", "a plaything")),
)

# The door is not a SceneObject (there is exactly one, fixed to the table), so its phrases are fixed per
# level; level 3 uses whole intent sentences instead of a door phrase.
DOOR_NAMES: tuple[str, ...] = ("cabinet door", "cupboard door")
_DOOR_L2 = ("the cabinet door", "the door of the cabinet", "the cupboard door")


def _door_side() -> str | None:
    """Which side of the table the door is on, from the scene's geometry rather than from memory."""
    try:  # scene.py is pure Python (no MuJoCo import), but the wording should not break if it is renamed
        from . import scene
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
# Templates. Slots: {t} target, {b} second object (move_near), {dir} left/right (push_aside), {door} door phrase.
# Level 1/2/4 slots take definite noun phrases ("the red can"); level 3 slots take indefinite intent phrases
# ("something to pour on my cereal"), so level-3 sentences refer back with "it" rather than repeat the slot.

TEMPLATES: dict[int, dict[str, dict[str, tuple[str, ...]]]] = {
    1: {
        "train": {
            "pick": ("pick {t}", "pick up {t}"),
            "place": ("place {t}", "put down {t}"),
            "move_near": ("move {t} near {b}", "put {t} near {b}"),
            "open_door": ("open the door", "open the cabinet door"),
            "close_door": ("close the door", "close the cabinet door"),
            "push_front": ("push {t} forward", "push {t} away"),
            "push_aside": ("push {t} {dir}", "push {t} to the {dir}"),
            "knock_over": ("knock over {t}", "knock {t} over"),
        },
        "test": {
            "pick": ("grasp {t}",),
            "place": ("set down {t}",),
            "move_near": ("place {t} next to {b}",),
            "open_door": ("open the cupboard door",),
            "close_door": ("shut the door",),
            "push_front": ("shove {t} forward",),
            "push_aside": ("slide {t} to the {dir}",),
            "knock_over": ("topple {t}",),
        },
    },
    2: {
        "train": {
            "pick": ("Can you please take {t} off the table?", "Please pick up {t}.",
                     "Could you grab {t} and lift it up?", "I'd like you to lift {t} off the table."),
            "place": ("Please put {t} down on the table.", "Could you set {t} back down on the table?",
                      "You're holding {t}; lower it onto the table, please.", "Go ahead and place {t} on the tabletop."),
            "move_near": ("Could you move {t} next to {b}?", "Please put {t} close to {b}.",
                          "Bring {t} over beside {b}, please.", "I'd like {t} to end up near {b}."),
            "open_door": ("Could you open {door} for me?", "Please open {door}.",
                          "Swing {door} open, please.", "Can you pull {door} open?"),
            "close_door": ("Could you close {door}, please?", "Please shut {door}.",
                           "Push {door} closed, please.", "Can you swing {door} shut?"),
            "push_front": ("Please push {t} forward.", "Could you push {t} away from you?",
                           "Slide {t} toward the back of the table, please.",
                           "Give {t} a push so it moves farther away."),
            "push_aside": ("Please push {t} to the {dir}.", "Could you slide {t} over to the {dir}?",
                           "Nudge {t} toward the {dir}, please.", "Give {t} a push to the {dir}."),
            "knock_over": ("Please knock {t} over.", "Could you tip {t} over?",
                           "Push {t} so that it falls over.", "Can you topple {t} onto its side?"),
        },
        "test": {
            "pick": ("Would you mind picking {t} up for me?", "Go ahead and raise {t} into the air."),
            "place": ("Would you rest {t} on the table for me?", "Let go of {t} once it's sitting on the table."),
            "move_near": ("Would you carry {t} over to {b}?", "Set {t} down right by {b}, please."),
            "open_door": ("Would you mind opening {door}?", "Go ahead and get {door} open."),
            "close_door": ("Would you mind closing {door}?", "Go ahead and get {door} shut."),
            "push_front": ("Would you shove {t} a little further from you?",
                           "Nudge {t} toward the far side of the table."),
            "push_aside": ("Would you shove {t} a bit to the {dir}?", "Move {t} sideways to the {dir} by pushing it."),
            "knock_over": ("Would you mind knocking over {t}?", "Make {t} fall over, please."),
        },
    },
    3: {
        "train": {
            "pick": ("Could you please go grab {t} for me?", "I'm looking for {t}; please pick it up.",
                     "I need {t}. Can you lift it off the table?", "Find {t} and pick it up, please."),
            "place": ("You're holding {t}; put it down on the table.",
                      "You have {t} in your hand; set it on the table, please.",
                      "That's {t} in your gripper. Place it back on the table, please.",
                      "The gripper has {t} in it; rest it on the table."),
            "move_near": ("Take {t} and put it close to {b}.", "I want {t} right beside {b}; please move it there.",
                          "Bring {t} over next to {b}.", "Find {t} and set it down near {b}."),
            "open_door": ("I need to get something out of the cabinet.",
                          "Could you give me access to what's inside the cabinet?",
                          "I'd like to see what's stored in the cabinet.",
                          "Let me reach inside the cabinet, please."),
            "close_door": ("The cabinet has been left open; please shut it.", "Keep the dust out of the cabinet, please.",
                           "I'm done with the cabinet, so close it up.", "Don't leave the cabinet open like that."),
            "push_front": ("Find {t} and push it forward.", "Give {t} a shove away from you.",
                           "There's {t} on the table; slide it toward the back.",
                           "Please nudge {t} farther away from you."),
            "push_aside": ("Find {t} and push it to the {dir}.", "Slide {t} over to the {dir}, please.",
                           "There's {t} on the table; nudge it toward the {dir}.", "Could you shove {t} to the {dir}?"),
            "knock_over": ("Find {t} and knock it over.", "I don't need {t} anymore; tip it over.",
                           "Could you topple {t}?", "Push {t} hard enough that it falls over."),
        },
        "test": {
            "pick": ("I could really use {t} right now, would you pick it up?",
                     "Hand me {t} by lifting it off the table."),
            "place": ("Since you're carrying {t}, go ahead and set it down on the table.",
                      "You've picked up {t}; now put it back down on the table."),
            "move_near": ("Could you move {t} so that it ends up by {b}?",
                          "Carry {t} over and leave it next to {b}."),
            "open_door": ("I have to grab something that's kept inside the cabinet.",
                          "Please make the inside of the cabinet reachable."),
            "close_door": ("Someone forgot to close the cabinet; could you take care of it?",
                           "Please make sure nothing can fall out of the cabinet."),
            "push_front": ("Locate {t} and push it toward the far side of the table.",
                           "Could you move {t} away from you by pushing it?"),
            "push_aside": ("Locate {t} and move it to the {dir} with a push.", "Push {t} sideways, toward the {dir}."),
            "knock_over": ("Locate {t} and make it fall onto its side.", "Tip over {t} on the table, please."),
        },
    },
    4: {
        "train": {
            "pick": ("Retrieve {t}.", "Pick up {t}, please.", "Could you lift {t} from the table?",
                     "Grab {t} and hold it up."),
            "place": ("Set {t} down on the table.", "Put {t} you're holding back on the table.",
                      "Lower {t} onto the table and let go.", "Place {t} back on the tabletop."),
            "move_near": ("Move {t} near {b}.", "Put {t} right next to {b}.", "Could you place {t} close to {b}?",
                          "Take {t} over to {b}."),
            "open_door": ("Open {door}.", "Pull open {door}.", "Could you swing open {door}?",
                          "Please open up {door}."),
            "close_door": ("Close {door}.", "Push shut {door}.", "Could you shut {door} for me?",
                           "Please swing shut {door}."),
            "push_front": ("Push {t} forward.", "Slide {t} away from you.", "Give {t} a push toward the back of the table.",
                           "Shove {t} a bit farther away."),
            "push_aside": ("Push {t} to the {dir}.", "Slide {t} toward the {dir}.", "Nudge {t} over to the {dir}.",
                           "Give {t} a shove to the {dir}."),
            "knock_over": ("Knock over {t}.", "Tip {t} over.", "Make {t} topple over.", "Push {t} until it falls down."),
        },
        "test": {
            "pick": ("I'd like you to get {t} off the table.", "Raise {t} off the tabletop."),
            "place": ("Please rest {t} on the table.", "Release {t} so it stands on the table."),
            "move_near": ("Bring {t} so that it's beside {b}.", "Carry {t} over and drop it off near {b}."),
            "open_door": ("Go ahead and fully open {door}.", "I'd like you to swing open {door}."),
            "close_door": ("Go ahead and fully close {door}.", "I'd like you to push shut {door}."),
            "push_front": ("Nudge {t} forward, away from the robot.", "Could you push {t} toward the far edge?"),
            "push_aside": ("Could you push {t} sideways to the {dir}?", "Move {t} a little to the {dir} by pushing it."),
            "knock_over": ("Could you knock {t} onto its side?", "Topple {t}, please."),
        },
    },
}


def template_counts(per_skill: bool = False) -> dict:
    """{level: {split: number of templates}}, or {level: {split: {skill: n}}} with per_skill=True."""
    if per_skill:
        return {lv: {sp: {sk: len(t) for sk, t in by.items()} for sp, by in splits.items()}
                for lv, splits in TEMPLATES.items()}
    return {lv: {sp: sum(len(t) for t in by.values()) for sp, by in splits.items()} for lv, splits in TEMPLATES.items()}


# ---------------------------------------------------------------------------------------------------------------
# Referring expressions

def names_of(spec: ObjectSpec) -> tuple[str, ...]:
    """Every noun that names the object (its catalogue name first)."""
    return (spec.name,) + tuple(spec.synonyms)


def mentions(text: str, phrase: str) -> bool:
    """`phrase` occurs in `text` as whole words (so 'ball' is in 'ball-shaped' but 'scrub' is not 'scrubber')."""
    return re.search(r"\b" + re.escape(phrase.lower()) + r"\b", text.lower()) is not None


def _scene_list(objects: Sequence[SceneObject]) -> str:
    return ", ".join(o.spec.name for o in objects) if len(objects) else "(no objects)"


def _index(objects: Sequence[SceneObject], name: str, role: str = "target") -> int:
    hits = [i for i, o in enumerate(objects) if o.spec.name == name]
    if not hits:
        raise InstructionError(f"{role} object {name!r} is not in the scene; the scene has: {_scene_list(objects)}")
    if len(hits) > 1:
        # Catalogue phrases assume one object per name; a duplicate would make them all ambiguous.
        raise InstructionError(f"{name!r} appears {len(hits)} times in the scene; object names must be unique")
    return hits[0]


def _xy(o: SceneObject) -> np.ndarray:
    return np.asarray(o.position, dtype=float)[:2]


def _volume(spec: ObjectSpec) -> float:
    h = spec.half_size
    if spec.shape == "box":
        return 8.0 * h[0] * h[1] * h[2]
    if spec.shape == "cylinder":
        return float(np.pi * h[0] ** 2 * 2 * h[1])
    return float(4.0 / 3.0 * np.pi * h[0] ** 3)


def _names_expr(t: int, objects: Sequence[SceneObject], level: int) -> list[Expression]:
    spec = objects[t].spec
    nouns = (spec.name,) if level == 1 else names_of(spec)
    # A noun is ambiguous if another object's name contains it ("cup" for the mug when the yogurt cup is
    # there); the reverse is fine ("the yogurt cup" is clear even though "cup" also names the mug).
    other = [n for i, o in enumerate(objects) if i != t for n in names_of(o.spec)]
    return [Expression(f"the {n}", "name", (n,)) for n in nouns if not any(mentions(m, n) for m in other)]


def _level3(t: int, objects: Sequence[SceneObject]) -> list[Expression]:
    spec = objects[t].spec
    others = [o.spec for i, o in enumerate(objects) if i != t]
    out = [Expression(p, "function", (p,)) for p in spec.functions if not any(p in s.functions for s in others)]
    for cats, phrases in CATEGORY_INTENTS:
        if spec.category in cats and not any(s.category in cats for s in others):
            out += [Expression(p, "category", tuple(sorted(cats))) for p in phrases]
    return out


def _extreme(values: dict[int, float], t: int, margin: float, ratio: bool = False) -> bool:
    """Is object t's value above every other one's by `margin` (or by the factor `margin`)?"""
    rest = [v for i, v in values.items() if i != t]
    if not rest:
        return False
    top = max(rest)
    return values[t] >= top * margin if ratio else values[t] - top >= margin


def _groups(t: int, objects: Sequence[SceneObject]) -> list[tuple[str, str | None, list[int], tuple[str, ...]]]:
    """Sets a superlative can range over: the whole scene, or the target's colour / shape mates.
    A colour or shape group is only useful when it has several members but is not the whole scene."""
    spec, n = objects[t].spec, len(objects)
    out = [("all", None, list(range(n)), ("object", "thing", "one"))]
    same_c = [i for i, o in enumerate(objects) if o.spec.color == spec.color]
    if 2 <= len(same_c) < n:
        out.append(("colour", spec.color, same_c, (f"{spec.color} object", f"{spec.color} one")))
    same_s = [i for i, o in enumerate(objects) if o.spec.shape == spec.shape]
    if 2 <= len(same_s) < n:
        out.append(("shape", spec.shape, same_s, _SHAPE_NOUNS[spec.shape]))
    return out


def _attribute_exprs(t: int, objects: Sequence[SceneObject]) -> list[Expression]:
    """Level-4 phrases from colour, shape and size (true wherever the target stands)."""
    spec = objects[t].spec
    others = [o.spec for i, o in enumerate(objects) if i != t]
    out: list[Expression] = []
    # Catalogue phrases describe colour and shape; they are safe unless another object shares both.
    if not any(s.color == spec.color and s.shape == spec.shape for s in others):
        out += [Expression(p, "appearance", (p,)) for p in spec.appearance if not any(p in s.appearance for s in others)]
    c = spec.color
    if not any(s.color == c for s in others):
        out += [Expression(f"the {c} {w}", "colour", (c,)) for w in ("object", "thing", "one")]
    if not any(s.color == c and s.shape == spec.shape for s in others):
        # "round" is an adjective and goes before the colour in English ("the round red object").
        forms = (f"the round {c} object", f"the {c} sphere") if spec.shape == "sphere" else \
            tuple(f"the {c} {w}" for w in _SHAPE_NOUNS[spec.shape])
        out += [Expression(x, "colour_shape", (c, spec.shape)) for x in forms]
    mates = [s for s in others if s.color == c]
    if mates and all(abs(s.height - spec.height) >= SIZE_WORD_GAP and s.size != spec.size for s in mates):
        size = "medium-sized" if spec.size == "medium" else spec.size
        out += [Expression(f"the {size} {c} {w}", "colour_size", (c, spec.size)) for w in ("object", "one")]
    if others and not any(s.shape == spec.shape for s in others):
        out += [Expression(p, "shape", (spec.shape,)) for p in _ONLY_SHAPE[spec.shape]]

    measures = {"tall": lambda s: s.height, "short": lambda s: -s.height, "big": _volume,
                "small": lambda s: 1.0 / _volume(s), "thin": lambda s: -s.width}
    for gkind, gval, members, nouns in _groups(t, objects):
        if len(members) < 2:
            continue
        for attr, f in measures.items():
            vals = {i: f(objects[i].spec) for i in members}
            margin, ratio = ((VOLUME_RATIO, True) if attr in ("big", "small")
                             else (WIDTH_MARGIN if attr == "thin" else HEIGHT_MARGIN, False))
            if not _extreme(vals, t, margin, ratio):
                continue
            adjs = _SIZE_WORDS[attr][0 if len(members) == 2 else 1]
            texts = [f"the {a} {n}" for a in adjs for n in nouns]
            if gkind == "all" and len(members) == 2:
                texts += [f"the {a} of the two" for a in adjs]
            out += [Expression(x, "size", (attr, gkind, gval)) for x in texts]
    if others:
        h, rest = spec.height, [s.height for s in others]
        if h >= ABS_HEIGHT_RATIO * max(rest):
            out += [Expression(p, "size_abs", ("tall",)) for p in ("the tall one", "the only tall object")]
        if h * ABS_HEIGHT_RATIO <= min(rest):
            out += [Expression(p, "size_abs", ("short",)) for p in ("the short one", "the only short object")]
    return out


def _spatial_exprs(t: int, objects: Sequence[SceneObject]) -> list[Expression]:
    out: list[Expression] = []
    for gkind, gval, members, nouns in _groups(t, objects):
        if len(members) < 2:
            continue
        for side, u in _SIDES.items():
            vals = {i: float(_xy(objects[i]) @ u) for i in members}
            if _extreme(vals, t, SUPERLATIVE_MARGIN):
                forms = _SPATIAL_WORDS[side][0 if len(members) == 2 else 1]
                out += [Expression(f.format(n=n), "spatial", (side, gkind, gval)) for f in forms for n in nouns]
    if len(objects) == 3:
        ys = sorted((float(_xy(o)[1]), i) for i, o in enumerate(objects))
        if ys[1][1] == t and ys[1][0] - ys[0][0] >= MIDDLE_MARGIN and ys[2][0] - ys[1][0] >= MIDDLE_MARGIN:
            out += [Expression(p, "middle", ()) for p in ("the middle one of the three, left to right",
                                                          "the object in the middle from left to right")]
    return out


def _relation_holds(d: np.ndarray, u: np.ndarray, min_along: float, cone: float) -> bool:
    along = float(d @ u)
    across = abs(float(d[0] * u[1] - d[1] * u[0]))
    return along > min_along and across <= cone * along


def _relation_exprs(t: int, objects: Sequence[SceneObject], exclude_anchor: int | None) -> list[Expression]:
    out: list[Expression] = []
    for a, anchor in enumerate(objects):
        if a == t or a == exclude_anchor:
            continue
        pa = _xy(anchor)
        rest = [i for i in range(len(objects)) if i not in (a, t)]
        found = []
        for rel, side in _REL_SIDE.items():
            u = _SIDES[side]
            # Strict for the target, loose for everyone else: nobody else may be even arguably there.
            if _relation_holds(_xy(objects[t]) - pa, u, RELATION_MIN, RELATION_CONE) and not any(
                    _relation_holds(_xy(objects[i]) - pa, u, LOOSE_MIN, LOOSE_CONE) for i in rest):
                found.append(rel)
        dist = {i: float(np.linalg.norm(_xy(objects[i]) - pa)) for i in range(len(objects)) if i != a}
        if rest:
            second = min(dist[i] for i in rest)
            if second >= NEAREST_RATIO * dist[t] and second - dist[t] >= NEAREST_GAP:
                found.append("near")
        if not found:
            continue
        # The anchor must itself be described without a relation, or phrases could nest without end.
        anchor_texts = [e.text for e in _attribute_exprs(a, objects) + _spatial_exprs(a, objects)]
        for rel in found:
            out += [Expression(w.format(a=x), "relation", (rel, anchor.spec.name))
                    for w in _REL_WORDS[rel] for x in anchor_texts]
    return out


def describe(level: int, target: str, objects: Sequence[SceneObject], *, spatial: bool = True,
             exclude_anchor: str | None = None) -> list[Expression]:
    """Structured referring expressions for `target` (see `referring_expressions`).

    spatial=False drops location-based phrases (used for `place`, whose target hangs in the gripper);
    exclude_anchor names an object that level-4 relations must not be anchored on (move_near's other object,
    so "move the thing behind the red can near the red can" is never produced).
    """
    level = _level(level)
    t = _index(objects, target)
    if level <= 2:
        out = _names_expr(t, objects, level)
    elif level == 3:
        out = _level3(t, objects)
    else:
        out = _attribute_exprs(t, objects)
        if spatial:
            ex = _index(objects, exclude_anchor, "anchor") if exclude_anchor is not None else None
            out += _spatial_exprs(t, objects) + _relation_exprs(t, objects, ex)
    if level >= 3:
        # Belt and braces: no level-3/4 phrase may contain any scene object's name or synonym.
        banned = re.compile(r"\b(?:" + "|".join(re.escape(n.lower()) for o in objects for n in names_of(o.spec))
                            + r")\b")
        out = [e for e in out if not banned.search(e.text.lower())]
    seen: set[str] = set()
    unique = []
    for e in out:
        if e.text not in seen:
            seen.add(e.text)
            unique.append(e)
    return unique


def referring_expressions(level: int, target: str, objects: Sequence[SceneObject]) -> list[str]:
    """Noun phrases that pick out exactly `target` (an object name) among `objects` at this level
    (level 1/2: names and synonyms; 3: function/intent phrases, plus category intents like 'something to drink'
    only when exactly one drink is present; 4: appearance, colour+shape, size superlatives, spatial
    superlatives and relations to another object). Raise InstructionError if target is not in objects.
    May return [] if none is unique."""
    return [e.text for e in describe(level, target, objects)]


# ---------------------------------------------------------------------------------------------------------------
# Instructions

def _level(level: int) -> int:
    try:
        return check_level(level)
    except ValueError as e:
        raise InstructionError(str(e)) from None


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
                     split: str = "train", target: str | None = None, second: str | None = None,
                     direction: str | None = None) -> str:
    """One instruction. target: object name (None for door skills); second: object B for move_near;
    direction: 'left'|'right' for push_aside (must appear in the text). Raises InstructionError with a
    clear message for: unknown skill/level (use check_skill/check_level), a target or second object not in
    `objects` (message names the missing object and lists the scene's objects), missing target/second/direction
    where the skill needs one, and when no expression at this level identifies the target uniquely."""
    level = _level(level)
    try:
        skill = check_skill(skill)
    except ValueError as e:
        raise InstructionError(str(e)) from None
    if split not in SPLITS:
        raise InstructionError(f"split must be one of {SPLITS}, not {split!r}")
    # Arguments a skill does not use are refused rather than ignored: they usually mean a mixed-up call.
    if second is not None and skill != "move_near":
        raise InstructionError(f"{skill!r} takes no second object (got {second!r}); only move_near does")
    if direction is not None and skill != "push_aside":
        raise InstructionError(f"{skill!r} takes no direction (got {direction!r}); only push_aside does")
    template = _pick(rng, TEMPLATES[level][split][skill])

    if skill in DOOR_SKILLS:
        if target is not None:
            raise InstructionError(f"{skill!r} acts on the cabinet door; pass target=None, not {target!r}")
        phrases = door_phrases(level)
        return _finish(template.format(door=_pick(rng, phrases) if phrases else ""), level)

    if target is None:
        raise InstructionError(f"{skill!r} needs a target object; the scene has: {_scene_list(objects)}")
    _index(objects, target)
    slots: dict[str, str] = {}
    if skill == "move_near":
        if second is None:
            raise InstructionError(f"move_near needs a second object to move {target!r} near; "
                                   f"the scene has: {_scene_list(objects)}")
        if second == target:
            raise InstructionError(f"move_near needs two different objects, got {target!r} twice")
        _index(objects, second, "second")
    if skill == "push_aside":
        if direction not in DIRECTIONS:
            raise InstructionError(f"push_aside needs direction 'left' or 'right', got {direction!r}")
        slots["dir"] = direction

    exprs = describe(level, target, objects, spatial=skill != "place", exclude_anchor=second)
    if not exprs:
        raise InstructionError(f"no level-{level} expression identifies {target!r} uniquely among: "
                               f"{_scene_list(objects)}")
    slots["t"] = _pick_expression(rng, exprs)
    if skill == "move_near":
        b_exprs = [e for e in describe(level, second, objects, exclude_anchor=target) if e.text != slots["t"]]
        if not b_exprs:
            raise InstructionError(f"no level-{level} expression identifies the second object {second!r} "
                                   f"uniquely among: {_scene_list(objects)}")
        slots["b"] = _pick_expression(rng, b_exprs)
    return _finish(template.format(**slots), level)


__all__ = ["InstructionError", "SceneObject", "Expression", "TEMPLATES", "SPLITS", "DIRECTIONS", "CATEGORY_INTENTS",
           "DOOR_NAMES", "door_phrases", "describe", "referring_expressions", "make_instruction", "template_counts",
           "names_of", "mentions", "LEVELS", "SKILLS"]
