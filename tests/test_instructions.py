"""Instruction generator: template inventory, the level-3 intent table, uniqueness of referring expressions,
no garden-path phrasings, no name leaks, errors.

The uniqueness checks re-derive each expression's claim from the raw geometry and specs here, with simpler
predicates than the generator's (looser thresholds, a 45-degree cone instead of margins), so they catch a
generator that asserts something false rather than just re-running its own code. Level 3 is re-checked through
the intent table itself: a phrase's intents against every scene object's `serves`.
"""
from __future__ import annotations

import re
import string

import numpy as np
import pytest

from pivot_r.sim import expressions
from pivot_r.sim import instructions as I
from pivot_r.sim import objects as O
from pivot_r.sim.skills import DOOR_SKILLS, LEVELS, SKILLS

NAMES = [o.name for o in O.CATALOG]
SIDES = {"left": (0.0, 1.0), "right": (0.0, -1.0), "back": (1.0, 0.0), "front": (-1.0, 0.0)}


def random_scene(rng, n=None, names=None):
    if names is None:
        n = int(rng.integers(2, 6)) if n is None else n
        names = [str(x) for x in rng.choice(NAMES, size=n, replace=False)]
    return [I.SceneObject(O.get(nm), np.array([rng.uniform(0.36, 0.66), rng.uniform(-0.26, 0.26),
                                               O.get(nm).height / 2])) for nm in names]


def scenes(count, seed=0, n=None):
    rng = np.random.default_rng(seed)
    return [random_scene(rng, n) for _ in range(count)]


def kwargs_for(skill, objs, rng):
    if skill in DOOR_SKILLS:
        return {}
    names = [o.spec.name for o in objs]
    kw = {"target": names[0]}
    if skill == "move_near":
        kw["second"] = names[1]
    if skill == "push_aside":
        kw["direction"] = str(rng.choice(["left", "right"]))
    return kw


def norm(t):
    return re.sub(r"[^a-z{} ]", "", t.lower()).strip()


# ---------------------------------------------------------------------------------------------------------------
# Templates

def test_template_counts():
    counts = I.template_counts()
    per = I.template_counts(per_skill=True)
    assert set(counts) == set(LEVELS)
    # The numbers the README's template table states.
    assert counts == {1: {"train": 16, "test": 8}, 2: {"train": 32, "test": 16}, 3: {"train": 32, "test": 16},
                      4: {"train": 32, "test": 16}}
    for lv in (2, 3, 4):
        assert counts[lv]["train"] >= 20 and counts[lv]["test"] >= 10, (lv, counts[lv])
    for lv in LEVELS:
        for sk in SKILLS:
            assert per[lv]["train"][sk] >= 2 and per[lv]["test"][sk] >= 1, (lv, sk)
            assert counts[lv]["train"] == sum(per[lv]["train"].values())


def test_train_and_test_phrasings_disjoint():
    train = {norm(t) for lv in LEVELS for ts in I.TEMPLATES[lv]["train"].values() for t in ts}
    test = {norm(t) for lv in LEVELS for ts in I.TEMPLATES[lv]["test"].values() for t in ts}
    assert not train & test


def test_template_slots_match_skill():
    for lv in LEVELS:
        for split in I.PHRASINGS:
            for sk, ts in I.TEMPLATES[lv][split].items():
                for t in ts:
                    slots = {f for _, f, _, _ in string.Formatter().parse(t) if f}
                    want = {"push_aside": {"t", "dir"}, "move_near": {"t", "b"}}.get(sk, {"t"})
                    if sk in DOOR_SKILLS:
                        want = {"door"} if lv in (2, 4) else set()
                    assert slots == want, (lv, split, sk, t)


def test_no_garden_path_slots():
    # At levels 3 and 4 a description may be followed only by punctuation or "and": "Move the yellow one closer
    # to you a little to the left" must not be writable. Checked here with a regex of its own.
    for lv in (3, 4):
        for split in I.PHRASINGS:
            for sk, ts in I.TEMPLATES[lv][split].items():
                for t in ts:
                    for m in re.finditer(r"\{(t|b|door)\}", t):
                        rest = t[m.end():]
                        assert re.match(r"(?:$|[.,;:?!]| and )", rest), (lv, split, sk, t)
                        assert I.slot_is_closed(t, m.group(1))
    assert not I.slot_is_closed("Push {t} to the {dir}.", "t")
    assert I.slot_is_closed("Take {t} and push it to the {dir}.", "t")


