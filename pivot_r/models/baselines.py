"""The paper's baselines, rebuilt in the same harness: same frozen tokens, same inputs, same action bins and
loss, same config (width, depth LS + LA, batch, steps, learning rate). What differs is only what each model
predicts and how tokens flow, which is what the comparison is about.

    rt1  RT-1-style: text FiLM on the image tokens, TokenLearner (8 tokens per frame), a self-attention
         transformer over [frame tokens ; state ; 7 action queries] -> 256-bin actions. No world model.
    bcz  BC-Z-style: FiLM-conditioned token-wise layers, spatially pooled features per frame, and an MLP head
         -> 256-bin actions. No attention, no world model.
         BC-Z regressed continuous actions; here it predicts bins with cross-entropy like the others, so the
         table compares architectures and not losses (and a regressed mean would blur the gripper's +-1).
    gr1  GR-1 / Surfer-style: a perceiver resampler (9 tokens per frame), one self-attention transformer over
         [prompt ; frames ; state ; 9 [OBS] queries ; 7 [ACT] queries], and a one-block decoder from the
         [OBS] outputs to the next frame's 49 tokens (L_scene with the "next" target), the action read from
         the same trunk. A world model, but of the next frame, not the next waypoint, and without a
         separate scene module whose prediction feeds an action module.

By default the baselines see the instruction only, as in the paper, where only PIVOT-R has a primitive
parser; `ModelConfig.use_primitive=True` gives them the primitive too (an ablation).
"""
from __future__ import annotations

import torch
from torch import nn

from pivot_r.models.base import Policy, check_batch, frozen, pooled_text, visible
from pivot_r.models.blocks import FeedForward, init_weights, stack
from pivot_r.models.config import ModelConfig
from pivot_r.models.pivot_r import scene_loss


class RT1(Policy):
    name = "rt1"
    learned_tokens = 8   # TokenLearner tokens per frame (RT-1: 8)

    def __init__(self, cfg: ModelConfig):
        super().__init__(cfg)
        d, k = cfg.d_model, self.learned_tokens
        self.film = nn.Linear(d, 2 * d)                            # pooled prompt -> (gamma, beta)
        self.film_norm = nn.LayerNorm(d)
        self.film_ffn = FeedForward(d, cfg.ffn_hidden, cfg.dropout)
        self.token_learner = nn.Sequential(nn.LayerNorm(d), nn.Linear(d, d), nn.GELU(), nn.Linear(d, k))
        self.action_queries = nn.Parameter(torch.randn(cfg.action_dim, d) * 0.02)
        self.transformer = stack(cfg.scene_layers + cfg.action_layers, d, cfg.heads, cfg.ffn_hidden,
                                 cfg.dropout, cross=False)
        self.norm = nn.LayerNorm(d)
        self.head = nn.Linear(d, cfg.bins)
        for m in (self.film, self.film_norm, self.film_ffn, self.token_learner, self.transformer, self.norm,
                  self.head):
            m.apply(init_weights)

    def action_logits(self, batch: dict) -> torch.Tensor:
        cfg = self.cfg
        text, mask = self.stem.prompt(batch["text_tokens"], batch["text_mask"], self.use_primitive)
        gamma, beta = self.film(pooled_text(text, mask))[:, None].chunk(2, -1)
        x = self.stem.frames(batch["obs_tokens"])                       # (B, h * 49, d)
        x = x * (1 + gamma) + beta
        x = x + self.film_ffn(self.film_norm(x))
        B = len(x)
        x = x.view(B, cfg.history, cfg.num_tokens, -1)
        weights = self.token_learner(x).softmax(dim=2)                  # (B, h, 49, 8): where each token looks
        tokens = torch.einsum("bhnk,bhnd->bhkd", weights, x).reshape(B, cfg.history * self.learned_tokens, -1)
        seq = torch.cat([tokens, self.stem.state(batch), self.action_queries[None].expand(B, -1, -1)], 1)
        for block in self.transformer:
            seq = block(seq)
        return self.head(self.norm(seq[:, -cfg.action_dim:]))


class BCZ(Policy):
    name = "bcz"

    def __init__(self, cfg: ModelConfig):
        super().__init__(cfg)
        d, layers = cfg.d_model, cfg.scene_layers + cfg.action_layers
        self.films = nn.ModuleList(nn.Linear(d, 2 * d) for _ in range(layers))
        self.norms = nn.ModuleList(nn.LayerNorm(d) for _ in range(layers))
        self.ffns = nn.ModuleList(FeedForward(d, cfg.ffn_hidden, cfg.dropout) for _ in range(layers))
        hidden = max(d, 256)
        self.head = nn.Sequential(nn.Linear((cfg.history + 1) * d, hidden), nn.GELU(), nn.Dropout(cfg.dropout),
                                  nn.Linear(hidden, hidden), nn.GELU(), nn.Linear(hidden, cfg.action_dim * cfg.bins))
        for m in (self.films, self.norms, self.ffns, self.head):
            m.apply(init_weights)

    def action_logits(self, batch: dict) -> torch.Tensor:
        cfg = self.cfg
        text, mask = self.stem.prompt(batch["text_tokens"], batch["text_mask"], self.use_primitive)
        prompt = pooled_text(text, mask)
        x = self.stem.frames(batch["obs_tokens"])                       # (B, h * 49, d)
        for film, norm, ffn in zip(self.films, self.norms, self.ffns):
            gamma, beta = film(prompt)[:, None].chunk(2, -1)
            x = x + ffn(norm(x) * (1 + gamma) + beta)
        B = len(x)
        pooled = x.view(B, cfg.history, cfg.num_tokens, -1).mean(2).reshape(B, -1)  # (B, h * d)
        z = torch.cat([pooled, self.stem.state(batch)[:, 0]], 1)
        return self.head(z).view(B, cfg.action_dim, cfg.bins)


