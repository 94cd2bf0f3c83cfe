"""open_clip ViT-B-32 as a frozen image encoder: its 49 patch tokens (768-d) at 224 px.

Weights come from a local file (`openclip:ViT-B-32:/path/to/weights.bin`) or from open_clip's cache for a
pretrained tag (`openclip:ViT-B-32:laion2b_s34b_b79k`), looked up with the Hugging Face hub offline, so a
missing file fails at once instead of starting a download. `openclip:ViT-B-32:random` is a random init
(seed 0), the baseline every probe reports beside the real thing.
"""
from __future__ import annotations

import os
from pathlib import Path

import open_clip
import torch

from pivot_r.encoders.base import GRID, ImageEncoder, quiet_logging, sha256_file, to_input

ARCHES = ("ViT-B-32",)  # 49 tokens at 224 px; other open_clip models have other grids


def check_arch(arch: str) -> str:
    if arch not in ARCHES:
        raise ValueError(f"unsupported open_clip architecture {arch!r}; choose one of: {', '.join(ARCHES)} "
                         f"(the policies expect {GRID}x{GRID} patch tokens)")
    return arch


def cached_weights(arch: str, tag: str) -> Path | None:
    """The file of an open_clip pretrained tag if a cache already holds it (the Hugging Face hub cache or
    open_clip's own ~/.cache/clip for URL weights), else None. Nothing is ever downloaded."""
    from open_clip.pretrained import get_pretrained_cfg

    cfg = get_pretrained_cfg(arch, tag)
    if cfg.get("hf_hub"):
        from huggingface_hub import try_to_load_from_cache

        repo, filename = os.path.split(cfg["hf_hub"])
        filename = filename or "open_clip_pytorch_model.bin"
        for name in (filename.rsplit(".", 1)[0] + ".safetensors", filename):
            found = try_to_load_from_cache(repo, name)
            if isinstance(found, str) and Path(found).is_file():
                return Path(found)
    if cfg.get("url"):
        found = Path("~/.cache/clip").expanduser() / os.path.basename(cfg["url"])
        if found.is_file():
            return found
    return None


def resolve_weights(arch: str, where: str) -> Path:
    """A local weights file for `where`: a path, or a pretrained tag already in a cache."""
    path = Path(where).expanduser()
    if path.is_file():
        return path
    tags = open_clip.list_pretrained_tags_by_model(arch)
    if where not in tags:
        raise FileNotFoundError(f"{where!r} is neither a weights file nor an open_clip pretrained tag of {arch} "
                                f"(tags: {', '.join(tags)})")
    found = cached_weights(arch, where)
    if found is None:
        raise FileNotFoundError(f"open_clip weights {arch}/{where} are not in the local cache, and this project "
                                "does not download: pass the path of a weights file instead")
    return found


def create_clip(arch: str, where: str, seed: int = 0) -> tuple[torch.nn.Module, str]:
    """(open_clip CLIP model, checkpoint id) for a weights file / cached tag, or "random"."""
    check_arch(arch)
    if where == "random":
        with torch.random.fork_rng(devices=[]), quiet_logging():  # open_clip warns about the random init
            torch.manual_seed(seed)
            model = open_clip.create_model(arch, pretrained=None)
        return model, f"random:{seed}"
    path = resolve_weights(arch, where)
    return open_clip.create_model(arch, pretrained=str(path)), sha256_file(path)


class OpenCLIPEncoder(ImageEncoder):
    """Frozen ViT patch tokens after the final LayerNorm (before the pooled projection)."""

    def __init__(self, model: torch.nn.Module, name: str, checkpoint: str):
        visual = model.visual
        super().__init__(name, checkpoint, visual.transformer.width)
        visual.output_tokens = True
        self.visual = visual
        self.image_size = int(visual.image_size[0])
        cfg = visual.preprocess_cfg if hasattr(visual, "preprocess_cfg") else {}
        mean = cfg.get("mean", open_clip.OPENAI_DATASET_MEAN)
        std = cfg.get("std", open_clip.OPENAI_DATASET_STD)
        self.register_buffer("mean", torch.tensor(mean).view(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor(std).view(1, 3, 1, 1))
        self.freeze()

    def tokens(self, rgb: torch.Tensor) -> torch.Tensor:
        x = (to_input(rgb, self.image_size) - self.mean) / self.std
        _, tokens = self.visual(x)
        return tokens


def make_openclip_encoder(spec: str, arch: str, where: str, device="cpu") -> OpenCLIPEncoder:
    model, checkpoint = create_clip(arch, where)
    return OpenCLIPEncoder(model, spec, checkpoint).to(device)
