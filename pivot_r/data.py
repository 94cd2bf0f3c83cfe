"""The demonstration dataset: one self-describing HDF5 file, and a torch `Dataset` over it.

Layout (robomimic-like):
    /data/demo_N/obs/rgb        (T+1, H, W, 3) uint8, chunked one frame per chunk, gzip
    /data/demo_N/obs/state      (T+1, 7) float32  S = (x, y, z, roll, pitch, yaw, gripper opening)
    /data/demo_N/actions        (T, 7) float32    clean expert actions in [-1, 1]
    /data/demo_N/primitive      (T,) int16        index into the demo's plan (attribute "plan", JSON)
    /data/demo_N/states         (T+1, nq) float64 MuJoCo qpos, for replays (MeshCat) and analysis
    /data/demo_N/waypoints/<p>  (T,) int32        M_t frame index for each labelling policy p
    demo attributes: instruction, level, skill, target, second, direction, seed, variation, split, table, plan
    /mask/train, /mask/valid    demo names
    file attributes: format_version, env_config (JSON), primitives (JSON), num_demos
Writes go to a temporary file in the same folder that is renamed into place only when complete, so an
interrupted collection never leaves a partial file under the final name.
"""
from __future__ import annotations

import json
import os
import tempfile
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Iterator

import h5py
import numpy as np
import torch
import torch.utils.data

from . import primitives as prims
from . import waypoints as wp

FORMAT_VERSION = 1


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


class DatasetError(RuntimeError):
    """A dataset file is missing, truncated, corrupt, or not in this project's format."""


# ------------------------------------------------------------------------------------------------ writing
class DatasetWriter:
    """Append demos one by one; `close()` (or leaving the `with`) publishes the file atomically."""

    def __init__(self, path: str | Path, env_config: dict):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".tmp", dir=self.path.parent)
        os.close(fd)
        self.tmp = Path(tmp)
        self.file = h5py.File(self.tmp, "w")
        self.file.attrs["format_version"] = FORMAT_VERSION
        self.file.attrs["env_config"] = json.dumps(env_config, sort_keys=True)
        self.file.attrs["primitives"] = json.dumps(prims.PRIMITIVES)
        self.group = self.file.create_group("data")
        self.splits: dict[str, list[str]] = {"train": [], "valid": []}
        self.closed = False

    def add(self, demo: Demo, meta: dict, split: str = "train") -> str:
        name = f"demo_{len(self.group)}"
        g = self.group.create_group(name)
        h, w = demo.rgb.shape[1:3]
        g.create_dataset("obs/rgb", data=demo.rgb, chunks=(1, h, w, 3), compression="gzip", compression_opts=4)
        g.create_dataset("obs/state", data=demo.state.astype(np.float32))
        g.create_dataset("actions", data=demo.actions.astype(np.float32))
        g.create_dataset("primitive", data=demo.primitive.astype(np.int16))
        g.create_dataset("states", data=demo.qpos, compression="gzip")
        for policy, frames in wp.label_all(demo.primitive, demo.state).items():
            g.create_dataset(f"waypoints/{policy}", data=frames.astype(np.int32))
        g.attrs["plan"] = json.dumps([asdict(p) for p in demo.plan])
        g.attrs["num_samples"] = demo.length
        for k, v in meta.items():
            g.attrs[k] = "" if v is None else v
        self.splits[split].append(name)
        return name

    def close(self) -> Path:
        if self.closed:
            return self.path
        try:
            for split, names in self.splits.items():
                self.file.create_dataset(f"mask/{split}", data=np.array(names, dtype="S"))
            self.file.attrs["num_demos"] = len(self.group)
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


# ------------------------------------------------------------------------------------------------ reading
REQUIRED = ("obs/rgb", "obs/state", "actions", "primitive")


@contextmanager
def open_dataset(path: str | Path) -> Iterator[h5py.File]:
    path = Path(path)
    if not path.exists():
        raise DatasetError(f"{path}: no such dataset file (build one with `python -m pivot_r.collect`)")
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        raise DatasetError(f"{path}: cannot be read as HDF5 (truncated or corrupt?): {e}") from e
    try:
        version = f.attrs.get("format_version")
        if version != FORMAT_VERSION or "data" not in f:
            raise DatasetError(f"{path}: not a pivot_r dataset of format version {FORMAT_VERSION} (found {version})")
        yield f
    finally:
        f.close()


def check_demo(path, f: h5py.File, name: str) -> int:
    """Validate one demo's structure without reading its frames; returns T."""
    if name not in f["data"]:
        raise DatasetError(f"{path}: no demo named {name!r} ({len(f['data'])} demos in /data)")
    g = f["data"][name]
    missing = [k for k in REQUIRED if k not in g]
    if missing:
        raise DatasetError(f"{path}: {name}: missing {', '.join(missing)}")
    T = g["actions"].shape[0]
    shapes = {"obs/rgb": T + 1, "obs/state": T + 1, "primitive": T}
    for k, n in shapes.items():
        if g[k].shape[0] != n:
            raise DatasetError(f"{path}: {name}: {k} has {g[k].shape[0]} entries, expected {n} for {T} actions")
    for policy in g.get("waypoints", {}):
        m = _read(path, g, f"waypoints/{policy}", name)
        if m.shape != (T,) or (T and (np.any(m <= np.arange(T)) or m.max() > T)):
            raise DatasetError(f"{path}: {name}: waypoints/{policy} is not a frame in (t, T] for every step t")
    for key in ("plan", "instruction"):
        if key not in g.attrs:
            raise DatasetError(f"{path}: {name}: missing attribute {key!r}")
    return T


