"""The words of a referring expression: the vocabulary the grammar (`expressions.py`) knows and the tokenizer.

Colours and their synonyms, shape words (and nouns that say a shape: "can", "ball", "block"), category
words, size and side words, the relation markers ("to the left of", "behind", "closest to"), and the
words that carry no constraint. A word that is in none of these lists is left for meaning to judge
(`grounding.py`, with the MiniLM encoder).

Every list is a plain table on purpose: a phrase the grounded parser misreads is most often a missing word
here, and adding it is the whole fix.
"""
from __future__ import annotations

import functools
import re
from typing import Sequence

from pivot_r.sim import objects as catalogue

# The longest instruction or phrase the grammar reads: MiniWave's are under 100 characters and 20 words, and
# MiniLM's time grows with the length (a 500-character one took seconds a call, a 100,000-character one 2-7 s).
# A longer one is refused with the reason (`too_long`; the callers raise `NoMatchingObject`).
MAX_TEXT_CHARS = 500
MAX_TEXT_WORDS = 60

# ------------------------------------------------------------------------------------------------ vocabulary
COLOURS: dict[str, str] = {c: c for c in ("white", "pink", "red", "orange", "blue", "purple", "yellow", "green",
                                          "brown", "black", "grey", "silver", "gold")}
COLOURS.update({"gray": "grey", "violet": "purple", "lilac": "purple", "lavender": "purple", "magenta": "pink",
                "rose": "pink", "crimson": "red", "scarlet": "red", "cherry": "red", "ruby": "red", "navy": "blue",
                "azure": "blue", "cyan": "blue", "turquoise": "blue", "teal": "blue", "lime": "green",
                "emerald": "green", "olive": "green", "lemon": "yellow", "golden": "yellow", "mustard": "yellow",
                "amber": "orange", "tangerine": "orange", "cream": "white", "ivory": "white", "snowy": "white"})

# Shape words: each allows a set of catalogue shapes. "Round" is a can seen from above as much as a ball.
SHAPES: dict[str, frozenset[str]] = {}
for _w in ("cylinder", "cylindrical", "tubular", "column", "pillar", "rod", "barrel"):
    SHAPES[_w] = frozenset({"cylinder"})
for _w in ("sphere", "spherical", "orb", "globe", "spheric", "ball shaped", "globular"):
    SHAPES[_w] = frozenset({"sphere"})
for _w in ("round", "rounded", "circular"):
    SHAPES[_w] = frozenset({"sphere", "cylinder"})
for _w in ("box", "boxy", "box shaped", "rectangular", "rectangle", "cuboid", "brick", "blocky", "slab", "prism",
           "angular"):
    SHAPES[_w] = frozenset({"box"})
# A cube is a box about as deep as it is wide and tall (`things.has_shape` measures it): the toy block, not a
# flat sponge or a tall carton.
CUBE = "cube"
for _w in ("cube", "cubic", "cube shaped", "square", "cubical", "dice"):
    SHAPES[_w] = frozenset({CUBE})
# Nouns that name objects but also say their shape: read as a shape when no scene object has that name
# ("the purple tube" is the glue stick, though "tube" is in the chips tube's name).
NOUN_SHAPES: dict[str, frozenset[str]] = {
    **{w: frozenset({"cylinder"}) for w in ("can", "tin", "bottle", "tube", "stick", "cup", "mug", "jar", "pot",
                                            "tub", "canister", "flask", "container")},
    **{w: frozenset({"sphere"}) for w in ("ball",)},
    **{w: frozenset({"box"}) for w in ("block", "carton", "pad", "piece", "box", "brick")},
    "cube": frozenset({CUBE}),
}

CATEGORY_WORDS: dict[str, str] = {"drink": "drink", "beverage": "drink", "drinkable": "drink",
                                  "snack": "snack", "tool": "tool", "utensil": "tool", "toy": "toy",
                                  "plaything": "toy", "fruit": "fruit", "container": "container",
                                  "vessel": "container"}

GENERIC_NOUNS = frozenset({"object", "thing", "one", "item", "stuff", "article", "something", "anything",
                           "whatever", "product", "entity", "shape", "piece"})

# Size words: attribute and degree (absolute "tall", comparative/superlative "taller"/"tallest").
SIZES: dict[str, tuple[str, str]] = {}


def _sizes(attr: str, absolute: str, comparative: str, superlative: str) -> None:
    for kind, words in (("abs", absolute), ("sup", comparative), ("sup", superlative)):
        for w in words.split():
            SIZES[w] = (attr, kind)