def test_paper_door_examples():
    assert "open the door" in I.TEMPLATES[1]["train"]["open_door"]
    assert "I need to get something out of the cabinet." in I.TEMPLATES[3]["train"]["open_door"]
    l4 = I.door_phrases(4)
    assert all("brown" in p for p in l4) and any("cream cabinet" in p for p in l4)
    # Level 3 door sentences describe the intent only: no "door" at all.
    for split in I.PHRASINGS:
        for sk in DOOR_SKILLS:
            assert not any(re.search(r"\bdoors?\b", t, re.I) for t in I.TEMPLATES[3][split][sk])


def test_catalogue_phrases():
    all_names = [n for o in O.CATALOG for n in I.names_of(o)]
    funcs = [f for o in O.CATALOG for f in o.functions]
    assert len(funcs) == len(set(funcs))
    for o in O.CATALOG:
        assert len(o.functions) >= 3 and len(o.appearance) >= 2, o.name
        for p in o.functions + o.appearance:
            assert not any(I.mentions(p, n) for n in all_names), (o.name, p)
        for p in o.appearance:
            assert o.color in p, (o.name, p)
    for p in list(I.FUNCTION_PHRASES) + list(I.CATEGORY_PHRASES):
        assert not any(I.mentions(p, n) for n in all_names), p


# ---------------------------------------------------------------------------------------------------------------
# The level-3 intent table

# Every phrase that more than one catalogue object fits, with the objects it fits. Review this list by meaning:
# if a person asked for the phrase could reasonably bring an object, that object belongs here.
CROSS_FITS = {
    "something for a light breakfast": {"milk carton", "yogurt cup", "juice bottle", "apple"},
    "something to quench my thirst": {"milk carton", "cola can", "juice bottle", "water bottle"},
    "something to drink after running": {"juice bottle", "water bottle"},
    "something crunchy to munch on": {"chips tube", "apple"},
    "something sweet to eat": {"yogurt cup", "apple"},
    "something a toddler plays with": {"toy block", "tennis ball"},
    "something to drink": {"milk carton", "cola can", "juice bottle", "water bottle"},
    "a refreshing beverage": {"milk carton", "cola can", "juice bottle", "water bottle"},
    "a cold drink": {"milk carton", "cola can", "juice bottle", "water bottle"},
    "something to eat": {"yogurt cup", "chips tube", "apple"},
    "a bite to eat": {"yogurt cup", "chips tube", "apple"},
    "a little snack": {"yogurt cup", "chips tube", "apple"},
    "something to play with": {"toy block", "tennis ball"},
    "a plaything": {"toy block", "tennis ball"},
}


def table_fits(phrase, spec):
    """The table read directly: the object serves every intent the phrase is tagged with."""
    tags = I.FUNCTION_PHRASES.get(phrase, I.CATEGORY_PHRASES.get(phrase))
    assert tags, f"untagged phrase {phrase!r}"
    return set(tags) <= set(spec.serves)


def test_intent_table_is_consistent():
    vocab = set(I.INTENTS)
    assert not set(I.FUNCTION_PHRASES) & set(I.CATEGORY_PHRASES)
    for phrase, tags in list(I.FUNCTION_PHRASES.items()) + list(I.CATEGORY_PHRASES.items()):
        assert tags and set(tags) <= vocab, (phrase, set(tags) - vocab)
        # Templates close a description with " and ..." ("Find {t} and pick it up"), so a phrase must not contain
        # one itself ("find something to throw and catch and pick it up").
        assert " and " not in phrase and "," not in phrase, phrase
        assert I.phrase_intents(phrase) == tags
    for o in O.CATALOG:
        assert o.serves and set(o.serves) <= vocab, (o.name, set(o.serves) - vocab)
        assert len(set(o.serves)) == len(o.serves), o.name
        for p in o.functions:
            assert p in I.FUNCTION_PHRASES, (o.name, p)          # every catalogue phrase is tagged ...
            assert table_fits(p, o) and I.fits(p, o), (o.name, p)  # ... and fits the object it was written for
        # Some phrase fits this object alone in the whole catalogue, so level 3 can describe it in any scene.
        assert any([x.name for x in O.CATALOG if table_fits(p, x)] == [o.name] for p in o.functions), o.name
    # A vocabulary entry nobody serves or nobody asks for is a typo or dead weight.
    used = {i for t in list(I.FUNCTION_PHRASES.values()) + list(I.CATEGORY_PHRASES.values()) for i in t}
    served = {i for o in O.CATALOG for i in o.serves}
    assert used <= served, used - served
    assert vocab == used | served, vocab - (used | served)
    with pytest.raises(ValueError, match="not tagged"):
        I.phrase_intents("something nobody wrote down")


