"""The 10 primitives, the skill plans, and parsing of model replies' verbs."""
from __future__ import annotations

import pytest

from pivot_r.core import primitives as prims
from pivot_r.sim import skills
from pivot_r.sim.skills import SKILLS


def test_ten_primitives_with_descriptions():
    assert len(prims.PRIMITIVES) == 10
    assert prims.PRIMITIVES["close to"] == "move close to the target object"


@pytest.mark.parametrize("skill", SKILLS)
def test_every_skill_has_a_plan_of_known_primitives(skill):
    plan = skills.plan(skill, "cola can", second="apple", direction="left")
    assert plan[0].name in ("close to", "move down")
    assert len({p.target for p in plan}) >= 1 and all(p.text.startswith(p.name) for p in plan)


def test_pick_plan_matches_the_paper():
    assert [p.text for p in skills.plan("pick", "milk carton")] == [
        "close to the milk carton", "grasp the milk carton", "move up the milk carton"]


@pytest.mark.parametrize("text, expected", [
    ("Clamp the cola can", ("grasp", None, "cola can")),
    ("unclamp the cup", ("release", None, "cup")),
    ("lift the apple.", ("move up", None, "apple")),
    ("move to the sponge", ("close to", None, "sponge")),
    ("push forward the box", ("push", "front", "box")),
    ("push the bottle to the left", ("push", "left", "bottle")),
    ("close the door", ("close", None, "door")),
    ("knock over the bottle", ("push", None, "bottle")),
])
def test_parse_synonyms(text, expected):
    assert prims.parse(text) == expected


def test_parse_rejects_non_primitives_and_bad_plans():
    assert prims.parse("sing a song") is None
    with pytest.raises(ValueError, match="unknown primitive"):
        prims.Primitive("teleport", "apple")
    with pytest.raises(ValueError, match="direction"):
        skills.plan("push_aside", "apple")
    with pytest.raises(ValueError, match="unknown skill"):
        skills.plan("juggle", "apple")
