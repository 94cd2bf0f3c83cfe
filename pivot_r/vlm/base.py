"""The one interface every primitive parser implements (docs/design.md §10, paper §3.3).

A parser is the slow, top layer of PIVOT-R: it reads the instruction and what the robot sees, decides which
skill the instruction asks for and on which object (the *plan*, cached per episode), and says which primitive
of that plan should run now. Its output, `Parse.primitive`, becomes the primitive half of the scene module's
prompt P_t = (instruction, primitive + target).

Parsers differ in what they may look at:
  * `oracle` reads the simulator's own progress (`info["primitive"]`): privileged, an upper bound;
  * `grounded` reads the instruction, the object list (`info["objects"]`: perfect perception) and the robot
    state, never the simulator's progress;
  * `smollm` and `hf-vlm` ask a language model with the paper's prompts.

Privileged means privileged: a parser receives the env's `info` only when its *class* says `privileged = True`
(`is_privileged`; an instance attribute changes nothing, and assigning one is refused). There is one way in:
`observe(parser, obs, info)` builds the observation a parser is shown, with `info` only for a privileged class,
and `__call__` and `parse` (however a subclass defines them, or assigns them later) strip `info` from any
observation handed to a parser that is not privileged. A parser records whether any observation it was
handed carried `info` (`received_info`): results are labelled from that, not from the class alone.
What Python cannot close (a parser reaching past its observation into the process) is stated in
`pivot_r/vlm/isolated.py`, which runs the evaluation's parser on a thread of its own.
"""
from __future__ import annotations

import functools
from abc import ABCMeta, abstractmethod
from dataclasses import dataclass, field, replace

import numpy as np

from pivot_r.core.primitives import Primitive


class NoMatchingObject(LookupError):
    """The instruction refers to no object in the scene (or to none unambiguously)."""


@dataclass
class Observation:
    """What a parser is given at one step. `objects` is the env's `info["objects"]` list (name, category,
    color, shape, size, position in world metres, functions); `info` is the env's whole info dict, which only
    privileged parsers may read."""
    instruction: str
    objects: list[dict]
    rgb: np.ndarray | None = None          # (H, W, 3) uint8 policy-camera image
    state: np.ndarray | None = None        # (7,) end effector x, y, z, roll, pitch, yaw, gripper opening
    history: list[np.ndarray] = field(default_factory=list)  # earlier states, oldest first
    info: dict | None = None               # privileged: only a parser whose class is privileged receives it

    @property
    def carries_info(self) -> bool:
        """Whether this observation holds the env's info dict (only a privileged parser is ever handed one)."""
        return self.info is not None

    @classmethod
    def from_env(cls, obs: dict, info: dict, history: list[np.ndarray] | None = None) -> "Observation":
        """The full view of one step, `info` included: a parser is shown it only through `observe` or its own
        `__call__` / `parse`, which leave `info` out unless the parser's class is privileged."""
        return cls(info["instruction"], info["objects"], obs.get("rgb"), obs.get("state"), list(history or []), info)


def is_privileged(parser) -> bool:
    """Whether a parser (an instance or a class) may read the env's `info`: `privileged is True` on its class,
    looked up in the class's own dicts (no attribute of the instance, and no code of the parser, is consulted)."""
    cls = parser if issubclass(type(parser), type) else type(parser)
    for klass in _MRO(cls):                      # type's own descriptors: no metaclass of the parser's runs
        value = _DICT(klass).get("privileged", _ABSENT)
        if value is not _ABSENT:
            return value is True
    return False


_MRO, _DICT, _ABSENT = type.__dict__["__mro__"].__get__, type.__dict__["__dict__"].__get__, object()


def _copy(a):
    return None if a is None else np.array(a, copy=True)


def observe(parser, obs: dict, info: dict, history=None) -> Observation:
    """The observation `parser` (an instance or a class) is shown of one env step: instruction, object list,
    image, state and history, copied (a parser cannot change what the policy reads); `info` only when the
    parser's class is privileged. The one place an evaluation builds a parser's observation: call it in a
    frame of its own, so the frame that then calls the parser holds nothing the parser may not see."""
    return Observation(str(info["instruction"]), [dict(o) for o in info["objects"]], _copy(obs.get("rgb")),
                       _copy(obs.get("state")), [_copy(h) for h in (history or ())],
                       dict(info) if is_privileged(parser) else None)


def _admit(parser, obs):
    """`obs` as `parser` may see it: without `info` unless its class is privileged. Records what it hands on."""
    if not isinstance(obs, Observation):
        if (obs.get("info") if isinstance(obs, dict) else getattr(obs, "info", None)) is not None:
            raise TypeError(f"a parser is handed an Observation, not a {type(obs).__name__} with an info dict")
        return obs
    if obs.info is not None:
        if not is_privileged(parser):
            return replace(obs, info=None)
        object.__setattr__(parser, "_received_info", True)
    return obs