def test_intent_cross_fits_reviewed():
    found = {}
    for phrase in list(I.FUNCTION_PHRASES) + list(I.CATEGORY_PHRASES):
        fit = {o.name for o in O.CATALOG if table_fits(phrase, o)}
        assert fit, phrase
        assert set(I.fitting_objects(phrase)) == fit
        if len(fit) > 1:
            found[phrase] = fit
    assert found == CROSS_FITS


def at(name, x, y):
    return I.SceneObject(O.get(name), np.array([x, y, O.get(name).height / 2]))


def test_level3_regressions_by_meaning():
    # Found bugs: the water bottle's "thirst" phrase with a cola can present; the yogurt's "light breakfast"
    # with an apple and juice present.
    objs = [at("water bottle", 0.45, 0.1), at("cola can", 0.5, -0.1)]
    water = I.referring_expressions(3, "water bottle", objs)
    assert "something to quench my thirst" not in water and "something to drink" not in water
    assert "a drink with no sugar at all" in water
    assert "something to quench my thirst" not in I.referring_expressions(3, "cola can", objs)
    objs = [at("yogurt cup", 0.45, 0.1), at("apple", 0.5, -0.1), at("juice bottle", 0.55, 0.2)]
    for name in ("yogurt cup", "apple", "juice bottle"):
        assert "something for a light breakfast" not in I.referring_expressions(3, name, objs), name
    assert "something sweet to eat" not in I.referring_expressions(3, "yogurt cup", objs)
    # A phrase written for one object describes another that fits it when nothing else does.
    objs = [at("apple", 0.45, 0.1), at("sponge", 0.5, -0.1)]
    assert "something for a light breakfast" in I.referring_expressions(3, "apple", objs)
    objs = [at("cola can", 0.45, 0.1), at("coffee mug", 0.5, -0.1)]
    assert "something to quench my thirst" in I.referring_expressions(3, "cola can", objs)
    # The mug is for drinking from, not a drink: "something to drink" still names the can.
    assert "something to drink" in I.referring_expressions(3, "cola can", objs)


def food_scenes(count, seed):
    """Scenes drawn from the foods, drinks and toys only, where the intent phrases overlap most."""
    pool = ["milk carton", "yogurt cup", "cola can", "juice bottle", "water bottle", "chips tube", "coffee mug",
            "apple", "toy block", "tennis ball"]
    rng = np.random.default_rng(seed)
    return [random_scene(rng, names=[str(x) for x in rng.choice(pool, size=int(rng.integers(2, 5)), replace=False)])
            for _ in range(count)]


def test_level3_unique_through_table_in_many_scenes():
    used = set()
    for objs in food_scenes(400, seed=31) + scenes(200, seed=32):
        for o in objs:
            for e in I.describe(3, o.spec.name, objs):
                fit = [x.spec.name for x in objs if table_fits(e.text, x.spec)]
                assert fit == [o.spec.name], (e.text, fit)
                used.add(e.text)
            # ... and nothing the table allows is left out (the generator is not just conservative by accident).
            allowed = {p for p in list(I.FUNCTION_PHRASES) + list(I.CATEGORY_PHRASES)
                       if [x.spec.name for x in objs if table_fits(p, x.spec)] == [o.spec.name]}
            assert allowed == {e.text for e in I.describe(3, o.spec.name, objs)}
    # Every cross-fit phrase is still used somewhere, when only one of its objects is there.
    assert set(CROSS_FITS) <= used


# ---------------------------------------------------------------------------------------------------------------
# Referring expressions re-checked from the geometry

def xy(o):
    """Where the object's centre appears in the policy image: the frame the spatial words are judged in."""
    from pivot_r.sim import scene
    return scene.policy_view(o.position)


