"""Writing a dataset file: demos are appended to a temporary file beside the target, signed, and the file is
renamed into place only when complete (format: `pivot_r.dataset.format`).
"""
from __future__ import annotations

import json
import os
import tempfile
import uuid
from dataclasses import asdict
from pathlib import Path

import h5py
import numpy as np

from pivot_r.core import primitives as prims
from pivot_r.core import provenance
from pivot_r.core.demo import Demo
from pivot_r.dataset import waypoints as wp
from pivot_r.dataset.format import (
    _RESERVED_ATTRS,
    DEMO_SPLITS,
    FORMAT_VERSION,
    LIBVER,
    _dt_of,
    _image_size_of,
    _set_attr,
    _sign_demo,
    _sign_file,
    array_specs,
    frame_crc32,
)


def _check_demo_to_write(demo: Demo, image_size: int, nq: int | None) -> None:
    """Refuse a malformed demo at collection time, where the bug is, rather than in training."""
    T = demo.length
    if T < 1:
        raise ValueError("a demo needs at least one action")
    shapes = {"rgb": (T + 1, image_size, image_size, 3), "state": (T + 1, 7), "actions": (T, 7),
              "primitive": (T,), "light": (T + 1, 4)}
    for key, shape in shapes.items():
        if np.shape(getattr(demo, key)) != shape:
            raise ValueError(f"demo.{key} has shape {np.shape(getattr(demo, key))}, expected {shape}")
    if demo.rgb.dtype != np.uint8:
        raise ValueError(f"demo.rgb must be uint8, not {demo.rgb.dtype}")
    qpos = np.asarray(demo.qpos)
    if qpos.ndim != 2 or len(qpos) != T + 1 or qpos.shape[1] < 1 or (nq is not None and qpos.shape[1] != nq):
        raise ValueError(f"demo.qpos has shape {qpos.shape}, expected ({T + 1}, {nq or 'nq'})")
    for key in ("state", "actions", "qpos", "light"):
        if not np.all(np.isfinite(getattr(demo, key))):
            raise ValueError(f"demo.{key} has non-finite values")
    if np.any(np.abs(demo.actions) > 1):
        raise ValueError("demo.actions must lie in [-1, 1]")
    p = np.asarray(demo.primitive)
    if not np.issubdtype(p.dtype, np.integer) or np.any(p < 0) or np.any(p >= len(demo.plan)):
        raise ValueError(f"demo.primitive must be integer indices into the plan of {len(demo.plan)} primitives")


class DatasetWriter:
    """Append demos one by one; `close()` (or leaving the `with`) publishes the file atomically.

    `env_config` is stored as JSON; it must hold `image_size` and `control_hz` (its dt = 1 / control_hz
    turns the waypoint thresholds, which are per second, into per-step values).
    """

    def __init__(self, path: str | Path, env_config: dict,
                 thresholds: wp.WaypointThresholds = wp.DEFAULT_THRESHOLDS):
        self.path = Path(path)
        self.dt = _dt_of(env_config)
        self.image_size = _image_size_of(env_config)
        self.thresholds = thresholds
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".tmp", dir=self.path.parent)
        os.close(fd)
        self.tmp = Path(tmp)
        self.file = h5py.File(self.tmp, "w", libver=LIBVER)
        self.file.attrs["format_version"] = FORMAT_VERSION
        # a new id per collection: a reader that indexed one file can tell when another replaced it
        _set_attr(self.file, "content_id", uuid.uuid4().hex)
        _set_attr(self.file, "env_config", json.dumps(env_config, sort_keys=True))
        _set_attr(self.file, "primitives", json.dumps(prims.PRIMITIVES))
        _set_attr(self.file, "waypoint_thresholds", thresholds.to_json(self.dt))
        # where and with what it was collected: not part of what it holds (content_sha256 leaves it out)
        _set_attr(self.file, "made_with", json.dumps(provenance.made_with(), sort_keys=True))
        self.group = self.file.create_group("data")
        self.splits: dict[str, list[str]] = {s: [] for s in DEMO_SPLITS}
        self.nq: int | None = None
        self.closed = False

    def add(self, demo: Demo, meta: dict, demo_split: str = "train") -> str:
        """Write one demo with its metadata (instruction, level, skill, phrasing, ...) into a demo split."""
        if demo_split not in DEMO_SPLITS:
            raise ValueError(f"demo_split must be one of {', '.join(DEMO_SPLITS)}, not {demo_split!r}")
        clash = [k for k in meta if k in _RESERVED_ATTRS]
        if clash:
            raise ValueError(f"meta keys {clash} are reserved for the writer")
        _check_demo_to_write(demo, self.image_size, self.nq)
        self.nq = demo.qpos.shape[1]
        name = f"demo_{len(self.group)}"
        g = self.group.create_group(name)
        h, w = demo.rgb.shape[1:3]
        g.create_dataset("obs/rgb", data=demo.rgb, chunks=(1, h, w, 3), compression="gzip", compression_opts=4,
                         fletcher32=True)
        arrays = {"obs/rgb_crc32": frame_crc32(demo.rgb), "obs/state": demo.state, "actions": demo.actions,
                  "primitive": demo.primitive, "states": demo.qpos, "light": demo.light}
        for policy, frames in wp.label_all(demo.primitive, demo.state, self.dt, self.thresholds).items():
            arrays[f"waypoints/{policy}"] = frames
        specs = array_specs(demo.length, self.image_size, self.nq)
        for key, value in arrays.items():
            g.create_dataset(key, data=np.asarray(value).astype(specs[key][0]), fletcher32=True,
                             compression="gzip" if key == "states" else None)
        _set_attr(g, "plan", json.dumps([asdict(p) for p in demo.plan]))
        g.attrs["num_samples"] = demo.length
        for k, v in meta.items():
            _set_attr(g, k, "" if v is None else v)
        _sign_demo(g)
        self.splits[demo_split].append(name)
        return name

    def close(self) -> Path:
        if self.closed:
            return self.path
        try:
            for split, names in self.splits.items():
                self.file.create_dataset(f"mask/{split}", data=np.array(names, dtype="S16"), fletcher32=True)
            self.file.attrs["num_demos"] = len(self.group)
            self.file.attrs["nq"] = self.nq or 0
            _sign_file(self.file)
            self.file.close()
            os.chmod(self.tmp, 0o644)  # mkstemp creates files readable by the owner only
            os.replace(self.tmp, self.path)
        except BaseException:
            self.abort()
            raise
        self.closed = True
        return self.path

    def abort(self) -> None:
        self.closed = True
        try:
            if self.file.id.valid:
                self.file.close()
        finally:
            self.tmp.unlink(missing_ok=True)

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        else:
            self.abort()
