"""What every policy shares: the input stem (frozen features -> width-d tokens), the batch check, the action
head's loss and decoding. The models themselves (`pivot_r.py`, `baselines.py`) only say how tokens flow.

A batch is a dict of batch-first tensors (contracts: models):
    obs_tokens       (B, h, 49, token_dim)  frozen image tokens of O_{t-h+1..t}, oldest first
    state            (B, h, 7)              S_{t-h+1..t}
    text_tokens      (B, L, text_dim)       P_t: positions [0, primitive_tokens) the primitive + target,
    text_mask        (B, L) bool            the rest the instruction; True on real tokens
    waypoint_tokens  (B, 49, token_dim)     training only: the scene target M_t (GR-1: the next frame)
    action           (B, 7) in [-1, 1]      training only: A_t
    waypoint_position (B, 3)                training only, with `waypoint_position`: the gripper's position at M_t
    target_offset    (B, h, 3)              only with `privileged_target`: gripper -> primitive target (metres)
    target_index     (B,) long              the catalogue object the primitive names, or -1 (`localiser.target_index`)
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from pivot_r.dataset.pixels import PATCH_VALUES
from pivot_r.inputs import perceived as localiser
from pivot_r.inputs import privileged
from pivot_r.models.blocks import init_weights
from pivot_r.models.config import ModelConfig
from pivot_r.models.tokenizer import ActionTokenizer


def normalise_tokens(tokens: torch.Tensor) -> torch.Tensor:
    """Frozen tokens as every model sees them and as the scene loss compares them: layer-normalised per token
    without learned scale (I-JEPA normalises its targets the same way). The loss is then on the same scale
    for any encoder, and a predicted feature F_M' lives in the space of the frames it is compared with."""
    return F.layer_norm(tokens.float(), tokens.shape[-1:])


def visible(tokens: torch.Tensor, cfg: ModelConfig) -> torch.Tensor:
    """The channels of frozen tokens (..., token_dim) that the models read: all, or from token_channels_from on."""
    return tokens[..., cfg.token_channels_from:] if cfg.token_channels_from else tokens


def frozen(tokens: torch.Tensor, cfg: ModelConfig) -> torch.Tensor:
    """Frozen tokens as the models see them: their visible channels, layer-normalised."""
    return normalise_tokens(visible(tokens, cfg))


class InputStem(nn.Module):
    """Projects frozen image and text tokens to width d and adds where (patch) and when (frame) they are."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        d = cfg.d_model
        self.cfg = cfg
        self.image_proj = nn.Linear(cfg.token_width, d)          # the paper: 768 -> 512
        self.text_proj = nn.Linear(cfg.text_dim, d)
        self.patch_pos = nn.Parameter(torch.zeros(cfg.num_tokens, d))
        self.frame_pos = nn.Parameter(torch.zeros(cfg.history + 1, d))  # index h: the predicted future frame
        self.text_segment = nn.Parameter(torch.zeros(2, d))     # 0: primitive + target, 1: instruction
        objects = 4 * len(localiser.OBJECTS) if cfg.perceived_objects else 0   # offset + in-view, per object
        state_in = cfg.history * (cfg.state_dim + cfg.state_frame_channels + cfg.target_channels + objects)
        self.state_mlp = nn.Sequential(nn.Linear(state_in, d), nn.GELU(), nn.Linear(d, d))
        # state statistics of the training set (set by Policy.fit_statistics; part of the checkpoint)
        self.register_buffer("state_mean", torch.zeros(cfg.state_dim))
        self.register_buffer("state_std", torch.ones(cfg.state_dim))
        if cfg.localises:  # the keypoint-to-table maps (set by Policy.fit_localiser; part of the checkpoint)
            self.register_buffer("localiser_maps", torch.zeros(len(localiser.OBJECTS), localiser.FEATURES, 3))
        self.apply(init_weights)
        for p in (self.patch_pos, self.frame_pos, self.text_segment):
            nn.init.normal_(p, std=0.02)

    def frames(self, tokens: torch.Tensor, first_frame: int = 0, normalised: bool = False) -> torch.Tensor:
        """(B, n, 49, token_dim) frames (token_width wide if `normalised`: `frozen` already applied) at positions
        first_frame.. -> (B, n * 49, d)."""
        B, n, N, _ = tokens.shape
        x = self.image_proj(tokens if normalised else frozen(tokens, self.cfg))
        x = x + self.patch_pos[None, None] + self.frame_pos[first_frame:first_frame + n][None, :, None]
        return x.reshape(B, n * N, -1)

    def prompt(self, text: torch.Tensor, mask: torch.Tensor, use_primitive: bool) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, L, text_dim), (B, L) -> (B, L', d), (B, L'). Without the primitive its positions are dropped."""
        L, P = text.shape[1], self.cfg.primitive_tokens
        segment = (torch.arange(L, device=text.device) >= P).long()
        x = self.text_proj(text.float()) + self.text_segment[segment][None]
        if not use_primitive:
            return x[:, P:], mask[:, P:].bool()
        return x, mask.bool()

    def state(self, batch: dict) -> torch.Tensor:
        """One token (B, 1, d): MLP(S_{t-h+1..t}) on standardised states (B, h, 7); with `state_frame_channels`,
        each frame's frame-level channels (read from its first token, raw) beside its state; with
        `privileged_target` or `perceived_target`, each step's target offset (B, h, 3) in units of
        `privileged.SCALE_M`; with `perceived_objects`, every catalogue object's offset (same units) and in-view
        probability."""
        raw = batch["state"].float()
        s = (raw - self.state_mean) / self.state_std
        n = self.cfg.state_frame_channels
        if n:
            s = torch.cat([s, batch["obs_tokens"][:, :, 0, -n:].float()], -1)
        if self.cfg.privileged_target:
            s = torch.cat([s, batch["target_offset"].float() / privileged.SCALE_M], -1)
        if self.cfg.perceived_target:
            offset = localiser.perceived_offset(batch["obs_tokens"], batch["target_index"], raw[..., :3],
                                                self.localiser_maps)
            s = torch.cat([s, offset / privileged.SCALE_M], -1)
        if self.cfg.perceived_objects:
            seen = localiser.perceived_objects(batch["obs_tokens"], raw[..., :3], self.localiser_maps)
            seen = torch.cat([seen[..., :3] / privileged.SCALE_M, seen[..., 3:]], -1)
            s = torch.cat([s, seen.flatten(2)], -1)
        return self.state_mlp(s.reshape(len(s), -1))[:, None]


