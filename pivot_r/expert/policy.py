"""Two reference policies for the evaluation harness: the scripted expert in closed loop, and zeros.

Both have the interface every evaluated policy has (`reset()`, `act(obs, instruction, primitive_text)`, and
optionally `timings`), so `pivot_r.evaluation.evaluate` runs them exactly as it runs a trained PolicyRunner. They bracket what a
learned policy can score and check the harness itself:

* `ExpertPolicy` is PRIVILEGED: it ignores the image, the instruction and the primitive text, and reads the
  task and every object pose from the simulator (through `attach(env)`), like the demonstrator that wrote the
  dataset. It is an upper bound and a harness check, never a result to compare models with: it should score
  what the expert scored when the dataset was collected (data/results/expert_success.json).
* `ZeroPolicy` outputs the all-zero action at every step: the arm holds still and the gripper is commanded
  half-closed. A harness that gives it more than a few lucky successes is broken.
"""
from __future__ import annotations

import time

import numpy as np

from pivot_r.expert.demonstrator import Expert, ExpertConfig


class ExpertPolicy:
    """The scripted expert (`pivot_r.expert.demonstrator.Expert`) as a closed-loop policy. Privileged: it needs the env."""

    name = "expert"
    privileged = True  # the harness calls attach(env) and the results say it was privileged
    reads = (("simulator", "the env itself: object poses, contacts and the task's plan", True),)

    def __init__(self, config: ExpertConfig = ExpertConfig()):
        self.config = config
        self.env = None
        self.expert: Expert | None = None
        self.timings: dict[str, list[float]] = {"step": []}

    def attach(self, env) -> None:
        """The env whose simulator state the expert reads; called once, before the first episode."""
        self.env = env.unwrapped

    def reset(self) -> None:
        """Start an episode: call after the env's reset (the expert reads the new task's plan from it)."""
        if self.env is None:
            raise RuntimeError("ExpertPolicy is privileged: call attach(env) before reset()")
        self.expert = Expert(self.env, self.config)
        self.expert.reset()

    def act(self, obs: dict, instruction: str, primitive_text: str) -> np.ndarray:
        if self.expert is None:
            raise RuntimeError("call reset() at the start of every episode, before act()")
        t0 = time.perf_counter()
        action, index = self.expert.act()
        action = self.expert.noisy(action, index)  # no noise unless the config asks for it, as when collecting
        self.timings["step"].append(1000 * (time.perf_counter() - t0))
        return np.asarray(action, np.float32)


class ZeroPolicy:
    """The all-zero action at every step: a lower bound that any learned policy must beat."""

    name = "zeros"
    privileged = False
    reads = ()

    def reset(self) -> None:
        pass

    def act(self, obs: dict, instruction: str, primitive_text: str) -> np.ndarray:
        return np.zeros(7, np.float32)


REFERENCE_POLICIES = {"expert": ExpertPolicy, "zeros": ZeroPolicy}
