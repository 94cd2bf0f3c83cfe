"""The policies: PIVOT-R's scene + action modules and the three baselines, behind one constructor.

    from pivot_r.models import make_model
    from pivot_r.models.config import PRESETS
    model = make_model("pivot_r", PRESETS["cpu"], token_dim=340, text_dim=384)  # SimCLIP, MiniLM widths
    out = model(batch)              # {"loss", "loss_act", "loss_scene"}
    action = model.act(batch)       # (B, 7) in [-1, 1]
"""
from __future__ import annotations

from dataclasses import replace

from pivot_r.models.base import Policy
from pivot_r.models.baselines import BCZ, GR1, RT1
from pivot_r.models.config import PRESETS, ModelConfig, get_preset
from pivot_r.models.pivot_r import PIVOTR
from pivot_r.models.tokenizer import ActionTokenizer

MODELS: dict[str, type[Policy]] = {"pivot_r": PIVOTR, "rt1": RT1, "bcz": BCZ, "gr1": GR1}


def model_class(name: str) -> type[Policy]:
    if name not in MODELS:
        raise ValueError(f"unknown model {name!r}; choose one of: {', '.join(MODELS)}")
    return MODELS[name]


def resolve_config(name: str, preset: ModelConfig, token_dim: int, text_dim: int) -> ModelConfig:
    """The config a model is actually built with: the encoders' widths, the model's prompt default, and the perceived
    target where the preset leaves it to the prompt (None: a model reads the parser's choice of target only if it
    reads the parser's primitive) filled in."""
    cls = model_class(name)
    use_primitive = cls.default_use_primitive if preset.use_primitive is None else preset.use_primitive
    perceived = use_primitive if preset.perceived_target is None else preset.perceived_target
    return replace(preset, token_dim=int(token_dim), text_dim=int(text_dim), use_primitive=use_primitive,
                   perceived_target=perceived)


def make_model(name: str, preset: ModelConfig, token_dim: int, text_dim: int) -> Policy:
    if not isinstance(preset, ModelConfig):
        raise ValueError(f"preset must be a ModelConfig (see pivot_r.models.config.PRESETS), not {type(preset).__name__}")
    return model_class(name)(resolve_config(name, preset, token_dim, text_dim))


__all__ = ["MODELS", "PRESETS", "ModelConfig", "Policy", "ActionTokenizer", "make_model", "model_class",
           "resolve_config", "get_preset", "PIVOTR", "RT1", "BCZ", "GR1"]
