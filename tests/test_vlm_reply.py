"""The reply reader (`pivot_r.vlm.reply`): malformed model output becomes a validated primitive or a reason,
and no string makes it raise."""
from __future__ import annotations

import json

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pivot_r.core.primitives import DIRECTIONS, NAMES, Primitive
from pivot_r.vlm import prompts
from pivot_r.vlm import reply as rp
from pivot_r.vlm.reply_json import json_complete

OBJECTS = [
    {"name": "cola can", "category": "drink", "color": "red", "shape": "cylinder", "size": "medium",
     "position": [0.45, 0.10, 0.06]},
    {"name": "apple", "category": "fruit", "color": "red", "shape": "sphere", "size": "small",
     "position": [0.50, -0.15, 0.03]},
    {"name": "juice bottle", "category": "drink", "color": "orange", "shape": "cylinder", "size": "medium",
     "position": [0.58, 0.00, 0.08]},
    {"name": "water bottle", "category": "drink", "color": "blue", "shape": "cylinder", "size": "large",
     "position": [0.40, -0.05, 0.10]},
    {"name": "yogurt cup", "category": "snack", "color": "pink", "shape": "cylinder", "size": "small",
     "position": [0.55, 0.20, 0.04]},
    {"name": "coffee mug", "category": "container", "color": "white", "shape": "cylinder", "size": "medium",
     "position": [0.38, 0.20, 0.05]},
]
ALLOWED = {o["name"] for o in OBJECTS} | {"door", "door handle"}

# reply -> the primitive it must become (name, target, direction)
GOOD = [
    # code fences, trailing commas, text around the JSON
    ('```json\n{"do_action": {"action": "clamp", "target": "the red cola can",}}\n```', ("grasp", "cola can", None)),
    ("```\n{\"do_action\": {\"action\": \"lift\", \"target\": \"apple\"}}", ("move up", "apple", None)),
    ("Sure! Here is the action: {'do_action': {'action': 'unclamp', 'target': 'apple'}} Hope it helps.",
     ("release", "apple", None)),
    # the paper's own format drops the colon after "do_action"
    ('{"do_action" {"action": "move to", "target": "the juice bottle"}}', ("close to", "juice bottle", None)),
    ('"do_action": {"action": "move to", "target": "the water bottle"}', ("close to", "water bottle", None)),
    ('{"do_action": {"action": "move to", "target": "the water bottle"', ("close to", "water bottle", None)),
    ("{do_action: {action: lift, target: apple}}", ("move up", "apple", None)),
    # synonyms and directions
    ('{"do_action": {"action": "push to the left", "target": "cola can"}}', ("push", "cola can", "left")),
    ('{"do_action": {"action": "push left", "target": "cola can"}}', ("push", "cola can", "left")),
    ('{"do_action": {"action": "move right", "target": "the apple"}}', ("push", "apple", "right")),
    ('{"do_action": {"action": "push", "target": "the cola can", "direction": "forward"}}',
     ("push", "cola can", "front")),
    ('{"do_action": {"action": "push", "target": "the cola can to the right"}}', ("push", "cola can", "right")),
    ('{"do_action": {"action": "pull backward", "target": "apple"}}', ("pull", "apple", "back")),
    ('{"do_action": {"action": "screw", "target": "coffee mug"}}', ("rotate", "coffee mug", None)),
    ('{"do_action": {"action": "rotate clockwise", "target": "coffee mug"}}', ("rotate", "coffee mug", "clockwise")),
    ('{"do_action": {"action": "put down", "target": "apple"}}', ("move down", "apple", None)),
    ('{"do_action": {"action": "lower", "target": "apple"}}', ("move down", "apple", None)),
    ('{"do_action": {"action": "grab", "target": "apple"}}', ("grasp", "apple", None)),
    ('{"do_action": {"action": "close the gripper", "target": "apple"}}', ("grasp", "apple", None)),
    ('{"do_action": {"action": "approach", "target": "apple"}}', ("close to", "apple", None)),
    ('{"do_action": {"action": "Move_To", "target": "APPLE"}}', ("close to", "apple", None)),
    ('{"do_action": {"action": "open", "target": "the cabinet"}}', ("open", "door", None)),
    ('{"do_action": {"action": "open"}}', ("open", "door", None)),
    ('{"do_action": {"action": "shut", "target": "door"}}', ("close", "door", None)),
    ('{"do_action": {"action": "clamp", "target": "the door handle"}}', ("grasp", "door handle", None)),
    ('{"do_action": {"action": "clamp", "target": "handle"}}', ("grasp", "door handle", None)),
    # the target in the action text, odd keys, nesting, a list
    ('{"do_action": {"action": "clamp the apple"}}', ("grasp", "apple", None)),
    ('{"do_action": {"name": "clamp", "object": "apple"}}', ("grasp", "apple", None)),
    ('{"current_action": {"action": "lift", "target": "apple"}}', ("move up", "apple", None)),
    ('{"result": {"do_action": {"action": "lift", "target": "apple"}}}', ("move up", "apple", None)),
    ('{"action": "lift", "target": "apple"}', ("move up", "apple", None)),
    ('{"do_action": {"clamp": "the apple"}}', ("grasp", "apple", None)),
    ('{"do_action": ["clamp", "apple"]}', ("grasp", "apple", None)),
    ('[{"action": "move to", "target": "apple"}, {"action": "clamp", "target": "apple"}]', ("close to", "apple", None)),
    # no JSON at all
    ("action: lift, target: the apple", ("move up", "apple", None)),
    ("I think the robot should clamp the apple now.", ("grasp", "apple", None)),
    ("Clamp the cola can.", ("grasp", "cola can", None)),
    # near misses of object names
    ('{"do_action": {"action": "clamp", "target": "cola cna"}}', ("grasp", "cola can", None)),
    ('{"do_action": {"action": "clamp", "target": "the coke"}}', ("grasp", "cola can", None)),
    ('{"do_action": {"action": "clamp", "target": "the mug"}}', ("grasp", "coffee mug", None)),
    ('{"do_action": {"action": "clamp", "target": "the pink cup"}}', ("grasp", "yogurt cup", None)),
    ('{"do_action": {"action": "clamp", "target": "the blue one"}}', ("grasp", "water bottle", None)),
    ('{"do_action": {"action": "clamp", "target": "the round red fruit"}}', ("grasp", "apple", None)),
    ('{"do_action": {"action": "clamp", "target": "the yogurt_cup"}}', ("grasp", "yogurt cup", None)),
]

