"""The referring-expression grammar: `describe` reads a phrase into a `Description`, before any scene is seen.

"The second tallest red cylinder to the left of the mug" becomes hard constraints (colour red, shape
cylinder), a selector (the 2nd leader on "tall") and a relation (left of an anchor, itself a `Description` of
"the mug", read recursively). Words that are no constraint but may name an object are kept as nouns; the
ones no list knows stay as `residual`, for meaning to judge (`grounding.py`).

The grammar is kept apart from resolution so that what a phrase says can be checked on its own
(`describe(...)` in the notebook and the tests) and a misreading is told apart from a mismatch.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

from pivot_r.vlm.base import NoMatchingObject
from pivot_r.vlm.lexicon import (ANCHOR_START, BACK_LANDMARKS, CATEGORY_WORDS, CLAUSE_OPENERS, COLOURS,
                                 GENERIC_NOUNS, INDEFINITE, INTENSIFIERS, MIDDLE_WORDS, NOUN_SHAPES, ORDINALS,
                                 RELATION_MARKERS, ROBOT_WORDS, SHAPES, SIDE_WORDS, SIZES, STOPWORDS,
                                 catalogue_name_words, join_words, known_words, singular, tokens)


@dataclass
class Selector:
    """Pick the object that leads on `key` (a side or a size attribute); `before_head` marks a prenominal
    word ("the leftmost cup"), which takes scope over the words after the noun ("... on the right")."""
    key: str
    degree: str = "sup"           # "abs" (tall) or "sup" (taller, tallest, leftmost)
    before_head: bool = True
    ordinal: int | None = None    # the k-th leader ("the second from the left": 2)


@dataclass
class Relation:
    kind: str                                        # left right front behind near far between
    anchors: list = field(default_factory=list)      # Description, or "robot" / "back" landmarks


@dataclass
class Description:
    """What a referring expression says, read by `describe`."""
    text: str
    words: list[str]
    colours: list[str] = field(default_factory=list)
    shapes: list[frozenset[str]] = field(default_factory=list)
    nouns: list[str] = field(default_factory=list)          # content words that may name an object
    head: str | None = None                                   # the noun the phrase is about
    selectors: list[Selector] = field(default_factory=list)
    middle: bool = False
    relation: Relation | None = None
    handle: bool = False
    indefinite: bool = False                                  # "something ...", "a ...": described by purpose
    definite: bool = False                                    # "the ...", "that ..."
    residual: list[str] = field(default_factory=list)         # words only meaning can use

    @property
    def unknown_head(self) -> bool:
        """A phrase about a noun we do not know ("the banana", "a book"): it names something, or nothing. (With
        more words it may describe a purpose instead: "a cultured dairy treat".)"""
        bare = self.indefinite and self.nouns == [self.head] and self.words[0] in ("a", "an", "some")
        return bool((self.definite or bare) and self.head is not None and self.head in self.residual)

    @property
    def has_constraints(self) -> bool:
        return bool(self.colours or self.shapes or self.selectors or self.middle or self.relation or self.handle
                    or any(n in CATEGORY_WORDS or n in catalogue_name_words() or n in NOUN_SHAPES
                           for n in self.nouns))


def _match_marker(words: list[str], i: int) -> tuple[int, str] | None:
    for marker, kind in RELATION_MARKERS:
        if tuple(words[i:i + len(marker)]) == marker:
            return len(marker), kind
    return None


def _anchor_follows(words: list[str], j: int, kind: str, marker_len: int) -> bool:
    """Does an anchor noun phrase start at j? After one-word markers such as "near" or "by" it must open with a
    determiner or name the robot ("closer to you"); those words are too common otherwise ("by pushing it")."""
    if j >= len(words) or words[j] in ".,;:!?":
        return False
    w = words[j]
    if w in ANCHOR_START:
        return True
    if marker_len > 1 or kind in ("behind", "between", "front"):
        # "left of the can" / "between cans": any describing word starts it
        return w in COLOURS or w in SHAPES or w in catalogue_name_words() or w in GENERIC_NOUNS or w.isalpha()
    return False


def describe(text: str | Sequence[str], depth: int = 0) -> Description:
    """Read a referring expression into a `Description` (relations' anchors are read recursively)."""
    words = [w for w in (tokens(text) if isinstance(text, str) else list(text)) if w not in ".,;:!?"]
    d = Description(join_words(words), words)
    known = known_words()
    words = [singular(w, known) for w in words]
    # 1. A relation to an anchor object: the first marker that an anchor follows. Everything after it is the
    #    anchor (nested relations belong to the anchor), except "between A and B".
    for i in range(len(words)):
        m = _match_marker(words, i)
        if m is None:
            continue
        n, kind = m
        if not _anchor_follows(words, i + n, kind, n):
            continue
        rest = words[i + n:]
        if kind == "between":
            if "and" not in rest:
                continue
            k = rest.index("and")
            parts = [rest[:k], rest[k + 1:]]
        else:
            parts = [rest]
        anchors = [_anchor(p, depth) for p in parts]
        d.relation = Relation(kind, anchors)
        words = words[:i]
        while words and words[-1] in ("right", "just", "directly", "immediately", "exactly", "straight"):
            words = words[:-1]   # "right in front of": an intensifier, not the right-hand side
        break
    # 2. Everything before the relation: the head noun and its modifiers.
    if words and words[0] in INDEFINITE:
        d.indefinite = True
    head_at = _head_index(words)
    d.head = words[head_at] if head_at is not None else None
    consumed: set[int] = set()
    for i, w in enumerate(words):
        if i in consumed:
            continue
        nxt = words[i + 1] if i + 1 < len(words) else ""
        before = head_at is None or i <= head_at
        if f"{w} {nxt}" in SHAPES:                                 # "box shaped", "ball shaped"
            d.shapes.append(SHAPES[f"{w} {nxt}"])
            consumed.add(i + 1)
        elif w in ORDINALS and (j := _next_key(words, i + 1)) is not None:
            # "the second one from the left", "the third tallest": the side / size word goes with the ordinal
            key = SIDE_WORDS.get(words[j]) or SIZES[words[j]][0]
            d.selectors.append(Selector(key, "sup", True, ORDINALS[w]))
            consumed.add(j)
        elif w in INTENSIFIERS and any(x in ("left", "right", "leftmost", "rightmost") for x in words[i + 1:i + 4]):
            pass                                                   # "far left", "furthest to the left"
        elif w in MIDDLE_WORDS:
            d.middle = True
        elif w == "right" and nxt in ("away", "now", "there", "here"):
            pass                                                   # "right away", "right there"
        elif w in SIDE_WORDS:
            d.selectors.append(Selector(SIDE_WORDS[w], "sup", before))
        elif w in SIZES:
            attr, degree = SIZES[w]
            d.selectors.append(Selector(attr, degree, before))
        elif w in COLOURS:
            d.colours.append(COLOURS[w])
        elif w in SHAPES:
            d.shapes.append(SHAPES[w])
        elif w == "handle":
            d.handle = True
        elif not (w in STOPWORDS or w in GENERIC_NOUNS or w.isdigit() or w in INDEFINITE):
            d.nouns.append(w)
    d.residual = [w for w in d.nouns if w not in catalogue_name_words() and w not in CATEGORY_WORDS
                  and w not in NOUN_SHAPES]
    d.definite = bool(words) and words[0] in ("the", "that", "this", "those", "these")
    return d


def _next_key(words: list[str], start: int) -> int | None:
    """Index of the first side or size word from `start` (what an ordinal counts by)."""
    for j in range(start, len(words)):
        w = words[j]
        if (w in SIDE_WORDS and w not in INTENSIFIERS) or w in SIZES:
            return j
    return None


def _head_index(words: list[str]) -> int | None:
    """The head noun: the last content word before a clause opener ("a fizzy *drink* for movie night")."""
    last = None
    for i, w in enumerate(words):
        if i > 0 and w in CLAUSE_OPENERS:
            break
        if w not in STOPWORDS and w not in INDEFINITE and w not in COLOURS and w not in SIZES:
            last = i
    if last is None and words and words[0] in INDEFINITE and words[0] not in ("a", "an", "some", "any"):
        return 0
    return last


def _anchor(words: list[str], depth: int):
    content = [w for w in words if w not in STOPWORDS or w in ROBOT_WORDS]
    if content and all(w in ROBOT_WORDS for w in content):
        return "robot"
    if content and any(w in BACK_LANDMARKS for w in content) and not any(w in catalogue_name_words()
                                                                          for w in content):
        return "back"
    if depth >= 3:
        raise NoMatchingObject(f"the description {' '.join(words)!r} nests too deeply to follow")
    return describe(words, depth + 1)
