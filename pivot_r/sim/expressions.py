"""Referring expressions for MiniWave's instructions: what a person could call the target in this scene.

Referring expressions are generated from the scene, never written per scene, and each one is kept only if a
person looking at the scene would pick exactly the target without hesitating:
  * level 3 decides this by meaning: every intent phrase is tagged with the intents it expresses
    (`FUNCTION_PHRASES`, `CATEGORY_PHRASES`, vocabulary `INTENTS`), every object lists the intents it can serve
    (`ObjectSpec.serves`), and a phrase is used only if the target is the one scene object that serves them all;
  * level 4 comparisons need a clear margin over every other object they range over (the constants below).

No garden paths. At levels 3 and 4 every object slot is followed only by punctuation or "and", so nothing after
the referring expression can be read as part of it ("Move the yellow one closer to you a little to the left" was
one); and location phrases after a noun are relative clauses ("the one that's closer to you"), so a motion verb
cannot take them as its goal ("take the object behind the red can" can be read as "put it behind the can").

Spatial frame. Positions are world (x, y, z) in metres: left = +y, right = -y, "far"/"behind"/"at the back" = +x
(farther from the robot), "near"/"in front"/"closest to you" = -x. The policy camera is rolled so that its image
shows this frame (up = far, left = left), and the spatial words are judged where each object's centre appears in
that image (`scene.policy_view`), not on the table: from the camera at the robot's left, a tall object's centre
appears further right than a short one standing at the same y.

`describe` returns structured `Expression`s (text plus what they assert), so tests can re-check every claim
independently; `referring_expressions` is the plain-text view of it.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from pivot_r.sim import scene
from pivot_r.sim.intents import CATEGORY_PHRASES, FUNCTION_PHRASES, fits
from pivot_r.sim.objects import ObjectSpec
from pivot_r.sim.skills import check_level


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
      function      (intents...)                    level 3: an intent phrase only the target serves
      category      (intents...)                    level 3: a broad one ("something to drink"), same rule
      appearance    (phrase,)                       level 4: catalogue appearance phrase
      colour        (colour,)                       only object of that colour
      colour_shape  (colour, shape)                 only object with both
      colour_size   (colour, size word)             "small"/"large" among its colour mates, by a clear ratio
      shape         (shape,)                        only object of that shape
      size          (attr, group_kind, group_value) attr in tall/short/big/small/thin, beats every group member
      size_abs      ("tall" | "short",)             "the only tall object": tall, and every other one is not
      spatial       (side, group_kind, group_value) side in left/right/back/front, leads every group member
      middle        ()                              middle one of three standing in a side-to-side row
      relation      (rel, anchor name)              rel in behind/front/left/right/near, relative to the anchor
    group_kind is "all", "colour" or "shape" (the objects the comparison ranges over).
    """
    text: str
    kind: str
    key: tuple = ()


# ---------------------------------------------------------------------------------------------------------------
# Clarity margins (metres unless noted). Each is a margin over EVERY other object a phrase ranges over, not just
# over the runner-up of one group, and each is big enough that a person glancing at the table would not hesitate
# (the layout keeps objects >= 7.5 cm apart, objects are 3-9 cm across).

# Location. 8 cm is more than the width of any object, so the leader is clearly past the others rather than
# beside them, and it survives the few centimetres that perspective shifts an object in the image.
SIDE_MARGIN = 0.08          # "the leftmost one", "the one that's closer to you": 8 cm lead over each other one
MIDDLE_GAP = 0.08           # "the middle one of the three": 8 cm sideways to each neighbour ...
MIDDLE_ROW_SLOPE = 0.5      # ... and each neighbour at most 0.5x as far front/back as sideways (a row, not a column)
RELATION_MIN = 0.08         # "A behind B": A at least 8 cm behind B (past it, not beside it) ...
RELATION_CONE = 0.7         # ... and at most 0.7x as far sideways (within ~35 degrees of straight behind)
LOOSE_MIN = 0.0             # no other object may even arguably be behind B: nothing behind it at all ...
LOOSE_CONE = 1.5            # ... within ~56 degrees of straight behind
NEAREST_RATIO = 1.5         # "the object closest to B": every other object is 1.5x as far ...
NEAREST_GAP = 0.05          # ... and 5 cm further