def _plan(path, g, name: str) -> list[prims.Primitive]:
    try:
        return [prims.Primitive(**p) for p in json.loads(g.attrs["plan"])]
    except (KeyError, TypeError, ValueError) as e:
        raise DatasetError(f"{path}: {name}: unreadable 'plan' attribute: {e}") from e


def demo_names(f: h5py.File, split: str | None = None) -> list[str]:
    if split is None:
        return sorted(f["data"].keys(), key=lambda n: int(n.split("_")[1]))
    if f"mask/{split}" not in f:
        raise DatasetError(f"{f.filename}: has no split {split!r} (splits: {list(f.get('mask', {}).keys())})")
    return [n.decode() for n in f[f"mask/{split}"][()]]


def _read(path, g, key: str, name: str, index=()):
    try:
        return g[key][index] if index != () else g[key][()]
    except (OSError, KeyError, ValueError) as e:
        raise DatasetError(f"{path}: {name}: cannot read {key} (corrupt or truncated file): {e}") from e


def load_demo(path: str | Path, name: str) -> dict:
    """Everything of one demo as numpy arrays and its attributes (for notebooks and analysis)."""
    with open_dataset(path) as f:
        check_demo(path, f, name)
        g = f["data"][name]
        out = {k: _read(path, g, k, name) for k in REQUIRED}
        if "states" in g:
            out["states"] = _read(path, g, "states", name)
        out["waypoints"] = {p: _read(path, g, f"waypoints/{p}", name) for p in g.get("waypoints", {})}
        out["attrs"] = dict(g.attrs)
        out["plan"] = _plan(path, g, name)
        return out


# -------------------------------------------------------------------------------------------- torch Dataset
class WaypointDataset(torch.utils.data.Dataset):
    """Samples (O_{t-h+1..t}, S_{t-h+1..t}, instruction, primitive text, A_t, M_t) for one waypoint policy.

    `history` frames are padded at the start of a demo by repeating frame 0. Images stay uint8 HxWx3;
    encoders do their own normalisation. The file is opened lazily, and again in each process that uses
    the dataset (an h5py handle must not cross a fork into DataLoader workers).
    """

    def __init__(self, path: str | Path, waypoints: str = "pac+rsc", history: int = 3, split: str | None = "train"):
        if waypoints not in wp.POLICIES:
            raise ValueError(f"unknown waypoint policy {waypoints!r}; choose one of: {', '.join(wp.POLICIES)}")
        if history < 1:
            raise ValueError(f"history must be >= 1, not {history}")
        self.path, self.policy, self.history = Path(path), waypoints, history
        self.index: list[tuple[str, int]] = []
        self.meta: dict[str, dict] = {}
        with open_dataset(self.path) as f:
            for name in demo_names(f, split):
                T = check_demo(self.path, f, name)
                g = f["data"][name]
                plan = _plan(self.path, g, name)
                self.meta[name] = {
                    "instruction": str(g.attrs["instruction"]),
                    "primitive": _read(self.path, g, "primitive", name).astype(np.int64),
                    "plan_text": [p.text for p in plan],
                    "waypoints": _read(self.path, g, f"waypoints/{waypoints}", name).astype(np.int64),
                }
                self.index.extend((name, t) for t in range(T))
        self._file: h5py.File | None = None
        self._pid = os.getpid()

    def __len__(self) -> int:
        return len(self.index)

    def _group(self, name: str):
        if self._file is not None and self._pid != os.getpid():  # inherited through a fork: reopen
            self._file = None
        if self._file is None:
            self._pid = os.getpid()
            try:
                self._file = h5py.File(self.path, "r")
            except OSError as e:
                raise DatasetError(f"{self.path}: cannot be opened: {e}") from e
        return self._file["data"][name]

    def __getitem__(self, i: int) -> dict:
        name, t = self.index[i]
        g, meta = self._group(name), self.meta[name]
        frames = np.clip(np.arange(t - self.history + 1, t + 1), 0, None)
        first, last = int(frames[0]), t + 1
        rgb = _read(self.path, g, "obs/rgb", name, np.s_[first:last])
        state = _read(self.path, g, "obs/state", name, np.s_[first:last])
        pad = self.history - len(rgb)
        if pad:
            rgb = np.concatenate([np.repeat(rgb[:1], pad, 0), rgb])
            state = np.concatenate([np.repeat(state[:1], pad, 0), state])
        m = int(meta["waypoints"][t])
        return {
            "rgb": torch.from_numpy(np.ascontiguousarray(rgb)),                 # (h, H, W, 3) uint8
            "state": torch.from_numpy(np.ascontiguousarray(state)),             # (h, 7)
            "instruction": meta["instruction"],
            "primitive": meta["plan_text"][meta["primitive"][t]],
            "action": torch.from_numpy(_read(self.path, g, "actions", name, t)),  # (7,)
            "waypoint_rgb": torch.from_numpy(_read(self.path, g, "obs/rgb", name, m)),  # (H, W, 3) uint8
            "waypoint_index": m, "t": t, "demo": name,
        }

    def __del__(self):
        if getattr(self, "_file", None) is not None:
            try:
                self._file.close()
            except Exception:
                pass
