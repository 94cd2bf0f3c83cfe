"""Target resolution for the `grounded` parser: which scene object a referring expression means.

A referring expression ("the red can", "the leftmost cylinder", "the one that's behind the mug", "something
refreshing to drink") is read with a small grammar into a `Description`: hard constraints (colour, shape, a
handle, names and categories), a relation to an anchor object (behind, in front of, left / right of, next to,
farthest from, between) and selectors (left / right / back / front, tall / short / big / small / thin, the
middle one, the second from the left). The description is then applied to the scene's objects. What the
grammar cannot read as a constraint is meaning, and meaning is judged by the bundled MiniLM sentence encoder:
an intent ("I'm thirsty", "something to pour on my cereal") is compared with what each object is for, and
leftover adjectives ("the fuzzy one") with what each object looks like.

The pieces, each in its own module: the words (`lexicon.py`), the grammar (`expressions.py`), the scene's
objects (`things.py`), side / size selectors and relations to an anchor (`relations.py`) and the MiniLM
encoder (`encoder.py`). This module applies a description to the objects: hard constraints first, then
names or meaning, then relations and selectors.

Spatial words are judged in the policy camera's frame (`scene.policy_view`): up in the image is away from the
robot ("behind", "at the back", "farther from you") and left is the robot's left, as the instructions mean them.

Anything that fits no object, or several objects equally well, raises `NoMatchingObject` with the reason: a
wrong target is worse than none, because the robot would act on it.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from pivot_r.vlm import relations
from pivot_r.vlm.base import NoMatchingObject
from pivot_r.vlm.encoder import TextEncoder, default_encoder
from pivot_r.vlm.expressions import Description, Relation, describe
from pivot_r.vlm.lexicon import CATEGORY_WORDS, NOUN_SHAPES, catalogue_name_words, too_long
from pivot_r.vlm.things import Thing, has_shape, name_tokens, names_of, thing

class Ambiguous(NoMatchingObject):
    """A description that fits several objects equally well; `names` are the ones it fits."""

    def __init__(self, message: str, names: Sequence[str] = ()):
        super().__init__(message)
        self.names = tuple(names)


# Below this cosine a description by purpose fits nothing in the scene. Measured: MiniWave's own intent
# phrases score their object >= 0.45 (they are its catalogue phrases or close to them), new wishes written for
# the tests >= 0.4; wishes no object serves ("I'd like to read a book", "my keys", "something warm to wear")
# score 0.24-0.38. Some score higher ("something to write with": the glue stick, 0.48): MiniLM cannot tell.
MEANING_MIN = 0.40
# What each catalogue category is, for ranking descriptions by purpose (see _by_meaning); measured on MiniWave's
# level-3 phrases, the tests' wishes and "something to quench my thirst" beside a mug: 0.7 ranks all right.
CATEGORY_TEXTS = {"drink": "a beverage to drink", "container": "a cup or vessel that holds a drink",
                  "snack": "a snack, food to eat", "fruit": "a piece of fruit to eat", "tool": "a household tool",
                  "toy": "a toy to play with"}
CATEGORY_WEIGHT = 0.7
# An unknown head noun ("the banana") must be this similar to an object's name to stand for it.
NAME_MIN = 0.60
NAME_MARGIN = 0.08


def _name_scores(nouns: list[str], text_words: list[str], cands: list[Thing]) -> dict[str, tuple[int, float]]:
    """Per object: how many of the phrase's words its names use, and the best fraction of one name covered."""
    words = set(nouns)
    out = {}
    for t in cands:
        hit: set[str] = set()
        best = 0.0
        for ws in name_tokens(t):
            common = ws & words
            hit |= common
            best = max(best, len(common) / len(ws))
        if hit:
            out[t.name] = (len(hit), best)
    return out


def _meaning_scores(text: str, cands: list[Thing], encoder: TextEncoder) -> dict[str, float]:
    """Cosine of the phrase to the closest of each object's purpose and look descriptions."""
    out = {}
    for t in cands:
        sims = encoder.similarity(text, list(t.meaning) + list(t.appearance))
        out[t.name] = float(np.max(sims))
    return out


