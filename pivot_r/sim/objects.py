"""The MiniWave object catalogue: household objects built from MuJoCo primitives.

Every object carries the words that instructions are made of (name, category, colour, shape, size,
function/intent phrases, appearance phrases) next to the geometry that the simulator builds, so the
language side and the physics side can never disagree about what is on the table.
Sizes are MuJoCo half-sizes in metres; the Panda's open fingers leave a 7.8 cm gap, so every object
is at most 6.6 cm across where it is gripped (IK tracking error and yaw error eat the rest).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ObjectSpec:
    name: str                 # "cola can": the noun phrase instructions use at levels 1-2
    category: str             # "drink", "snack", "tool", "toy", "fruit", "container"
    color: str                # one colour word, shared by some objects on purpose (red can, red apple)
    rgba: tuple[float, float, float, float]
    shape: str                # MuJoCo geom type: "box" | "cylinder" | "sphere"
    half_size: tuple[float, ...]  # box (hx, hy, hz); cylinder (r, hz); sphere (r,)
    mass: float               # kg
    functions: tuple[str, ...]   # level-3 intent phrases written for this object (others may fit them too)
    appearance: tuple[str, ...]  # level-4 appearance phrases ("the white carton")
    synonyms: tuple[str, ...] = ()  # other nouns for level 2 ("soda can")
    handle: bool = False      # coffee mug: a handle box on the side (visual + collision)
    # Level-3 intents this object can serve (vocabulary: intents.INTENTS). An intent phrase fits the
    # object when the object serves every intent the phrase expresses (intents.FUNCTION_PHRASES).
    serves: tuple[str, ...] = ()

    @property
    def height(self) -> float:
        return 2 * (self.half_size[0] if self.shape == "sphere" else self.half_size[-1])

    @property
    def width(self) -> float:
        """Largest horizontal extent (what the gripper must span)."""
        if self.shape == "box":
            return 2 * max(self.half_size[0], self.half_size[1])
        return 2 * self.half_size[0]

    @property
    def grip_width(self) -> float:
        """Extent between the fingers when grasped: a box is gripped across its shorter side."""
        return 2 * min(self.half_size[:2]) if self.shape == "box" else self.width

    @property
    def footprint_radius(self) -> float:
        """Radius of a disc covering the object seen from above (for non-overlapping layouts)."""
        if self.shape == "box":
            r = float(np.hypot(self.half_size[0], self.half_size[1]))
        else:
            r = self.half_size[0]
        return r + (0.02 if self.handle else 0.0)

    @property
    def volume(self) -> float:
        """Cubic metres of the primitive shape (what "bigger" compares)."""
        h = self.half_size
        if self.shape == "box":
            return 8.0 * h[0] * h[1] * h[2]
        if self.shape == "cylinder":
            return float(np.pi * h[0] ** 2 * 2 * h[1])
        return float(4.0 / 3.0 * np.pi * h[0] ** 3)

    @property
    def size(self) -> str:
        """Absolute size word, from height: thresholds chosen so each word covers several objects."""
        h = self.height
        return "small" if h < 0.08 else ("large" if h >= 0.16 else "medium")

    @property
    def tall(self) -> bool:
        """Tall enough to be knocked over by a push near its top."""
        return self.shape != "sphere" and self.height >= 0.12

    @property
    def rolls(self) -> bool:
        return self.shape == "sphere"


CATALOG: tuple[ObjectSpec, ...] = (
    ObjectSpec("milk carton", "drink", "white", (0.95, 0.95, 0.92, 1), "box", (0.028, 0.028, 0.09), 0.25,
               ("something to pour on my cereal", "a dairy drink full of calcium", "something to add to my coffee"),
               ("the white carton", "the tall white box"), ("milk",),
               serves=("drink", "breakfast", "dairy", "calcium", "cereal", "coffee_addition", "creamy")),
    ObjectSpec("yogurt cup", "snack", "pink", (0.95, 0.55, 0.7, 1), "cylinder", (0.03, 0.035), 0.12,
               ("a creamy snack I can eat with a spoon", "something for a light breakfast", "a cultured dairy treat"),
               ("the short pink tub", "the little pink pot"), ("yogurt", "yoghurt"),
               # pink reads as strawberry, hence fruity and sweet
               serves=("eat", "snack", "breakfast", "sweet", "fruity", "dairy", "calcium", "spoon", "creamy",
                       "cultured", "healthy")),
    ObjectSpec("cola can", "drink", "red", (0.8, 0.08, 0.08, 1), "cylinder", (0.03, 0.062), 0.2,
               ("a fizzy drink", "a sweet sparkling drink", "a caffeinated soft drink"),
               ("the red can", "the shiny red cylinder"), ("soda can", "coke"),
               serves=("drink", "sweet", "fizzy", "caffeine", "movie_night")),
    ObjectSpec("juice bottle", "drink", "orange", (0.95, 0.45, 0.04, 1), "cylinder", (0.03, 0.08), 0.22,
               ("something squeezed from oranges", "a drink full of vitamin C", "something fruity to drink"),
               ("the orange bottle", "the orange cylinder"), ("juice", "orange juice"),
               serves=("drink", "breakfast", "sweet", "fruity", "citrus", "vitamin_c", "hydrate", "healthy")),
    ObjectSpec("water bottle", "drink", "blue", (0.35, 0.6, 0.95, 1), "cylinder", (0.028, 0.095), 0.2,
               ("something to quench my thirst", "a drink with no sugar at all", "something to drink after running",
                "something calorie-free to drink"),
               ("the blue bottle", "the tall blue cylinder"), ("water", "bottle of water"),
               serves=("drink", "no_sugar", "hydrate", "healthy")),
    ObjectSpec("glue stick", "tool", "purple", (0.55, 0.25, 0.8, 1), "cylinder", (0.014, 0.05), 0.05,
               ("something to stick paper together", "something for my craft project", "the thing I use to paste photos in an album"),
               ("the thin purple stick", "the slim purple tube"), ("gluestick", "glue"),
               serves=("adhesive", "craft")),
    ObjectSpec("chips tube", "snack", "yellow", (0.95, 0.8, 0.1, 1), "cylinder", (0.03, 0.1), 0.18,
               ("a salty snack", "something crunchy to munch on", "a snack for movie night"),
               ("the tall yellow tube", "the yellow cylinder"), ("chips", "crisps tube", "pringles"),
               serves=("eat", "snack", "salty", "crunchy", "movie_night")),
    ObjectSpec("coffee mug", "container", "white", (0.92, 0.9, 0.85, 1), "cylinder", (0.03, 0.045), 0.18,
               ("something to hold a hot drink", "something I can sip my tea from", "something to drink hot chocolate from"),
               ("the white thing that has a handle", "the short white cylinder that has a handle"), ("mug", "cup"),
               handle=True, serves=("drinkware", "hot")),
    ObjectSpec("apple", "fruit", "red", (0.75, 0.1, 0.12, 1), "sphere", (0.033,), 0.15,
               ("a piece of fruit", "a healthy snack that keeps the doctor away", "a sweet crunchy fruit from a tree",
                "something sweet to eat"),
               ("the round red fruit", "the red spherical thing"), ("red apple",),
               serves=("eat", "snack", "breakfast", "sweet", "fruit", "fruity", "crunchy", "vitamin_c", "tree",
                       "healthy")),
    ObjectSpec("sponge", "tool", "yellow", (0.98, 0.9, 0.35, 1), "box", (0.045, 0.03, 0.02), 0.03,
               ("something to wash the dishes", "something to wipe the table clean", "something to scrub the sink with"),
               ("the flat yellow pad", "the soft yellow rectangle"), ("kitchen sponge", "scrubber"),
               serves=("clean", "dishes")),
    ObjectSpec("toy block", "toy", "green", (0.2, 0.7, 0.25, 1), "box", (0.025, 0.025, 0.025), 0.06,
               ("something a child can stack", "a piece for building a tower", "something a toddler plays with"),
               ("the small green cube", "the green cube-shaped piece"), ("block", "wooden block"),
               serves=("play", "toddler", "stack")),
    ObjectSpec("tennis ball", "toy", "green", (0.55, 0.88, 0.18, 1), "sphere", (0.03,), 0.06,
               ("something to play fetch with the dog", "something to hit with a racket", "something to play catch with"),
               ("the fuzzy green sphere", "the small round green thing"), ("ball",),
               serves=("play", "toddler", "throw", "dog", "sport")),
)

BY_NAME: dict[str, ObjectSpec] = {o.name: o for o in CATALOG}
CATALOG_INDEX: dict[str, int] = {o.name: k for k, o in enumerate(CATALOG)}


def get(name: str) -> ObjectSpec:
    try:
        return BY_NAME[name]
    except KeyError:
        raise ValueError(f"unknown object {name!r}; MiniWave has: {', '.join(BY_NAME)}") from None
