"""The grounded parser: target resolution (a grammar for colour, shape, size and camera-frame relations, MiniLM for
meaning), the skill reading, honest "no matching object" answers, and progress tracked from observations only."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pivot_r.core.config import smoke_or
from pivot_r.expert.demonstrator import Expert
from pivot_r.sim import objects as catalogue
from pivot_r.vlm import NoMatchingObject, Observation, make_parser
from pivot_r.vlm.expressions import describe
from pivot_r.vlm.grounded import GroundedParser, ground
from pivot_r.vlm.grounding import resolve
from pivot_r.vlm.reading import NEW_TASK, read

FIXTURE = Path(__file__).parent / "fixtures" / "unseen_instructions.json"


def obj(name: str, x: float, y: float, z: float | None = None) -> dict:
    """An entry of info['objects'] for a catalogue object standing at world (x, y) (x = away from the robot,
    y = the robot's left)."""
    s = catalogue.get(name)
    return {"name": name, "category": s.category, "color": s.color, "shape": s.shape, "size": s.size,
            "position": [x, y, s.height / 2 if z is None else z], "functions": list(s.functions)}


# A row from the robot's left to its right, and a few objects spread front to back.
ROW = [obj("cola can", 0.48, 0.20), obj("water bottle", 0.48, 0.00), obj("toy block", 0.48, -0.20)]
SPREAD = [obj("apple", 0.40, 0.10), obj("coffee mug", 0.58, 0.10), obj("juice bottle", 0.48, -0.15),
          obj("sponge", 0.40, -0.15)]


@pytest.fixture(scope="module")
def parser() -> GroundedParser:
    return make_parser("grounded")


# ------------------------------------------------------------------------------------------- the grammar
@pytest.mark.parametrize("phrase, target", [
    ("the leftmost object", "cola can"), ("the thing on the far right", "toy block"),
    ("the middle one", "water bottle"), ("the one in the centre", "water bottle"),
    ("the second object from the left", "water bottle"), ("the second from the right", "water bottle"),
    ("the object to the left of the water bottle", "cola can"),
    ("the thing on the right side of the bottle", "toy block"),
    ("whatever sits between the can and the block", "water bottle"),
    ("the tallest one", "water bottle"), ("the shortest object", "toy block"), ("the smallest thing", "toy block"),
    ("the red one", "cola can"), ("the cube", "toy block"), ("the green box-shaped object", "toy block"),
    ("the soda", "cola can"), ("the bottle of water", "water bottle"), ("the rightmost cylinder", "water bottle"),
])
def test_grammar_on_a_row(phrase, target):
    assert resolve(phrase, ROW) == target


@pytest.mark.parametrize("phrase, target", [
    ("the object behind the apple", "coffee mug"), ("the thing in front of the mug", "apple"),
    ("the one nearest to you", "apple"), ("whatever is farthest from the robot", "coffee mug"),
    ("the object at the back", "coffee mug"), ("the object closest to the juice", "sponge"),
    ("the yellow thing next to the bottle", "sponge"), ("the white thing that has a handle", "coffee mug"),
    ("the flat yellow pad", "sponge"), ("the round red fruit", "apple"), ("the object in the back left corner",
                                                                          "coffee mug"),
    ("the front one on the right", "sponge"),
])
def test_grammar_front_to_back(phrase, target):
    assert resolve(phrase, SPREAD) == target


ONE_DRINK = [obj("water bottle", 0.45, 0.15), obj("toy block", 0.50, -0.05), obj("sponge", 0.42, -0.2)]


@pytest.mark.parametrize("phrase, objects, target", [
    ("something refreshing to drink", ONE_DRINK, "water bottle"), ("I'm thirsty", ONE_DRINK, "water bottle"),
    ("something to clean up a spill", ONE_DRINK, "sponge"), ("something I could play with", ROW, "toy block"),
    ("a fizzy drink", ROW, "cola can"),
])
def test_intents_by_meaning(phrase, objects, target):
    assert resolve(phrase, objects) == target


def scene(*names: str) -> list[dict]:
    return [obj(n, 0.45 + 0.05 * (i % 2), 0.2 - 0.13 * i) for i, n in enumerate(names)]


@pytest.mark.parametrize("instruction, names, target", [
    ("I'm parched.", ("water bottle", "apple", "sponge"), "water bottle"),
    ("My coffee needs a splash of something.", ("milk carton", "apple", "toy block"), "milk carton"),
    ("I want a healthy fruit snack.", ("apple", "chips tube", "cola can"), "apple"),
    ("The puppy wants to play fetch.", ("tennis ball", "toy block", "glue stick"), "tennis ball"),
    ("I'm going for a jog and need to stay hydrated.", ("water bottle", "cola can", "yogurt cup"), "water bottle"),
    ("I need a vessel for my hot tea.", ("coffee mug", "water bottle", "juice bottle"), "coffee mug"),
])
def test_wishes_whole_sentences(parser, instruction, names, target):
    assert parser.resolve_target(instruction, scene(*names)) == target


@pytest.mark.parametrize("instruction", ["I'd like to read a book.", "Bring me my keys.",
                                         "Please move the soda next to the H2O."])
def test_wishes_nothing_serves(parser, instruction):
    with pytest.raises(NoMatchingObject):
        parser.resolve_target(instruction, scene("sponge", "apple", "cola can"))


def test_the_frame_is_the_cameras_left_and_right():
    # y > 0 is the robot's left: the left one of two side by side
    pair = [obj("cola can", 0.48, -0.12), obj("juice bottle", 0.48, 0.12)]
    assert resolve("the left one", pair) == "juice bottle"
    assert resolve("the can", pair) == "cola can"


@pytest.mark.parametrize("phrase, objects, why", [
    ("the banana", ROW, "banana"),                       # a noun naming nothing there
    ("the apple", ROW, "apple"),                         # a catalogue object that is not in this scene
    ("the purple object", ROW, "purple"),                # a colour nobody has
    ("the bottle", SPREAD + [obj("water bottle", 0.55, -0.05)], "ambiguous"),
    ("the object behind the mug", SPREAD, "behind"),      # nothing stands behind it
    ("the green sphere", ROW, "shape"),
])
def test_no_matching_object_is_raised_with_the_reason(phrase, objects, why):
    with pytest.raises(NoMatchingObject, match=why):
        resolve(phrase, objects)


def test_ties_are_not_broken_at_random():
    side_by_side = [obj("cola can", 0.40, 0.0), obj("juice bottle", 0.40, 0.004)]
    with pytest.raises(NoMatchingObject, match="tied"):
        resolve("the one closest to you", side_by_side)


def test_describe_reads_the_structure():
    d = describe("the second tallest red cylinder to the left of the mug")
    assert d.colours == ["red"] and d.relation is not None and d.relation.kind == "left"
    assert [(s.key, s.ordinal) for s in d.selectors] == [("tall", 2)]


def test_bad_input_is_refused_clearly():
    with pytest.raises(ValueError, match="info\\['objects'\\]"):
        resolve("the can", [{"colour": "red"}])
    with pytest.raises(ValueError, match="string"):
        resolve(42, ROW)


# ------------------------------------------------------------------------------------------- reading
@pytest.mark.parametrize("instruction, skill, direction", [
    ("Shove the soda can to your left.", "push_aside", "left"),
    ("Nudge the block a bit rightwards.", "push_aside", "right"),
    ("Push the one that's further to the left away from you.", "push_front", None),
    ("Make the water bottle fall over.", "knock_over", None),
    ("Put the cola can alongside the block.", "move_near", None),
    ("Hoist the block into the air.", "pick", None),
    ("Someone left the cupboard open, please deal with it.", "close_door", None),
    ("Give the mug a gentle shove to the left.", "push_aside", "left"),
    ("Could you shift the apple so it's next to the mug?", "move_near", None),
    ("I want to see what's inside the cabinet.", "open_door", None),
])
def test_skill_and_direction(instruction, skill, direction):
    r = read(instruction)
    assert (r.skill, r.direction) == (skill, direction), r


def test_place_uses_what_the_gripper_holds(parser):
    held = [obj("coffee mug", 0.5, 0.0, z=0.17), obj("apple", 0.45, 0.15)]
    task = parser.plan_for("Okay, let go of it on the table now.", held)
    assert (task.skill, task.target) == ("place", "coffee mug")


def test_out_of_distribution_instructions(parser):
    # paper appendix: a danger becomes a learned skill, a new task a composition of learned primitives
    scene = [obj("water bottle", 0.40, 0.22), obj("toy block", 0.5, 0.0), obj("apple", 0.45, -0.2)]
    r, task = ground("The bottle is at the edge of the table, it's dangerous.", scene)
    assert (task.skill, task.target) == ("push_front", "water bottle") and "new instruction" in r.note
    r, task = ground("Move the middle object to the left.", ROW)
    assert task.skill == NEW_TASK and task.target == "water bottle"
    assert [p.text for p in task.plan] == ["close to the water bottle", "grasp the water bottle",
                                            "move up the water bottle", "push left the water bottle",
                                            "move down the water bottle", "release the water bottle"]


# ------------------------------------------------------------------------------- negation and exclusion
NEG = ("apple", "chips tube", "coffee mug", "cola can")


@pytest.mark.parametrize("instruction, skill, target", [
    ("do not pick up the apple, pick up the chips tube", "pick", "chips tube"),
    ("leave the apple alone and pick up the coffee mug", "pick", "coffee mug"),
    ("Don't grab the apple; grab the cola can instead.", "pick", "cola can"),
    ("pick up the chips tube, not the apple", "pick", "chips tube"),
    ("pick up the apple but not the cola can", "pick", "apple"),
    ("pick up the chips tube rather than the apple", "pick", "chips tube"),
    ("instead of the apple, pick up the mug", "pick", "coffee mug"),
    ("pick up the mug without knocking over the apple", "pick", "coffee mug"),
    ("stay away from the apple and grab the chips tube", "pick", "chips tube"),
    ("Don't knock over the mug, pick up the apple", "pick", "apple"),       # nor is what not to do the skill
    ("push the apple and not the mug to the left", "push_aside", "apple"),
    ("Don't forget to pick up the apple.", "pick", "apple"),               # no negation of the apple
    ("I don't need something to pour on my cereal; tip it over.", "knock_over", "milk carton"),  # "it" refers back
])
def test_what_the_instruction_says_not_to_act_on_is_never_the_target(instruction, skill, target):
    task = ground(instruction, scene(*NEG, "milk carton"))[1]
    assert (task.skill, task.target) == (skill, target)


@pytest.mark.parametrize("instruction", ["pick up anything except the apple", "pick up anything but the apple",
                                         "grab something other than the apple",
                                         "pick up any object other than the apple"])
def test_anything_except_x_is_the_one_other_object_or_no_answer(parser, instruction):
    assert parser.resolve_target(instruction, scene("apple", "cola can")) == "cola can"
    with pytest.raises(NoMatchingObject, match="say which one"):     # three others fit: which?
        parser.resolve_target(instruction, scene(*NEG))


@pytest.mark.parametrize("instruction, why", [
    ("pick the apple and not the apple", "contradicts itself"),
    ("pick up the apple and the cola can", "two targets"),
    ("Pick up the apple, then the cola can.", "two targets"),
    ("knock over the apple and the cola can too", "two targets"),
    ("do not pick up the apple", "only what not to act on"),
])
def test_contradictions_and_two_targets_are_no_match_with_the_reason(parser, instruction, why):
    with pytest.raises(NoMatchingObject, match=why):
        parser.resolve_target(instruction, scene(*NEG))
    parser.reset()
    p = parser(Observation(instruction, scene(*NEG), None, np.zeros(7, np.float32)))
    assert p.failed and p.primitive is None and why in p.note


def test_an_excluded_phrase_that_fits_several_objects_excludes_them_all():
    drinks = scene("water bottle", "juice bottle", "cola can")
    assert ground("pick up a drink, not the bottle", drinks)[1].target == "cola can"


def test_an_overlong_instruction_is_refused_at_once(parser):
    import time

    for text, why in (("pick up the apple " * 6000, "characters long"), (" ".join(["the apple"] * 45), "words long")):
        t0 = time.perf_counter()
        with pytest.raises(NoMatchingObject, match=why):
            ground(text, scene(*NEG))
        with pytest.raises(NoMatchingObject, match=why):
            resolve(text, scene(*NEG))
        assert time.perf_counter() - t0 < 0.5      # 100,000 characters once took 2-7 s a call
        parser.reset()
        assert why in parser(Observation(text, scene(*NEG), None, np.zeros(7, np.float32))).note
    assert ground(("pick up the apple " + "please " * 40).strip(), scene(*NEG))[1].target == "apple"


# ------------------------------------------------------------------------------- held-out phrasings
def test_held_out_phrasings_from_the_fixture(parser):
    """Instructions written for this test (none in MiniWave's templates) on scenes drawn from the env."""
    fx = json.loads(FIXTURE.read_text())
    wrong = []
    for c in fx["cases"]:
        try:
            task = parser.plan_for(c["instruction"], fx["scenes"][c["scene"]]["objects"])
            got = (task.skill, task.target, task.second, task.direction)
        except NoMatchingObject as e:
            got = ("no match", str(e))
        if got != (c["skill"], c["target"], c["second"], c["direction"]):
            wrong.append((c["instruction"], got))
    assert len(wrong) <= 0.05 * len(fx["cases"]), wrong
    for c in fx["no_match"]:
        with pytest.raises(NoMatchingObject):
            parser.resolve_target(c["instruction"], fx["scenes"][c["scene"]]["objects"])
    for c in fx["ood"]:
        task = parser.plan_for(c["instruction"], fx["scenes"][c["scene"]]["objects"])
        assert (task.skill, task.target) == (c["skill"], c["target"])


@pytest.mark.parametrize("level", [1, 2, 3, 4])
def test_env_instructions_with_held_out_phrasings(fast_env, parser, level):
    """The env's own held-out ("test") templates, in scenes no other test uses."""
    n = smoke_or(40, 10)
    right = skill_right = 0
    for seed in range(10_000, 10_000 + n):
        _, info = fast_env.reset(seed=seed, options={"level": level, "phrasing": "test"})
        try:
            task = parser.plan_for(info["instruction"], info["objects"])
        except NoMatchingObject:
            continue
        right += task.target == info["target"] and task.second == info["second"]
        skill_right += task.skill == info["skill"]
    need = 0.95 if level <= 2 else 0.85
    assert right >= need * n and skill_right >= 0.9 * n, (right, skill_right, n)


# ------------------------------------------------------------------------------------------- progress
def _rollout(env, parser, seed: int, options: dict, poison: bool = False) -> tuple[int, int]:
    """Steps where the parser's current primitive equals the env's (privileged) one, of all steps. The parser
    is given no info dict, or (poison=True) one whose progress fields are wrong, which it must ignore."""
    obs, info = env.reset(seed=seed, options=options)
    parser.reset()
    expert = Expert(env)
    expert.reset()
    history, agree, steps, done = [], 0, 0, False
    while True:
        fake = {"primitive": info["plan"][-1], "primitive_index": len(info["plan"]) - 1, "target": "nothing"}
        o = Observation(info["instruction"], info["objects"], None, obs["state"], list(history),
                        fake if poison else None)
        p = parser(o)
        agree += p.primitive == info["primitive"]
        steps += 1
        if done:
            return agree, steps
        history.append(obs["state"])
        action, _ = expert.act()
        obs, _, terminated, truncated, info = env.step(action)
        done = terminated or truncated


@pytest.mark.parametrize("skill, poison", [("move_near", False), ("open_door", True)])
def test_progress_follows_expert_rollouts_from_observations(fast_env, parser, skill, poison):
    agree, steps = _rollout(fast_env, parser, 60_001, {"skill": skill, "level": 2, "phrasing": "test"}, poison)
    assert steps > 30 and agree >= 0.9 * steps, (agree, steps)


def test_an_instruction_naming_nothing_gives_a_counted_failure(parser):
    parser.reset()
    before = parser.failures
    p = parser(Observation("Pick up the banana.", ROW, None, np.zeros(7, np.float32)))
    assert p.failed and p.primitive is None and "no matching object" in p.note
    assert parser.failures == before + 1
    with pytest.raises(NoMatchingObject):
        parser.resolve_target("Pick up the banana.", ROW)


_WORDS = ("the a of and to left right behind between next near pick push put it that one second middle red can "
          "apple sponge , . ? ! 's far closest tallest something drink open door cabinet move").split()


@settings(max_examples=smoke_or(300, 80), deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.one_of(st.text(max_size=60), st.lists(st.sampled_from(_WORDS), max_size=14).map(" ".join)))
def test_any_instruction_grounds_or_says_no_match(parser, text):
    """Never any other exception: an instruction either becomes a plan or a clear "no matching object"."""
    try:
        task = parser.plan_for(text, SPREAD)
    except NoMatchingObject as e:
        assert str(e)
    else:
        assert task.plan and task.target in {o["name"] for o in SPREAD} | {"door"}
