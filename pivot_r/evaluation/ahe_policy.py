"""A trained policy and a primitive parser as the three modules of the asynchronous executor (`pivot_r.evaluation.ahe`).

    observe            the control loop, every step: encode the new frame into the runner's history, and take a
                       snapshot (the encoded history, the state, the parser's observation)
    parse              the parser on a snapshot's observation -> the current primitive's text
    predict_waypoint   PIVOT-R's scene module on a snapshot and a primitive -> F_M' (None for the baselines,
                       whose one network is all action module)
    act                the action module on a snapshot, a primitive and F_M' -> the action

Snapshots are copies, so a module that runs late (another thread, or later on the simulated clock) reads the
history as it was when it started, never one that the control loop changed under it.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch


@dataclass(frozen=True)
class Snapshot:
    history: tuple[torch.Tensor, torch.Tensor]   # encoded frames (h, 49, d) and states (h, s)
    instruction: str
    observation: object      # the parser's `pivot_r.vlm.Observation` (an IsolatedParser's: obs, info, history)


class PolicyModules:
    def __init__(self, runner, parser):
        if runner.privileged:
            raise ValueError("a privileged_target checkpoint reads the simulator every step; the executor runs the "
                             "policies that read pixels, state and text")
        self.runner, self.parser = runner, parser
        self.isolated = hasattr(parser, "step")  # an IsolatedParser builds the observation on its own thread
        self.has_scene = runner.has_scene_module
        self.reset()

    def reset(self) -> None:
        self.runner.reset()
        self.parser.reset()
        self.states: list[np.ndarray] = []

    def expect(self) -> dict:
        """The shapes of a usable action and F_M', for the executor's garbage check."""
        cfg = self.runner.model.cfg
        return {"action": (cfg.action_dim,), "scene": (1, cfg.num_tokens, cfg.token_width) if self.has_scene else None}

    def observe(self, obs: dict, info: dict) -> Snapshot:
        from pivot_r.vlm.base import observe

        self.runner.observe(obs)
        if self.isolated:
            observation = (obs, info, list(self.states))
        else:
            observation = observe(self.parser, obs, info, self.states)  # info only for a privileged parser
        self.states.append(obs["state"])
        return Snapshot(self.runner.history_now(), info["instruction"], observation)

    def parse(self, snapshot: Snapshot) -> str | None:
        if self.isolated:
            result = self.parser.step(*snapshot.observation)
        else:
            result = self.parser(snapshot.observation)
        return result.primitive.text if result.primitive is not None else None

    def predict_waypoint(self, snapshot: Snapshot, primitive: str):
        if not self.has_scene:
            return None
        with torch.no_grad():
            return self.runner.model.predict_waypoint(self._batch(snapshot, primitive))

    def act(self, snapshot: Snapshot, primitive: str, waypoint) -> np.ndarray:
        batch = self._batch(snapshot, primitive)
        model = self.runner.model
        action = model.act(batch, waypoint_feature=waypoint) if self.has_scene else model.act(batch)
        return action[0].cpu().numpy().astype(np.float32)

    def _batch(self, snapshot: Snapshot, primitive: str) -> dict:
        return self.runner.batch(snapshot.instruction, primitive, snapshot.history)


RANDOM_ENCODERS = {"smoke": "simclip:random", "cpu": "simclip:random", "paper": "openclip:ViT-B-32:random"}


def load_runner(ckpt: str | None = None, preset: str = "cpu"):
    """A trained checkpoint's `PolicyRunner`, or (no checkpoint) a PIVOT-R of `preset`'s shapes with random weights
    and random encoders: what it costs to run, not what it does."""
    from pivot_r.encoders import make_image_encoder, make_text_encoder
    from pivot_r.evaluation.policy import PolicyRunner
    from pivot_r.models import get_preset, make_model

    if ckpt:
        return PolicyRunner.from_checkpoint(ckpt)
    image, text = make_image_encoder(RANDOM_ENCODERS[preset]), make_text_encoder("minilm")
    return PolicyRunner(make_model("pivot_r", get_preset(preset), image.dim, text.dim), image, text)


def play_episode(env, executor, modules: PolicyModules, seed: int, options: dict, max_steps: int | None = None) -> dict:
    """One episode under `executor` (reset here); its outcome and the executor's report. On the real clock the loop
    keeps the action rate: a step that ends early waits for its period, one that ends late does not."""
    from pivot_r.evaluation.ahe import Pacer, ThreadedExecutor

    obs, info = env.reset(seed=seed, options=options)
    modules.reset()
    executor.reset_stats()
    if hasattr(executor, "reset"):
        executor.reset()
    pacer = Pacer(executor.rates.action) if isinstance(executor, ThreadedExecutor) else None
    steps, done = 0, False
    while not done and (max_steps is None or steps < max_steps):
        obs, _, terminated, truncated, info = env.step(executor.step(obs, info))
        steps += 1
        done = terminated or truncated
        if pacer is not None:
            pacer.wait()
    executor.stop()
    return {"success": bool(info["success"]), "steps": steps, "report": executor.report()}
