"""Where the fingertips go to hold an object: shared by the expert and by `place`'s starting grasp."""
from __future__ import annotations

import numpy as np

from pivot_r.sim.objects import ObjectSpec

PALM_ABOVE_PADS = 0.085   # the palm sits this far above the fingertip pads (the `grip` site)
PAD_CLEARANCE = 0.018     # lowest pad height that keeps the fingertips off the table


def grasp_height(spec: ObjectSpec) -> float:
    """Pad height for a top-down grasp: mid-height, but high enough on tall objects that the palm stays
    1.5 cm above their top, and never so low that the fingertips touch the table."""
    h = spec.height
    return float(max(PAD_CLEARANCE, 0.5 * h, h - PALM_ABOVE_PADS + 0.015))


def nearest_yaw(yaw: float, current_yaw: float) -> float:
    """The two-finger gripper is symmetric under a half turn: of yaw + k*pi, the one the wrist reaches
    with the least turning from `current_yaw`."""
    return float(current_yaw + (yaw - current_yaw + np.pi / 2) % np.pi - np.pi / 2)


def grasp_yaw(spec: ObjectSpec, object_yaw: float, current_yaw: float) -> float:
    """Gripper yaw for a grasp: fingers across a box's faces (or away from a mug's handle)."""
    if spec.shape == "box":
        # the fingers close along the gripper's y axis; span the box's shorter side
        return nearest_yaw(object_yaw + (0.0 if spec.half_size[1] <= spec.half_size[0] else np.pi / 2), current_yaw)
    if spec.handle:  # handle on the mug's local +y: close the fingers along local x, clear of it
        return nearest_yaw(object_yaw + np.pi / 2, current_yaw)
    return float(current_yaw)
