"""Noun phrases of an instruction: where each phrase that may name an object starts and ends.

The grounded parser's first look at an instruction (`chunk`): split it into clauses (at punctuation and
"and" / "then" / "but", but not the "and" of "between A and B"), then find the noun phrases in each, with the
destination marker that comes right before one ("put A *next to* B"). A phrase ends where the rest of the verb
phrase begins ("pick *the glue* up for me"), unless that word belongs to the phrase's own relative clause or
relation ("the one *that is further from you*", "the can *closest to* the apple").

Places ("the far side of the table", the cabinet and its door) and pronouns are phrases too, marked as such:
`reading.py` decides what each phrase is for, `grounding.py` which object it names.

Negation and exclusion (`negations`): a phrase after "not", "never", "without", "avoid", "except", "instead
of", "rather than", "other than", "anything but" ... in its clause, or in a clause "leave X alone", is one the
instruction says *not* to act on ("do not pick up *the apple*, pick up the chips tube", "anything except *the
apple*"). A negation inside a phrase's own relative clause ("the one that is not red") is the phrase's.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Sequence

from pivot_r.vlm.lexicon import (CLAUSE_OPENERS, GENERIC_NOUNS, INDEFINITE, SIDE_WORDS, STOPWORDS,
                                 catalogue_name_words, join_words, tokens)

# Noun-phrase openers at the level of the sentence.
# ("I spilled *my coffee*, hand me something to mop it up": of several, the phrase in the verb's clause is the one.)
_NP_START = frozenset({"the", "a", "an", "something", "anything", "some", "whatever", "this", "those", "these",
                       "what", "whichever", "my", "your", "its", "his", "her", "their", "everything", "any"})
# Noun phrases that are places, not objects ("the table", "the far side of the table", "your left").
_PLACE_WORDS = frozenset({"table", "tabletop", "air", "floor", "ground", "counter", "surface", "side", "edge",
                          "end", "back", "front", "left", "right", "far", "robot", "gripper", "hand", "way",
                          "spot", "place", "position", "bit", "little", "moment", "top", "other", "rear", "centre",
                          "center", "middle", "fingers", "grip", "direction", "sideways", "you", "me", "it",
                          "push", "shove", "nudge", "bump", "tap", "poke", "try", "go", "hand", "lot", "wall",
                          "cabinet", "cupboard", "door", "inside", "distance", "ways", "centimetres",
                          "centimeters", "inches", "cm", "few", "couple", "second", "edge", "camera"})
# Where a noun phrase ends and the rest of the verb phrase begins ("pick the glue *up for me*").
_TAIL_START = frozenset({"off", "into", "onto", "up", "down", "for", "toward", "towards", "forward", "forwards",
                         "away", "slightly", "over", "sideways", "aside", "back", "so", "until", "once", "while",
                         "letting", "moving", "then", "please", "now", "gently", "carefully", "quickly", "fully",
                         "right", "left", "again", "upward", "upwards", "downward", "ahead", "out", "above",
                         "onto", "along", "across", "around", "further", "farther", "somewhat", "instead",
                         "if", "because", "since", "as", "open", "shut", "closed", "leftward", "leftwards",
                         "rightward", "rightwards", "sideway", "fall", "falls", "topple", "topples", "tumble",
                         "drop", "stand", "tip"})
_TAIL_PHRASES = (("a", "little"), ("a", "bit"), ("a", "few"), ("on", "the", "table"), ("on", "the", "tabletop"),
                 ("to", "the", "left"), ("to", "the", "right"), ("by", "pushing"), ("with", "a", "push"),
                 ("on", "to"), ("to", "end", "up"), ("from", "the", "table"), ("in", "the", "air"),
                 ("on", "its", "side"), ("on", "the", "counter"), ("with", "the", "gripper"),
                 ("to", "the", "side"), ("to", "the", "back"), ("to", "the", "front"))
_PREPOSITIONS = frozenset({"of", "to", "on", "at", "in", "from", "behind", "near", "by", "beside", "than", "and",
                           "between", "with", "for", "like", "into", "onto", "toward", "towards", "past", "besides",
                           "alongside", "nearest", "closest", "under", "over", "above", "below", "inside"})
_EVENT_NOUNS = frozenset({"push", "shove", "nudge", "bump", "tap", "poke", "try", "go", "hand", "kick", "flick",
                          "knock", "lift"})
_MOTION_TAILS = frozenset({"away", "forward", "forwards", "ahead", "aside", "sideways", "leftward", "leftwards",
                           "rightward", "rightwards", "off", "into", "onto", "over"})
_KEEPS_AWAY = frozenset({"further", "farther", "far", "furthest", "farthest", "most", "is", "are", "sits", "stands",
                         "that", "which", "lies", "located", "placed", "right", "straight", "way"})
# Words after which "to" belongs to a relation inside the phrase ("the one closest to the can").
_RELATION_WORDS = frozenset({"closest", "nearest", "closer", "nearer", "close", "near", "next", "farthest",
                             "furthest", "farther", "further", "far", "away", "front", "back", "left", "right",
                             "side", "adjacent", "opposite", "relative", "similar", "compared", "up"})
# Relative-clause openers: after them, words belong to the noun phrase ("the one *that is further from you*").
_RELATIVE = frozenset({"that", "which", "who", "whose", "where"})
# Destination markers of move_near: "put A *next to* B".
_DESTINATIONS: tuple[tuple[str, ...], ...] = tuple(sorted((tuple(m.split()) for m in (
    "near", "next to", "beside", "by", "close to", "closer to", "over to", "to", "toward", "towards",
    "alongside", "against", "right by", "right next to", "right beside", "up next to", "up by", "up near",
    "up beside", "over beside", "over by", "over near", "over next to", "beside of", "close by", "nearby",
    "in front of", "behind", "with", "near to", "adjacent to", "up against", "together with", "so it is next to",
    "so it is near", "so that it is next to", "so it sits next to", "so it is beside", "so it is by",
    "so it is close to", "so that it is near", "so that it is beside", "so it touches", "until it is next to",
    "until it is near", "until it touches", "up close to", "over close to")), key=len, reverse=True))

# The cabinet and its door: a place to act on, not an object to ground (the door skills' cue, too).
DOOR_WORDS = re.compile(r"\b(?:door|cabinet|cupboard|closet|wardrobe|cupboards|cabinets|doors|hatch|panel)\b")

# Negation and exclusion cues: a phrase after one of these, in the same clause, is what not to act on.
_NEGATIONS = frozenset({"not", "never", "neither", "nor", "without", "avoid", "avoiding", "ignore", "ignoring",
                        "skip", "skipping", "except", "excluding", "exclude"})
_NEGATION_PHRASES = (("instead", "of"), ("rather", "than"), ("other", "than"), ("apart", "from"), ("aside", "from"),
                     ("except", "for"), ("stay", "away", "from"), ("keep", "away", "from"), ("stay", "clear", "of"),
                     ("keep", "clear", "of"), ("steer", "clear", "of"), ("hands", "off"))
# Exclusion words end a noun phrase wherever they stand ("anything | except the apple").
_EXCLUSIONS = frozenset({"except", "excluding"}) | {m[0] for m in _NEGATION_PHRASES[:5]}
# "not" / "never" before these negates no object: "don't forget the apple", "do not let the mug fall".
_NOT_NEGATING = frozenset({"forget", "only", "just", "too", "hesitate", "fail", "miss", "let", "allow", "mind"})
# "anything *but* the apple": "but" after one of these excludes (after anything else it only joins clauses).
_BUT_EXCLUDES = frozenset({"anything", "everything", "something", "whatever", "all", "any", "one", "object", "objects",
                           "thing", "things", "item", "items", "else"})
# "leave the apple alone", "let the mug be": every phrase of such a clause is what not to touch.
_LEAVE_ALONE = re.compile(r"\b(?:leave|let)\b.*\b(?:alone|be|untouched|where it is|as it is|in peace|in place)\b")


@dataclass(frozen=True)
class Chunk:
    """A noun phrase of the instruction: its words and where it stands."""
    words: tuple[str, ...]
    start: int
    end: int            # exclusive, in the instruction's token list
    after: str = ""     # the destination marker right before it ("next to"), if any
    clause: int = 0     # which clause of the instruction it is in

    @property
    def text(self) -> str:
        return join_words(self.words)

    @property
    def pronoun(self) -> bool:
        return self.words in (("it",), ("them",), ("that",), ("this",), ("one",))

    @property
    def place(self) -> bool:
        """A place ("the far side of the table"), or the cabinet and its door, rather than an object."""
        content = [w for w in self.words if w not in STOPWORDS or w in _PLACE_WORDS]
        if any(DOOR_WORDS.fullmatch(w) for w in content) and not any(
                w in catalogue_name_words() for w in content):
            return True
        return bool(content) and all(w in _PLACE_WORDS or w in SIDE_WORDS for w in content)


def clauses(toks: list[str]) -> list[tuple[int, int]]:
    """Spans of clauses: split at punctuation and at "and" / "then" / "but" (not the "and" of "between A and B")."""
    spans, start, between_open = [], 0, False
    for i, w in enumerate(toks):
        if w == "between" or (w == "of" and toks[i - 1:i] in (["middle"], ["midway"], ["centre"], ["center"])):
            between_open = True   # "between A and B", "in the middle of A and B": one clause
        if w in ".,;:!?" or (w in ("and", "then", "but") and not between_open):
            if i > start:
                spans.append((start, i))
            start, between_open = i + 1, (False if w != "and" or not between_open else between_open)
        if w == "and" and between_open:
            between_open = False
    if start < len(toks):
        spans.append((start, len(toks)))
    return spans


def _match(toks: list[str], i: int, options: Sequence[tuple[str, ...]]) -> int:
    for m in options:
        if tuple(toks[i:i + len(m)]) == m:
            return len(m)
    return 0


def chunk(instruction: str) -> tuple[list[str], list[Chunk]]:
    """The instruction's tokens and its noun phrases (with the destination marker that precedes each, if any)."""
    toks = tokens(instruction)
    chunks: list[Chunk] = []
    for k, (a, b) in enumerate(clauses(toks)):
        i, marker = a, ""
        while i < b:
            w = toks[i]
            n = _match(toks, i, _DESTINATIONS)
            if n and i + n < b and (toks[i + n] in _NP_START or toks[i + n] == "it"):
                marker = " ".join(toks[i:i + n])
                i += n
                continue
            if w in _NP_START or w == "it":
                j = _np_end(toks, i, b)
                chunks.append(Chunk(tuple(toks[i:j]), i, j, marker, k))
                marker = ""
                i = j
                continue
            i += 1
    return toks, chunks


