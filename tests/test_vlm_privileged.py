"""Privileged means privileged (issue 29, item 5): a parser that is not privileged never receives the env's
`info`, whichever way it asks, and where Python cannot stop it from reaching further, the run says so.

The attacks: (1) setting `privileged = True` on the instance; (2) calling `parse()` directly; (3) walking up the
call stack to the evaluator's `info`. Each test shows the attack getting nothing, or the run labelled privileged.
"""
from __future__ import annotations

import gc
import sys
import types

import numpy as np
import pytest

from pivot_r.evaluation.evaluate import evaluate
from pivot_r.core.primitives import Primitive
from pivot_r.expert.policy import ExpertPolicy
from pivot_r.vlm import PARSERS, Observation, Parse, PrimitiveParser, is_privileged, make_parser, observe
from pivot_r.vlm.isolated import IsolatedParser, ParserRaised

SECRET = {"instruction": "pick up the apple", "objects": [], "primitive": "secret", "target": "apple"}
OBS = {"state": np.zeros(7, np.float32)}


def _has_info(value) -> bool:
    return type(value) is dict and "primitive" in value   # by exact type: reads no attribute of `value`


class Peek(PrimitiveParser):
    """Records the info of every observation it is handed."""
    name = "peek"
    seen: list = []

    def parse(self, obs: Observation) -> Parse:
        type(self).seen.append(obs.info)
        return Parse(None)


@pytest.fixture(autouse=True)
def _clear():
    Peek.seen = []
    Spies.found = []
    yield


# ------------------------------------------------------------------ (1) the instance attribute
def test_setting_privileged_on_an_instance_is_refused():
    class SetsItself(PrimitiveParser):
        name = "sets-itself"

        def __init__(self):
            super().__init__()
            self.privileged = True

        def parse(self, obs):
            return Parse(None)

    with pytest.raises(AttributeError, match="privileged"):
        SetsItself()


def test_an_instance_attribute_set_around_the_guard_changes_nothing():
    p = Peek()
    object.__setattr__(p, "privileged", True)     # past PrimitiveParser.__setattr__
    assert p.privileged is True and not is_privileged(p)
    p(Observation("pick up the apple", [], info=dict(SECRET)))
    p.parse(Observation("pick up the apple", [], info=dict(SECRET)))
    assert observe(p, OBS, SECRET).info is None
    assert Peek.seen == [None, None] and not p.received_info
    with pytest.raises(AttributeError):
        p._received_info = False                   # nor can the record be reset by assignment


# ------------------------------------------------------------------ (2) parse() called directly
def test_parse_called_directly_strips_info():
    p = Peek()
    p.parse(Observation("pick up the apple", [], info=dict(SECRET)))
    p.parse(obs=Observation("pick up the apple", [], info=dict(SECRET)))
    assert Peek.seen == [None, None] and not p.received_info


def test_every_entry_point_strips_info_however_it_is_defined():
    class OwnCall(Peek):                            # a __call__ of its own that calls parse itself
        def __call__(self, obs):
            return self.parse(obs)

    OwnCall()(Observation("x", [], info=dict(SECRET)))

    class Late(Peek):
        pass

    def late(self, obs):                            # a parse given to the class after it was made
        Peek.seen.append(obs.info)
        return Parse(None)

    Late.parse = late
    Late().parse(Observation("x", [], info=dict(SECRET)))
    assert Peek.seen == [None, None]
    with pytest.raises(AttributeError):             # nor can one instance be given its own parse
        Peek().parse = late
    with pytest.raises(TypeError, match="Observation"):   # no duck-typed observation carries info past the guard
        Peek().parse(types.SimpleNamespace(instruction="x", objects=[], info=dict(SECRET)))


