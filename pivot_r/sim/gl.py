"""Offscreen MuJoCo renderers, made one way for the whole package.

On CPU machines MuJoCo's EGL (and OSMesa) backend draws with Mesa's llvmpipe, which links LLVM. Triton (a torch
dependency, pulled in lazily by `torch._dynamo`, e.g. when transformers loads a model) links its own LLVM; importing
it *after* a llvmpipe context exists crashes the process (segmentation fault), importing it before is fine. So when
Triton is installed it is imported before the first renderer is made.
"""
from __future__ import annotations

import importlib.util
import os

import mujoco

_prepared = False


def _prepare() -> None:
    global _prepared
    if not _prepared and os.environ.get("MUJOCO_GL", "egl") in ("egl", "osmesa"):
        if importlib.util.find_spec("triton") is not None:
            import triton  # noqa: F401  (its LLVM first; see the module docstring)
    _prepared = True


def renderer(model: mujoco.MjModel, height: int, width: int) -> mujoco.Renderer:
    _prepare()
    return mujoco.Renderer(model, height, width)