# replies that must be counted failures (and the words their reason contains)
BAD = [
    ("", "empty"),
    ("garbage", "unknown action"),
    ('{"do_action": {"action": "fly", "target": "apple"}}', "unknown action"),
    ('{"do_action": {"action": "dance"}}', "unknown action"),
    ('{"do_action": {"action": "clamp", "target": "the banana"}}', "matches no object"),
    ('{"do_action": {"action": "clamp", "target": "the pen"}}', "matches no object"),
    ('{"do_action": {"action": "clamp", "target": "the blue cup"}}', "matches no object"),
    ('{"do_action": {"action": "clamp", "target": "the bottle"}}', "several objects"),
    ('{"do_action": {"action": "clamp", "target": "the red one"}}', "several objects"),
    ('{"do_action": {"action": "clamp"}}', "names no object"),
    ('{"do_action": {"action": "unclamp", "target": "the gripper"}}', "names no object"),
    ('{"do_action": {"action": 3, "target": "apple"}}', ""),
    ('{"do_action": null}', ""),
    ('{"scene": "On the table there is an apple"}', ""),
    ("[" * 5000, ""),
    ('{"a":' * 3000, ""),
    ("\x00\ud800\uffff", ""),
]


def _check(p: Primitive) -> None:
    assert p.name in NAMES and p.target in ALLOWED
    assert p.direction is None or p.direction in DIRECTIONS


@pytest.mark.parametrize("text,expected", GOOD)
def test_malformed_but_usable_replies_become_the_right_primitive(text, expected):
    got = rp.read_do_action(text, OBJECTS)
    assert got.ok, got.reason
    assert (got.primitive.name, got.primitive.target, got.primitive.direction) == expected
    _check(got.primitive)


@pytest.mark.parametrize("text,words", BAD)
def test_unusable_replies_are_failures_with_a_reason(text, words):
    got = rp.read_do_action(text, OBJECTS)
    assert not got.ok and got.primitive is None
    assert got.reason and words in got.reason


def test_a_target_that_names_no_object_takes_the_callers_default():
    got = rp.read_do_action('{"do_action": {"action": "unclamp", "target": "the gripper"}}', OBJECTS,
                            default_target="apple")
    assert got.primitive == Primitive("release", "apple")
    # but a named object that is not in the scene never does
    assert not rp.read_do_action('{"do_action": {"action": "clamp", "target": "banana"}}', OBJECTS, "apple").ok


def test_non_string_replies():
    for value in (None, 12, 3.5, b"{}", ["a"], {"do_action": 1}):
        assert not rp.read_do_action(value, OBJECTS).ok