def _np_end(toks: list[str], i: int, b: int) -> int:
    """Where the noun phrase that starts at i ends: before a tail of the verb phrase or a destination marker,
    unless that word sits in the phrase's relative clause ("the one that is further from you")."""
    if toks[i] == "it":
        return i + 1
    if toks[i] in ("a", "an"):
        for k in range(i + 1, min(i + 3, b)):
            if toks[k] in _EVENT_NOUNS:
                return k + 1  # "give it *a (gentle) push*": an action, not an object
    indefinite = toks[i] in INDEFINITE
    relative = False
    j = i + 1
    while j < b:
        w, prev = toks[j], toks[j - 1]
        nxt = toks[j + 1] if j + 1 < b else ""
        if w in _RELATIVE or (indefinite and w in CLAUSE_OPENERS and w not in ("of",)) or (
                prev in GENERIC_NOUNS and (w in ("for", "i", "you", "we", "used")
                                                     or w == "to" and nxt not in _NP_START)):
            relative = True   # "something *to* drink", "the thing *I* use to ...": the rest describes it
        if not relative and w in ("a", "an", "the") and prev not in _PREPOSITIONS:
            return j          # "give the can *a* push": a second noun phrase begins
        # "next to B" ends the phrase unless it is the relation of "the one that is next to B" or the end of a
        # relation word ("closest | to B", "further | to the right")
        n = _match(toks, j, _DESTINATIONS)
        if w == "to" and _side_of(toks, j, b):
            n = 0             # "the thing to the right of the can": a relation inside the phrase
        if (n and j + n < b and toks[j + n] in _NP_START and not _in_relative(toks, i, j)
                and prev not in _RELATION_WORDS
                and not ((indefinite or relative) and n == 1 and w in ("to", "with", "toward", "towards"))):
            return j
        if not relative and w in ("is", "are", "was", "were", "has", "have") and j > i + 1:
            return j          # "the gripper | is holding ...": a new clause, not part of the phrase
        if not relative and (_exclusion_at(toks, j) or (w in ("not", "never") and j > i + 1)
                             or (w == "without" and nxt.endswith("ing") and j > i + 1)):
            return j          # "anything | except the apple", "the chips tube | not the apple", "the mug |
            #                   without touching the apple" (but "a drink without any sugar" is one phrase)
        if relative and not indefinite and w in _MOTION_TAILS and prev not in _KEEPS_AWAY:
            return j          # "the one that is further to the left | away from you": the verb's tail again
        tail = w in _TAIL_START or _match(toks, j, _TAIL_PHRASES)
        if w == "to" and _side_of(toks, j, b):
            tail = False      # "the thing to the right of the can" is a relation, not a direction
        if not relative and tail and j > i + 1:
            if not (w in SIDE_WORDS and prev in ("the", "far", "very", "most")):  # "the left one"
                return j
        j += 1
    return b