def group_members(objs, t, gkind, gval):
    if gkind == "all":
        return list(range(len(objs)))
    attr = "color" if gkind == "colour" else "shape"
    assert getattr(objs[t].spec, attr) == gval
    return [i for i, o in enumerate(objs) if getattr(o.spec, attr) == gval]


def volume(s):
    h = s.half_size
    return {"box": lambda: 8 * h[0] * h[1] * h[2], "cylinder": lambda: np.pi * h[0] ** 2 * 2 * h[1],
            "sphere": lambda: 4 / 3 * np.pi * h[0] ** 3}[s.shape]()


def thickness(s):
    dims = [2 * v for v in s.half_size[:2]] + [s.height] if s.shape == "box" else [s.width, s.height]
    return min(dims)


# "a clearly has more of attr than b", with thresholds a little looser than the generator's.
CLEARLY = {
    "tall": lambda a, b: a.height >= 1.2 * b.height and a.height - b.height >= 0.02,
    "short": lambda a, b: b.height >= 1.2 * a.height and b.height - a.height >= 0.02,
    "big": lambda a, b: volume(a) >= 1.8 * volume(b) and a.height >= b.height,
    "small": lambda a, b: volume(b) >= 1.8 * volume(a) and b.height >= a.height,
    # both readings of "thin": narrower seen from above, and flatter/slimmer in its smallest extent
    "thin": lambda a, b: a.width < b.width and thickness(a) < thickness(b),
}
LOCATION_KINDS = ("spatial", "middle", "relation")
INTRINSIC_KINDS = ("appearance", "colour", "colour_shape", "colour_size", "shape")


def no_bare_locative(text):
    """Location words after the noun come as a relative clause, or the location is a prenominal adjective."""
    return bool(re.match(r"the (leftmost|rightmost|frontmost|left|right|front) [\w-]+( [\w-]+)?$", text)
                or re.search(r" that(?:'s)? ", text) or text == "the middle one of the three")


