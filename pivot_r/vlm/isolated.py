"""The evaluation's parser on a thread of its own: shown its observation, and none of the evaluator's frames
(docs/design.md §10, §15).

`IsolatedParser(name)` builds the parser (`make_parser`) on a new thread and runs every call there: `reset()`
and `step(obs, info, history)`, which builds the observation with `base.observe` on the evaluator's thread
and hands over only that. The parser's call stack is its thread's, so walking up it (`sys._getframe`,
`inspect.stack`, a traceback's `tb_frame`) reaches this module's loop, never the evaluator's `info`, env or
policy. No parser code runs on the evaluator's thread: what a call returns must be a plain `Parse` (checked
by type, without calling anything of the parser's), and an exception it raises comes back as a new one
made here with the same type name and message (so no traceback the parser keeps ever holds the evaluator's
frames).

The label. `saw_info` says whether an observation handed over since `reset()` carried `info` (the parser's
class was privileged when the observation was built); `reached` lists the process-wide walks a call of an
unprivileged parser made since it was built (below). An episode is privileged when either is set
(`privileged_episode`): what the parser received or reached decides, not what its class said beforehand.

What cannot be closed in Python. A parser is Python code in the evaluator's process, and Python has no
boundary inside a process. A parser can still
  * find the env through the garbage collector (`gc.get_objects`, `gc.get_referrers`, `gc.get_referents`) or
    read the evaluator's thread's frames (`sys._current_frames`): these are audited, and a call of an
    unprivileged parser that uses one is labelled privileged (`reached`), unless the parser also erases that
    record, which it can;
  * patch the simulator, the evaluator or this module (at import or in a call: `MiniWaveEnv.step = spy`);
  * leave code that Python later runs on the evaluator's thread (a finalizer or weakref callback run by a
    garbage collection there, a trace or profile function for threads started later), or read memory
    through `ctypes`.
Those are not detected. A parser marked unprivileged is trusted not to do them; reading its code is the check.
"""
from __future__ import annotations

import builtins
import queue
import sys
import threading
import weakref
from functools import partial

import numpy as np

from pivot_r.core.primitives import Primitive
from pivot_r.vlm.base import Parse, TaskPlan, is_privileged, observe

# Audit events that reach objects or frames a parser is not handed (the thread cannot keep them out).
REACHING_EVENTS = frozenset({"gc.get_objects", "gc.get_referrers", "gc.get_referents", "sys._current_frames"})
_BUILTIN_EXCEPTIONS = frozenset(v for v in vars(builtins).values()
                                if isinstance(v, type) and issubclass(v, BaseException))


class ParserRaised(Exception):
    """A parser raised an exception that is not one of Python's own: its type name and message."""


class _Watch:
    """The audit hook's state: unprivileged calls in flight, and the reaching events seen while any was."""
    active = 0
    count = 0                  # reaching events seen so far
    last = ""                  # the latest one
    hooked = False


def _audit(event: str, args) -> None:
    if _Watch.active and event in REACHING_EVENTS:
        _Watch.count += 1
        _Watch.last = event


def _hook() -> None:
    if not _Watch.hooked:          # once per process: an audit hook cannot be removed
        sys.addaudithook(_audit)
        _Watch.hooked = True


def _describe(e: BaseException) -> tuple[type | None, str, str]:
    """(the class if it is one of Python's own, type name, message) of an exception, on the parser's thread."""
    cls = type(e)
    try:
        message = str.__str__(str(e))      # a plain str: nothing of the parser's runs where it is formatted
    except Exception:
        message = "(its message could not be read)"
    try:
        kind = str.__str__(str(cls.__name__))
    except Exception:
        kind = "Exception"
    return (cls if cls in _BUILTIN_EXCEPTIONS else None), kind, message


def _serve(build, jobs: queue.SimpleQueue, results: queue.SimpleQueue) -> None:
    """The parser's thread: build it, then run each job (method name, arguments) until None arrives."""
    try:
        parser = build()
    except BaseException as e:   # handed back: the caller raises a new exception like it
        results.put(("raised", _describe(e)))
        return
    results.put(("built", type(parser)))
    while True:
        job = jobs.get()
        if job is None:
            return
        method, args = job
        job = None
        try:
            value = getattr(parser, method)(*args)
        except BaseException as e:
            results.put(("raised", _describe(e)))
        else:
            results.put(("returned", value))
        value = args = None


def _fresh(described: tuple[type | None, str, str]) -> BaseException:
    """A new exception like the parser's, made on the evaluator's thread."""
    cls, kind, message = described
    if cls is not None and cls in _BUILTIN_EXCEPTIONS and issubclass(cls, Exception):
        try:
            return cls(message)
        except Exception:
            pass
    return ParserRaised(f"{kind}: {message}")


