"""`ModelConfig`: every size and training knob of the policies, and the three presets.

    paper   the paper's appendix table: LS 12, LA 3, width 512, 8 heads, dropout 0.1, lr 3e-5, h = 3,
            frozen CLIP ViT-B/32 (49 patch tokens of 768-d, projected to 512; CLIP text tokens 512-d)
    cpu     sized so the four models train in about an hour on two CPU cores (README: the measurement), with
            two declared deviations: the perceived target and primitive_lag (below; README, "The cpu preset's two
            deviations")
    smoke   seconds: for tests and PIVOT_R_SMOKE=1 notebooks

One config serves all four models (PIVOT-R and the three baselines), so "the same budget" is literally the
same object: same width, depth, batch, steps and learning rate. Token widths here are only defaults for a
`--dry-run` without encoders; a real run takes them from the encoders it uses (`make_model(..., token_dim,
text_dim)`), and the checkpoint records the values actually used.

Why the paper preset uses a thin feed-forward layer (ffn_mult 0.5): with d = 512, one [self-attention,
cross-attention] pair alone holds 8 d^2 = 2.1 M weights, so LS + LA = 15 such blocks hold 31.5 M before any
feed-forward layer. The paper's 30 M total therefore cannot hold a standard 4x FFN (that would be 63 M);
a 0.5x FFN is the nearest reading that keeps every layer the paper names (trainable total: about 37 M,
`python -m pivot_r.train --preset paper --dry-run`).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace

BIN_KINDS = ("uniform", "quantile")
SCENE_TARGETS = ("features", "pixels")


@dataclass(frozen=True)
class ModelConfig:
    # ---- the trainable modules (paper appendix, "hyperparameter setting of imitation learning")
    scene_layers: int = 12          # LS: [self-attn, cross-attn, FFN] blocks of the scene module
    action_layers: int = 3          # LA: blocks of the action module
    d_model: int = 512              # "embedded dims": width inside both modules
    heads: int = 8                  # attention heads
    ffn_mult: float = 0.5           # FFN hidden width = ffn_mult * d_model (module docstring: why 0.5)
    dropout: float = 0.1
    history: int = 3                # h: frames O_{t-h+1..t} and states S_{t-h+1..t} seen at step t
    # ---- inputs (defaults for a dry run; real runs take them from the encoders)
    token_dim: int = 768            # width of one frozen image token (ViT-B/32: 768)
    text_dim: int = 512             # width of one frozen text token (CLIP text: 512, MiniLM: 384)
    num_tokens: int = 49            # image tokens per frame (7 x 7 patches)
    state_dim: int = 7              # S = (x, y, z, roll, pitch, yaw, gripper opening)
    action_dim: int = 7             # A = (dx, dy, dz, droll, dpitch, dyaw, gripper command)
    primitive_tokens: int = 16      # text positions [0, 16) hold the primitive + target, the rest the instruction
    token_channels_from: int = 0    # the models read channels [N:] of each frozen token: 256 leaves SimCLIP's
    #                                 keypoint readout alone (84 channels) and hides its ViT features: an ablation
    state_frame_channels: int = 0   # > 0: the last N channels of the image tokens are frame-level (the same in all
    #                                 49; SimCLIP's keypoint locations and in-view probabilities, N = 42), and join
    #                                 S_{t-h+1..t} in the state MLP as they are: an ablation (README)
    privileged_target: bool = False  # the vector from the gripper to the current primitive's target, read from the
    #                                  simulator, joins each S_t: is perception the limit? (pivot_r.inputs.privileged)
    perceived_target: bool | None = False  # the same vector, perceived: the named object's SimCLIP keypoint mapped
    #   to the table, minus the gripper's state (pivot_r.inputs.perceived; needs SimCLIP tokens). *Which* object is
    #   named comes from the parser's primitive, so None gives it only to a model that reads the primitive (the cpu
    #   preset: PIVOT-R alone); True gives the parser's choice to any model (a control, privileged with `oracle`)
    perceived_objects: bool = False  # every catalogue object's perceived offset from the gripper and in-view
    #                                  probability join each S_t: the perception of perceived_target without its
    #                                  choice of target, for models that read no primitive (pivot_r.inputs.perceived).
    #                                  Measured: it left GR-1 below the paper's inputs (README, the screen)
    use_primitive: bool | None = None  # primitive in the prompt? None: the model's own default (PIVOT-R yes,
    #                                    the baselines no, as in the paper where only PIVOT-R has a parser)
    scene_residual: bool = True     # F_M' = O_t + change: "nothing moves" is the starting guess, not zeros
    action_prompt: bool = False     # PIVOT-R's action module also reads P_t by cross-attention (the paper's reads
    #                                 only F_M', the frames and the states): an ablation (README)
    waypoint_position: bool = False  # PIVOT-R only (the baselines ignore it): read from F_M' where the gripper will
    #                                  be at the waypoint; the action module gets that minus S_t's position as one
    #                                  more query token, and L adds its error (L_position): an ablation (README)
    scene_target: str = "features"  # PIVOT-R's F_M' predicts the waypoint's frozen "features" (the paper's design) or
    #                                 its "pixels" (the paper's video-decoder ablation, MAE-style: 8 x 8 patches of
    #                                 the frame at 56 px, pivot_r.dataset.pixels), which the action module then reads
    scene_weight: float = 1.0       # L = scene_weight * L_scene + L_act (the paper: 1)
    primitive_lag: int = 0          # training only: each sample's P_t names the primitive of a frame up to this many
    #                                 steps back (uniform), as a slow parser delivers it to the asynchronous
    #                                 executor, so the model must see in O_t and S_t that a primitive is done
    #                                 rather than wait for its text to change: an ablation (README)
    # ---- actions
    bins: int = 256                 # per action dimension (RT-1)
    bin_kind: str = "uniform"       # "uniform" width (RT-1) or "quantile" (equal mass per bin)
    label_sigma: float = 0.0        # > 0: Gaussian soft bin targets of this width in action units (HL-Gauss)
    # ---- optimisation (AdamW, linear warm-up then inverse-sqrt decay)
    lr: float = 3e-5
    weight_decay: float = 0.01
    warmup_steps: int = 2000
    batch_size: int = 64            # global: split across processes under torchrun
    steps: int = 100_000
    grad_clip: float = 1.0          # max gradient norm
    # ---- bookkeeping
    log_every: int = 10             # steps between metric rows
    eval_every: int = 2000          # steps between validation passes (and at the end)
    val_batches: int = 50           # batches of held-out demos per validation pass
    checkpoint_every: int = 2000    # steps between last.pt writes (and at the end)

    def __post_init__(self):
        self.validate()

    def validate(self) -> "ModelConfig":
        """Raise ValueError, naming the field and what it allows, for any value the models or the trainer cannot
        run with; return the config. The one place the values are checked: every ModelConfig (a preset, a preset
        changed by --set or --steps, a checkpoint's) is checked when made."""
        positive = ("scene_layers", "action_layers", "d_model", "heads", "history", "token_dim", "text_dim",
                    "num_tokens", "state_dim", "action_dim", "primitive_tokens", "bins", "warmup_steps",
                    "batch_size", "steps", "log_every", "eval_every", "val_batches", "checkpoint_every")
        for name in positive:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"ModelConfig.{name} must be a positive integer, not {v!r}")
        if self.d_model % self.heads:
            raise ValueError(f"ModelConfig.d_model ({self.d_model}) must be a multiple of heads ({self.heads})")
        if self.scene_target not in SCENE_TARGETS:
            raise ValueError(f"ModelConfig.scene_target {self.scene_target!r} is not one of: {', '.join(SCENE_TARGETS)}")
        if self.bin_kind not in BIN_KINDS:
            raise ValueError(f"ModelConfig.bin_kind {self.bin_kind!r} is not one of: {', '.join(BIN_KINDS)}")
        if self.bins < 2:
            raise ValueError(f"ModelConfig.bins must be at least 2, not {self.bins}")
        for name, low, high in (("dropout", 0.0, 0.9), ("ffn_mult", 1e-3, 64.0), ("lr", 1e-9, 1.0),
                                ("weight_decay", 0.0, 10.0), ("grad_clip", 1e-6, 1e6), ("scene_weight", 0.0, 1e3),
                                ("label_sigma", 0.0, 1.0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not low <= v <= high:
                raise ValueError(f"ModelConfig.{name} must be a number in [{low}, {high}], not {v!r}")
        for name, high in (("primitive_lag", 1000), ("state_frame_channels", self.token_dim),
                           ("token_channels_from", self.token_dim - 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= high:
                raise ValueError(f"ModelConfig.{name} must be an integer in [0, {high}] (token_dim {self.token_dim}), "
                                 f"not {v!r}")
        for name in ("use_primitive", "perceived_target"):
            if not (getattr(self, name) is None or isinstance(getattr(self, name), bool)):
                raise ValueError(f"ModelConfig.{name} must be None, True or False, not {getattr(self, name)!r}")
        for name in ("privileged_target", "perceived_objects", "action_prompt",
                     "waypoint_position", "scene_residual"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"ModelConfig.{name} must be True or False, not {getattr(self, name)!r}")
        if self.privileged_target and self.perceived_target:
            raise ValueError("ModelConfig: privileged_target and perceived_target are two versions of one input; "
                             "choose one")
        return self

    @property
    def token_width(self) -> int:
        """Channels of a frozen token that the models read."""
        return self.token_dim - self.token_channels_from

    @property
    def target_channels(self) -> int:
        """Channels per step of the gripper-to-target vector (privileged or perceived) beside S_t."""
        return 3 if self.privileged_target or self.perceived_target else 0

    @property
    def localises(self) -> bool:
        """Does the model map SimCLIP keypoints to table positions (and so carry the localiser's maps)?"""
        return bool(self.perceived_target or self.perceived_objects)

    @property
    def ffn_hidden(self) -> int:
        return max(1, int(round(self.ffn_mult * self.d_model)))

    def to_dict(self) -> dict:
        """Plain types only, as stored in checkpoints (torch.load(weights_only=True) reads them back)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "ModelConfig":
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown ModelConfig fields {unknown}; known: {', '.join(sorted(known))}")
        return cls(**d)

    def override(self, **changes) -> "ModelConfig":
        """A copy with the given fields changed (None values are ignored: 'not given on the command line')."""
        return replace(self, **{k: v for k, v in changes.items() if v is not None})


PAPER = ModelConfig()

# Sized on this project's 2-core CPU (README: the measurement): 4 models x 5000 steps x 64 samples train in
# about an hour on ~65 k frames, about 5 epochs each. No dropout: at 5 epochs these models underfit rather
# than overfit, and dropout costs a tenth of a CPU training step.
# One-hot bin targets, as RT-1 and the paper. Soft ones (--set label_sigma=0.02) helped PIVOT-R learn one skill
# from 800 demos, but did not change the full run's four models beyond noise (README, "Soft bin targets").
# Two declared deviations from the paper's inputs, each chosen by an ablation (docs/lab_notebook.md, "The cpu
# preset's two deviations"); --set perceived_target=false --set primitive_lag=0 gives the paper's inputs back:
#  - perceived_target: PIVOT-R, the one model that reads the parser's primitive, also reads where that primitive's
#    target is, from SimCLIP's own keypoint of it (None: only a model that reads the primitive). On the paper's
#    inputs alone the four models picked in 1 of 112 held-out episodes and moved near in 0 of 96: an encoder
#    pretrained for 30 CPU minutes is no web-scale CLIP. The baselines read images, states and the instruction, as
#    in the paper: the target's identity comes from the parser, and the parser's plan is PIVOT-R's, not theirs.
#  - primitive_lag=10: trained on primitive texts up to 1 s stale, PIVOT-R no longer waits at a finished primitive
#    for its text to change (at test time it changes only once the primitive is done). Training only.
CPU = ModelConfig(
    scene_layers=4, action_layers=2, d_model=128, heads=4, ffn_mult=2.0, dropout=0.0, history=3,
    token_dim=340, text_dim=384,    # SimCLIP tokens (256 ViT + 6 keypoint channels x 14 keypoints) and MiniLM tokens
    perceived_target=None, primitive_lag=10,
    lr=5e-4, weight_decay=0.01, warmup_steps=300, batch_size=64, steps=5000,
    log_every=10, eval_every=500, val_batches=20, checkpoint_every=250,
)

SMOKE = ModelConfig(
    scene_layers=1, action_layers=1, d_model=32, heads=2, ffn_mult=2.0, dropout=0.1, history=3,
    token_dim=340, text_dim=384,
    lr=1e-3, weight_decay=0.0, warmup_steps=5, batch_size=16, steps=30,
    log_every=1, eval_every=10, val_batches=2, checkpoint_every=10,
)

PRESETS: dict[str, ModelConfig] = {"paper": PAPER, "cpu": CPU, "smoke": SMOKE}


def get_preset(name: str) -> ModelConfig:
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of: {', '.join(PRESETS)}")
    return PRESETS[name]