def _resolve(d: Description, scene_things: list[Thing], exclude: Sequence[str], depth: int,
             encoder: TextEncoder, meaning_min: float = MEANING_MIN) -> Thing:
    why = f"{d.text!r}"
    cands = [t for t in scene_things if t.name not in exclude]
    if not cands:
        raise NoMatchingObject(f"{why}: there are no objects to choose from")
    # Hard constraints: what an object is or looks like.
    for c in d.colours:
        cands = [t for t in cands if t.color == c]
        if not cands:
            raise NoMatchingObject(f"{why}: nothing {c} is on the table ({names_of(scene_things)})")
    for s in d.shapes:
        cands = [t for t in cands if has_shape(t, s)]
        if not cands:
            raise NoMatchingObject(f"{why}: no object of that shape ({'/'.join(sorted(s))}) fits")
    if d.handle:
        cands = [t for t in cands if t.handle]
        if not cands:
            raise NoMatchingObject(f"{why}: nothing there has a handle")

    intent = (d.indefinite and not d.unknown_head) or not (d.has_constraints or d.unknown_head)
    if intent and not (d.colours or d.shapes or d.handle):
        # "a little snack" is a snack, not the smallest object: absolute size words describe, they do not pick
        d.selectors = [s for s in d.selectors if s.degree != "abs"]
        cands = _by_meaning(d, cands, scene_things, encoder, why, meaning_min)
    else:
        cands = _by_name(d, cands, scene_things, encoder, why)

    if d.relation is not None:
        cands = _relation_candidates(d.relation, cands, scene_things, depth, encoder, why)
        if len(cands) > 1 and not (d.selectors or d.middle):
            cands = cands[:1]   # the most squarely placed one
    cands = relations.select(d, cands, why)
    if len(cands) == 1:
        return cands[0]
    # Several remain: leftover words ("the fuzzy one") may still tell them apart by look or purpose.
    if d.residual:
        scores = _meaning_scores(" ".join(d.residual), cands, encoder)
        ranked = sorted(cands, key=lambda t: -scores[t.name])
        if scores[ranked[0].name] - scores[ranked[1].name] >= 0.05:
            return ranked[0]
    raise Ambiguous(f"{why} is ambiguous: it fits {names_of(cands)}", [t.name for t in cands])


def _by_name(d: Description, cands: list[Thing], scene_things: list[Thing], encoder: TextEncoder,
             why: str) -> list[Thing]:
    """Definite descriptions: a name or synonym keeps only the objects it names; a name of something absent
    means there is no such object; a bare unknown noun must be close in meaning to an object's name."""
    scores = _name_scores(d.nouns, d.words, cands)
    if scores:
        best = max(scores.values())
        return [t for t in cands if scores.get(t.name) == best]
    names = catalogue_name_words()
    shape_nouns = [n for n in d.nouns if n in NOUN_SHAPES]
    absent = [n for n in d.nouns if n in names and n not in NOUN_SHAPES and n not in CATEGORY_WORDS]
    if absent:
        raise NoMatchingObject(f"{why}: no {absent[0]!r} among {names_of(cands)}")
    for n in shape_nouns:
        cands = [t for t in cands if has_shape(t, NOUN_SHAPES[n])]
        if not cands:
            raise NoMatchingObject(f"{why}: nothing there is shaped like a {n}")
    cats = {CATEGORY_WORDS[n] for n in d.nouns if n in CATEGORY_WORDS}
    if cats:
        cands = [t for t in cands if t.category in cats]
        if not cands:
            raise NoMatchingObject(f"{why}: nothing there is a {'/'.join(sorted(cats))}")
    if d.unknown_head and not (d.colours or d.shapes or shape_nouns or cats or d.handle):
        # "the banana": a noun we do not know; it must mean one of the objects clearly, or none
        sims = {t.name: float(np.max(encoder.similarity(d.head, list(t.names)))) for t in cands}
        ranked = sorted(cands, key=lambda t: -sims[t.name])
        top = sims[ranked[0].name]
        second = sims[ranked[1].name] if len(ranked) > 1 else -1.0
        if top < NAME_MIN or top - second < NAME_MARGIN:
            raise NoMatchingObject(f"{why}: nothing on the table is a {d.head!r} ({names_of(scene_things)})")
        return [ranked[0]]
    return cands


