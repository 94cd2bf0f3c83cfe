"""Which scene object a model's target text names: `match_target`, forgiving but never guessing.

A model writes "the red cola can", "cola cna", "the soda", "it" or "the cupboard". The text is matched against
the scene's objects by exact name, then name words, catalogue synonyms, colour, shape and category, then
near-miss spelling; "door" / "cabinet" words name the door (or its handle). Words that name no object ("it",
"the gripper") take the caller's default target. A text that fits two objects equally is refused with the
reason, since a wrong target is worse than none.
"""
from __future__ import annotations

import difflib
import re
from dataclasses import dataclass
from typing import Any, Sequence

from pivot_r.sim import objects as catalog
from pivot_r.vlm.reply_actions import plain_words
from pivot_r.vlm.reply_json import as_text

DOOR, HANDLE = "door", "door handle"

# Target words that name no object: the gripper, "it", "the object". They take the caller's default target.
GENERIC = frozenset({"it", "object", "item", "thing", "target", "target object", "gripper", "robot", "arm", "hand",
                     "fingers", "robot arm", "robotic arm", "held object", "object in hand", "same object", "one"})
NONE_WORDS = frozenset({"none", "nothing", "no object", "null", "n a", "na", "unknown", "no match", "no target"})
SHAPE_WORDS: dict[str, frozenset] = {
    "sphere": frozenset({"sphere", "spherical", "ball", "round", "orb"}),
    "cylinder": frozenset({"cylinder", "cylindrical", "tube", "can", "bottle", "tub"}),
    "box": frozenset({"box", "cube", "block", "rectangular", "rectangle", "square", "carton"}),
}
COLOURS = frozenset({o.color for o in catalog.CATALOG} | {"black", "brown", "grey", "gray", "silver", "gold",
                                                          "beige", "violet", "cyan", "magenta"})


@dataclass(frozen=True)
class _Candidate:
    name: str
    phrases: tuple[str, ...]        # the name first, then catalogue synonyms
    color: str = ""
    shape: str = ""
    category: str = ""


def _candidates(objects: Sequence[Any]) -> list[_Candidate]:
    out = []
    for o in objects or ():
        if isinstance(o, dict):
            name = str(o.get("name", ""))
            color, shape, category = (str(o.get(k, "")) for k in ("color", "shape", "category"))
        else:
            name, color, shape, category = str(o), "", "", ""
        spec = catalog.BY_NAME.get(name)
        if spec is not None:
            color, shape, category = color or spec.color, shape or spec.shape, category or spec.category
        synonyms = tuple(plain_words(s) for s in spec.synonyms) if spec else ()
        if name and name not in (DOOR, HANDLE):
            out.append(_Candidate(name, (plain_words(name), *synonyms), color, shape, category))
    return out


def _has(text: str, phrase: str) -> bool:
    return bool(phrase) and re.search(rf"\b{re.escape(phrase)}\b", text) is not None


def _score(t: str, words: set[str], c: _Candidate, nouns: set[str]) -> int:
    """How well target text `t` fits an object: its name counts most, then a synonym, words of its name,
    its colour, shape and category; a colour that is not its own, or a noun that only other objects are
    called by ('the blue cup' for the water bottle), counts against it."""
    score = 0
    own = {w for p in c.phrases for w in p.split()}
    if words & (nouns - own):
        score -= 3
    if _has(t, c.phrases[0]):
        score = 10 + len(c.phrases[0].split())
    elif any(_has(t, p) for p in c.phrases[1:]):
        score = 6 + max(len(p.split()) for p in c.phrases[1:] if _has(t, p))
    score += 3 * len(words & set(c.phrases[0].split()))
    if c.color and c.color in words:
        score += 2
    elif words & (COLOURS - {c.color}):
        score -= 8
    if words & SHAPE_WORDS.get(c.shape, frozenset()):
        score += 2
    if c.category and c.category in words:
        score += 2
    return score


def match_target(text: Any, objects: Sequence[Any], default: str | None = None) -> tuple[str | None, str]:
    """(name, "") for the scene object, "door" or "door handle" that `text` names, else (None, reason).
    Near misses match ('the red cola can' -> 'cola can', 'cola cna' -> 'cola can'); words that name no object
    ('it', 'the gripper') give `default` when there is one; an ambiguous text ('the bottle' with two) fails."""
    t = re.sub(r"^(?:(?:the|a|an|to|towards?|on|onto|at|of|with|over|near|target|object)\s+)+", "",
               plain_words(text)[:200]).strip()
    if not t or t in GENERIC:
        return (default, "") if default else (None, f"the target {as_text(text)[0][:60]!r} names no object")
    if t in NONE_WORDS:
        return None, "the reply names no object"
    cands = _candidates(objects)
    names = [c.name for c in cands]
    if t in names:
        return t, ""
    words = set(t.split())
    if words & {"door", "cabinet", "cupboard"} or t == "handle":
        return (HANDLE if "handle" in words else DOOR), ""
    nouns = {w for c in cands for p in c.phrases for w in p.split()} - COLOURS
    scored = sorted(((_score(t, words, c, nouns), c.name) for c in cands), reverse=True)
    if scored and scored[0][0] >= 2 and (len(scored) == 1 or scored[0][0] > scored[1][0]):
        return scored[0][1], ""
    phrases = {p: c.name for c in cands for p in c.phrases}
    close = difflib.get_close_matches(t, list(phrases), n=1, cutoff=0.8)
    if close:
        return phrases[close[0]], ""
    why = "could mean several objects" if scored and scored[0][0] >= 2 else "matches no object"
    return None, f"the target {as_text(text)[0][:60]!r} {why} (scene: {', '.join(names) or 'no objects'}, door, door handle)"
