"""The paper's 10 primitive actions, their text, the plan of each skill, and parsing of names/synonyms.

A primitive is object-centred: a verb (optionally with a direction) applied to a target. Every
skill is a fixed plan of primitives; the expert executes the plan and labels each frame with its
active primitive, and the end of each primitive is a primitive-action-completion (PAC) waypoint.
`rotate` and `pull` belong to the vocabulary (parsers and new-task prompts may use them) although no
MiniWave skill's plan needs them.
"""
from __future__ import annotations

import re
from dataclasses import dataclass

# name -> one-line description (paper, appendix "primitive actions")
PRIMITIVES: dict[str, str] = {
    "close to": "move close to the target object",
    "grasp": "hold or pick up the target object",
    "move up": "lift the target object upwards",
    "move down": "lower the target object downwards",
    "release": "let go of or put down the target object",
    "rotate": "turn the target object",
    "push": "push the target object",
    "pull": "pull the target object",
    "open": "open an object, such as a door or container",
    "close": "close an object, such as a door or container",
}
NAMES: tuple[str, ...] = tuple(PRIMITIVES)
DIRECTIONS: tuple[str, ...] = ("front", "back", "left", "right", "up", "down", "clockwise", "counterclockwise")
DIRECTIONAL = ("rotate", "push", "pull")

# Words a language model may use for a primitive; longest first so "move to" wins over "move".
SYNONYMS: dict[str, str] = {
    "approach": "close to", "move to": "close to", "move close to": "close to", "go to": "close to",
    "reach": "close to", "reach for": "close to", "move towards": "close to", "move toward": "close to",
    "clamp": "grasp", "grab": "grasp", "grip": "grasp", "hold": "grasp", "pick up": "grasp", "seize": "grasp",
    "lift": "move up", "raise": "move up", "lift up": "move up",
    "lower": "move down", "put down": "move down", "set down": "move down",
    "unclamp": "release", "let go": "release", "drop": "release", "ungrip": "release", "let go of": "release",
    "turn": "rotate", "twist": "rotate", "shove": "push", "nudge": "push", "knock over": "push", "knock": "push",
    "tug": "pull",
    "drag": "pull", "shut": "close",
}
DIRECTION_SYNONYMS = {"forward": "front", "forwards": "front", "ahead": "front", "backward": "back",
                      "backwards": "back"}


@dataclass(frozen=True)
class Primitive:
    name: str                     # one of NAMES
    target: str                   # object name, "door handle", "door"
    direction: str | None = None  # for rotate / push / pull

    def __post_init__(self):
        if self.name not in PRIMITIVES:
            raise ValueError(f"unknown primitive {self.name!r}; primitives are: {', '.join(NAMES)}")
        if self.direction is not None and self.direction not in DIRECTIONS:
            raise ValueError(f"unknown direction {self.direction!r}; directions are: {', '.join(DIRECTIONS)}")

    @property
    def text(self) -> str:
        """Short text given to the scene module as part of P_t, e.g. 'push left the cola can'."""
        verb = f"{self.name} {self.direction}" if self.direction else self.name
        return f"{verb} the {self.target}"


def normalize(verb: str) -> str | None:
    """Canonical primitive name for a verb phrase (name or synonym), or None if it is not one."""
    v = re.sub(r"[\s_\-]+", " ", verb.strip().lower())
    if v in PRIMITIVES:
        return v
    return SYNONYMS.get(v)


def parse(text: str) -> tuple[str, str | None, str] | None:
    """Split free text like 'Clamp the cola can' or 'push forward the box' into (primitive, direction,
    rest of the text). Returns None when no primitive verb starts the text."""
    t = re.sub(r"\s+", " ", text.strip().lower())
    words = sorted(set(PRIMITIVES) | set(SYNONYMS), key=len, reverse=True)
    for w in words:
        if t == w or t.startswith(w + " "):
            name, rest = normalize(w), t[len(w):].strip()
            direction = None
            if name in DIRECTIONAL:
                head = rest.split(" ", 1)
                d = DIRECTION_SYNONYMS.get(head[0], head[0]) if head and head[0] else None
                if d in DIRECTIONS:
                    direction, rest = d, head[1] if len(head) > 1 else ""
                elif (m := re.search(r"\b(?:to the |towards? the )?(front|back|left|right|forward|backward)\b", rest)):
                    direction = DIRECTION_SYNONYMS.get(m.group(1), m.group(1))
                    rest = (rest[: m.start()] + rest[m.end():]).strip()
            rest = re.sub(r"^(the|a|an)\s+", "", rest).strip(" .")
            return name, direction, rest
    return None