class _Unprintable:
    def __str__(self):
        raise ValueError("no text here")

    __repr__ = __str__


class _NotText:
    def __str__(self):
        return 42


def _deep(n: int) -> list:
    value: list = []
    for _ in range(n):
        value = [value]
    return value


@pytest.mark.parametrize("reply, cause", [(_deep(10_000), "RecursionError"), (_Unprintable(), "ValueError"),
                                          (_NotText(), "TypeError"), ({"do_action": _deep(10_000)}, "RecursionError")])
def test_a_reply_that_cannot_be_read_as_text_is_unusable_not_an_exception(reply, cause):
    """Issue 29 item 8: a 10,000-deep list, a __str__ that raises (or returns no string) is an unusable reply."""
    got = rp.read_do_action(reply, OBJECTS)
    assert not got.ok and "cannot be read as text" in got.reason and cause in got.reason
    actions = rp.read_actions(reply, OBJECTS)
    assert not actions.ok and "cannot be read as text" in actions.reason
    assert rp.read_text(reply, "scene") is None
    name, reason = rp.read_target(reply, OBJECTS)
    assert name is None and "cannot be read as text" in reason
    task = rp.read_new_task(reply, OBJECTS)
    assert task.do_action is None and not task.actions and "cannot be read as text" in task.problems[0]
    assert rp.match_target(reply, OBJECTS)[0] is None and not json_complete(reply)
    assert isinstance(rp.to_primitive(reply, OBJECTS), str)   # a reason, not a primitive
    _all_readers(reply)


def test_a_str_subclass_reply_is_read_as_its_text():
    class Shouty(str):
        def __getitem__(self, key):
            raise RuntimeError("sliced")

    got = rp.read_do_action(Shouty('{"do_action": {"action": "clamp", "target": "apple"}}'), OBJECTS)
    assert got.primitive == Primitive("grasp", "apple")


def test_match_target_rules():
    assert rp.match_target("the red cola can", OBJECTS) == ("cola can", "")
    assert rp.match_target("Cola Can.", OBJECTS) == ("cola can", "")
    assert rp.match_target("the cabinet door", OBJECTS) == ("door", "")
    assert rp.match_target("it", OBJECTS, default="apple") == ("apple", "")
    assert rp.match_target("none", OBJECTS)[0] is None
    assert rp.match_target("the bottle", OBJECTS)[0] is None                   # two bottles
    assert rp.match_target("the bottle", OBJECTS[:3])[0] == "juice bottle"     # only one
    assert rp.match_target("the apple", ["apple", "sponge"]) == ("apple", "")  # plain names work too
    assert rp.match_target("the yellow sponge", ["apple", "sponge"]) == ("sponge", "")


def test_read_actions_plan():
    text = ('Here is the plan:\n```json\n{"actions": [{"action": "move to", "target": "the apple"}, '
            '{"action": "clamp", "target": "it"}, {"action": "lift"}, {"action": "move left", "target": "the apple"},'
            ' {"action": "put down", "target": "apple"}, {"action": "unclamp", "target": "apple"}, '
            '{"action": "fly", "target": "apple"},]}\n```')
    got = rp.read_actions(text, OBJECTS)
    assert [(p.name, p.target, p.direction) for p in got.primitives] == [
        ("close to", "apple", None), ("grasp", "apple", None), ("move up", "apple", None),
        ("push", "apple", "left"), ("move down", "apple", None), ("release", "apple", None)]
    assert len(got.problems) == 1 and "unknown action 'fly'" in got.problems[0]
    # a numbered list in prose
    prose = rp.read_actions("1. Move to the apple\n2. Clamp it\n3. Lift it up\nThat's all!", OBJECTS)
    assert [p.name for p in prose.primitives] == ["close to", "grasp", "move up"] and prose.ok
    # paper format without outer braces
    bare = rp.read_actions('"actions": [{"action": "move to", "target": "the cola can"}]', OBJECTS)
    assert bare.primitives == (Primitive("close to", "cola can"),)
    assert not rp.read_actions("nothing useful", OBJECTS).ok
    assert rp.read_actions("", OBJECTS).reason


def test_read_text_fields():
    assert rp.read_text('{"scene": "On the table there is an apple",}', "scene") == "On the table there is an apple"
    assert rp.read_text("```json\n{'instruction': 'Push the bottle front'}\n```", "instruction") == \
        "Push the bottle front"
    assert rp.read_text("Push the cola can to the left.", "instruction") == "Push the cola can to the left."
    assert rp.read_text("", "scene") is None and rp.read_text("{}", "scene") is None


