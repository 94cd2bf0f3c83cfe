"""What every frozen image encoder shares: uint8 frames in, (B, 49, d) float32 tokens out.

An encoder resizes and normalises its input itself, so callers (the feature cache, the policy runner, the
probe) hand it raw policy-camera frames of any size. It is frozen for good: `train()` keeps it in eval mode
and no parameter asks for gradients, so a policy built on top can never fine-tune it by accident.
"""
from __future__ import annotations

import hashlib
import logging
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

GRID = 7                      # 7 x 7 = 49 patch tokens, as ViT-B/32 at 224 px
NUM_TOKENS = GRID * GRID


def sha256_file(path: str | Path, chunk: int = 1 << 20) -> str:
    """Hex digest of a weights file: what an encoder's `checkpoint` attribute names."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


@contextmanager
def quiet_logging(level: int = logging.ERROR):
    """Silence the root logger for a moment (open_clip logs a warning for every randomly initialised model)."""
    root = logging.getLogger()
    saved = root.level
    root.setLevel(max(saved, level))
    try:
        yield
    finally:
        root.setLevel(saved)


def check_frames(rgb: torch.Tensor) -> None:
    if not isinstance(rgb, torch.Tensor) or rgb.dtype != torch.uint8 or rgb.ndim != 4 or rgb.shape[-1] != 3:
        what = f"{rgb.dtype} {tuple(rgb.shape)}" if isinstance(rgb, torch.Tensor) else type(rgb).__name__
        raise ValueError(f"an image encoder takes torch.uint8 frames of shape (B, H, W, 3), not {what}")


def to_input(rgb: torch.Tensor, size: int) -> torch.Tensor:
    """(B, H, W, 3) uint8 -> (B, 3, size, size) float in [0, 1]. Antialiased bilinear resizing, so a 224-px
    frame shrunk to 112 px averages its pixels instead of skipping every other one."""
    x = rgb.permute(0, 3, 1, 2).float().div_(255.0)
    if x.shape[-2:] != (size, size):
        x = F.interpolate(x, size=(size, size), mode="bilinear", antialias=True, align_corners=False)
    return x


def resize_uint8(rgb: np.ndarray, size: int, batch: int = 256) -> np.ndarray:
    """Frames (N, H, W, 3) uint8 resized as `to_input` does, back to uint8 (for frame banks kept in memory)."""
    if rgb.shape[1:3] == (size, size):
        return rgb
    out = np.empty((len(rgb), size, size, 3), np.uint8)
    for i in range(0, len(rgb), batch):
        x = to_input(torch.from_numpy(np.ascontiguousarray(rgb[i:i + batch])), size)
        out[i:i + batch] = x.mul_(255.0).round_().clamp_(0, 255).byte().permute(0, 2, 3, 1).numpy()
    return out


class ImageEncoder(torch.nn.Module):
    """Base of the frozen image encoders. Subclasses set `dim` and implement `tokens(rgb)`."""

    num_tokens: int = NUM_TOKENS

    def __init__(self, name: str, checkpoint: str, dim: int):
        super().__init__()
        self.name, self.checkpoint, self.dim = name, checkpoint, int(dim)

    def freeze(self) -> "ImageEncoder":
        for p in self.parameters():
            p.requires_grad_(False)
        return super().train(False)

    def train(self, mode: bool = True) -> "ImageEncoder":
        return super().train(False)  # frozen: dropout and the like stay off whatever a caller asks

    def tokens(self, rgb: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def forward(self, rgb: torch.Tensor) -> torch.Tensor:
        check_frames(rgb)
        with torch.no_grad():
            out = self.tokens(rgb.to(self.device))
        if out.shape[1:] != (self.num_tokens, self.dim):
            raise RuntimeError(f"{self.name}: produced tokens of shape {tuple(out.shape)}, "
                               f"expected (B, {self.num_tokens}, {self.dim})")
        return out.float()

    @property
    def device(self) -> torch.device:
        return next(self.parameters()).device

    def encode_numpy(self, rgb: np.ndarray, batch_size: int = 64) -> np.ndarray:
        """(B, H, W, 3) uint8 array -> (B, num_tokens, dim) float32 array, in batches."""
        rgb = np.asarray(rgb)
        if rgb.dtype != np.uint8 or rgb.ndim != 4 or rgb.shape[-1] != 3:
            raise ValueError(f"encode_numpy takes uint8 frames of shape (B, H, W, 3), not {rgb.dtype} {rgb.shape}")
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, not {batch_size}")
        out = np.empty((len(rgb), self.num_tokens, self.dim), np.float32)
        for i in range(0, len(rgb), batch_size):
            out[i:i + batch_size] = self(torch.from_numpy(np.ascontiguousarray(rgb[i:i + batch_size]))).cpu().numpy()
        return out

    def extra_repr(self) -> str:
        return f"name={self.name!r}, checkpoint={self.checkpoint[:16]!r}, tokens={self.num_tokens}x{self.dim}"
