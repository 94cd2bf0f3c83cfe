"""The pixel-decoder ablation's targets: frames averaged down to 56 px and cut into the image tokens' 7 x 7 grid."""
import numpy as np
import pytest

from pivot_r.dataset.pixels import PATCH_VALUES, PixelFrames, patchify


def test_patches_are_the_area_average_in_the_token_grid_order():
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, (2, 224, 224, 3), dtype=np.uint8)
    patches = patchify(frames)
    assert patches.shape == (2, 49, PATCH_VALUES) and patches.dtype == np.uint8
    small = frames.reshape(2, 56, 4, 56, 4, 3).mean((2, 4))
    # patch 9 is row 1, column 2 of the grid: pixels [8:16, 16:24] of the 56 px image
    assert np.abs(patches[1, 9].reshape(8, 8, 3) - small[1, 8:16, 16:24]).max() <= 0.5
    flat = np.full((1, 96, 96, 3), 77, np.uint8)   # 96 px bins are 1 or 2 pixels wide: a flat frame stays flat
    assert (patchify(flat) == 77).all()


def test_a_frame_below_56_px_or_not_rgb_is_refused():
    for bad in (np.zeros((1, 32, 32, 3), np.uint8), np.zeros((1, 64, 64), np.uint8)):
        with pytest.raises(ValueError, match="patchify takes"):
            patchify(bad)


def test_pixel_frames_wrap_any_frame_source():
    class Source:
        def read(self, demo, indices):
            return np.stack([np.full((64, 64, 3), i, np.uint8) for i in indices])

    out = PixelFrames(Source()).read("demo_0", [3, 5])
    assert out.shape == (2, 49, PATCH_VALUES) and (out[0] == 3).all() and (out[1] == 5).all()