def test_read_target_and_new_task():
    assert rp.read_target('{"target": "the mug"}', OBJECTS) == ("coffee mug", "")
    assert rp.read_target("The red apple.", OBJECTS) == ("apple", "")
    assert rp.read_target('{"target": "none"}', OBJECTS)[0] is None
    reply = ('{"instruction": "Pick up the apple and move it left", "actions": [{"action": "close to", "target": '
             '"the apple"}, {"action": "clamp", "target": "the apple"}, {"action": "move up", "target": "apple"}, '
             '{"action": "push left", "target": "apple"}], "do_action" {"action": "close to", "target": "the apple"}}')
    task = rp.read_new_task(reply, OBJECTS)
    assert task.instruction == "Pick up the apple and move it left"
    assert [p.name for p in task.actions] == ["close to", "grasp", "move up", "push"]
    assert task.do_action == Primitive("close to", "apple") and not task.problems
    no_now = rp.read_new_task('{"instruction": "x", "actions": [{"action": "lift", "target": "apple"}]}', OBJECTS)
    assert no_now.do_action == Primitive("move up", "apple") and no_now.problems


def test_prompt_examples_are_valid_json_that_the_reader_reads():
    """The worked examples in the prompts show the exact schema; the reader must accept the format it teaches."""
    action_list = prompts.actions_text([Primitive("close to", "apple"), Primitive("push", "apple", "left")])
    assert json.loads(action_list) == [{"action": "move to", "target": "the apple"},
                                       {"action": "push left", "target": "the apple"}]
    assert rp.read_actions('{"actions": ' + action_list + "}", OBJECTS).primitives == (
        Primitive("close to", "apple"), Primitive("push", "apple", "left"))
    for word in prompts.ACTION_MENU:          # every menu word the prompts offer reads as a primitive
        assert rp.read_action(word) is not None, word
    assert rp.read_action("move left")[:2] == ("push", "left")


def test_json_complete():
    assert json_complete('{"do_action": {"action": "lift", "target": "the } apple"}}')
    assert not json_complete('{"do_action": {"action": "lift", "target": "the } apple"}')
    assert not json_complete("no json")


# --------------------------------------------------------------------------------------------- fuzzing
_pieces = st.sampled_from(['{', '}', '[', ']', '"', "'", ':', ',', '```', '```json\n', 'do_action', 'actions',
                           'action', 'target', 'direction', 'clamp', 'unclamp', 'move to', 'push left', 'lift',
                           'screw', 'the red cola can', 'apple', 'door handle', 'none', 'null', 'true', '\\', '\n',
                           ' ', '#', '/*', 'NaN', '1e999', '\u00e9', '\ud83e', '{"do_action" {'])
_json_ish = st.lists(_pieces, max_size=40).map("".join)


def _json_values():
    leaves = st.one_of(st.none(), st.booleans(), st.integers(), st.floats(allow_nan=True), st.text(max_size=20),
                       st.sampled_from(["clamp", "move to", "apple", "the cola can", "push left", "door"]))
    return st.recursive(leaves, lambda inner: st.one_of(
        st.lists(inner, max_size=4),
        st.dictionaries(st.sampled_from(["do_action", "action", "target", "direction", "actions", "scene", "x"]),
                        inner, max_size=4)), max_leaves=20)


def _all_readers(text):
    got = rp.read_do_action(text, OBJECTS, default_target="apple")
    assert (got.primitive is None) == bool(got.reason)
    if got.ok:
        _check(got.primitive)
    for p in rp.read_actions(text, OBJECTS).primitives:
        _check(p)
    rp.read_text(text, "scene")
    rp.read_text(text, "instruction")
    name, reason = rp.read_target(text, OBJECTS)
    assert (name in ALLOWED) if name is not None else bool(reason)
    task = rp.read_new_task(text, OBJECTS)
    for p in task.actions + ((task.do_action,) if task.do_action else ()):
        _check(p)
    json_complete(text)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.text(max_size=300))
def test_fuzz_any_text_never_raises(text):
    _all_readers(text)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_json_ish)
def test_fuzz_json_like_text_never_raises(text):
    _all_readers(text)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_json_values(), st.sampled_from(["", "```json\n", "Answer: "]), st.booleans())
def test_fuzz_arbitrary_json_never_raises(value, before, single_quotes):
    text = before + json.dumps(value)
    _all_readers(text.replace('"', "'") if single_quotes else text)
