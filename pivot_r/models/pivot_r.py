"""PIVOT-R's trainable part (paper §3.3, Figure 2): the scene prediction module and the action prediction module.

    P_t = (instruction, primitive + target) --text tokens--+
                                                           | cross-attention context
    O_{t-h+1..t} --image tokens (h x 49)-------------------+
    O_t's 49 tokens --queries--> [SA, CA, FFN] x LS --> F_M'  (49 x token_width)   L_scene = |F_M' - M_t|^2
                                                            |
    [F_M' ; O_{t-h+1..t}] --cross-attention context---------+
    [MLP(S_{t-h+1..t}) ; 7 action queries] --> [SA, CA, FFN] x LA --> 7 x 256 logits   L_act = CE
                                                                               L = L_scene + L_act

The scene module's queries start from the newest frame: each of its 49 tokens asks "what will my patch look
like at the next waypoint?", reading the prompt and the recent frames by cross-attention. With
`scene_residual` the output is added to O_t, so predicting "no change" is where training starts. The action
module is the light one (LA = 3 against LS = 12): its queries are only the state token and one token per
action dimension, which read the predicted waypoint and the frames by cross-attention. Gradients of L_act
flow into the scene module (trained jointly, as the paper's L = L_scene + L_act). With `action_prompt` (an
ablation, not the paper's design) the action module's context also holds P_t's text tokens.

With `waypoint_position` (an ablation, not the paper's design) one learned query reads from F_M' where the
gripper will be at the waypoint, p' (metres, world frame), supervised by the demo's state at M_t
(L_position, the squared error in units of 10 cm, joins L). The action module then gets p' - S_t's position
as one more query token beside MLP(S): "how far, and which way, to the waypoint" in three numbers, instead
of a difference it must find between 49 predicted tokens and the frames. p' is read from F_M' itself, so an
action module running on an older F_M' (the asynchronous executor) still measures from the current state.

With `scene_target="pixels"` (the paper's video-decoder ablation) F_M' is the waypoint frame itself, 49 patches of
8 x 8 x 3 pixels at 56 px (`pivot_r.dataset.pixels`), and L_scene compares them per patch normalised, as MAE does;
the action module reads them through a patch embedding of their own.

Both modules can run on their own (`predict_waypoint`, `act(..., waypoint_feature=)`), as the asynchronous
executor needs: the action module at a high rate on the latest F_M' the scene module produced.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from pivot_r.dataset.pixels import PATCH_VALUES
from pivot_r.inputs.privileged import SCALE_M
from pivot_r.models.base import Policy, check_batch, frozen, normalise_tokens, visible
from pivot_r.models.blocks import init_weights, stack
from pivot_r.models.config import ModelConfig


class PIVOTR(Policy):
    name = "pivot_r"
    uses_waypoint = True
    default_waypoints = "pac+rsc"
    default_use_primitive = True

    def __init__(self, cfg: ModelConfig):
        super().__init__(cfg)
        d = cfg.d_model
        # scene prediction module Phi_sp
        self.scene_module = stack(cfg.scene_layers, d, cfg.heads, cfg.ffn_hidden, cfg.dropout, cross=True)
        self.scene_norm = nn.LayerNorm(d)
        self.pixels = cfg.scene_target == "pixels"
        self.scene_head = nn.Linear(d, PATCH_VALUES if self.pixels else cfg.token_width)
        # action prediction module Phi_ap
        self.action_queries = nn.Parameter(torch.randn(cfg.action_dim, d) * 0.02)
        self.action_module = stack(cfg.action_layers, d, cfg.heads, cfg.ffn_hidden, cfg.dropout, cross=True)
        self.action_norm = nn.LayerNorm(d)
        self.action_head = nn.Linear(d, cfg.bins)   # shared by the 7 dimension queries
        for m in (self.scene_module, self.scene_norm, self.scene_head, self.action_module, self.action_norm,
                  self.action_head):
            m.apply(init_weights)
        if self.pixels:  # predicted patches -> width d (the frames' own projection reads tokens, not pixels)
            self.pixel_embed = nn.Linear(PATCH_VALUES, d)
            self.pixel_embed.apply(init_weights)
        if cfg.waypoint_position:
            self.position_query = nn.Parameter(torch.randn(1, d) * 0.02)
            self.position_reader = stack(1, d, cfg.heads, cfg.ffn_hidden, cfg.dropout, cross=True)
            self.position_head = nn.Linear(d, 3)
            self.position_token = nn.Sequential(nn.Linear(3, d), nn.GELU(), nn.Linear(d, d))
            for m in (self.position_reader, self.position_head, self.position_token):
                m.apply(init_weights)

    # ---------------------------------------------------------------------------- scene module
    def _frames(self, batch: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """(frozen tokens as the models see them (B, h, 49, token_width), their embeddings (B, h * 49, d));
        computed once per step and shared by both modules."""
        frames = frozen(batch["obs_tokens"], self.cfg)
        return frames, self.stem.frames(frames, normalised=True)

    def _with_prompt(self, batch: dict, tokens: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """[P_t's text tokens ; tokens] (B, L' + n, d) and its mask (padding False): a cross-attention context."""
        text, text_mask = self.stem.prompt(batch["text_tokens"], batch["text_mask"], self.use_primitive)
        return torch.cat([text, tokens], 1), torch.cat([text_mask, text_mask.new_ones(tokens.shape[:2])], 1)

    def predict_waypoint(self, batch: dict, frames: tuple | None = None) -> torch.Tensor:
        """F_M' (B, 49, token_width), in the layer-normalised token space of the frames (with `scene_target`
        "pixels": (B, 49, 192) patches, normalised per patch)."""
        h, N = self.cfg.history, self.cfg.num_tokens
        tokens, embedded = self._frames(batch) if frames is None else frames
        context, context_mask = self._with_prompt(batch, embedded)
        # queries: O_t's tokens, moved from the newest frame position (h - 1) to the future one (h)
        x = embedded[:, -N:] + (self.stem.frame_pos[h] - self.stem.frame_pos[h - 1])
        for block in self.scene_module:
            x = block(x, context, context_mask)
        feature = self.scene_head(self.scene_norm(x))
        # (pixels have no frame token to start from: "nothing moves" would be O_t's pixels, not its features)
        return tokens[:, -1] + feature if self.cfg.scene_residual and not self.pixels else feature

    def _embedded_waypoint(self, waypoint_feature: torch.Tensor) -> torch.Tensor:
        """F_M' (B, 49, token_width) -> (B, 49, d) at the future frame's position h."""
        if self.pixels:
            return self.pixel_embed(waypoint_feature) + self.stem.patch_pos[None] + self.stem.frame_pos[self.cfg.history]
        return self.stem.frames(waypoint_feature[:, None], first_frame=self.cfg.history, normalised=True)

    def waypoint_gripper(self, waypoint_feature: torch.Tensor) -> torch.Tensor:
        """p' (B, 3): the gripper's position at the waypoint, metres, read from F_M' (`waypoint_position`)."""
        return self._read_gripper(self._embedded_waypoint(waypoint_feature))

    def _read_gripper(self, embedded: torch.Tensor) -> torch.Tensor:
        """p' from the embedded F_M' (B, 49, d). The head predicts it standardised like the states' positions,
        so it starts at their mean."""
        x = self.position_query[None].expand(len(embedded), -1, -1)
        for block in self.position_reader:
            x = block(x, embedded)
        return self.stem.state_mean[:3] + self.position_head(x[:, 0]) * self.stem.state_std[:3]

    # --------------------------------------------------------------------------- action module
    def action_logits(self, batch: dict, waypoint_feature: torch.Tensor | None = None,
                      frames: tuple | None = None, gripper: torch.Tensor | None = None) -> torch.Tensor:
        """(B, 7, bins). Without `waypoint_feature` the scene module is run first; with `waypoint_position`,
        `gripper` is p' (`waypoint_gripper` of that feature when not given)."""
        return self._act(batch, waypoint_feature, frames, gripper)[0]

    def _act(self, batch: dict, waypoint_feature: torch.Tensor | None, frames: tuple | None,
             gripper: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor | None]:
        """(action logits, p' or None): F_M' is embedded once for both the action module and p'."""
        frames = self._frames(batch) if frames is None else frames
        if waypoint_feature is None:
            waypoint_feature = self.predict_waypoint(batch, frames)
        embedded = self._embedded_waypoint(waypoint_feature)
        context = torch.cat([embedded, frames[1]], 1)
        B, mask = len(context), None
        if self.cfg.action_prompt:
            context, mask = self._with_prompt(batch, context)
        queries = [self.stem.state(batch)]
        if self.cfg.waypoint_position:
            gripper = self._read_gripper(embedded) if gripper is None else gripper
            to_waypoint = (gripper - batch["state"][:, -1, :3].float()) / SCALE_M
            queries.append(self.position_token(to_waypoint)[:, None])
        x = torch.cat([*queries, self.action_queries[None].expand(B, -1, -1)], 1)
        for block in self.action_module:
            x = block(x, context, mask)
        return self.action_head(self.action_norm(x[:, -self.cfg.action_dim:])), gripper

    # --------------------------------------------------------------------------------- training
    def forward(self, batch: dict) -> dict:
        check_batch(batch, self.cfg, training=True, waypoint=True)
        frames = self._frames(batch)
        feature = self.predict_waypoint(batch, frames)
        target = batch["waypoint_pixels"] if self.pixels else visible(batch["waypoint_tokens"], self.cfg)
        loss_scene = scene_loss(feature, target)
        logits, gripper = self._act(batch, feature, frames, None)
        loss_act = self.action_loss(logits, batch["action"])
        out = {"loss": self.cfg.scene_weight * loss_scene + loss_act, "loss_act": loss_act, "loss_scene": loss_scene}
        if gripper is not None:
            out["loss_position"] = F.mse_loss(gripper / SCALE_M, batch["waypoint_position"].float() / SCALE_M)
            out["loss"] = out["loss"] + out["loss_position"]
        return out

    @torch.no_grad()
    def act(self, batch: dict, waypoint_feature: torch.Tensor | None = None) -> torch.Tensor:
        check_batch(batch, self.cfg, training=False)
        return self.tokenizer.decode(self.action_logits(batch, waypoint_feature).argmax(-1))


def scene_loss(predicted: torch.Tensor, target_tokens: torch.Tensor) -> torch.Tensor:
    """L_scene: mean squared L2 distance per token dimension between F_M' and the normalised frozen M_t (or M_t's
    pixel patches, each normalised by its own mean and spread: MAE's normalised-pixel target)."""
    return F.mse_loss(predicted, normalise_tokens(target_tokens))