# Size. Heights are compared by ratio as well as by difference because perspective scales a far object down by
# up to ~20 % against a near one; a 25 % lead (and 2.5 cm) still reads the same way from anywhere on the table.
HEIGHT_RATIO = 1.25         # "the tallest / the shorter": 1.25x the height of each other one ...
HEIGHT_MARGIN = 0.025       # ... and 2.5 cm more
# "Thin" has two readings: narrow (the glue stick) and flat (the sponge). The target must win under both, so
# "the thinner box" is never the milk carton while a flat sponge is there.
WIDTH_MARGIN = 0.015        # its largest horizontal extent 1.5 cm less than each other one's ...
THICKNESS_MARGIN = 0.01     # ... and its smallest extent in any direction 1 cm less
# Volume grows with the cube of size, so 2x volume is only ~1.26x in each direction: the least a person calls
# "bigger" at a glance. The heights must agree too: a tall thin stick is not "bigger" than a squat ball, nor
# "smaller" than it.
VOLUME_RATIO = 2.0
# Absolute words are only used when the scene splits into clearly different sizes: "the only short object" must
# be short, and nothing else may be arguably short (the 6.6 cm apple next to a 4 cm sponge is short too).
SHORT_MAX = 0.08            # short: under 8 cm (a hand's width) ...
NOT_SHORT_MIN = 0.12        # ... and every other object at least 12 cm tall
TALL_MIN = 0.16             # tall: at least 16 cm ...
NOT_TALL_MAX = 0.10         # ... and every other object at most 10 cm
COLOUR_SIZE_RATIO = 1.5     # "the small red one": each other red object 1.5x its height (and the other size word)

_SIDES = {"left": np.array([0.0, 1.0]), "right": np.array([0.0, -1.0]),
          "back": np.array([1.0, 0.0]), "front": np.array([-1.0, 0.0])}

# Comparatives for pairs, superlatives for groups of three or more: "the left red one" reads naturally when there
# are only two red things, "the leftmost red one" when there are more. Every form is either a prenominal adjective
# ("the leftmost one") or a relative clause ("the one that is furthest back"), never a bare prepositional phrase.
_SPATIAL_WORDS = {
    "left": (("the left {n}", "the {n} that is on the left", "the {n} that's further to the left"),
             ("the leftmost {n}", "the {n} that is furthest to the left", "the {n} that's on the far left")),
    "right": (("the right {n}", "the {n} that is on the right", "the {n} that's further to the right"),
              ("the rightmost {n}", "the {n} that is furthest to the right", "the {n} that's on the far right")),
    "back": (("the {n} that is at the back", "the {n} that's further from you"),
             ("the {n} that is furthest back", "the {n} that's farthest from you",
              "the {n} that sits at the very back")),
    "front": (("the front {n}", "the {n} that is in front", "the {n} that's closer to you"),
              ("the frontmost {n}", "the {n} that is closest to you", "the {n} that's nearest the robot")),
}
_SIZE_WORDS = {
    "tall": (("taller",), ("tallest",)),
    "short": (("shorter",), ("shortest",)),
    "big": (("bigger", "larger"), ("biggest", "largest")),
    "small": (("smaller",), ("smallest", "tiniest")),
    "thin": (("thinner", "slimmer"), ("thinnest", "slimmest")),
}
# Shape nouns avoid "round" (a can is round seen from above) and a bare "box" (nobody calls a sponge a box).
_SHAPE_NOUNS = {"box": ("box-shaped object", "rectangular object"), "cylinder": ("cylinder", "cylindrical object"),
                "sphere": ("sphere", "spherical object")}
_ONLY_SHAPE = {"box": ("the only box-shaped object", "the rectangular object"),
               "cylinder": ("the only cylinder", "the cylindrical object"),
               "sphere": ("the only sphere", "the spherical object")}
# Colour + shape, adjectives in English order (shape before colour): "the rectangular yellow object".
_COLOUR_SHAPE = {"box": ("the {c} box-shaped object", "the rectangular {c} object"),
                 "cylinder": ("the {c} cylinder", "the cylindrical {c} object"),
                 "sphere": ("the {c} sphere", "the spherical {c} object")}