def pooled_text(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean of the real (mask True) text tokens: (B, L, d) -> (B, d)."""
    m = mask.float()[..., None]
    return (x * m).sum(1) / m.sum(1).clamp(min=1.0)


class Policy(nn.Module):
    """Base class: subclasses define `action_logits(batch)` and, if they predict a scene, `forward`."""

    name = "policy"
    uses_waypoint = False            # does training read batch["waypoint_tokens"]?
    default_waypoints = "pac+rsc"    # the labelling policy the scene target follows by default
    default_use_primitive = False    # is the primitive part of the prompt unless the config says otherwise?

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        self.use_primitive = self.default_use_primitive if cfg.use_primitive is None else cfg.use_primitive
        self.tokenizer = ActionTokenizer(cfg.bins, cfg.bin_kind, cfg.action_dim)
        self.stem = InputStem(cfg)

    # ------------------------------------------------------------------------------ data statistics
    def fit_localiser(self, coef) -> None:
        """Set the perceived target's keypoint-to-table maps (`localiser.fit_on_demos`)."""
        self.stem.localiser_maps.copy_(torch.as_tensor(coef, dtype=torch.float32))

    def fit_statistics(self, actions, states) -> None:
        """Fit the action bins and the state standardisation on the training set: (N, 7) and (M, 7) arrays."""
        self.tokenizer.fit(actions)
        s = torch.as_tensor(states, dtype=torch.float32)
        self.stem.state_mean.copy_(s.mean(0))
        self.stem.state_std.copy_(s.std(0).clamp(min=1e-3))  # a constant channel (a fixed angle) stays finite

    # ---------------------------------------------------------------------------------- interfaces
    def action_logits(self, batch: dict) -> torch.Tensor:  # (B, 7, bins)
        raise NotImplementedError

    def action_loss(self, logits: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Cross-entropy over the bins of every action dimension (RT-1); with `label_sigma` > 0 against Gaussian
        soft targets (HL-Gauss) instead of the one bin the action falls in."""
        if self.cfg.label_sigma > 0:
            target = self.tokenizer.soft_targets(action.float(), self.cfg.label_sigma)
            return -(target * F.log_softmax(logits.float(), -1)).sum(-1).mean()
        target = self.tokenizer.encode(action.float())
        return F.cross_entropy(logits.reshape(-1, self.cfg.bins), target.reshape(-1))

    def forward(self, batch: dict) -> dict:
        check_batch(batch, self.cfg, training=True, waypoint=self.uses_waypoint)
        loss_act = self.action_loss(self.action_logits(batch), batch["action"])
        return {"loss": loss_act, "loss_act": loss_act}

    @torch.no_grad()
    def act(self, batch: dict) -> torch.Tensor:
        """Continuous actions (B, 7) in [-1, 1]: the decoded value of each dimension's most likely bin.
        The caller chooses train/eval mode (PolicyRunner uses eval: no dropout)."""
        check_batch(batch, self.cfg, training=False)
        return self.tokenizer.decode(self.action_logits(batch).argmax(-1))

    def num_trainable(self) -> int:
        return sum(p.numel() for p in self.parameters() if p.requires_grad)


def check_batch(batch: dict, cfg: ModelConfig, training: bool, waypoint: bool = False) -> None:
    """Raise ValueError naming the first key whose presence or shape does not fit `cfg`."""
    need = ["obs_tokens", "state", "text_tokens", "text_mask"] + (["action"] if training else [])
    if training and waypoint:
        need.append("waypoint_pixels" if cfg.scene_target == "pixels" else "waypoint_tokens")
    if training and cfg.waypoint_position:
        need.append("waypoint_position")
    if cfg.privileged_target:
        need.append("target_offset")
    if cfg.perceived_target:
        need.append("target_index")
    missing = [k for k in need if k not in batch]
    if missing:
        raise ValueError(f"batch lacks {missing}; it has {sorted(batch)}")
    B = batch["obs_tokens"].shape[0]
    expect = {"obs_tokens": (B, cfg.history, cfg.num_tokens, cfg.token_dim),
              "state": (B, cfg.history, cfg.state_dim),
              "target_offset": (B, cfg.history, 3),
              "target_index": (B,),
              "text_mask": (B, batch["text_tokens"].shape[1]),
              "action": (B, cfg.action_dim),
              "waypoint_tokens": (B, cfg.num_tokens, cfg.token_dim),
              "waypoint_pixels": (B, cfg.num_tokens, PATCH_VALUES),
              "waypoint_position": (B, 3)}
    for key in need:
        shape = tuple(batch[key].shape)
        if key == "text_tokens":
            if len(shape) != 3 or shape[0] != B or shape[2] != cfg.text_dim:
                raise ValueError(f"batch['text_tokens'] has shape {shape}, expected ({B}, L, {cfg.text_dim})")
        elif shape != expect[key]:
            raise ValueError(f"batch[{key!r}] has shape {shape}, expected {expect[key]}")
