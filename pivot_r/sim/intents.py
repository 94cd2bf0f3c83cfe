"""Level-3 intents: which objects a phrase like "something to quench my thirst" could mean.

Every level-3 phrase is tagged with the intents it expresses, and every catalogue object lists the intents it can
serve (`ObjectSpec.serves`); a phrase fits an object when the object serves all of the phrase's intents. The
instruction generator uses a phrase for a target only when no other object in the scene fits it.
"""
from __future__ import annotations

from typing import Sequence

from pivot_r.sim.objects import CATALOG, ObjectSpec

# A phrase fits an object when the object serves every intent the phrase is tagged with; it is
# used for the target only when no other object in the scene fits it. So "something to quench my thirst" (drink)
# is never said while a second drink stands on the table, whichever object's catalogue entry the phrase came from.
# When unsure whether an object could serve an intent, it does: a spurious fit costs one phrase in some scenes,
# a missing fit makes an instruction two objects answer.

INTENTS: dict[str, str] = {
    "drink": "a beverage, drunk as it is (not a vessel to drink from)",
    "eat": "food to eat as it is",
    "snack": "a snack between meals",
    "breakfast": "could be (part of) a light breakfast",
    "sweet": "tastes sweet",
    "fizzy": "carbonated",
    "caffeine": "contains caffeine",
    "fruit": "is a piece of fruit",
    "fruity": "made from or tasting of fruit",
    "citrus": "made from oranges",
    "vitamin_c": "a good source of vitamin C",
    "dairy": "made from milk",
    "calcium": "a good source of calcium",
    "creamy": "creamy",
    "cultured": "fermented with cultures",
    "cereal": "poured on cereal",
    "coffee_addition": "added to coffee or tea",
    "spoon": "eaten with a spoon",
    "no_sugar": "contains no sugar and no calories",
    "hydrate": "what you drink to rehydrate after exercise",
    "healthy": "thought of as healthy",
    "salty": "tastes salty",
    "crunchy": "crunchy",
    "movie_night": "had in front of a film",
    "tree": "grows on a tree",
    "drinkware": "a vessel to drink from",
    "hot": "made for hot contents",
    "adhesive": "sticks things together",
    "craft": "used in crafts",
    "clean": "used for cleaning",
    "dishes": "used for washing dishes",
    "play": "a toy",
    "toddler": "a toy a small child plays with",
    "stack": "can be stacked to build things",
    "throw": "made to be thrown and caught",
    "dog": "used to play fetch with a dog",
    "sport": "used in a racket sport",
}

# Every catalogue function phrase, tagged with what it asks for (a test checks that each object's own phrases fit
# it and lists every phrase that fits several objects).
FUNCTION_PHRASES: dict[str, frozenset[str]] = {p: frozenset(i) for p, i in {
    "something to pour on my cereal": {"cereal"},
    "a dairy drink full of calcium": {"drink", "dairy", "calcium"},
    "something to add to my coffee": {"coffee_addition"},
    "a creamy snack I can eat with a spoon": {"snack", "creamy", "spoon"},
    "something for a light breakfast": {"breakfast"},
    "a cultured dairy treat": {"eat", "dairy", "cultured"},
    "a fizzy drink": {"drink", "fizzy"},
    "a sweet sparkling drink": {"drink", "sweet", "fizzy"},
    "a caffeinated soft drink": {"drink", "fizzy", "caffeine"},
    "something squeezed from oranges": {"citrus"},
    "a drink full of vitamin C": {"drink", "vitamin_c"},
    "something fruity to drink": {"drink", "fruity"},
    "something to quench my thirst": {"drink"},
    "a drink with no sugar at all": {"drink", "no_sugar"},
    "something to drink after running": {"drink", "hydrate"},
    "something calorie-free to drink": {"drink", "no_sugar"},
    "something to stick paper together": {"adhesive"},
    "something for my craft project": {"craft"},
    "the thing I use to paste photos in an album": {"adhesive"},
    "a salty snack": {"snack", "salty"},
    "something crunchy to munch on": {"eat", "crunchy"},
    "a snack for movie night": {"snack", "movie_night"},
    "something to hold a hot drink": {"drinkware", "hot"},
    "something I can sip my tea from": {"drinkware", "hot"},
    "something to drink hot chocolate from": {"drinkware", "hot"},
    "a piece of fruit": {"fruit"},
    "a healthy snack that keeps the doctor away": {"snack", "healthy", "fruit"},
    "a sweet crunchy fruit from a tree": {"fruit", "sweet", "crunchy", "tree"},
    "something sweet to eat": {"eat", "sweet"},
    "something to wash the dishes": {"dishes"},
    "something to wipe the table clean": {"clean"},
    "something to scrub the sink with": {"clean"},
    "something a child can stack": {"stack"},
    "a piece for building a tower": {"stack"},
    "something a toddler plays with": {"play", "toddler"},
    "something to play fetch with the dog": {"dog"},
    "something to hit with a racket": {"sport"},
    "something to play catch with": {"throw"},
}.items()}

# Broad intents: the same table, just phrases that many objects fit ("something to eat": yogurt, chips, apple).
CATEGORY_PHRASES: dict[str, frozenset[str]] = {p: frozenset(i) for p, i in {
    "something to drink": {"drink"},
    "a refreshing beverage": {"drink"},
    "a cold drink": {"drink"},
    "something to eat": {"eat"},
    "a bite to eat": {"eat"},
    "a little snack": {"snack"},
    "something to play with": {"play"},
    "a plaything": {"play"},
}.items()}


def phrase_intents(phrase: str) -> frozenset[str]:
    """The intents a level-3 phrase expresses (from FUNCTION_PHRASES or CATEGORY_PHRASES)."""
    for table in (FUNCTION_PHRASES, CATEGORY_PHRASES):
        if phrase in table:
            return table[phrase]
    raise ValueError(f"intent phrase {phrase!r} is not tagged; add it to FUNCTION_PHRASES or CATEGORY_PHRASES")


def fits(phrase: str, spec: ObjectSpec) -> bool:
    """Could a person asked for `phrase` reasonably bring this object? Yes if it serves every intent in it."""
    return phrase_intents(phrase) <= set(spec.serves)


def fitting_objects(phrase: str, specs: Sequence[ObjectSpec] = CATALOG) -> list[str]:
    """Names of the objects a phrase fits (the whole catalogue by default): the table's cross-fits."""
    return [s.name for s in specs if fits(phrase, s)]