# No "just" or "directly": the cone allows ~35 degrees and any distance, so a word claiming closeness or alignment
# would be a claim the geometry does not check.
_REL_WORDS = {
    "behind": ("the object that is behind {a}", "the one that's behind {a}", "the thing that sits behind {a}"),
    "front": ("the object that is in front of {a}", "the one that's in front of {a}",
              "the thing that sits in front of {a}"),
    "left": ("the object that is to the left of {a}", "the one that's on the left side of {a}",
             "the thing that sits to the left of {a}"),
    "right": ("the object that is to the right of {a}", "the one that's on the right side of {a}",
              "the thing that sits to the right of {a}"),
    "near": ("the object that is closest to {a}", "the one that's nearest to {a}",
             "the thing that sits closest to {a}"),
}
_REL_SIDE = {"behind": "back", "front": "front", "left": "left", "right": "right"}
_MIDDLE_WORDS = ("the middle one of the three", "the one that is in the middle of the row")
# Expression kinds that describe an object by itself: the only ones a relation may be anchored on, so phrases
# never nest ("the object behind the one that is left of ...") and the anchor stays easy to find.
_INTRINSIC_KINDS = ("appearance", "colour", "colour_shape", "colour_size", "shape")
_DOOR_L2 = ("the cabinet door", "the door of the cabinet", "the cupboard door")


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
    """(far, left) of the object's centre as the policy image shows it, in metres at the table centre."""
    return scene.policy_view(o.position)


def _thickness(spec: ObjectSpec) -> float:
    """Smallest extent in any direction: what makes a flat sponge look thin."""
    if spec.shape == "box":
        return 2.0 * min(spec.half_size)
    return min(2.0 * spec.half_size[0], spec.height)


def _names_expr(t: int, objects: Sequence[SceneObject], level: int) -> list[Expression]:
    spec = objects[t].spec
    nouns = (spec.name,) if level == 1 else names_of(spec)
    # A noun is ambiguous if another object's name contains it ("cup" for the mug when the yogurt cup is
    # there); the reverse is fine ("the yogurt cup" is clear even though "cup" also names the mug).
    other = [n for i, o in enumerate(objects) if i != t for n in names_of(o.spec)]
    return [Expression(f"the {n}", "name", (n,)) for n in nouns if not any(mentions(m, n) for m in other)]


# ----- level 3 ---------------------------------------------------------------------------------------------------

def _level3(t: int, objects: Sequence[SceneObject]) -> list[Expression]:
    # Any tagged phrase the target fits may describe it, not only the ones written for it ("something for a
    # light breakfast" names the apple when no yogurt, milk or juice is there), but only if it fits nothing else.
    spec = objects[t].spec
    others = [o.spec for i, o in enumerate(objects) if i != t]
    out = []
    for kind, table in (("function", FUNCTION_PHRASES), ("category", CATEGORY_PHRASES)):
        for phrase, intents in table.items():
            if fits(phrase, spec) and not any(fits(phrase, s) for s in others):
                out.append(Expression(phrase, kind, tuple(sorted(intents))))
    return out


# ----- level 4: what the object looks like ---------------------------------------------------------------------