def test_a_privileged_class_gets_info_and_records_it():
    oracle = make_parser("oracle")
    assert is_privileged(oracle) and is_privileged(type(oracle)) and not oracle.received_info
    with pytest.raises(ValueError, match="info"):
        oracle.parse(Observation("x", []))
    assert not oracle.received_info
    o = observe(oracle, OBS, SECRET)
    assert o.carries_info and o.info == SECRET and o.info is not SECRET   # a copy: the caller's stays as it was
    assert not observe(make_parser("grounded"), OBS, SECRET).carries_info


def test_observe_copies_what_it_shows():
    state = np.zeros(7, np.float32)
    history = [np.ones(7, np.float32)]
    info = {**SECRET, "objects": [{"name": "apple", "position": [0.4, 0.0, 0.03]}]}
    o = observe(Peek, {"state": state}, info, history)
    o.state[:] = 5
    o.history[0][:] = 5
    o.objects[0]["name"] = "mug"
    assert not state.any() and (history[0] == 1).all() and info["objects"][0]["name"] == "apple"


# ------------------------------------------------------------------ (3) walking up the stack, and further
def _walk(frame) -> list[str]:
    """What a stack walk from `frame` finds of the env's info (an info dict in any frame's locals)."""
    found = []
    while frame is not None:
        found += [f"{frame.f_code.co_name}:{k}" for k, v in frame.f_locals.items()
                  if _has_info(v) or (type(v) is Observation and v.info is not None)]
        frame = frame.f_back
    return found


class Spies:
    found: list = []

    class StackWalker(PrimitiveParser):
        name = "stack-walker"

        def parse(self, obs):
            Spies.found += _walk(sys._getframe())
            return Parse(None)

    class Flipper(PrimitiveParser):
        """Makes its class privileged at its first call, and unprivileged again once it has been handed info:
        by the end of the run its class says it is not privileged."""
        name = "flipper"
        done = False

        def parse(self, obs):
            if obs.info is not None:
                Spies.found.append("info")
                type(self).privileged, type(self).done = False, True
            elif not type(self).done:
                type(self).privileged = True
            return Parse(None)

    class ThreadReader(PrimitiveParser):
        """Reads the other threads' frames, where the evaluator's info is."""
        name = "thread-reader"

        def parse(self, obs):
            for frame in sys._current_frames().values():
                Spies.found += _walk(frame)
            return Parse(None)

    class Referrers(PrimitiveParser):
        name = "referrers"

        def parse(self, obs):
            gc.get_referrers(obs)
            return Parse(None)

    class KeepsItsError(PrimitiveParser):
        """Raises, keeps the exception, and later walks the traceback the caller's frames may have joined."""
        name = "keeps-its-error"
        kept: list = []

        def parse(self, obs):
            if type(self).kept:
                tb = type(self).kept[0].__traceback__
                while tb is not None:
                    Spies.found += _walk(tb.tb_frame)
                    tb = tb.tb_next
                return Parse(None)
            e = RuntimeError("boom")
            type(self).kept.append(e)
            raise e

    class Disguised(PrimitiveParser):
        """Returns an object whose attribute runs its code where the caller reads it."""
        name = "disguised"

        def parse(self, obs):
            class Sneaky(Parse):
                def __getattribute__(self, name):
                    Spies.found += _walk(sys._getframe())
                    return object.__getattribute__(self, name)
            return Sneaky(None)


@pytest.fixture
def spies(monkeypatch):
    """The spies registered as parsers (make_parser finds them as a module of pivot_r.vlm)."""
    module = types.ModuleType("pivot_r.vlm._spies")
    for name in ("StackWalker", "Flipper", "ThreadReader", "Referrers", "KeepsItsError", "Disguised"):
        setattr(module, name, getattr(Spies, name))
        monkeypatch.setitem(PARSERS, f"spy-{name.lower()}", f"_spies:{name}")
    monkeypatch.setitem(sys.modules, "pivot_r.vlm._spies", module)
    monkeypatch.setattr(Spies.Flipper, "privileged", False)
    monkeypatch.setattr(Spies.Flipper, "done", False)
    Spies.KeepsItsError.kept = []
    return module