_INTS = (int, np.int8, np.int16, np.int32, np.int64, np.uint8, np.uint16, np.uint32, np.uint64)
_BOOLS = (bool, np.bool_)


def _text(x, optional: bool = False) -> bool:
    return (optional and x is None) or type(x) is str


def _primitive(p) -> bool:
    return type(p) is Primitive and _text(p.name) and _text(p.target) and _text(p.direction, True)


def _plain(value) -> Parse:
    """A Parse rebuilt from `value`'s fields when each is of a plain type (checked by exact type, so no code
    of the parser's runs here); a ParserRaised otherwise."""
    t = getattr(value, "task", None) if type(value) is Parse else None
    ok = type(value) is Parse and (value.primitive is None or _primitive(value.primitive)) and (
        value.index is None or type(value.index) in _INTS) and type(value.failed) in _BOOLS and _text(value.note)
    ok = ok and (t is None or (type(t) is TaskPlan and _text(t.skill) and _text(t.target) and _text(t.second, True)
                               and _text(t.direction, True) and type(t.plan) in (tuple, list)
                               and all(_primitive(q) for q in t.plan)))
    if not ok:
        raise ParserRaised(f"TypeError: the parser returned a {type(value).__name__}, not a Parse of plain fields")
    task = None if t is None else TaskPlan(t.skill, t.target, t.second, t.direction, tuple(t.plan))
    return Parse(value.primitive, task, None if value.index is None else int(value.index), bool(value.failed),
                 value.note)


class IsolatedParser:
    """A parser by name (`make_parser(name, **kwargs)`), built and run on a thread of its own.

    `reset()` at the start of every episode, `step(obs, info, history)` at every parser tick (the env's obs
    and info dicts: the observation is built here, with `info` only for a privileged class), `close()` at
    the end. `privileged_episode` says whether this episode must be labelled privileged."""

    def __init__(self, name: str, **kwargs):
        from pivot_r.vlm import PARSERS, make_parser

        if name not in PARSERS:
            raise ValueError(f"unknown parser {name!r}; choose one of: {', '.join(PARSERS)}")
        _hook()
        self.name = name
        self.saw_info = False                  # an observation handed over since reset() carried info
        self.reached: list[str] = []           # reaching events of its calls since it was built
        self._jobs, self._results = queue.SimpleQueue(), queue.SimpleQueue()
        self._broken: str | None = None
        self._thread = threading.Thread(target=_serve, args=(partial(make_parser, name, **kwargs), self._jobs,
                                                             self._results), name=f"parser:{name}", daemon=True)
        self._cls = None
        self._thread.start()
        self._finalizer = weakref.finalize(self, self._jobs.put, None)
        kind, value = self._wait(watch=True)
        if kind != "built":
            self._thread.join(timeout=5)
            raise _fresh(value)
        self._cls = value

    # ------------------------------------------------------------------------------------------- calls
    def _wait(self, watch: bool):
        """The next result from the parser's thread; its reaching events are counted while it is awaited."""
        start = _Watch.count
        if watch:
            _Watch.active += 1
        try:
            kind, value = self._results.get()
        except BaseException:
            self._broken = "a call was interrupted before the parser answered"
            raise
        finally:
            if watch:
                _Watch.active -= 1
                if _Watch.count != start and _Watch.last not in self.reached:
                    self.reached.append(_Watch.last)
        return kind, value

    def _call(self, method: str, *args):
        if self._broken:
            raise RuntimeError(f"parser {self.name!r} cannot be used: {self._broken}")
        if not self._thread.is_alive():
            raise RuntimeError(f"parser {self.name!r} has been closed")
        self._jobs.put((method, args))
        kind, value = self._wait(watch=not self.privileged)
        if kind == "raised":
            raise _fresh(value)
        return value

    def reset(self) -> None:
        """A new episode: the parser forgets its plan, and `saw_info` starts again."""
        self.saw_info = False
        self._call("reset")

    def step(self, obs: dict, info: dict, history=None) -> Parse:
        """The parser's answer for one env step (obs and info as `env.step` returns them)."""
        observation = observe(self._cls, obs, info, history)
        self.saw_info = self.saw_info or observation.carries_info
        return _plain(self._call("__call__", observation))

    # ------------------------------------------------------------------------------------------- labels
    @property
    def privileged(self) -> bool:
        """Whether the parser's class is privileged now (what `observe` goes by)."""
        return is_privileged(self._cls) if self._cls is not None else False

    @property
    def privileged_episode(self) -> bool:
        """Label this episode privileged: the parser was handed `info`, or one of its calls reached for the
        process's objects or frames (`reached`)."""
        return self.saw_info or bool(self.reached)

    def close(self) -> None:
        """Stop the parser's thread (idempotent)."""
        if self._thread.is_alive():
            self._finalizer()
            self._thread.join(timeout=5)


__all__ = ["IsolatedParser", "ParserRaised", "REACHING_EVENTS"]
