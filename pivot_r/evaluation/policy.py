"""`PolicyRunner`: a trained checkpoint as a closed-loop policy for MiniWave.

    runner = PolicyRunner.from_checkpoint("data/checkpoints/pivot_r_cpu/last.pt")
    runner.reset()
    action = runner.act(obs, instruction, primitive_text)     # obs = {"rgb": HxWx3 uint8, "state": (7,)}

It holds what a trained model needs at run time: the checkpoint's image encoder (the live frame is encoded
every step, as the cache encoded the training frames; a different encoder or checkpoint is refused), its
text encoder (memoised per string), and the h-frame history, padded at the start of an episode with the first
frame, exactly as `WaypointDataset` pads. Each stage is timed with perf_counter into `timings` (ms per call):
    encoder   image tokens of the live frame
    scene     PIVOT-R's scene module (F_M'); empty for models without a separate one
    action    the action module (for the baselines: the whole model)
    step      the whole act() call
A checkpoint trained with `privileged_target` (an ablation, `pivot_r.inputs.privileged`) is privileged: the harness
calls `attach(env)`, and each step's gripper-to-target vector is read from the simulator, for the target of the
plan's primitive whose text the parser gave. One trained with `perceived_target` is not: the runner only names the
object the primitive's text ends with (`localiser.target_index`), and the model reads its keypoint from the tokens.
The stages can also be called one by one (`observe`, `predict_waypoint`, `predict_action`), which is what an
asynchronous executor needs: the scene module at a low rate, the action module on its latest output.
"""
from __future__ import annotations

import time
from collections import deque
from pathlib import Path

import numpy as np
import torch

from pivot_r.inputs import perceived as localiser
from pivot_r.inputs import privileged
from pivot_r.models import model_class
from pivot_r.models.config import ModelConfig
from pivot_r.models.prompt import PromptEncoder


