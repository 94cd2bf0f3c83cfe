"""The torch view of a demonstration dataset: (history, state, prompt, action, waypoint frame) samples.

Frames come through a swappable source (`HDF5Frames` here; cached encoder features plug in the same way),
and everything is validated by `pivot_r.data` as it is read.
"""
from __future__ import annotations

import os
from collections import OrderedDict
from pathlib import Path

import h5py
import numpy as np
import torch
import torch.utils.data

from . import privileged, waypoints as wp
from .data import (DatasetError, FileInfo, _child, _dataset, _open, _open_h5, _names, _read_frames, _where,
                   array_specs, file_info, read_demo)


# ----------------------------------------------------------------------------------------- frame sources
class HDF5Frames:
    """Frames straight from a dataset file's obs/rgb: `read(demo_name, indices) -> (n, H, W, 3) uint8`.

    The file is opened lazily, and again in each process (an h5py handle must not cross a fork into
    DataLoader workers). Every (re)open checks the file's content id against `content_id`, so a file
    replaced since indexing is refused instead of mixed with what was indexed. Each frame is checked
    against its stored CRC-32 (given in `crc32` by the dataset that indexed the file, or read on demand).
    """

    open_handles = 8  # demos whose obs/rgb stays open between reads

    def __init__(self, path: str | Path, content_id: str | None = None, crc32: dict[str, np.ndarray] | None = None):
        self.path, self.content_id = Path(path), content_id
        self._crc32 = dict(crc32 or {})
        # checked obs/rgb handles of the file open now, the most recently read last. Bounded: each open h5py
        # dataset keeps its own chunk cache, so a handle per demo held the whole decoded dataset in memory
        # (24 GB, killed, when the cache of a 4,600-demo dataset was built)
        self._rgb: OrderedDict[str, h5py.Dataset] = OrderedDict()
        self._file: h5py.File | None = None
        self._info: FileInfo | None = None
        self._pid = os.getpid()

    def _open(self) -> tuple[h5py.File, FileInfo]:
        if self._file is not None and self._pid != os.getpid():
            self._file = None  # inherited through a fork: drop it, never use it from here
        if self._file is None:
            self._rgb = OrderedDict()
            f = _open_h5(self.path)
            try:
                info = file_info(self.path, f)
                if self.content_id is None:
                    self.content_id = info.content_id
                elif info.content_id != self.content_id:
                    raise DatasetError(f"{self.path}: was replaced since this dataset indexed it (content id "
                                       f"{info.content_id}, indexed {self.content_id}); build a new dataset object")
            except BaseException:
                f.close()
                raise
            self._file, self._info, self._pid = f, info, os.getpid()
        return self._file, self._info

    def read(self, demo, indices) -> np.ndarray:
        name = demo if isinstance(demo, str) else str(demo.name).rsplit("/", 1)[-1]  # a demo name or its group
        f, info = self._open()
        if name not in self._crc32:
            self._crc32[name] = read_demo(self.path, f, name, info)["obs/rgb_crc32"]
        crc32 = self._crc32[name]
        where = _where(self.path, name)
        if name in self._rgb:
            self._rgb.move_to_end(name)
        else:
            g = _child(str(self.path), _child(str(self.path), f, "data", h5py.Group), name, h5py.Group)
            spec = array_specs(len(crc32) - 1, info.image_size, info.nq)["obs/rgb"]
            self._rgb[name] = _dataset(where, g, "obs/rgb", *spec)
            while len(self._rgb) > self.open_handles:
                self._rgb.popitem(last=False)
        return _read_frames(where, self._rgb[name], indices, crc32)

    def close(self) -> None:
        self._rgb = OrderedDict()
        if getattr(self, "_file", None) is not None and self._pid == os.getpid():
            try:
                self._file.close()
            except Exception:
                pass
        self._file = None

    def __getstate__(self):  # picklable for spawned DataLoader workers: the handle is reopened there
        state = dict(self.__dict__)
        state["_file"], state["_info"], state["_rgb"] = None, None, OrderedDict()
        return state

    def __del__(self):
        self.close()


# -------------------------------------------------------------------------------------------- torch Dataset
class WaypointDataset(torch.utils.data.Dataset):
    """Samples (O_{t-h+1..t}, S_{t-h+1..t}, instruction, primitive text, A_t, M_t) for one waypoint policy.

    `demo_split` picks the demos: "train", "valid" (the file's masks) or None for all. (The instruction
    phrasing, "train" or "test" templates, is a property of how the data was collected, not chosen here.)
    `history` frames are padded at the start of a demo by repeating frame 0. Images stay uint8 HxWx3;
    encoders do their own normalisation. Everything but the frames is read and validated once, here;
    frames come from `frames` (default: `HDF5Frames` over this file), any object with
    `read(demo_name, indices) -> array` whose first axis follows `indices`.
    `privileged_target` adds "target_offset" (h, 3): the vector from the gripper to the current primitive's
    target at each history step, from the stored qpos (`pivot_r.privileged`; an ablation input).
    """

    def __init__(self, path: str | Path, waypoints: str = "pac+rsc", history: int = 3,
                 demo_split: str | None = "train", frames=None, privileged_target: bool = False):
        if waypoints not in wp.POLICIES:
            raise ValueError(f"unknown waypoint policy {waypoints!r}; choose one of: {', '.join(wp.POLICIES)}")
        if isinstance(history, bool) or not isinstance(history, int) or history < 1:
            raise ValueError(f"history must be an integer >= 1, not {history!r}")
        self.path, self.policy, self.history, self.demo_split = Path(path), waypoints, history, demo_split
        self.privileged_target = privileged_target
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
        }
