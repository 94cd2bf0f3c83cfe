"""Instruction generator: template inventory, uniqueness of referring expressions, no name leaks, errors.

The uniqueness checks re-derive each expression's claim from the raw geometry and specs here, with simpler
predicates than the generator's (argmax / a 45-degree cone instead of margins), so they catch a generator
that asserts something false rather than just re-running its own code.
"""
from __future__ import annotations

import re
import string

import numpy as np
import pytest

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
        for split in I.SPLITS:
            for sk, ts in I.TEMPLATES[lv][split].items():
                for t in ts:
                    slots = {f for _, f, _, _ in string.Formatter().parse(t) if f}
                    want = {"push_aside": {"t", "dir"}, "move_near": {"t", "b"}}.get(sk, {"t"})
                    if sk in DOOR_SKILLS:
                        want = {"door"} if lv in (2, 4) else set()
                    assert slots == want, (lv, split, sk, t)


def test_paper_door_examples():
    assert "open the door" in I.TEMPLATES[1]["train"]["open_door"]
    assert "I need to get something out of the cabinet." in I.TEMPLATES[3]["train"]["open_door"]
    l4 = I.door_phrases(4)
    assert all("brown" in p for p in l4) and any("cream cabinet" in p for p in l4)
    # Level 3 door sentences describe the intent only: no "door" at all.
    for split in I.SPLITS:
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


# ---------------------------------------------------------------------------------------------------------------
# Referring expressions re-checked from the geometry

def xy(o):
    return np.asarray(o.position, float)[:2]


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


def check_claim(e, t, objs, level, anchor_cache):
    """Assert the expression's claim holds for objs[t] and for no other object."""
    spec, others = objs[t].spec, [o.spec for i, o in enumerate(objs) if i != t]
    k = e.key
    if e.kind == "name":
        assert level <= 2 and k[0] in I.names_of(spec)
        assert not any(I.mentions(n, k[0]) for s in others for n in I.names_of(s))
    elif e.kind == "function":
        assert k[0] in spec.functions and not any(k[0] in s.functions for s in others)
    elif e.kind == "category":
        assert spec.category in k and sum(s.category in k for s in others) == 0
    elif e.kind == "appearance":
        assert k[0] in spec.appearance
        assert not any(s.color == spec.color and s.shape == spec.shape for s in others)
    elif e.kind == "colour":
        assert k[0] in e.text and spec.color == k[0] and not any(s.color == k[0] for s in others)
    elif e.kind == "colour_shape":
        assert spec.color in e.text
        assert not any(s.color == spec.color and s.shape == spec.shape for s in others)
    elif e.kind == "colour_size":
        assert spec.size in e.text and spec.color in e.text
        assert not any(s.color == spec.color and s.size == spec.size for s in others)
    elif e.kind == "shape":
        assert not any(s.shape == spec.shape for s in others)
    elif e.kind == "size":
        attr, gkind, gval = k
        members = group_members(objs, t, gkind, gval)
        f = {"tall": lambda s: s.height, "short": lambda s: -s.height, "big": volume,
             "small": lambda s: -volume(s), "thin": lambda s: -s.width}[attr]
        vals = {i: f(objs[i].spec) for i in members}
        assert len(members) >= 2 and all(vals[t] > vals[i] for i in members if i != t), e.text
        stem = {"tall": "tall", "short": "short", "big": ("big", "larg"), "small": ("small", "tini"),
                "thin": ("thin", "slim")}[attr]
        assert any(w in e.text for w in ((stem,) if isinstance(stem, str) else stem)), e.text
    elif e.kind == "size_abs":
        h = [s.height for s in others]
        assert (spec.height > 1.5 * max(h)) if k[0] == "tall" else (spec.height * 1.5 < min(h))
    elif e.kind == "spatial":
        side, gkind, gval = k
        u = np.array(SIDES[side])
        members = group_members(objs, t, gkind, gval)
        v = {i: xy(objs[i]) @ u for i in members}
        assert all(v[t] >= v[i] + 0.03 for i in members if i != t), e.text
        words = {"left": ("left",), "right": ("right",), "back": ("back", "far", "further from"), "front": ("front", "you", "robot")}
        assert any(w in e.text for w in words[side]), e.text
    elif e.kind == "middle":
        ys = sorted(xy(o)[1] for o in objs)
        assert len(objs) == 3 and xy(objs[t])[1] == ys[1]
    elif e.kind == "relation":
        rel, anchor = k
        a = [o.spec.name for o in objs].index(anchor)
        assert a != t
        pa = xy(objs[a])
        if rel == "near":
            d = {i: np.linalg.norm(xy(o) - pa) for i, o in enumerate(objs) if i != a}
            assert all(d[t] < d[i] for i in d if i != t), e.text
        else:
            u = np.array(SIDES[I._REL_SIDE[rel]])

            def in_cone(i):
                dd = xy(objs[i]) - pa
                along, across = dd @ u, abs(dd[0] * u[1] - dd[1] * u[0])
                return along > 0 and across < along

            assert in_cone(t), e.text
            assert not any(in_cone(i) for i in range(len(objs)) if i not in (a, t)), e.text
        # The anchor phrase is itself one of the anchor's own (non-relational) unique descriptions.
        if anchor not in anchor_cache:
            anchor_cache[anchor] = [x.text for x in I.describe(4, anchor, objs) if x.kind != "relation"]
        anchor_texts = anchor_cache[anchor]
        assert any(e.text.endswith(x) for x in anchor_texts), e.text
    else:
        raise AssertionError(f"unknown kind {e.kind}")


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
    def at(name, x, y):
        return I.SceneObject(O.get(name), np.array([x, y, 0.05]))

    objs = [at("cola can", 0.45, -0.20), at("apple", 0.45, 0.0), at("sponge", 0.45, 0.20), at("toy block", 0.64, 0.0)]
    assert "the leftmost object" in I.referring_expressions(4, "sponge", objs)
    assert "the rightmost object" in I.referring_expressions(4, "cola can", objs)
    assert "the object furthest back" in I.referring_expressions(4, "toy block", objs)
    assert "the object behind the round red thing" in I.referring_expressions(4, "toy block", objs)
    assert "the tallest object" in I.referring_expressions(4, "cola can", objs)
    assert "the object behind the red can" not in I.referring_expressions(4, "toy block", objs)  # it is not
    # Nothing is "leftmost" when two objects are within the clarity margin of each other.
    close = [at("cola can", 0.45, 0.20), at("apple", 0.55, 0.18), at("sponge", 0.45, -0.2)]
    assert not any("left" in x for x in I.referring_expressions(4, "cola can", close))
    assert not any("left" in x for x in I.referring_expressions(4, "apple", close))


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
            for split in I.SPLITS:
                text = I.make_instruction(level, skill, objs, rng, split=split, **kwargs_for(skill, objs, rng))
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
            for split in I.SPLITS:
                kw = kwargs_for(skill, objs, rng)
                text = I.make_instruction(level, skill, objs, rng, split=split, **kw)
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
                for split in I.SPLITS:
                    text = I.make_instruction(level, "push_aside", objs, rng, split=split,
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
        I.make_instruction(3, "pick", objs, rng, target="apple", split="val")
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