def check_claim(e, t, objs, level, anchor_cache):
    """Assert the expression's claim holds for objs[t] and for no other object."""
    spec, others = objs[t].spec, [o.spec for i, o in enumerate(objs) if i != t]
    k = e.key
    if e.kind == "name":
        assert level <= 2 and k[0] in I.names_of(spec)
        assert not any(I.mentions(n, k[0]) for s in others for n in I.names_of(s))
    elif e.kind in ("function", "category"):
        assert level == 3
        table = I.FUNCTION_PHRASES if e.kind == "function" else I.CATEGORY_PHRASES
        assert e.text in table and tuple(sorted(table[e.text])) == k
        assert table_fits(e.text, spec) and not any(table_fits(e.text, s) for s in others), e.text
    elif e.kind == "appearance":
        assert k[0] in spec.appearance
        assert not any(s.color == spec.color and s.shape == spec.shape for s in others)
    elif e.kind == "colour":
        assert k[0] in e.text and spec.color == k[0] and not any(s.color == k[0] for s in others)
    elif e.kind == "colour_shape":
        assert spec.color in e.text and "round" not in e.text
        assert not any(s.color == spec.color and s.shape == spec.shape for s in others)
    elif e.kind == "colour_size":
        word = k[1]
        assert word in ("small", "large") and word in e.text and spec.color in e.text and spec.size == word
        mates = [s for s in others if s.color == spec.color]
        assert mates
        for m in mates:
            lo, hi = (spec, m) if word == "small" else (m, spec)
            assert m.size != word and hi.height >= 1.4 * lo.height, e.text
    elif e.kind == "shape":
        assert not any(s.shape == spec.shape for s in others) and "round" not in e.text
    elif e.kind == "size":
        attr, gkind, gval = k
        members = group_members(objs, t, gkind, gval)
        assert len(members) >= 2
        for i in members:
            if i != t:
                assert CLEARLY[attr](spec, objs[i].spec), (e.text, objs[i].spec.name)
        stem = {"tall": "tall", "short": "short", "big": ("big", "larg"), "small": ("small", "tini"),
                "thin": ("thin", "slim")}[attr]
        assert any(w in e.text for w in ((stem,) if isinstance(stem, str) else stem)), e.text
    elif e.kind == "size_abs":
        h = [s.height for s in others]
        if k[0] == "tall":
            assert spec.height >= 0.15 and spec.height >= 1.5 * max(h), e.text
        else:   # "the only short object": it is short, and nothing else is even arguably short
            assert spec.height < 0.08 and min(h) >= 0.11 and spec.height * 1.5 <= min(h), e.text
    elif e.kind == "spatial":
        side, gkind, gval = k
        u = np.array(SIDES[side])
        members = group_members(objs, t, gkind, gval)
        v = {i: xy(objs[i]) @ u for i in members}
        assert all(v[t] >= v[i] + 0.07 for i in members if i != t), e.text
        words = {"left": ("left",), "right": ("right",), "back": ("back", "far", "further from"),
                 "front": ("front", "you", "robot")}
        assert any(w in e.text for w in words[side]), e.text
    elif e.kind == "middle":
        assert len(objs) == 3
        order = sorted(range(3), key=lambda i: xy(objs[i])[1])
        assert order[1] == t, e.text
        for i in (order[0], order[2]):
            dx, dy = np.abs(xy(objs[i]) - xy(objs[t]))
            assert dy >= 0.07 and dx <= 0.6 * dy, (e.text, dx, dy)   # a side-to-side row, clearly spaced
    elif e.kind == "relation":
        rel, anchor = k
        a = [o.spec.name for o in objs].index(anchor)
        assert a != t
        pa = xy(objs[a])
        if rel == "near":
            d = {i: np.linalg.norm(xy(o) - pa) for i, o in enumerate(objs) if i != a}
            assert all(d[t] < d[i] for i in d if i != t), e.text
        else:
            u = np.array(SIDES[expressions._REL_SIDE[rel]])

            def in_cone(i):
                dd = xy(objs[i]) - pa
                along, across = dd @ u, abs(dd[0] * u[1] - dd[1] * u[0])
                return along > 0 and across < along

            assert in_cone(t), e.text
            assert not any(in_cone(i) for i in range(len(objs)) if i not in (a, t)), e.text
        # The anchor phrase is one of the anchor's own unique descriptions that need no comparison at all.
        if anchor not in anchor_cache:
            anchor_cache[anchor] = [x.text for x in I.describe(4, anchor, objs) if x.kind in INTRINSIC_KINDS]
        assert any(e.text.endswith(x) for x in anchor_cache[anchor]), e.text
    else:
        raise AssertionError(f"unknown kind {e.kind}")
    if e.kind in LOCATION_KINDS:
        assert no_bare_locative(e.text), e.text
    assert " and " not in e.text, e.text   # templates end a description with " and ..."
    if e.kind == "relation":
        assert re.match(r"the \w+ that", e.text), e.text


@pytest.mark.parametrize("level", LEVELS)
def test_expressions_are_unique_and_true(level):
    kinds = set()
    for objs in scenes(250, seed=level):
        cache: dict = {}
        for o in objs:
            exprs = I.describe(level, o.spec.name, objs)
            assert [e.text for e in exprs] == I.referring_expressions(level, o.spec.name, objs)
            assert len({e.text for e in exprs}) == len(exprs)
            for e in exprs:
                check_claim(e, objs.index(o), objs, level, cache)
                kinds.add(e.kind)
    expected = {1: {"name"}, 2: {"name"}, 3: {"function", "category"},
                4: {"appearance", "colour", "colour_shape", "colour_size", "shape", "size", "size_abs",
                    "spatial", "middle", "relation"}}[level]
    assert kinds == expected


def test_spatial_superlatives_by_hand():
    # A fixed scene where the answer is obvious: three objects in a row from right to left, one far behind.
    objs = [at("cola can", 0.45, -0.20), at("apple", 0.45, 0.0), at("sponge", 0.45, 0.20), at("toy block", 0.64, 0.0)]
    assert "the leftmost object" in I.referring_expressions(4, "sponge", objs)
    assert "the rightmost object" in I.referring_expressions(4, "cola can", objs)
    assert "the object that is furthest back" in I.referring_expressions(4, "toy block", objs)
    assert "the object that is behind the round red fruit" in I.referring_expressions(4, "toy block", objs)
    assert "the tallest object" in I.referring_expressions(4, "cola can", objs)
    assert not any("behind the red can" in x for x in I.referring_expressions(4, "toy block", objs))  # it is not
    # Nothing is "leftmost" when two objects are within the clarity margin of each other.
    close = [at("cola can", 0.45, 0.20), at("apple", 0.55, 0.15), at("sponge", 0.45, -0.2)]
    assert not any("left" in x for x in I.referring_expressions(4, "cola can", close))
    assert not any("left" in x for x in I.referring_expressions(4, "apple", close))