class PolicyRunner:
    def __init__(self, model, image_encoder, text_encoder, info: dict | None = None, device="cpu"):
        self.model = model.to(device).eval()
        self.image_encoder, self.text_encoder = image_encoder, text_encoder
        self.prompts = PromptEncoder(text_encoder, model.cfg.primitive_tokens)
        self.device = torch.device(device)
        self.info = dict(info or {})
        self.history = model.cfg.history
        self.privileged = model.cfg.privileged_target
        self.env = None
        self.has_scene_module = hasattr(model, "predict_waypoint")
        self.timings: dict[str, list[float]] = {"encoder": [], "scene": [], "action": [], "step": []}
        self.reset()

    @classmethod
    def from_checkpoint(cls, path: str | Path, device="cpu", image_encoder=None, text_encoder=None) -> "PolicyRunner":
        """Load a `python -m pivot_r.train` checkpoint (weights_only) with its own encoders (or the given
        ones, which must be the same encoder and checkpoint as the ones it was trained on)."""
        from pivot_r.encoders import make_image_encoder, make_text_encoder
        from pivot_r.training.checkpoint import load_checkpoint

        ck = load_checkpoint(path, device)
        cfg = ModelConfig.from_dict(ck["preset"])
        model = model_class(ck["model"])(cfg)
        model.load_state_dict(ck["model_state"])
        model.tokenizer.load_state_dict(ck["tokenizer"])
        image_encoder = image_encoder or make_image_encoder(ck["image_encoder"]["name"], device=device)
        text_encoder = text_encoder or make_text_encoder(ck["text_encoder"]["name"])
        for what, enc, want in (("image", image_encoder, ck["image_encoder"]), ("text", text_encoder, ck["text_encoder"])):
            if enc.name != want["name"] or enc.checkpoint != want["checkpoint"]:
                raise ValueError(f"{path}: was trained on the {what} encoder {want['name']} ({want['checkpoint'][:12]}), "
                                 f"not {enc.name} ({enc.checkpoint[:12]}); its features would not match")
        info = {k: ck[k] for k in ("model", "preset_name", "waypoints", "history", "control_hz", "dataset", "step",
                                   "image_encoder", "text_encoder") if k in ck}
        info["path"] = str(path)
        return cls(model, image_encoder, text_encoder, info, device)

    def attach(self, env) -> None:
        """The simulator a privileged (`privileged_target`) checkpoint reads its target offsets from."""
        self.env = env

    def target_offset(self, primitive_text: str) -> np.ndarray:
        """Gripper -> target (3,) of the current plan's primitive named `primitive_text`, from the attached env."""
        if self.env is None or self.env.task is None:
            raise RuntimeError("this checkpoint was trained with privileged_target: attach(env) and reset the env "
                               "before acting")
        targets = {p.text: p.target for p in self.env.plan}
        if primitive_text not in targets:
            raise ValueError(f"privileged_target: {primitive_text!r} is not a primitive of the episode's plan "
                             f"({', '.join(targets)}); run it with the oracle parser")
        return privileged.target_offset(self.env, targets[primitive_text])

    # ---------------------------------------------------------------------------------------- episode
    def reset(self) -> None:
        """Forget the history (call at the start of every episode)."""
        self._frames: deque[torch.Tensor] = deque(maxlen=self.history)
        self._states: deque[torch.Tensor] = deque(maxlen=self.history)

    def observe(self, obs: dict) -> None:
        """Encode the live frame and push it and the state (with `privileged_target`, the state and
        obs["target_offset"]) into the history."""
        rgb, state = obs["rgb"], obs["state"]
        if not (isinstance(rgb, np.ndarray) and rgb.dtype == np.uint8 and rgb.ndim == 3 and rgb.shape[-1] == 3):
            raise ValueError(f"obs['rgb'] must be an HxWx3 uint8 array, not {getattr(rgb, 'dtype', type(rgb))} "
                             f"{getattr(rgb, 'shape', '')}")
        t0 = time.perf_counter()
        with torch.no_grad():
            tokens = self.image_encoder(torch.from_numpy(np.ascontiguousarray(rgb))[None].to(self.device))[0]
        self.timings["encoder"].append(1000 * (time.perf_counter() - t0))
        tokens = tokens.half().float()  # the cache stores fp16 tokens: act on what training saw
        s = torch.as_tensor(np.asarray(state, dtype=np.float32), device=self.device)
        if self.privileged:  # the state history carries the offset beside S_t; batch() splits them again
            s = torch.cat([s, torch.as_tensor(np.asarray(obs["target_offset"], dtype=np.float32), device=self.device)])
        if not self._frames:  # the first frame pads the history, as WaypointDataset does
            for _ in range(self.history - 1):
                self._frames.append(tokens)
                self._states.append(s)
        self._frames.append(tokens)
        self._states.append(s)

    def history_now(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The encoded frames (h, 49, d) and states (h, s) of the history now: a snapshot that an asynchronous
        module reads later, while the control loop goes on observing."""
        if not self._frames:
            raise RuntimeError("observe(obs) before asking for an action")
        return torch.stack(list(self._frames)), torch.stack(list(self._states))

    def batch(self, instruction: str, primitive_text: str, history: tuple | None = None) -> dict:
        """The model's input for `instruction` and `primitive_text` on `history` (default: the history now)."""
        frames, states = self.history_now() if history is None else history
        text, mask = self.prompts.encode([instruction], [primitive_text])
        states = states[None]
        batch = {"obs_tokens": frames[None], "state": states[..., :self.model.cfg.state_dim],
                 "text_tokens": text.to(self.device), "text_mask": mask.to(self.device)}
        if self.privileged:
            batch["target_offset"] = states[..., self.model.cfg.state_dim:]
        if self.model.cfg.perceived_target:
            batch["target_index"] = torch.tensor([localiser.target_index(primitive_text)], device=self.device)
        return batch

    @torch.no_grad()
    def predict_waypoint(self, instruction: str, primitive_text: str, batch: dict | None = None) -> torch.Tensor:
        """F_M' (1, 49, token_dim) from the current history (PIVOT-R's scene module)."""
        if not self.has_scene_module:
            raise ValueError(f"model {self.info.get('model', type(self.model).__name__)} has no separate scene module")
        batch = batch if batch is not None else self.batch(instruction, primitive_text)
        t0 = time.perf_counter()
        feature = self.model.predict_waypoint(batch)
        self.timings["scene"].append(1000 * (time.perf_counter() - t0))
        return feature

    @torch.no_grad()
    def predict_action(self, instruction: str, primitive_text: str, waypoint_feature=None) -> np.ndarray:
        """The action (7,) from the current history (and, for PIVOT-R, a given or freshly predicted F_M')."""
        batch = self.batch(instruction, primitive_text)
        if self.has_scene_module and waypoint_feature is None:
            waypoint_feature = self.predict_waypoint(instruction, primitive_text, batch)
        t0 = time.perf_counter()
        if self.has_scene_module:
            action = self.model.act(batch, waypoint_feature=waypoint_feature)
        else:
            action = self.model.act(batch)
        self.timings["action"].append(1000 * (time.perf_counter() - t0))
        return action[0].cpu().numpy().astype(np.float32)

    def act(self, obs: dict, instruction: str, primitive_text: str) -> np.ndarray:
        """One synchronous control step: encode, scene module, action module."""
        t0 = time.perf_counter()
        if self.privileged:
            obs = {**obs, "target_offset": self.target_offset(primitive_text)}
        self.observe(obs)
        action = self.predict_action(instruction, primitive_text)
        self.timings["step"].append(1000 * (time.perf_counter() - t0))
        return action

    def mean_timings(self) -> dict[str, float]:
        return {k: float(np.mean(v)) for k, v in self.timings.items() if v}
