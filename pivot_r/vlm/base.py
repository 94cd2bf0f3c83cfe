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
"""
from __future__ import annotations

from abc import ABC, abstractmethod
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
    info: dict | None = None               # privileged: only a parser with `privileged = True` receives it

    @classmethod
    def from_env(cls, obs: dict, info: dict, history: list[np.ndarray] | None = None) -> "Observation":
        return cls(info["instruction"], info["objects"], obs.get("rgb"), obs.get("state"), list(history or []), info)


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


class PrimitiveParser(ABC):
    """Call `reset()` at the start of every episode, then `parser(observation)` at every parser tick."""

    name: str = "parser"
    privileged: bool = False               # reads the simulator's progress (results must say so)

    def __init__(self):
        self.failures = 0                  # replies that could not be used, since construction
        self.calls = 0
        self.reset()

    def reset(self) -> None:
        """Forget the cached plan and progress (a new episode)."""
        self.task: TaskPlan | None = None
        self.last: Parse = Parse(None)

    def __call__(self, obs: Observation) -> Parse:
        self.calls += 1
        if not self.privileged:  # the simulator's own view (progress, target, plan) is for the oracle only
            obs = replace(obs, info=None)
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