def test_level4_regressions_margin_over_everyone():
    # "The thinner box" was the milk carton while a flat sponge (thinner the other way) was there too.
    objs = [at("milk carton", 0.45, 0.15), at("sponge", 0.5, -0.15), at("cola can", 0.6, 0.0)]
    for name in ("milk carton", "sponge"):
        assert not any(re.search(r"\b(thin|slim)(mer|ner|mest|nest)\b", x)
                       for x in I.referring_expressions(4, name, objs)), name
    # The glue stick is thin in both senses, against every other object.
    objs = [at("glue stick", 0.45, 0.15), at("sponge", 0.5, -0.15), at("milk carton", 0.6, 0.0)]
    assert "the thinnest object" in I.referring_expressions(4, "glue stick", objs)
    # "The only short object" with a 6.6 cm apple next to the 4 cm sponge: the apple is short too.
    objs = [at("sponge", 0.45, 0.15), at("apple", 0.5, -0.15), at("juice bottle", 0.6, 0.0),
            at("water bottle", 0.4, -0.05)]
    assert not any(x in ("the only short object", "the short one") for x in I.referring_expressions(4, "sponge", objs))
    objs = [at("sponge", 0.45, 0.15), at("cola can", 0.5, -0.15), at("juice bottle", 0.6, 0.0)]
    assert "the only short object" in I.referring_expressions(4, "sponge", objs)
    # "The tallest" needs a clear lead over each other object: the water bottle (19 cm) is not "taller" than
    # the chips tube (20 cm), and a 2 cm lead over the milk carton (18 cm) is not enough either.
    objs = [at("chips tube", 0.45, 0.15), at("milk carton", 0.5, -0.15), at("apple", 0.6, 0.0)]
    assert not any(re.search(r"taller|tallest|tall one|only tall", x)
                   for x in I.referring_expressions(4, "chips tube", objs))
    # A tall thin stick is not "bigger" than a squat ball, nor "smaller" than it.
    objs = [at("glue stick", 0.45, 0.15), at("tennis ball", 0.5, -0.15)]
    for name in ("glue stick", "tennis ball"):
        assert not any(e.kind == "size" and e.key[0] in ("big", "small") for e in I.describe(4, name, objs)), name


def test_middle_needs_a_clear_row():
    # Two of the three 4.6 cm apart sideways: not "the middle one".
    objs = [at("cola can", 0.45, -0.15), at("apple", 0.5, 0.0), at("sponge", 0.42, 0.046)]
    assert not any("middle" in x for x in I.referring_expressions(4, "apple", objs))
    # A clear row from right to left: the middle one is obvious.
    objs = [at("cola can", 0.45, -0.15), at("apple", 0.47, 0.0), at("sponge", 0.44, 0.15)]
    assert "the middle one of the three" in I.referring_expressions(4, "apple", objs)
    # Mostly front-to-back (a diagonal column): the middle one by y is not what a person calls "the middle".
    objs = [at("cola can", 0.36, -0.09), at("apple", 0.49, 0.0), at("sponge", 0.62, 0.09)]
    assert not any("middle" in x for x in I.referring_expressions(4, "apple", objs))


def test_no_garden_path_instructions():
    # The found case: a location phrase after the noun, then a direction. Now the location is a relative clause
    # and the template closes the description before the direction.
    objs = [at("chips tube", 0.40, 0.05), at("sponge", 0.58, -0.1), at("cola can", 0.5, 0.2)]
    exprs = I.referring_expressions(4, "chips tube", objs)
    assert "the yellow one that's closer to you" in exprs and "the yellow one closer to you" not in exprs
    rng = np.random.default_rng(0)
    for objs in scenes(150, seed=41):
        for skill in ("push_aside", "push_front", "move_near", "pick", "knock_over"):
            for level in (3, 4):
                for split in I.PHRASINGS:
                    kw = kwargs_for(skill, objs, rng)
                    text = I.make_instruction(level, skill, objs, rng, split, **kw)
                    target = [e.text for e in I.describe(level, kw["target"], objs, exclude_anchor=kw.get("second"))]
                    used = [x for x in target if x[:1].upper() + x[1:] in text or x in text]
                    assert used, text
                    # The target's description ends the clause it is in.
                    assert any(re.match(r"(?:$|[.,;:?!]| and )", text[m.end():])
                               for x in used for m in re.finditer(re.escape(x), text, re.I)), text
                    # Relation phrases never say where to put something ("take the object behind the can").
                    assert not re.search(r"\b(?:object|one|thing) (?:behind|in front of|to the left of|"
                                         r"to the right of|closest to|nearest to|right next to)\b", text), text


