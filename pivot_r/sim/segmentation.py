"""Segmentation renders: which geom each pixel of a camera shows, and how much of an object is visible.

They measure what the policy camera shows (`pivot_r.experiments.observability`) and label frame banks with
per-patch object coverage (`pivot_r.encoders.frames`).
"""
from __future__ import annotations

import mujoco
import numpy as np

from pivot_r.sim import gl


class Segmenter:
    """Segmentation renders of one env camera, with the env's own policy scene options."""

    def __init__(self, env, camera: str = "policy"):
        self.env, self.camera = env, camera
        s = env.cfg.image_size
        self.renderer = gl.renderer(env.model, s, s)
        self.renderer.enable_segmentation_rendering()
        self.option = env.policy_scene_option()

    def geom_ids(self, option: mujoco.MjvOption | None = None) -> np.ndarray:
        """(H, W) geom id per pixel, -1 where no geom is drawn."""
        self.renderer.update_scene(self.env.data, camera=self.camera, scene_option=option or self.option)
        seg = self.renderer.render()
        ids = seg[..., 0].astype(np.int64)
        ids[seg[..., 1] != int(mujoco.mjtObj.mjOBJ_GEOM)] = -1
        return ids

    def alone(self, geoms: list[int]) -> np.ndarray:
        """Pixels `geoms` cover with nothing else drawn: they are moved to geom group 5 for one render."""
        m = self.env.model
        saved = m.geom_group[geoms].copy()
        m.geom_group[geoms] = 5
        opt = mujoco.MjvOption()
        opt.geomgroup[:] = [0, 0, 0, 0, 0, 1]
        try:
            return np.isin(self.geom_ids(opt), geoms)
        finally:
            m.geom_group[geoms] = saved

    def visible_fraction(self, geoms: list[int]) -> float:
        """Share of the pixels `geoms` would cover unoccluded that they do cover (nan if off-screen)."""
        full = self.alone(geoms).sum()
        if full == 0:
            return float("nan")
        return float(np.isin(self.geom_ids(), geoms).sum() / full)

    def close(self) -> None:
        self.renderer.close()


def object_geoms(env, name: str) -> list[int]:
    """Geoms of a catalogue object, or of the door (panel, post and handle bar) for the door skills."""
    m = env.model
    if name == "door":
        return [m.geom(g).id for g in ("door_panel", "door_standoff", "door_handle")]
    body = env.object_body_id(name)
    return [g for g in range(m.ngeom) if m.geom_bodyid[g] == body]