def _exclusion_at(toks: list[str], j: int) -> bool:
    """Does an exclusion ("except", "excluding", "instead of", "rather than", "other than", ...) start at j?"""
    return toks[j] in ("except", "excluding") or bool(_match(toks, j, _NEGATION_PHRASES[:5]))


def _cue_at(toks: list[str], k: int, a: int) -> int:
    """Length of the negation or exclusion cue at token k of the clause starting at a (0: none there)."""
    n = _match(toks, k, _NEGATION_PHRASES)
    if n:
        return n
    w = toks[k]
    if w not in _NEGATIONS:
        return 0
    if w in ("not", "never") and (toks[k + 1:k + 2] and toks[k + 1] in _NOT_NEGATING
                                  or k > a and toks[k - 1] in ("if", "why", "whether")):
        return 0              # "don't forget the apple", "why not the mug"
    return 1


def negations(toks: list[str], chunks: Sequence[Chunk]) -> tuple[frozenset[int], list[tuple[int, int]]]:
    """Which chunks (indices into `chunks`) the instruction says not to act on, and the token spans that say
    so (each from its cue to the end of the last phrase it negates). A cue inside a phrase (its relative clause: "the one that
    is not red") belongs to that phrase and negates nothing."""
    inside = {k for c in chunks for k in range(c.start, c.end)}
    negated: set[int] = set()
    spans: list[tuple[int, int]] = []
    for clause, (a, b) in enumerate(clauses(toks)):
        cues = []
        if a >= 2 and toks[a - 1] == "but" and toks[a - 2] in _BUT_EXCLUDES:
            cues.append(a - 1)    # "pick up anything but | the apple"
        if _LEAVE_ALONE.search(" ".join(toks[a:b])):
            cues.append(next(k for k in range(a, b) if toks[k] in ("leave", "let")))
        k = a
        while k < b:
            n = 0 if k in inside else _cue_at(toks, k, a)
            if n:
                cues.append(k)
            k += max(n, 1)
        if not cues:
            continue
        first = min(cues)
        hit = {i for i, c in enumerate(chunks) if c.clause == clause and c.start > first and not c.place}
        # what says so: from the cue to its last phrase ("not the mug", but not the "to the left" after it)
        spans.append((max(first, a), max([chunks[i].end for i in hit] + [first + 1])))
        negated |= hit
    return frozenset(negated), spans


def _side_of(toks: list[str], j: int, b: int) -> bool:
    """Does "to the left/right ... of" start at j ("to the right of", "to the left hand side of")?"""
    if not (j + 2 < b and toks[j + 1] == "the" and toks[j + 2] in SIDE_WORDS):
        return False
    rest = [w for w in toks[j + 3:min(b, j + 6)] if w not in ("side", "hand")]
    return bool(rest) and rest[0] == "of"


def _in_relative(toks: list[str], i: int, j: int) -> bool:
    """Is position j inside a relative clause of the phrase starting at i, right after its verb
    ("the can that is | next to the apple")?"""
    span = toks[i:j]
    if not any(w in _RELATIVE for w in span):
        return False
    k = max(idx for idx, w in enumerate(span) if w in _RELATIVE)
    between = [w for w in span[k + 1:] if w not in ("is", "are", "sits", "stands", "lies", "located", "placed",
                                                      "standing", "sitting", "lying", "right", "just", "now")]
    return not between