def test_level4_variety():
    texts: dict[str, set] = {}
    for objs in scenes(150, seed=7):
        for o in objs:
            for e in I.describe(4, o.spec.name, objs):
                texts.setdefault(e.kind, set()).add(e.text)
    assert len(texts["colour"] | texts["colour_shape"]) >= 10
    assert len(texts["size"] | texts["size_abs"]) >= 10
    assert len(texts["spatial"]) >= 10
    assert len(texts["relation"]) >= 10
    for phrase in ("the tallest object", "the smallest object", "the short one", "the leftmost object",
                   "the red object"):
        assert any(phrase in s for s in texts.values()), phrase


# ---------------------------------------------------------------------------------------------------------------
# Instructions

@pytest.mark.parametrize("level", (3, 4))
def test_no_names_at_levels_3_and_4(level):
    rng = np.random.default_rng(100 + level)
    for objs in scenes(200, seed=10 + level):
        for skill in SKILLS:
            for split in I.PHRASINGS:
                text = I.make_instruction(level, skill, objs, rng, phrasing=split, **kwargs_for(skill, objs, rng))
                for o in objs:
                    for n in I.names_of(o.spec):
                        assert not I.mentions(text, n), (text, n)
                for n in I.DOOR_NAMES:
                    assert not I.mentions(text, n), text


@pytest.mark.parametrize("level", LEVELS)
def test_every_skill_generates(level):
    rng = np.random.default_rng(level)
    for objs in scenes(40, seed=20 + level):
        for skill in SKILLS:
            for split in I.PHRASINGS:
                kw = kwargs_for(skill, objs, rng)
                text = I.make_instruction(level, skill, objs, rng, phrasing=split, **kw)
                assert text and "{" not in text and "  " not in text
                if level >= 2:
                    assert text[0].isupper()
                if level <= 2 and "target" in kw:
                    assert any(I.mentions(text, n) for n in I.names_of(O.get(kw["target"])))
                if skill == "move_near" and level <= 2:
                    assert any(I.mentions(text, n) for n in I.names_of(O.get(kw["second"])))


def test_push_aside_direction_in_text():
    rng = np.random.default_rng(3)
    for level in LEVELS:
        for objs in scenes(30, seed=level):
            for d in ("left", "right"):
                for split in I.PHRASINGS:
                    text = I.make_instruction(level, "push_aside", objs, rng, phrasing=split,
                                              target=objs[0].spec.name, direction=d)
                    assert re.search(rf"\b{d}\b", text), text


def test_move_near_refers_to_both_without_names():
    rng = np.random.default_rng(5)
    for objs in scenes(100, seed=5):
        a, b = objs[0].spec.name, objs[1].spec.name
        text = I.make_instruction(4, "move_near", objs, rng, target=a, second=b)
        # Both slots filled with distinct unique descriptions: B's must appear after A's template slot.
        a_texts = I.referring_expressions(4, a, objs)
        b_texts = I.referring_expressions(4, b, objs)
        assert any(x in text for x in a_texts) and any(x in text for x in b_texts), text


def test_move_near_descriptions_do_not_share_a_beginning():
    # The can is "something to drink", the mug "something to drink hot chocolate from": never both at once.
    objs = [at("cola can", 0.45, 0.1), at("coffee mug", 0.5, -0.1)]
    for seed in range(200):
        text = I.make_instruction(3, "move_near", objs, np.random.default_rng(seed), target="cola can",
                                  second="coffee mug")
        assert text.lower().count("something to drink") < 2, text