class GR1(Policy):
    name = "gr1"
    uses_waypoint = True
    default_waypoints = "next"   # its world model predicts the next frame
    resampled_tokens = 9         # GR-1's perceiver resampler: 9 tokens per frame
    observation_queries = 9      # GR-1's [OBS] tokens, decoded into the next frame

    def __init__(self, cfg: ModelConfig):
        super().__init__(cfg)
        d = cfg.d_model
        self.resampler_latents = nn.Parameter(torch.randn(self.resampled_tokens, d) * 0.02)
        self.resampler = stack(1, d, cfg.heads, cfg.ffn_hidden, cfg.dropout, cross=True)
        self.obs_queries = nn.Parameter(torch.randn(self.observation_queries, d) * 0.02)
        self.action_queries = nn.Parameter(torch.randn(cfg.action_dim, d) * 0.02)
        self.transformer = stack(cfg.scene_layers + cfg.action_layers, d, cfg.heads, cfg.ffn_hidden,
                                 cfg.dropout, cross=False)
        self.decoder = stack(1, d, cfg.heads, cfg.ffn_hidden, cfg.dropout, cross=True)
        self.frame_norm = nn.LayerNorm(d)
        self.frame_head = nn.Linear(d, cfg.token_width)
        self.action_norm = nn.LayerNorm(d)
        self.action_head = nn.Linear(d, cfg.bins)
        for m in (self.resampler, self.transformer, self.decoder, self.frame_norm, self.frame_head,
                  self.action_norm, self.action_head):
            m.apply(init_weights)

    def _trunk(self, batch: dict, decode: bool = True) -> tuple[torch.Tensor | None, torch.Tensor]:
        """-> (next-frame feature (B, 49, token_dim) or None, action logits (B, 7, bins)) from one pass."""
        cfg, stem = self.cfg, self.stem
        h, N, R = cfg.history, cfg.num_tokens, self.resampled_tokens
        text, text_mask = stem.prompt(batch["text_tokens"], batch["text_mask"], self.use_primitive)
        frames = frozen(batch["obs_tokens"], cfg)
        B = len(frames)
        # perceiver resampler: each frame's 49 tokens -> 9 (frame position added to the latents)
        per_frame = stem.frames(frames, normalised=True).view(B * h, N, -1)
        latents = (self.resampler_latents[None] + stem.frame_pos[:h, None]).repeat(B, 1, 1)  # (B * h, 9, d)
        for block in self.resampler:
            latents = block(latents, per_frame)
        seq = torch.cat([text, latents.view(B, h * R, -1), stem.state(batch),
                         self.obs_queries[None].expand(B, -1, -1), self.action_queries[None].expand(B, -1, -1)], 1)
        mask = torch.cat([text_mask, text_mask.new_ones(B, seq.shape[1] - text.shape[1])], 1)
        for block in self.transformer:
            seq = block(seq, self_mask=mask)
        logits = self.action_head(self.action_norm(seq[:, -cfg.action_dim:]))
        if not decode:
            return None, logits
        # decoder: the future frame's 49 patch queries read the [OBS] outputs
        obs = seq[:, -cfg.action_dim - self.observation_queries:-cfg.action_dim]
        x = (stem.patch_pos + stem.frame_pos[h])[None].expand(B, -1, -1)
        for block in self.decoder:
            x = block(x, obs)
        feature = self.frame_head(self.frame_norm(x))
        if cfg.scene_residual:
            feature = frames[:, -1] + feature
        return feature, logits

    def predict_next_frame(self, batch: dict) -> torch.Tensor:
        return self._trunk(batch)[0]

    def action_logits(self, batch: dict) -> torch.Tensor:
        # the [ACT] token does not attend to the decoder, so acting can skip decoding the frame
        return self._trunk(batch, decode=False)[1]

    def forward(self, batch: dict) -> dict:
        check_batch(batch, self.cfg, training=True, waypoint=True)
        feature, logits = self._trunk(batch)
        loss_scene = scene_loss(feature, visible(batch["waypoint_tokens"], self.cfg))
        loss_act = self.action_loss(logits, batch["action"])
        return {"loss": self.cfg.scene_weight * loss_scene + loss_act, "loss_act": loss_act, "loss_scene": loss_scene}
