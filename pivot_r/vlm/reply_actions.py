"""Action words to primitives: how a model's "Clamp the apple", "move left" or "open the gripper" is read.

A model names actions in its own words. `read_action` finds the first action word in a text (after fillers
like "step 1", "then", "I will") and returns the primitive it means, its direction and the rest of the text
(the target, for `reply_targets.match_target`). The words are `pivot_r.core.primitives`' names and synonyms
plus `EXTRA_SYNONYMS` below; "move left" is a push to the left, as in the paper's new-task example, and phrases
about the gripper itself ("open the gripper") must not read as the door primitives.
"""
from __future__ import annotations

import re
from typing import Any

from pivot_r.core import primitives as prims
from pivot_r.core.primitives import DIRECTIONAL, DIRECTIONS
from pivot_r.vlm.reply_json import as_text

# Action words models use that `pivot_r.core.primitives.SYNONYMS` lacks (the paper's menu has "screw"; phrases
# about the gripper itself must not read as the door primitives "open"/"close").
EXTRA_SYNONYMS: dict[str, str] = {
    "screw": "rotate", "unscrew": "rotate", "rotate gripper": "rotate", "turn gripper": "rotate",
    "close gripper": "grasp", "close the gripper": "grasp", "close the gripper on": "grasp",
    "open gripper": "release", "open the gripper": "release", "release gripper": "release",
    "pick": "grasp", "take": "grasp", "catch": "grasp", "clasp": "grasp", "clench": "grasp",
    "place": "move down", "put": "move down", "put it down": "move down", "lower down": "move down",
    "move downward": "move down", "move downwards": "move down", "go down": "move down", "descend": "move down",
    "move upward": "move up", "move upwards": "move up", "go up": "move up", "raise up": "move up",
    "elevate": "move up",
    "move closer to": "close to", "move near": "close to", "move over to": "close to", "get close to": "close to",
    "go near": "close to", "go close to": "close to", "come close to": "close to", "navigate to": "close to",
    "approach to": "close to", "move gripper to": "close to", "move the gripper to": "close to",
    "unclasp": "release", "open fingers": "release", "open the fingers": "release",
    "slide": "push", "press": "push", "swing open": "open", "swing shut": "close", "swing closed": "close",
}
DIRECTION_WORDS: dict[str, str] = {**{d: d for d in DIRECTIONS}, **prims.DIRECTION_SYNONYMS,
                                   "away": "front", "ahead": "front", "forwards": "front", "behind": "back",
                                   "anticlockwise": "counterclockwise", "counter clockwise": "counterclockwise",
                                   "anti clockwise": "counterclockwise", "toward me": "back", "towards me": "back",
                                   "toward you": "back", "towards you": "back", "toward the robot": "back",
                                   "towards the robot": "back"}
_DIRECTION_RE = re.compile(r"\b(?:to the |towards? the |to )?(" + "|".join(
    sorted((re.escape(w) for w in DIRECTION_WORDS), key=len, reverse=True)) + r")\b")
# "move left the cup", "move it to the right": carrying/pushing sideways is the push primitive (paper)
_MOVE_DIRECTION = re.compile(r"^(?:move|shift|carry|bring|slide|take)\s+(?:it\s+|the object\s+)?"
                             r"(?:to the\s+|towards? the\s+)?"
                             r"(left|right|front|back|forward|forwards|backward|backwards|away|ahead)\b(.*)$")
_FILLER = re.compile(r"^(?:(?:step\s*)?\d+\s*|then |now |next |first |finally |i will |i would |we should |"
                     r"the robot should |robot should |should |please |action |to )+")


def plain_words(text: Any) -> str:
    """Lower case, possessives and punctuation gone, single spaces."""
    t = as_text(text)[0].lower().replace("'s ", " ").replace("_", " ").replace("-", " ")
    return re.sub(r"\s+", " ", re.sub(r"[^a-z0-9 ]+", " ", t)).strip()


def split_direction(text: str) -> tuple[str | None, str]:
    """A direction word in `text` (normalised) and the text without it."""
    m = _DIRECTION_RE.search(text)
    if not m:
        return None, text
    return DIRECTION_WORDS[m.group(1)], (text[: m.start()] + " " + text[m.end():]).strip()


# every action word -> its primitive, longest first, so "close the gripper" wins over "close", "pick up" over "pick"
_VERBS = sorted({**{w: prims.normalize(w) for w in (*prims.NAMES, *prims.SYNONYMS)}, **EXTRA_SYNONYMS}.items(),
                key=lambda kv: len(kv[0]), reverse=True)


def _read_verb(t: str) -> tuple[str, str | None, str] | None:
    m = _MOVE_DIRECTION.match(t)
    if m:
        return "push", DIRECTION_WORDS[m.group(1)], m.group(2).strip()
    for word, name in _VERBS:
        if t == word or t.startswith(word + " "):
            return prims.parse(name + t[len(word):])         # the primitive's own name: parse finds directions
    return None


def read_action(text: Any) -> tuple[str, str | None, str] | None:
    """(primitive, direction, rest of the text) from action words like 'Clamp the cola can', 'move left',
    'screw', 'open the gripper'; a verb later in a sentence is found too ('I will clamp it'). None if none."""
    t = _FILLER.sub("", plain_words(text)[:300]).strip()
    if not t:
        return None
    words = t.split(" ")
    for start in range(min(len(words), 12)):
        got = _read_verb(" ".join(words[start:]))
        if got is not None:
            name, direction, rest = got
            if name in DIRECTIONAL and direction is None:
                direction, rest = split_direction(rest)
            return name, direction if name in DIRECTIONAL else None, re.sub(r"^(the|a|an)\s+", "", rest).strip()
    return None
