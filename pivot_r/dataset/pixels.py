"""Pixel targets for the `pixel_decoder` ablation: the waypoint frame as 49 patches of raw pixels.

The paper's "video decoder" variant (its ablation table; MAE-style) asks the scene module for the waypoint image
instead of its features. Here the frame is averaged down to 56 x 56 and cut into the same 7 x 7 grid as the image
tokens, so each of the scene module's 49 queries predicts its own 8 x 8 x 3 patch: 192 values.
"""
from __future__ import annotations

import numpy as np

PIXEL_SIZE = 56                       # the target image is PIXEL_SIZE x PIXEL_SIZE
GRID = 7                              # patches per side: the image tokens' grid
PATCH = PIXEL_SIZE // GRID            # 8 pixels per patch side
PATCH_VALUES = PATCH * PATCH * 3      # 192 values per patch


def _area_mean(x: np.ndarray, axis: int) -> np.ndarray:
    """x averaged down to PIXEL_SIZE along `axis` over bins of whole pixels (4 px each from 224, 1 or 2 from 96)."""
    edges = np.arange(PIXEL_SIZE + 1) * x.shape[axis] // PIXEL_SIZE
    counts = np.diff(edges).reshape([-1 if a == axis else 1 for a in range(x.ndim)])
    return np.add.reduceat(x, edges[:-1], axis=axis) / counts


def patchify(rgb: np.ndarray) -> np.ndarray:
    """(n, H, W, 3) uint8 frames, H and W at least 56 -> (n, 49, 192) uint8 patches of the frames averaged down to
    56 x 56."""
    rgb = np.asarray(rgb)
    if rgb.ndim != 4 or rgb.shape[-1] != 3 or min(rgb.shape[1:3]) < PIXEL_SIZE:
        raise ValueError(f"patchify takes (n, H, W, 3) frames of at least {PIXEL_SIZE} px, not {rgb.shape}")
    n = len(rgb)
    small = _area_mean(_area_mean(rgb.astype(np.float32), 1), 2)
    patches = small.reshape(n, GRID, PATCH, GRID, PATCH, 3).transpose(0, 1, 3, 2, 4, 5)
    return np.rint(patches.reshape(n, GRID * GRID, PATCH_VALUES)).astype(np.uint8)


class PixelFrames:
    """A frame source (`read(demo, indices)`) of pixel patches over one of raw frames (`HDF5Frames`)."""

    def __init__(self, source):
        self.source = source

    def read(self, demo, indices) -> np.ndarray:
        return patchify(self.source.read(demo, indices))
