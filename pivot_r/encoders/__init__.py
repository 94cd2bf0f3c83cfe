"""Frozen encoders (docs/design.md §4): images -> 49 patch tokens, texts -> token features and a mask.

    make_image_encoder("simclip")                         SimCLIP, data/checkpoints/simclip.pt (the offline default)
    make_image_encoder("simclip:/path/to/simclip.pt")     another SimCLIP checkpoint
    make_image_encoder("simclip:random")                  SimCLIP at random init (seed 0; "simclip:random:3" for seed 3)
    make_image_encoder("openclip:ViT-B-32:/path/or/tag")  open_clip ViT-B-32 with real weights (local file or cache)
    make_image_encoder("openclip:ViT-B-32:random")        ViT-B-32 at random init
    make_text_encoder("minilm")                           bundled all-MiniLM-L6-v2 (384-d)
    make_text_encoder("openclip-text:ViT-B-32:/path")     CLIP's text tower (512-d)

Every encoder is a frozen `torch.nn.Module` with `name` (its spec) and `checkpoint` (sha256 of its weights file,
or "random:<seed>"), which the feature cache and policy checkpoints record. See `cache.py` for the feature
cache, `pretrain.py` for SimCLIP's pretraining and `probe.py` for the position probe.
"""
from __future__ import annotations

from pivot_r.encoders.base import NUM_TOKENS, ImageEncoder
from pivot_r.encoders.text import TextEncoder

IMAGE_KINDS = ("simclip", "simclip:<checkpoint.pt | random[:seed]>", "openclip:ViT-B-32:<weights file | tag | random>")
TEXT_KINDS = ("minilm", "openclip-text:ViT-B-32:<weights file | tag>")


def make_image_encoder(spec: str, device="cpu") -> ImageEncoder:
    if not isinstance(spec, str) or not spec:
        raise ValueError(f"an image encoder spec is a string, one of: {', '.join(IMAGE_KINDS)} (got {spec!r})")
    kind, _, rest = spec.partition(":")
    if kind == "simclip":
        from pivot_r.encoders.simclip import make_simclip_encoder

        return make_simclip_encoder(spec, rest or None, device)
    if kind == "openclip":
        arch, where = _arch_and_weights(spec, rest,
                                        "open_clip image encoders are named openclip:<arch>:<weights | tag | random>")
        from pivot_r.encoders.openclip import make_openclip_encoder

        return make_openclip_encoder(spec, arch, where, device)
    raise ValueError(f"unknown image encoder {spec!r}; choose one of: {', '.join(IMAGE_KINDS)}")


def _arch_and_weights(spec: str, rest: str, form: str) -> tuple[str, str]:
    """'<arch>:<weights>' of an open_clip spec, both required."""
    arch, _, where = rest.partition(":")
    if not arch or not where:
        raise ValueError(f"{form}, not {spec!r}")
    return arch, where


def make_text_encoder(spec: str = "minilm", device="cpu") -> TextEncoder:
    if spec == "minilm":
        from pivot_r.encoders.text import MiniLMTextEncoder

        return MiniLMTextEncoder(spec, device=device)
    kind, _, rest = spec.partition(":") if isinstance(spec, str) else ("", "", "")
    if kind == "openclip-text":
        arch, where = _arch_and_weights(spec, rest, "CLIP text encoders are named openclip-text:<arch>:<weights | tag>")
        from pivot_r.encoders.text import OpenCLIPTextEncoder

        return OpenCLIPTextEncoder(spec, arch, where, device)
    raise ValueError(f"unknown text encoder {spec!r}; choose one of: {', '.join(TEXT_KINDS)}")


__all__ = ["ImageEncoder", "TextEncoder", "NUM_TOKENS", "make_image_encoder", "make_text_encoder"]
