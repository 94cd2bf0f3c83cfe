"""The `perceived` parser: the `grounded` grammar over objects the robot sees, not the simulator's object list.

`grounded` reads `info["objects"]`, every object's true name and position: perfect perception. This parser
builds its own list from the policy camera's image alone, with the frozen image encoder that the policies use:

  * *which* catalogue objects are in view: SimCLIP's keypoint head (one of its dense heads, trained on the
    simulator's masks) gives each catalogue object a probability of being in view; an object at
    `in_view >= IN_VIEW` is listed. What the catalogue knows of an object of that name (its category, colour,
    shape and size) comes with it, as a detector's class list does;
  * *where* they are: the head's expected image location of each listed object, taken to a table position by
    the localiser's maps (`pivot_r.inputs.maps`, fitted on the training demos).

Everything else is `grounded`'s: the reading of the instruction, the grounding of its noun phrases on this
list, and the progress tracker, which also reads the perceived positions each step. It never reads `info`, nor
the `objects` of the observation it is handed (the env's list): with pixels, the robot state and the text, it
is the one parser that needs nothing privileged.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from pivot_r.vlm.base import Observation, Parse
from pivot_r.vlm.grounded import GroundedParser

IN_VIEW = 0.5   # the keypoint head's in-view probability above which an object is listed


class PerceivedParser(GroundedParser):
    """`grounded` on the objects SimCLIP sees. `encoder`: an image encoder spec (default: the project's
    SimCLIP); `maps`: its localiser maps file (default: beside the encoder's checkpoint)."""

    name = "perceived"
    privileged = False
    reads = (("instruction", "the episode's instruction", False),
             ("image", "the policy camera, through the frozen image encoder and its localiser maps", False),
             ("state", "proprioception: the end effector's pose and gripper opening", False))

    def __init__(self, encoder: str = "simclip", maps: str | None = None, in_view: float = IN_VIEW):
        import torch

        from pivot_r.encoders import make_image_encoder
        from pivot_r.inputs import maps as localiser_maps

        super().__init__()
        self.encoder = make_image_encoder(encoder)
        self.coef = torch.from_numpy(localiser_maps.load(maps or localiser_maps.default_path(self.encoder),
                                                          self.encoder))
        self.in_view = float(in_view)

    def see(self, rgb: np.ndarray) -> list[dict]:
        """The catalogue objects in view of one (H, W, 3) uint8 frame: name, category, colour, shape and
        perceived position (world metres), with `in_view`, the probability the head gave it."""
        import torch

        from pivot_r.encoders.frames import KEYPOINTS, OBJECTS
        from pivot_r.inputs.perceived import frame_keypoints, locate
        from pivot_r.sim import objects as catalogue

        if rgb is None:
            raise ValueError("the perceived parser needs the policy camera's image (obs.rgb)")
        n = len(OBJECTS)
        with torch.inference_mode():
            tokens = self.encoder(torch.from_numpy(np.ascontiguousarray(rgb)[None]))
            frame = frame_keypoints(tokens[:, None])[0, 0]
            uv, seen = frame[:2 * n].view(n, 1, 2), frame[2 * len(KEYPOINTS):2 * len(KEYPOINTS) + n]
            xyz = locate(uv, torch.arange(n), self.coef)[:, 0].numpy().astype(float)
        out = []
        for k in np.flatnonzero(seen.numpy() >= self.in_view):
            spec = catalogue.BY_NAME[OBJECTS[k]]
            out.append({"name": spec.name, "category": spec.category, "color": spec.color, "shape": spec.shape,
                        "position": xyz[k].tolist(), "in_view": round(float(seen[k]), 3)})
        return out

    def parse(self, obs: Observation) -> Parse:
        return super().parse(replace(obs, objects=self.see(obs.rgb)))


__all__ = ["PerceivedParser", "IN_VIEW"]
