"""Scene objects as the grounded parser sees them: `Thing`, one per entry of the env's `info["objects"]`.

An entry says name, category, colour, shape, size and position: perfect perception. What the catalogue
knows about an object of that name (synonyms, dimensions, what it is for, what it looks like) is looked up
by name, so that "the tall one" and "something to drink" can be judged; an object the catalogue does not
know keeps what its dict says, with a height from its size word.

Positions are also kept as the policy camera shows them (`scene.policy_view`), because spatial words are
judged in that frame: up in the image is away from the robot and left is the robot's left.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from pivot_r.sim import objects as catalogue
from pivot_r.sim import scene
from pivot_r.sim.intents import INTENTS
from pivot_r.vlm.lexicon import COLOURS, CUBE, GENERIC_NOUNS, STOPWORDS, tokens


@dataclass(frozen=True)
class Thing:
    """One scene object with what resolution needs: the env's dict plus the catalogue's knowledge of it."""
    name: str
    category: str
    color: str
    shape: str
    position: np.ndarray          # world metres (the env's centre)
    view: np.ndarray              # (up = away from the robot, left) where the policy camera shows its centre
    height: float
    width: float                  # largest horizontal extent
    thickness: float              # smallest extent in any direction
    volume: float
    names: tuple[str, ...]        # name first, then synonyms
    appearance: tuple[str, ...]   # phrases about its look
    meaning: tuple[str, ...]      # phrases about what it is for
    handle: bool = False
    held: bool = False            # off the table (in the gripper)


# Heights for an object the catalogue does not know, from its size word.
_SIZE_HEIGHT = {"small": 0.06, "medium": 0.12, "large": 0.18}
HELD_ABOVE_M = 0.03   # a centre this far above its resting height: the object is off the table (held)


def thing(obj: dict) -> Thing:
    """A `Thing` from one entry of `info["objects"]` (raises ValueError naming a missing field)."""
    missing = [k for k in ("name", "position") if k not in obj]
    if missing:
        raise ValueError(f"an object needs {missing} (got keys {sorted(obj)}); pass the env's info['objects']")
    name = str(obj["name"])
    pos = np.asarray(obj["position"], float)
    spec = catalogue.BY_NAME.get(name)
    functions = tuple(obj.get("functions") or ())
    if spec is not None:
        h, w = spec.height, spec.width
        thick = 2.0 * min(spec.half_size) if spec.shape == "box" else min(2.0 * spec.half_size[0], h)
        serves = tuple(INTENTS[i] for i in spec.serves if i in INTENTS)
        appearance = spec.appearance + (f"{spec.color} {spec.shape}",)
        return Thing(name, spec.category, spec.color, spec.shape, pos, scene.policy_view(pos), h, w, thick,
                     spec.volume, (name,) + spec.synonyms, appearance,
                     tuple(dict.fromkeys((name,) + spec.synonyms + (f"a {spec.category}",) + functions
                                         + spec.functions + serves)),
                     spec.handle, bool(pos[2] > scene.TABLE_TOP + h / 2 + HELD_ABOVE_M))
    colour, shape = str(obj.get("color", "")), str(obj.get("shape", ""))
    h = _SIZE_HEIGHT.get(str(obj.get("size", "medium")), 0.12)
    category = str(obj.get("category", ""))
    return Thing(name, category, colour, shape, pos, scene.policy_view(pos), h, 0.06, min(0.06, h), 0.0036 * h,
                 (name,), (f"{colour} {shape}",), (name, f"a {category}") + functions, False,
                 bool(pos[2] > scene.TABLE_TOP + h / 2 + HELD_ABOVE_M))


def things(objects: Sequence[dict]) -> list[Thing]:
    if not isinstance(objects, (list, tuple)):
        raise ValueError(f"objects must be the env's info['objects'] list, not {type(objects).__name__}")
    return [thing(o) for o in objects]


def names_of(ts: Sequence[Thing]) -> str:
    """The objects' names for a message (why nothing, or several, fit)."""
    return ", ".join(t.name for t in ts) or "(nothing)"


def name_tokens(t: Thing) -> list[set[str]]:
    """Content words of each of the object's names (colours and generic words left out)."""
    out = []
    for n in t.names:
        ws = {w for w in tokens(n) if w not in STOPWORDS and w not in COLOURS and w not in GENERIC_NOUNS}
        if ws:
            out.append(ws)
    return out


# A box whose longest side is under this many times its shortest is a cube ("the cube": the toy block).
CUBE_RATIO = 1.4


def has_shape(t: Thing, shapes: frozenset[str]) -> bool:
    """Is the object one of `shapes` (catalogue shapes, or CUBE)?"""
    if CUBE in shapes and t.shape == "box":
        dims = (t.width, t.thickness, t.height)
        return max(dims) / max(min(dims), 1e-6) < CUBE_RATIO
    return t.shape in shapes