def test_place_level4_uses_no_location():
    rng = np.random.default_rng(9)
    for objs in scenes(60, seed=9):
        text = I.make_instruction(4, "place", objs, rng, target=objs[0].spec.name)
        spatial = [e.text for e in I.describe(4, objs[0].spec.name, objs) if e.kind in ("spatial", "relation", "middle")]
        allowed = [e.text for e in I.describe(4, objs[0].spec.name, objs, spatial=False)]
        assert any(x in text for x in allowed)
        assert not any(x in text and not any(x in y for y in allowed) for x in spatial), text


def test_determinism():
    def run(seed):
        rng = np.random.default_rng(seed)
        out = []
        for objs in scenes(20, seed=1):
            for level in LEVELS:
                for skill in SKILLS:
                    out.append(I.make_instruction(level, skill, objs, rng, **kwargs_for(skill, objs, rng)))
        return out

    assert run(42) == run(42)
    assert run(42) != run(43)


def test_errors():
    rng = np.random.default_rng(0)
    objs = random_scene(rng, names=["cola can", "apple", "sponge"])
    with pytest.raises(I.InstructionError, match="unknown skill"):
        I.make_instruction(2, "juggle", objs, rng, target="apple")
    with pytest.raises(I.InstructionError, match="level"):
        I.make_instruction(5, "pick", objs, rng, target="apple")
    with pytest.raises(I.InstructionError, match="level"):
        I.referring_expressions(0, "apple", objs)
    with pytest.raises(I.InstructionError) as err:
        I.make_instruction(2, "pick", objs, rng, target="milk carton")
    assert "milk carton" in str(err.value) and "cola can" in str(err.value)
    with pytest.raises(I.InstructionError, match="tennis ball"):
        I.make_instruction(2, "move_near", objs, rng, target="apple", second="tennis ball")
    with pytest.raises(I.InstructionError, match="milk carton"):
        I.referring_expressions(4, "milk carton", objs)
    with pytest.raises(I.InstructionError, match="needs a target"):
        I.make_instruction(3, "pick", objs, rng)
    with pytest.raises(I.InstructionError, match="second"):
        I.make_instruction(3, "move_near", objs, rng, target="apple")
    with pytest.raises(I.InstructionError, match="direction"):
        I.make_instruction(3, "push_aside", objs, rng, target="apple")
    with pytest.raises(I.InstructionError, match="direction"):
        I.make_instruction(3, "push_aside", objs, rng, target="apple", direction="up")
    with pytest.raises(I.InstructionError, match="split"):
        I.make_instruction(3, "pick", objs, rng, target="apple", phrasing="val")
    with pytest.raises(I.InstructionError, match="door"):
        I.make_instruction(3, "open_door", objs, rng, target="apple")
    assert isinstance(I.InstructionError("x"), ValueError)


def test_no_unique_expression_raises():
    # Two objects of identical colour and shape standing side by side within every margin: level 4 has
    # nothing that separates them... except that the catalogue has no such pair, so build one by hand.
    twin = O.ObjectSpec("red box", "toy", "red", (1, 0, 0, 1), "box", (0.03, 0.03, 0.03), 0.1,
                        ("a", "b", "c"), ("the red box", "the red cube"))
    twin2 = O.ObjectSpec("red crate", "toy", "red", (1, 0, 0, 1), "box", (0.03, 0.03, 0.03), 0.1,
                         ("d", "e", "f"), ("the red crate", "the red square"))
    objs = [I.SceneObject(twin, np.array([0.5, 0.0, 0.03])), I.SceneObject(twin2, np.array([0.51, 0.01, 0.03]))]
    assert I.referring_expressions(4, "red box", objs) == []
    with pytest.raises(I.InstructionError, match="uniquely"):
        I.make_instruction(4, "pick", objs, np.random.default_rng(0), target="red box")


def test_phrasing_argument():
    # The phrasing split can be passed positionally or as phrasing= (tasks.py passes it positionally).
    objs = [at("cola can", 0.45, 0.1), at("apple", 0.5, -0.1)]

    def make(*args, **kw):
        return I.make_instruction(4, "pick", objs, np.random.default_rng(3), *args, target="apple", **kw)

    assert make("test") == make(phrasing="test")
    assert make() == make("train")
    assert make("test") != make("train")   # train and test templates are disjoint
    with pytest.raises(I.InstructionError, match="phrasing split"):
        make("val")
