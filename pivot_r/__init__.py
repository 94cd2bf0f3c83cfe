"""pivot_r: a notebook-first reproduction of PIVOT-R (NeurIPS 2024) on MiniWave, a MuJoCo task suite."""
from __future__ import annotations

import os

# MuJoCo picks its GL backend when it is first imported, so this must run before any `import mujoco`.
# EGL renders offscreen on machines without a display (Mesa llvmpipe on CPU); a user's choice wins.
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

__version__ = "0.1.0"


def _register() -> None:
    import gymnasium

    if "pivot_r/MiniWave-v0" not in gymnasium.registry:
        gymnasium.register(id="pivot_r/MiniWave-v0", entry_point="pivot_r.sim.env:MiniWaveEnv")


_register()