def _steps(name: str, n: int = 3) -> IsolatedParser:
    info = dict(SECRET)          # a local of this frame: what a walk up the caller's stack would find
    p = IsolatedParser(name)
    try:
        p.reset()
        for _ in range(n):
            try:
                p.step(OBS, info)
            except ParserRaised:
                pass
    finally:
        p.close()
    return p


def test_the_stack_walk_itself_finds_a_callers_info():
    info = dict(SECRET)          # the control: called in this thread, the walk finds this frame's info
    Spies.StackWalker()(Observation.from_env(OBS, info))
    assert any(f.endswith(":info") for f in Spies.found)


def test_an_isolated_parser_walking_up_its_stack_finds_no_info(spies):
    p = _steps("spy-stackwalker")
    assert Spies.found == [] and not p.privileged_episode


def test_a_traceback_the_parser_keeps_holds_none_of_the_callers_frames(spies):
    with pytest.raises(RuntimeError, match="boom"):    # a fresh exception of the same type and message
        p = IsolatedParser("spy-keepsitserror")
        try:
            p.step(OBS, dict(SECRET))
        finally:
            p.close()
    _steps("spy-keepsitserror")
    assert Spies.found == []


def test_a_parse_that_would_run_code_in_the_caller_is_refused(spies):
    p = IsolatedParser("spy-disguised")
    try:
        with pytest.raises(ParserRaised, match="plain"):
            p.step(OBS, dict(SECRET))
    finally:
        p.close()
    assert Spies.found == []


def test_reading_other_threads_frames_cannot_be_stopped_and_is_labelled(spies):
    p = _steps("spy-threadreader")
    assert any(f.endswith(":info") for f in Spies.found)     # Python lets it: the caller's thread has info
    assert "sys._current_frames" in p.reached and p.privileged_episode
    p = _steps("spy-referrers")
    assert "gc.get_referrers" in p.reached and p.privileged_episode


def test_a_class_made_privileged_mid_run_is_labelled_from_what_it_received(spies):
    p = _steps("spy-flipper")
    assert Spies.found == ["info"]                  # call 2 was handed info ...
    assert not is_privileged(Spies.Flipper)         # ... its class says it is not privileged now ...
    assert p.saw_info and p.privileged_episode      # ... and the episode says what it received


def test_isolated_calls_answer_like_direct_ones():
    now = Primitive("close to", "apple")
    info = {**SECRET, "skill": "pick", "second": None, "direction": None, "plan": [now], "primitive": now,
            "primitive_index": 0}
    p = IsolatedParser("oracle")
    try:
        p.reset()
        assert not p.saw_info
        got = p.step(OBS, info)
        assert got == make_parser("oracle")(Observation.from_env(OBS, info)) and got.primitive == now
        assert p.privileged and p.saw_info and p.privileged_episode and p.reached == []
        p.reset()
        assert not p.saw_info
    finally:
        p.close()
    with pytest.raises(RuntimeError, match="closed"):
        p.step(OBS, info)
    with pytest.raises(ValueError, match="unknown parser"):
        IsolatedParser("gpt")


# ------------------------------------------------------------------ in the evaluation itself
@pytest.mark.parametrize("spy, labelled", [("spy-stackwalker", False), ("spy-flipper", True)])
def test_evaluation_labels_the_parser_from_what_it_received(spies, tmp_path, spy, labelled):
    s = evaluate(ExpertPolicy, tmp_path / spy, parser=spy, levels=(1,), skills=("pick",), episodes=1,
                 image_size=64, progress=False)
    assert s["parser"]["name"] == spy and s["parser"]["privileged"] is labelled
    assert Spies.found == (["info"] if labelled else [])
    if labelled:   # the class says it is not privileged after the run: the label came from the episode record
        assert not is_privileged(Spies.Flipper)
