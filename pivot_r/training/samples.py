"""The training samples of a demonstration dataset: (history, state, prompt, action, waypoint frame) samples.

Frames come through a swappable source (`pivot_r.dataset.frame_source.HDF5Frames` by default; cached encoder
features plug in the same way), and everything is validated by `pivot_r.dataset.hdf5` as it is read.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import torch.utils.data

from pivot_r.dataset import waypoints as wp
from pivot_r.dataset.frame_source import HDF5Frames
from pivot_r.dataset.hdf5 import DatasetError, _names, _open, read_demo
from pivot_r.inputs import privileged


class WaypointDataset(torch.utils.data.Dataset):
    """Samples (O_{t-h+1..t}, S_{t-h+1..t}, instruction, primitive text, A_t, M_t) for one waypoint policy.

    `demo_split` picks the demos: "train", "valid" (the file's masks) or None for all. (The instruction
    phrasing, "train" or "test" templates, is a property of how the data was collected, not chosen here.)
    `history` frames are padded at the start of a demo by repeating frame 0. Images stay uint8 HxWx3;
    encoders do their own normalisation. Everything but the frames is read and validated once, here;
    frames come from `frames` (default: `HDF5Frames` over this file), any object with
    `read(demo_name, indices) -> array` whose first axis follows `indices`.
    `privileged_target` adds "target_offset" (h, 3): the vector from the gripper to the current primitive's
    target at each history step, from the stored qpos (`pivot_r.inputs.privileged`; an ablation input).
    `waypoint_pixels`, a frame source too (`pivot_r.dataset.pixels.PixelFrames`), adds "waypoint_pixels" (49, 192):
    M_t's pixel patches, the scene target of the pixel-decoder ablation.
    """

    def __init__(self, path: str | Path, waypoints: str = "pac+rsc", history: int = 3,
                 demo_split: str | None = "train", frames=None, privileged_target: bool = False,
                 waypoint_pixels=None):
        if waypoints not in wp.POLICIES:
            raise ValueError(f"unknown waypoint policy {waypoints!r}; choose one of: {', '.join(wp.POLICIES)}")
        if isinstance(history, bool) or not isinstance(history, int) or history < 1:
            raise ValueError(f"history must be an integer >= 1, not {history!r}")
        self.path, self.policy, self.history, self.demo_split = Path(path), waypoints, history, demo_split
        self.privileged_target, self.waypoint_pixels = privileged_target, waypoint_pixels
        self.index: list[tuple[str, int]] = []
        self.meta: dict[str, dict] = {}
        crc32 = {}
        env = privileged.kinematics_env() if privileged_target else None
        with _open(self.path) as (f, info):
            self.content_id = info.content_id
            for name in _names(info, demo_split):
                d = read_demo(self.path, f, name, info)
                attrs = d["attrs"]
                self.meta[name] = {
                    "instruction": str(attrs["instruction"]),
                    "level": int(attrs["level"]),
                    "skill": str(attrs["skill"]),
                    "plan_text": [p.text for p in d["plan"]],
                    "primitive": d["primitive"].astype(np.int64),
                    "waypoints": d[f"waypoints/{waypoints}"].astype(np.int64),
                    "state": d["obs/state"],
                    "actions": d["actions"],
                }
                if env is not None:
                    _, self.meta[name]["target_offset"] = privileged.demo_targets(
                        env, d["states"], [p.target for p in d["plan"]], self.meta[name]["primitive"], range(d["T"]))
                crc32[name] = d["obs/rgb_crc32"]
                self.index.extend((name, t) for t in range(d["T"]))
        if env is not None:
            env.close()
        self.frames = frames if frames is not None else HDF5Frames(self.path, self.content_id, crc32)

    def __len__(self) -> int:
        return len(self.index)

    def primitive_at(self, name: str, t: int) -> str:
        """The text of demo `name`'s current primitive at frame t (frame 0's before the demo starts)."""
        meta = self.meta[name]
        return meta["plan_text"][meta["primitive"][max(t, 0)]]

    def __getitem__(self, i: int) -> dict:
        name, t = self.index[i]
        meta = self.meta[name]
        history = np.clip(np.arange(t - self.history + 1, t + 1), 0, None).astype(np.int64)
        m = int(meta["waypoints"][t])
        frames = np.asarray(self.frames.read(name, np.concatenate([history, [m]])))
        if len(frames) != self.history + 1:
            raise DatasetError(f"{self.path}: {name}: frame source returned {len(frames)} frames, "
                               f"expected {self.history + 1}")
        return {
            "rgb": torch.from_numpy(np.ascontiguousarray(frames[:-1])),                 # (h, H, W, 3) uint8
            "state": torch.from_numpy(np.ascontiguousarray(meta["state"][history])),    # (h, 7)
            "history_index": torch.from_numpy(history),                                 # (h,) frames of rgb
            "instruction": meta["instruction"],
            "primitive": self.primitive_at(name, t),
            "action": torch.from_numpy(meta["actions"][t].copy()),                      # (7,)
            "waypoint_rgb": torch.from_numpy(np.ascontiguousarray(frames[-1])),         # (H, W, 3) uint8
            "waypoint_position": torch.from_numpy(meta["state"][m, :3].copy()),         # (3,) gripper at M_t
            "waypoint_index": m, "t": t, "demo": name, "level": meta["level"], "skill": meta["skill"],
            **({"target_offset": torch.from_numpy(meta["target_offset"][history])} if self.privileged_target else {}),
            **({"waypoint_pixels": torch.from_numpy(np.asarray(self.waypoint_pixels.read(name, [m]))[0])}
               if self.waypoint_pixels is not None else {}),
        }