def _by_meaning(d: Description, cands: list[Thing], scene_things: list[Thing], encoder: TextEncoder,
                why: str, meaning_min: float = MEANING_MIN) -> list[Thing]:
    """Descriptions by purpose: the objects whose purpose is closest to the phrase's meaning. With selectors or a
    relation still to come, every object nearly as close stays a candidate."""
    if not d.nouns and (d.selectors or d.relation or d.middle):
        return cands     # "whatever is farthest from you": nothing about purpose, only where it is
    raw = _meaning_scores(d.text, cands, encoder)
    # Ranking adds how well the phrase fits the object's kind: MiniLM scores "something to quench my thirst"
    # closer to the mug's "something I can sip my tea from" than to any drink's own phrase, but closer to "a
    # beverage" than to "a cup that holds a drink". The threshold below stays on the phrase's own fit.
    scores = {t.name: raw[t.name] + CATEGORY_WEIGHT * float(encoder.similarity(
        d.text, [CATEGORY_TEXTS.get(t.category, f"a {t.category}")])[0]) for t in cands}
    head = d.head
    for t in cands:   # a head noun that names the object ("a cold *cola*") counts for it; its category is
        # already among its descriptions, and would count twice ("a healthy fruit *snack*" is not the crisps)
        if head is not None and any(head in ws for ws in name_tokens(t)):
            scores[t.name] += 0.15
    ranked = sorted(cands, key=lambda t: -scores[t.name])
    best = max(raw.values())
    if best < meaning_min:
        raise NoMatchingObject(f"{why}: nothing on the table fits that ({names_of(scene_things)}; best fit "
                               f"{max(raw, key=raw.get)} at {best:.2f})")
    if d.selectors or d.relation or d.middle:
        return [t for t in ranked if scores[t.name] >= scores[ranked[0].name] - 0.08]
    return ranked[:1]


def _relation_candidates(rel: Relation, cands: list[Thing], scene_things: list[Thing], depth: int,
                         encoder: TextEncoder, why: str) -> list[Thing]:
    """Objects that stand in `rel` to its anchor(s), best first: the anchors are resolved like any phrase."""
    anchors = [_resolve(a, scene_things, (), depth + 1, encoder) for a in rel.anchors if isinstance(a, Description)]
    return relations.related(rel, anchors, cands, why)


# ----------------------------------------------------------------------------------------------- interface
def resolve(phrase: str, objects: Sequence[dict] | Sequence[Thing], exclude: Sequence[str] = (),
            encoder: TextEncoder | None = None, meaning_min: float = MEANING_MIN) -> str:
    """The name of the object `phrase` refers to among `objects` (the env's info['objects'], or `Thing`s),
    leaving out the names in `exclude`. Raises `NoMatchingObject` when nothing, or nothing unambiguously, fits;
    a description by purpose must reach `meaning_min` cosine with the object's descriptions."""
    if not isinstance(phrase, str):
        raise ValueError(f"a referring expression is a string, not {type(phrase).__name__}")
    if why := too_long(phrase, "description", slack=20):   # room for the context grounded.py adds
        raise NoMatchingObject(why)
    scene_things = [o if isinstance(o, Thing) else thing(o) for o in objects]
    if not scene_things:
        raise NoMatchingObject(f"{phrase!r}: the table is empty")
    d = describe(phrase)
    if not d.words:
        raise NoMatchingObject("an empty description refers to nothing")
    return _resolve(d, scene_things, exclude, 0, encoder or default_encoder(), meaning_min).name


__all__ = ["resolve", "MEANING_MIN", "NoMatchingObject", "Ambiguous"]