_sizes("tall", "tall high long", "taller higher longer", "tallest highest longest")
_sizes("short", "short low squat stubby", "shorter lower", "shortest lowest")
_sizes("big", "big large huge giant bulky massive", "bigger larger", "biggest largest")
_sizes("small", "small little tiny mini miniature wee", "smaller littler tinier", "smallest littlest tiniest")
_sizes("thin", "thin slim skinny narrow slender", "thinner slimmer skinnier narrower",
       "thinnest slimmest skinniest narrowest")
_sizes("wide", "wide fat thick broad stout chunky", "wider fatter thicker broader chunkier",
       "widest fattest thickest broadest chunkiest")
_sizes("flat", "flat", "flatter", "flattest")

# Location words in the camera frame: a side and whether the word is a superlative ("leftmost") or not.
SIDE_WORDS: dict[str, str] = {
    "left": "left", "leftmost": "left", "lefthand": "left", "leftward": "left", "leftwards": "left",
    "right": "right", "rightmost": "right", "righthand": "right", "rightward": "right", "rightwards": "right",
    "back": "back", "backmost": "back", "rear": "back", "rearmost": "back", "top": "back", "topmost": "back",
    "upper": "back", "uppermost": "back", "distant": "back", "far": "back", "farther": "back", "further": "back",
    "farthest": "back", "furthest": "back", "deepest": "back", "behind": "back",
    "front": "front", "frontmost": "front", "foremost": "front", "bottom": "front", "bottommost": "front",
    "near": "front", "nearer": "front", "nearest": "front", "closer": "front", "closest": "front",
}
INTENSIFIERS = frozenset({"far", "farther", "further", "farthest", "furthest", "most", "very", "extreme"})
MIDDLE_WORDS = frozenset({"middle", "center", "centre", "central", "midst", "mid", "between"})
# "The last one on the left" is the leftmost: counted from that side, like "the first one on the left".
ORDINALS = {"first": 1, "1st": 1, "second": 2, "2nd": 2, "third": 3, "3rd": 3, "fourth": 4, "4th": 4,
            "fifth": 5, "5th": 5, "last": 1}

# Words that carry no constraint inside a noun phrase.
STOPWORDS = frozenset("""the a an that this these those which who whom is are was be being sits sitting sit stands
standing stand lies lying located placed positioned set there here of on at in to from with by as it its one's
side hand most very just exactly only also right-hand over up down part area end edge corner all any some each
than and or please kind sort type looking appears seems your my our their his her me you we us i two three
four five both row line group bunch set lot others other rest directly immediately straight squarely closely
slightly roughly approximately currently now still found kept put away""".split())
# Determiners and quantifiers that open a noun phrase; the indefinite ones open a description by purpose.
INDEFINITE = frozenset({"something", "anything", "a", "an", "some", "whatever", "stuff", "any", "what", "whichever"})
# Words that start a clause inside a noun phrase ("something *to* drink", "a snack *for* movie night").
CLAUSE_OPENERS = frozenset({"to", "for", "that", "which", "who", "with", "from", "of", "full", "i", "you", "we",
                            "on", "in", "at", "so", "after", "before", "when", "while", "can", "could", "is",
                            "made", "used", "good"})

ROBOT_WORDS = frozenset({"you", "me", "us", "yourself", "myself", "robot", "arm", "gripper", "viewer", "base"})
BACK_LANDMARKS = frozenset({"cabinet", "cupboard", "door", "wall", "shelf"})

# Relations to an anchor: marker words -> kind. A marker counts only when an anchor follows it (see ANCHOR_START).
RELATION_MARKERS: list[tuple[tuple[str, ...], str]] = []
for _side in ("left", "right"):
    for _m in ("to the {s} of", "on the {s} of", "at the {s} of", "{s} of", "on the {s} side of",
               "to the {s} side of", "on the {s} hand side of", "to the {s} hand side of", "at the {s} side of",
               "{s} side of", "{s}ward of"):
        RELATION_MARKERS.append((tuple(_m.format(s=_side).split()), _side))
for _m, _kind in (("in front of", "front"), ("just in front of", "front"), ("in the front of", "front"),
                  ("closer to you than", "front"), ("nearer to you than", "front"),
                  ("behind", "behind"), ("in back of", "behind"), ("at the back of", "behind"),
                  ("beyond", "behind"), ("further back than", "behind"), ("farther back than", "behind"),
                  ("further away than", "behind"), ("farther away than", "behind"),
                  ("in between", "between"), ("between", "between"), ("in the middle of", "between"),
                  ("right next to", "near"), ("next to", "near"), ("beside", "near"), ("besides", "near"),
                  ("alongside", "near"), ("adjacent to", "near"), ("near to", "near"), ("nearest to", "near"),
                  ("closest to", "near"), ("close to", "near"), ("closer to", "near"), ("nearer to", "near"),
                  ("right by", "near"), ("by", "near"), ("near", "near"), ("nearest", "near"),
                  ("closest", "near"), ("nearer", "near"), ("closer", "near"), ("neighbouring", "near"),
                  ("neighboring", "near"), ("touching", "near"), ("up against", "near"),
                  ("farthest from", "far"), ("furthest from", "far"), ("farther from", "far"),
                  ("further from", "far"), ("far from", "far"), ("far away from", "far"), ("away from", "far"),
                  ("most distant from", "far")):
    RELATION_MARKERS.append((tuple(_m.split()), _kind))