def _groups(t: int, objects: Sequence[SceneObject]) -> list[tuple[str, str | None, list[int], tuple[str, ...]]]:
    """Sets a comparison can range over: the whole scene, or the target's colour / shape mates.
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


def _intrinsic_exprs(t: int, objects: Sequence[SceneObject]) -> list[Expression]:
    """Colour and shape phrases: true wherever the target stands, and needing no comparison of sizes."""
    spec = objects[t].spec
    others = [o.spec for i, o in enumerate(objects) if i != t]
    c, shape = spec.color, spec.shape
    out: list[Expression] = []
    colour_shape_unique = not any(s.color == c and s.shape == shape for s in others)
    # Catalogue appearance phrases describe colour and shape; they are safe unless another object shares both.
    if colour_shape_unique:
        out += [Expression(p, "appearance", (p,)) for p in spec.appearance
                if not any(p in s.appearance for s in others)]
    if not any(s.color == c for s in others):
        out += [Expression(f"the {c} {w}", "colour", (c,)) for w in ("object", "thing", "one")]
    if colour_shape_unique:
        out += [Expression(f.format(c=c), "colour_shape", (c, shape)) for f in _COLOUR_SHAPE[shape]]
    word = _colour_size_word(spec, [s for s in others if s.color == c])
    if word:
        out += [Expression(f"the {word} {c} {w}", "colour_size", (c, word)) for w in ("object", "one")]
    if others and not any(s.shape == shape for s in others):
        out += [Expression(p, "shape", (shape,)) for p in _ONLY_SHAPE[shape]]
    return out


def _colour_size_word(spec: ObjectSpec, mates: list[ObjectSpec]) -> str | None:
    """"small" or "large" if that word is true of the target and clearly false of each same-coloured object.
    "Medium-sized" is never used: among two objects it leaves a person wondering "medium compared to what?"."""
    if not mates or spec.size == "medium":
        return None
    for m in mates:
        if m.size == spec.size:
            return None
        lo, hi = (spec, m) if spec.size == "small" else (m, spec)
        if hi.height < COLOUR_SIZE_RATIO * lo.height:
            return None
    return spec.size


def _taller(a: ObjectSpec, b: ObjectSpec) -> bool:
    return a.height >= HEIGHT_RATIO * b.height and a.height - b.height >= HEIGHT_MARGIN


def _bigger(a: ObjectSpec, b: ObjectSpec) -> bool:
    return a.volume >= VOLUME_RATIO * b.volume and a.height >= b.height


def _thinner(a: ObjectSpec, b: ObjectSpec) -> bool:
    return a.width <= b.width - WIDTH_MARGIN and _thickness(a) <= _thickness(b) - THICKNESS_MARGIN


# attr -> "does a clearly have more of attr than b?"
_BEATS = {"tall": _taller, "short": lambda a, b: _taller(b, a), "big": _bigger, "small": lambda a, b: _bigger(b, a),
          "thin": _thinner}


def _size_exprs(t: int, objects: Sequence[SceneObject]) -> list[Expression]:
    """Comparatives and superlatives of size ("the taller red one"), and "the only tall/short object"."""
    spec = objects[t].spec
    out: list[Expression] = []
    for gkind, gval, members, nouns in _groups(t, objects):
        rivals = [objects[i].spec for i in members if i != t]
        if not rivals:
            continue
        for attr, beats in _BEATS.items():
            if not all(beats(spec, r) for r in rivals):
                continue
            adjs = _SIZE_WORDS[attr][0 if len(members) == 2 else 1]
            texts = [f"the {a} {n}" for a in adjs for n in nouns]
            if gkind == "all" and len(members) == 2:
                texts += [f"the {a} of the two" for a in adjs]
            out += [Expression(x, "size", (attr, gkind, gval)) for x in texts]
    rest = [o.spec.height for i, o in enumerate(objects) if i != t]
    if rest:
        if spec.height >= TALL_MIN and max(rest) <= NOT_TALL_MAX:
            out += [Expression(p, "size_abs", ("tall",)) for p in ("the tall one", "the only tall object")]
        if spec.height < SHORT_MAX and min(rest) >= NOT_SHORT_MIN:
            out += [Expression(p, "size_abs", ("short",)) for p in ("the short one", "the only short object")]
    return out


# ----- level 4: where the object is ----------------------------------------------------------------------------

def _leads(values: dict[int, float], t: int, margin: float) -> bool:
    """Is object t's value above every other one's by at least `margin`?"""
    rest = [v for i, v in values.items() if i != t]
    return bool(rest) and all(values[t] - v >= margin for v in rest)


def _row_neighbour(middle: np.ndarray, other: np.ndarray) -> bool:
    """Is `other` clearly beside `middle` (far enough sideways, not mostly in front or behind)?"""
    dx, dy = np.abs(other - middle)
    return dy >= MIDDLE_GAP and dx <= MIDDLE_ROW_SLOPE * dy


def _spatial_exprs(t: int, objects: Sequence[SceneObject]) -> list[Expression]:
    out: list[Expression] = []
    for gkind, gval, members, nouns in _groups(t, objects):
        if len(members) < 2:
            continue
        for side, u in _SIDES.items():
            vals = {i: float(_xy(objects[i]) @ u) for i in members}
            if _leads(vals, t, SIDE_MARGIN):
                forms = _SPATIAL_WORDS[side][0 if len(members) == 2 else 1]
                out += [Expression(f.format(n=n), "spatial", (side, gkind, gval)) for f in forms for n in nouns]
    if len(objects) == 3:
        # "The middle one" only for three objects in a row from left to right: in a column, or with two of
        # them side by side, a person would not know which one is meant.
        order = sorted(range(3), key=lambda i: float(_xy(objects[i])[1]))
        if order[1] == t and all(_row_neighbour(_xy(objects[t]), _xy(objects[i])) for i in (order[0], order[2])):
            out += [Expression(p, "middle", ()) for p in _MIDDLE_WORDS]
    return out


def _relation_holds(d: np.ndarray, u: np.ndarray, min_along: float, cone: float) -> bool:
    along = float(d @ u)
    across = abs(float(d[0] * u[1] - d[1] * u[0]))
    return along > min_along and across <= cone * along


def _relations_to(t: int, a: int, objects: Sequence[SceneObject]) -> list[str]:
    """Relations (behind/front/left/right/near) that pick out object t, and only t, relative to anchor a."""
    pa = _xy(objects[a])
    rest = [i for i in range(len(objects)) if i not in (a, t)]
    found = []
    for rel, side in _REL_SIDE.items():
        u = _SIDES[side]
        # Strict for the target, loose for everyone else: nobody else may be even arguably there.
        if _relation_holds(_xy(objects[t]) - pa, u, RELATION_MIN, RELATION_CONE) and not any(
                _relation_holds(_xy(objects[i]) - pa, u, LOOSE_MIN, LOOSE_CONE) for i in rest):
            found.append(rel)
    if rest:
        dist = {i: float(np.linalg.norm(_xy(objects[i]) - pa)) for i in range(len(objects)) if i != a}
        second = min(dist[i] for i in rest)
        if second >= NEAREST_RATIO * dist[t] and second - dist[t] >= NEAREST_GAP:
            found.append("near")
    return found


def _relation_exprs(t: int, objects: Sequence[SceneObject], exclude_anchor: int | None) -> list[Expression]:
    out: list[Expression] = []
    for a, anchor in enumerate(objects):
        if a == t or a == exclude_anchor:
            continue
        found = _relations_to(t, a, objects)
        if not found:
            continue
        anchor_texts = [e.text for e in _intrinsic_exprs(a, objects)]
        for rel in found:
            out += [Expression(w.format(a=x), "relation", (rel, anchor.spec.name))
                    for w in _REL_WORDS[rel] for x in anchor_texts]
    return out


def describe(level: int, target: str, objects: Sequence[SceneObject], *, spatial: bool = True,
             exclude_anchor: str | None = None) -> list[Expression]:
    """Structured referring expressions for `target` (see `referring_expressions`).

    spatial=False drops location-based phrases (used for `place`, whose target hangs in the gripper);
    exclude_anchor names an object that level-4 relations must not be anchored on (move_near's other object,
    so "take the thing that is behind the red can and move it near the red can" is never produced).
    """
    level = _level(level)
    t = _index(objects, target)
    if level <= 2:
        out = _names_expr(t, objects, level)
    elif level == 3:
        out = _level3(t, objects)
    else:
        out = _intrinsic_exprs(t, objects) + _size_exprs(t, objects)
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
    (level 1/2: names and synonyms; 3: intent phrases that fit the target and no other scene object;
    4: appearance, colour+shape, size comparisons, location and relations to another object).
    Raise InstructionError if target is not in objects. May return [] if none is unique."""
    return [e.text for e in describe(level, target, objects)]


# ---------------------------------------------------------------------------------------------------------------
# Instructions

def _level(level: int) -> int:
    try:
        return check_level(level)
    except ValueError as e:
        raise InstructionError(str(e)) from None
