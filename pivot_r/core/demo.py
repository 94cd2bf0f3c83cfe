"""One expert demonstration as the expert records it and the dataset stores it."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pivot_r.core import primitives as prims


@dataclass
class Demo:
    """One demonstration: T actions, T+1 observations (the last is after the last action)."""
    rgb: np.ndarray              # (T+1, H, W, 3) uint8
    state: np.ndarray            # (T+1, 7) float32
    actions: np.ndarray          # (T, 7) float32, the clean expert actions
    primitive: np.ndarray        # (T,) int: index into `plan` of the primitive producing each action
    plan: list[prims.Primitive]
    qpos: np.ndarray             # (T+1, nq) float64 simulator positions: replays, the MeshCat viewer
    light: np.ndarray            # (T+1, 4) float32 key light: diffuse intensity, direction (x, y, z)
    success: bool
    info: dict = field(default_factory=dict)

    @property
    def length(self) -> int:
        return len(self.actions)