RELATION_MARKERS.sort(key=lambda m: -len(m[0]))
# An anchor starts with a determiner, a pronoun for the robot, or a word that describes an object.
ANCHOR_START = frozenset({"the", "a", "an", "that", "this", "your", "my", "our", "its"}) | ROBOT_WORDS


# --------------------------------------------------------------------------------------------------- text
_CONTRACTIONS = ((r"\bthat's\b", "that is"), (r"\bit's\b", "it is"), (r"\bwhat's\b", "what is"),
                 (r"\bthere's\b", "there is"), (r"\bi'm\b", "i am"), (r"\byou're\b", "you are"),
                 (r"\bwho's\b", "who is"), (r"\bhere's\b", "here is"), (r"\bwhich's\b", "which is"),
                 (r"\blet's\b", "let us"), (r"\bcan't\b", "can not"), (r"\bwon't\b", "will not"),
                 (r"n't\b", " not"), (r"'ll\b", " will"), (r"'d\b", " would"), (r"'ve\b", " have"),
                 (r"'re\b", " are"), (r"\bone's\b", "one is"))


def tokens(text: str) -> list[str]:
    """Lower-case word tokens (contractions spelled out, hyphens split, "'s" its own token) and punctuation."""
    t = str(text).lower().replace("\u2019", "'").replace("\u2018", "'").replace("`", "'")
    for pat, rep in _CONTRACTIONS:
        t = re.sub(pat, rep, t)
    t = re.sub(r"(?<=[a-z])'s\b", " 's", t)
    t = re.sub(r"[-_/]", " ", t)
    return re.findall(r"[a-z0-9]+|'s|[.,;:!?]", t)


def too_long(text: str, what: str = "instruction", slack: int = 0) -> str:
    """Why `text` is too long to read ("" when it is not): over MAX_TEXT_CHARS characters or MAX_TEXT_WORDS words
    (`slack` more words and 10x as many characters: room for what a reader adds to a phrase)."""
    chars, words = MAX_TEXT_CHARS + 10 * slack, MAX_TEXT_WORDS + slack
    if len(text) > chars:
        size = f"{len(text)} characters long; at most {chars} are read"
    elif len(found := [w for w in tokens(text) if w[0].isalnum()]) > words:
        size = f"{len(found)} words long; at most {words} are read"
    else:
        return ""
    return f"the {what} is {size} (it starts {text[:60]!r}...)"


def singular(word: str, known: set[str] | frozenset[str]) -> str:
    """'bottles' -> 'bottle' when the singular is a word we know ('chips' stays: it is a name)."""
    if word in known or len(word) < 4:
        return word
    for cut in ("es", "s"):
        if word.endswith(cut) and word[: -len(cut)] in known:
            return word[: -len(cut)]
    return word


def join_words(words: Sequence[str]) -> str:
    """Tokens back into text: no space before punctuation or a possessive."""
    return re.sub(r"\s+([.,;:!?])", r"\1", " ".join(words)).replace(" 's", "'s").strip()


@functools.lru_cache(maxsize=1)
def catalogue_name_words() -> frozenset[str]:
    """Every word that names some catalogue object: such a word not matching the scene means a missing object."""
    words: set[str] = set()
    for spec in catalogue.CATALOG:
        for n in (spec.name,) + spec.synonyms:
            words |= {w for w in tokens(n) if w not in STOPWORDS and w not in COLOURS}
    return frozenset(words)


@functools.lru_cache(maxsize=1)
def known_words() -> frozenset[str]:
    """Every word some list above knows: only unknown words are spelled back to a singular (`singular`)."""
    return (frozenset(COLOURS) | frozenset(SHAPES) | frozenset(NOUN_SHAPES) | frozenset(CATEGORY_WORDS)
            | GENERIC_NOUNS | frozenset(SIZES) | frozenset(SIDE_WORDS) | MIDDLE_WORDS | catalogue_name_words()
            | ROBOT_WORDS | BACK_LANDMARKS | frozenset({"handle", "table"}))