_ENTRY_POINTS = ("__call__", "parse")   # the methods an observation is handed to


def _admitting(fn):
    """`fn` (a parser's `__call__` or `parse`) behind `_admit`: it never sees what its class may not."""
    if getattr(fn, "_admits", False) or not callable(fn) or isinstance(fn, (staticmethod, classmethod)):
        return fn

    @functools.wraps(fn)
    def entry(self, *args, **kwargs):
        if args:
            args = (_admit(self, args[0]),) + args[1:]
        elif "obs" in kwargs:
            kwargs["obs"] = _admit(self, kwargs["obs"])
        return fn(self, *args, **kwargs)

    entry._admits = True
    return entry


class _ParserType(ABCMeta):
    """Puts every `__call__` and `parse` a parser class defines, or is given later, behind `_admit`."""

    def __new__(mcls, name, bases, namespace, **kwargs):
        for entry in _ENTRY_POINTS:
            if entry in namespace:
                namespace[entry] = _admitting(namespace[entry])
        return super().__new__(mcls, name, bases, namespace, **kwargs)

    def __setattr__(cls, name, value):
        super().__setattr__(name, _admitting(value) if name in _ENTRY_POINTS else value)


@dataclass(frozen=True)
class TaskPlan:
    """What an instruction asks for: a skill, its objects and its primitive plan."""
    skill: str
    target: str
    second: str | None = None
    direction: str | None = None
    plan: tuple[Primitive, ...] = ()


@dataclass(frozen=True)
class Parse:
    """A parser's answer at one step. `failed` counts a reply that could not be used (the previous primitive
    was kept); `primitive` is None only when there has never been a usable one."""
    primitive: Primitive | None
    task: TaskPlan | None = None
    index: int | None = None               # position of `primitive` in the task's plan, when known
    failed: bool = False
    note: str = ""                         # why it failed, or what the model said


class PrimitiveParser(metaclass=_ParserType):
    """Call `reset()` at the start of every episode, then `parser(observation)` at every parser tick.

    `privileged` is a class attribute: only a class that says `privileged = True` is handed `info`. Setting it
    (or `parse` / `__call__`) on an instance is refused; `received_info` says whether any observation handed
    to this parser carried `info`, which is what results are labelled from."""

    name: str = "parser"
    privileged: bool = False               # reads the simulator's progress (results must say so)
    # What the parser reads, as results list it: (input, its source, whether it comes from simulator state). A
    # parser with any privileged input makes its primitive, and what is derived from it, privileged.
    reads: tuple[tuple[str, str, bool], ...] = ()

    def __init__(self):
        self.failures = 0                  # replies that could not be used, since construction
        self.calls = 0
        self.reset()

    def __setattr__(self, name, value):
        if name in ("privileged", "_received_info") or name in _ENTRY_POINTS:
            raise AttributeError(f"{name!r} cannot be set on a parser ({type(self).__name__}): whether a parser may "
                                 "read the env's info is its class's `privileged`, and what it was handed is "
                                 "recorded by the interface")
        super().__setattr__(name, value)

    @property
    def received_info(self) -> bool:
        """Whether any observation handed to this parser, since it was built, carried the env's `info`."""
        return self.__dict__.get("_received_info", False) is True

    def reset(self) -> None:
        """Forget the cached plan and progress (a new episode)."""
        self.task: TaskPlan | None = None
        self.last: Parse = Parse(None)

    def __call__(self, obs: Observation) -> Parse:
        # `obs` has been through `_admit` (see _ParserType): the simulator's own view (progress, target, plan)
        # reaches only a privileged class
        self.calls += 1
        try:
            result = self.parse(obs)
        except NoMatchingObject as e:  # a clear, counted answer: the previous primitive (if any) stays
            result = Parse(None, failed=True, note=f"no matching object: {e}")
        if result.failed:
            self.failures += 1
            result = Parse(self.last.primitive, self.last.task, self.last.index, True, result.note)
        self.last = result
        return result

    @abstractmethod
    def parse(self, obs: Observation) -> Parse:
        """One step's answer; return `Parse(None, failed=True, note=...)` for an unusable reply, or raise
        `NoMatchingObject` when the instruction refers to nothing in the scene (`__call__` counts it)."""

    def resolve_target(self, instruction: str, objects: list[dict]) -> str:
        """The name of the object the instruction refers to; raises `NoMatchingObject`."""
        raise NotImplementedError(f"{self.name} does not resolve targets")
