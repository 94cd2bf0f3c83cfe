"""Frames read straight from a dataset file, checked frame by frame: the default frame source of a training
dataset (`pivot_r.training.samples.WaypointDataset`; cached encoder features plug in the same way)."""
from __future__ import annotations

import os
from collections import OrderedDict
from pathlib import Path

import h5py
import numpy as np

from pivot_r.dataset.hdf5 import (
    DatasetError,
    FileInfo,
    _child,
    _dataset,
    _open_h5,
    _read_frames,
    _where,
    array_specs,
    file_info,
    read_demo,
)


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

    def close(self, _getpid=os.getpid) -> None:
        """Close the file (in the process that opened it). Safe at interpreter exit, when __del__ may run after the
        module's globals (os, OrderedDict) are gone: it uses none of them (os.getpid is bound at definition)."""
        handles = getattr(self, "_rgb", None)
        if handles is not None:
            handles.clear()
        f, self._file = getattr(self, "_file", None), None
        if f is not None and getattr(self, "_pid", None) == _getpid():
            try:
                f.close()
            except Exception:
                pass

    def __getstate__(self):  # picklable for spawned DataLoader workers: the handle is reopened there
        state = dict(self.__dict__)
        state["_file"], state["_info"], state["_rgb"] = None, None, OrderedDict()
        return state

    def __del__(self):
        try:
            self.close()
        except Exception:  # a destructor must not raise: at exit, h5py itself may be half torn down
            pass
