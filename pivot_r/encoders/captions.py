"""Scene captions for SimCLIP's contrastive loss: what the policy image shows, in short words.

A caption names every visible object with its colour and where it stands in the image (back / middle /
front rows, left / centre / right columns of the policy camera, whose image up is away from the robot),
then the gripper (open or closed, what it holds, how high, where) and the cabinet door. The words come
from the simulator, so they are always true of the frame; object order is shuffled with a seeded generator
so the text tower cannot learn position words from word order alone.
"""
from __future__ import annotations

import numpy as np

ROWS = ("back", "middle", "front")     # image rows, top to bottom: far from the robot ... near it
COLUMNS = ("left", "centre", "right")
# Where the words change, in normalised image coordinates: the terciles of where objects appear in the
# policy image (measured on 1000 bank frames), so that each word is used about as often as the others.
ROW_EDGES = (0.465, 0.59)
COLUMN_EDGES = (0.36, 0.64)


def region(u: float, v: float) -> str:
    """The 3x3 region word of a point at normalised image coordinates (u right, v down)."""
    row = ROWS[int(np.searchsorted(ROW_EDGES, v))]
    col = COLUMNS[int(np.searchsorted(COLUMN_EDGES, u))]
    return "middle" if (row, col) == ("middle", "centre") else f"{row} {col}"


def gripper_words(opening: float, z: float, held: str | None) -> str:
    state = f"holding the {held}" if held else ("open" if opening > 0.5 else "closed")
    height = "low" if z < 0.06 else ("high" if z > 0.2 else "raised")
    return f"gripper {state}, {height}"


def scene_caption(objects: list[tuple[str, str, float, float]],
                  gripper: tuple[float, float, tuple[float, float] | None, str | None],
                  door_open: bool, rng: np.random.Generator) -> str:
    """`objects`: the visible ones as (name, colour, u, v); `gripper`: (opening in [0, 1], height z in metres,
    (u, v) in the image or None when out of view, the name of the object it holds or None)."""
    parts = [f"{colour} {name} {region(u, v)}" for name, colour, u, v in objects]
    order = rng.permutation(len(parts))
    opening, z, uv, held = gripper
    text = "; ".join(parts[i] for i in order) if parts else "no objects"
    where = region(*uv) if uv is not None else "out of view"
    return f"{text}. {gripper_words(opening, z, held)}, {where}. door {'open' if door_open else 'closed'}."
