"""Reading a dataset file with every check (format: `pivot_r.dataset.format`): each array, attribute and frame
is validated as it is read, and every failure is a `DatasetError` naming the file, the demo and the array.
"""
from __future__ import annotations

import json
import math
import re
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import h5py
import numpy as np

from pivot_r.core import primitives as prims
from pivot_r.dataset import waypoints as wp
from pivot_r.dataset.format import (
    _DEMO_NAME,
    _SIGNATURES,
    DEMO_SPLITS,
    FORMAT_VERSION,
    DatasetError,
    _attrs,
    _digest,
    _guarded,
    _dt_of,
    _image_size_of,
    _sha256,
    array_specs,
    frame_crc32,
)


# ----------------------------------------------------------------------------------- guarded HDF5 access
# A corrupt file can make h5py, numpy or json raise almost anything (OSError, KeyError, ValueError,
# TypeError, UnicodeDecodeError, RuntimeError ...), so every access to the file goes through these
# helpers, which turn whatever it raised into a DatasetError that says where.
def _where(path, demo: str | None = None, array: str | None = None) -> str:
    return ": ".join(str(x) for x in (path, demo, array) if x is not None)


def _child(where: str, parent, key: str, kind=h5py.Dataset):
    """parent[key], which must exist and be a dataset (or group)."""
    with _guarded(where, f"cannot look up {key}"):
        if key not in parent:
            raise DatasetError(f"{where}: missing {key}")
        obj = parent[key]
    if not isinstance(obj, kind):
        raise DatasetError(f"{where}: {key} is not a {'group' if kind is h5py.Group else 'dataset'}")
    return obj


def _attr(where: str, attrs: dict, key: str, kind):
    """attrs[key], which must exist and be of `kind` (str or int; a bool is not an int)."""
    if key not in attrs:
        raise DatasetError(f"{where}: missing attribute {key!r}")
    v = attrs[key]
    v = v.item() if isinstance(v, np.generic) else v
    if not isinstance(v, kind) or isinstance(v, bool):
        raise DatasetError(f"{where}: attribute {key!r} is {v!r}, expected a {kind.__name__}")
    return v


def _json_attr(where: str, attrs: dict, key: str):
    text = _attr(where, attrs, key, str)
    with _guarded(where, f"attribute {key!r} is not valid JSON"):
        return json.loads(text)


def _dataset(where: str, g, key: str, dtype: np.dtype, shape: tuple) -> h5py.Dataset:
    """The dataset g[key], checked for dtype, full shape and checksum filter before anything is read."""
    ds = _child(where, g, key)
    with _guarded(_where(where, array=key), "cannot read its header"):
        found_dtype, found_shape, checked = ds.dtype, ds.shape, ds.fletcher32
    if found_dtype != dtype:
        raise DatasetError(f"{where}: {key} has dtype {found_dtype}, expected {dtype}")
    if found_shape != shape:
        raise DatasetError(f"{where}: {key} has shape {found_shape}, expected {shape}")
    if not checked:
        raise DatasetError(f"{where}: {key} was written without the fletcher32 checksum")
    return ds


def _read(where: str, ds: h5py.Dataset, key: str, index=()) -> np.ndarray:
    """ds[index], checked to come back with the dtype and shape asked for (h5py may serve a chunk from
    the wrong place, or nothing, if the chunk index is corrupt)."""
    with _guarded(where, f"cannot read {key}"):
        out = np.asarray(ds[index])
        expected = np.broadcast_to(np.False_, ds.shape)[index].shape  # the shape asked for, allocating nothing
    if out.dtype != ds.dtype or out.shape != expected:
        raise DatasetError(f"{where}: {key} read back as {out.dtype}{out.shape}, expected {ds.dtype}{expected}")
    return out


# ----------------------------------------------------------------------------------- reading: the file
@dataclass
class FileInfo:
    """A dataset file's validated file-level description."""
    path: Path
    content_id: str
    env_config: dict
    image_size: int
    dt: float
    thresholds: wp.WaypointThresholds
    nq: int
    demos: list[str]                  # all demo names, in order
    masks: dict[str, list[str]]       # the demo split: split name -> demo names


def _open_h5(path: Path) -> h5py.File:
    if not path.exists():
        raise DatasetError(f"{path}: no such dataset file (build one with `python -m pivot_r.collect`)")
    with _guarded(str(path), "cannot be read as HDF5"):
        return h5py.File(path, "r")


def _masks(where: str, f: h5py.File) -> dict[str, list[str]]:
    out = {}
    for split in DEMO_SPLITS:
        key = f"mask/{split}"
        ds = _child(where, f, key)
        with _guarded(_where(where, array=key), "cannot read its header"):
            dtype, ndim, checked = ds.dtype, ds.ndim, ds.fletcher32
        if dtype.kind != "S" or ndim != 1:
            raise DatasetError(f"{where}: {key} has dtype {dtype} and {ndim} dimensions, expected 1-D bytes")
        if not checked:
            raise DatasetError(f"{where}: {key} was written without the fletcher32 checksum")
        raw = _read(where, ds, key)
        with _guarded(where, f"{key} holds names that are not ASCII"):
            out[split] = [n.decode("ascii") for n in raw]
    return out


def file_info(path: str | Path, f: h5py.File) -> FileInfo:
    """Validate the file-level attributes and the demo split; raise DatasetError on anything wrong."""
    path = Path(path)
    where = str(path)
    attrs = _attrs(where, f)
    version = attrs.get("format_version")
    if not isinstance(version, (int, np.integer)) or version != FORMAT_VERSION:
        raise DatasetError(f"{where}: not a pivot_r dataset of format version {FORMAT_VERSION} (found {version!r});"
                           " re-collect it with `python -m pivot_r.collect`")
    content_id = _attr(where, attrs, "content_id", str)
    if not re.fullmatch(r"[0-9a-f]{32}", content_id):
        raise DatasetError(f"{where}: attribute 'content_id' is {content_id!r}, not a uuid4 hex")
    env_config = _json_attr(where, attrs, "env_config")
    if not isinstance(env_config, dict):
        raise DatasetError(f"{where}: attribute 'env_config' is not a JSON object")
    try:
        image_size, dt = _image_size_of(env_config), _dt_of(env_config)
    except ValueError as e:
        raise DatasetError(f"{where}: attribute 'env_config': {e}") from e
    with _guarded(where, "attribute 'waypoint_thresholds' is malformed"):
        thresholds, thresholds_dt = wp.WaypointThresholds.from_json(_attr(where, attrs, "waypoint_thresholds", str))
    if not math.isclose(thresholds_dt, dt):
        raise DatasetError(f"{where}: waypoint thresholds were applied at dt={thresholds_dt}, but control dt is {dt}")
    if not isinstance(_json_attr(where, attrs, "primitives"), dict):
        raise DatasetError(f"{where}: attribute 'primitives' is not a JSON object")
    num_demos = _attr(where, attrs, "num_demos", int)
    nq = _attr(where, attrs, "nq", int)
    if nq < (1 if num_demos else 0):
        raise DatasetError(f"{where}: attribute 'nq' is {nq}")
    data = _child(where, f, "data", h5py.Group)
    with _guarded(where, "cannot list /data"):
        names = list(data.keys())
    bad = [n for n in names if not _DEMO_NAME.fullmatch(n)]
    if bad or len(names) != num_demos or set(names) != {f"demo_{i}" for i in range(num_demos)}:
        raise DatasetError(f"{where}: /data holds {sorted(names)[:5]}..., expected demo_0..demo_{num_demos - 1}")
    masks = _masks(where, f)
    listed = masks["train"] + masks["valid"]
    if len(listed) != len(set(listed)) or set(listed) != set(names):
        raise DatasetError(f"{where}: mask/train and mask/valid must split the {num_demos} demos, each in one mask")
    stored = attrs.pop("file_sha256", None)
    with _guarded(where, "cannot digest the file attributes"):
        actual = _digest(attrs, masks)
    if stored != actual:
        raise DatasetError(f"{where}: file attributes or masks fail their checksum (file_sha256)")
    demos = sorted(names, key=lambda n: int(n.split("_")[1]))
    return FileInfo(path, content_id, env_config, image_size, dt, thresholds, nq, demos, masks)


@contextmanager
def _open(path: str | Path) -> Iterator[tuple[h5py.File, FileInfo]]:
    path = Path(path)
    f = _open_h5(path)
    try:
        yield f, file_info(path, f)
    finally:
        f.close()


@contextmanager
def open_dataset(path: str | Path) -> Iterator[h5py.File]:
    """The validated file, open for reading (use `demo_names` and `load_demo` to read it)."""
    with _open(path) as (f, _):
        yield f


def demo_names(f: h5py.File, demo_split: str | None = None) -> list[str]:
    """All demo names (`demo_split=None`), or those of the "train" or "valid" demo split."""
    return _names(file_info(f.filename, f), demo_split)


def _names(info: FileInfo, demo_split: str | None) -> list[str]:
    if demo_split is None:
        return list(info.demos)
    if demo_split not in info.masks:
        raise DatasetError(f"{info.path}: has no demo split {demo_split!r} (demo splits: {', '.join(DEMO_SPLITS)})")
    return list(info.masks[demo_split])


# ----------------------------------------------------------------------------------- reading: one demo
def _plan(where: str, attrs: dict) -> list[prims.Primitive]:
    raw = _json_attr(where, attrs, "plan")
    with _guarded(where, "unreadable 'plan' attribute"):
        plan = [prims.Primitive(**p) for p in raw]
    if not plan:
        raise DatasetError(f"{where}: empty 'plan' attribute")
    return plan


def _check_values(where: str, key: str, a: np.ndarray, T: int, plan_length: int) -> None:
    """The value rules of each array (its dtype and shape are already checked)."""
    if key in ("obs/state", "actions", "states", "light") and not np.all(np.isfinite(a)):
        raise DatasetError(f"{where}: {key} has non-finite values")
    if key == "actions" and np.any(np.abs(a) > 1):
        raise DatasetError(f"{where}: actions outside [-1, 1] (max |a| = {np.abs(a).max():.3g})")
    if key == "primitive" and np.any((a < 0) | (a >= plan_length)):
        raise DatasetError(f"{where}: primitive has indices outside [0, {plan_length}) of the plan")
    if key.startswith("waypoints/") and np.any((a <= np.arange(T)) | (a > T)):
        raise DatasetError(f"{where}: {key} is not a frame in (t, T] for every step t")


def read_demo(path: str | Path, f: h5py.File, name: str, info: FileInfo, frames: bool = False) -> dict:
    """One demo's validated arrays (obs/rgb only if `frames`), plan and metadata.

    Arrays are keyed as in the file; "attrs" holds the metadata, "plan" the parsed plan, "T" the length.
    """
    where = _where(path, name)
    data = _child(str(path), f, "data", h5py.Group)
    with _guarded(where, "cannot look up the demo"):
        present = name in data
    if not present:
        raise DatasetError(f"{path}: no demo named {name!r} ({len(info.demos)} demos in /data)")
    g = _child(str(path), data, name, h5py.Group)
    attrs = _attrs(where, g)
    plan = _plan(where, attrs)
    _attr(where, attrs, "instruction", str)
    _attr(where, attrs, "skill", str)
    _attr(where, attrs, "level", int)
    T = _attr(where, attrs, "num_samples", int)
    if T < 1:
        raise DatasetError(f"{where}: attribute 'num_samples' is {T}")
    digests = _json_attr(where, attrs, "sha256")
    if not isinstance(digests, dict):
        raise DatasetError(f"{where}: attribute 'sha256' is not a JSON object")
    out: dict = {"T": T, "plan": plan}
    for key, (dtype, shape) in array_specs(T, info.image_size, info.nq).items():
        ds = _dataset(where, g, key, dtype, shape)
        if key == "obs/rgb":
            continue  # frames are checked one by one, against obs/rgb_crc32, when read
        a = _read(where, ds, key)
        _check_values(where, key, a, T, len(plan))
        if digests.get(key) != _sha256(a):
            raise DatasetError(f"{where}: {key} fails its checksum (sha256)")
        out[key] = a
    stored = attrs.pop("attrs_sha256", None)
    with _guarded(where, "cannot digest the attributes"):
        actual = _digest(attrs)
    if stored != actual:
        raise DatasetError(f"{where}: attributes fail their checksum (attrs_sha256)")
    out["attrs"] = {k: v for k, v in attrs.items() if k not in _SIGNATURES}
    if frames:
        ds = _dataset(where, g, "obs/rgb", *array_specs(T, info.image_size, info.nq)["obs/rgb"])
        out["obs/rgb"] = _read_frames(where, ds, np.arange(T + 1), out["obs/rgb_crc32"])
    return out


def _read_frames(where: str, ds: h5py.Dataset, indices: np.ndarray, crc32: np.ndarray) -> np.ndarray:
    """Frames ds[indices] (any order, repeats allowed), each checked against its stored CRC-32."""
    indices = np.asarray(indices, dtype=np.int64)
    if indices.ndim != 1 or np.any(indices < 0) or np.any(indices >= len(crc32)):
        raise IndexError(f"{where}: frame indices {indices.tolist()} outside 0..{len(crc32) - 1}")
    unique, inverse = np.unique(indices, return_inverse=True)
    lo, hi = int(unique[0]), int(unique[-1]) + 1
    if hi - lo <= 2 * len(unique):   # one contiguous read (the history window) beats many small ones
        block = _read(where, ds, "obs/rgb", np.s_[lo:hi])
        got = block[unique - lo]
    else:
        got = np.stack([_read(where, ds, "obs/rgb", int(k)) for k in unique])
    bad = unique[frame_crc32(got) != crc32[unique]]
    if len(bad):
        raise DatasetError(f"{where}: obs/rgb frames {bad.tolist()} fail their checksum (obs/rgb_crc32)")
    return got[inverse]


def check_demo(path, f: h5py.File, name: str) -> int:
    """Validate one demo without reading its frames; returns T."""
    return read_demo(path, f, name, file_info(path, f))["T"]


def load_demo(path: str | Path, name: str) -> dict:
    """Everything of one demo, validated, as numpy arrays and its attributes (for notebooks and analysis).

    Keys: obs/rgb, obs/state, actions, primitive, states, light, waypoints (policy -> array), attrs, plan.
    """
    with _open(path) as (f, info):
        d = read_demo(path, f, name, info, frames=True)
    out = {k: d[k] for k in ("obs/rgb", "obs/state", "actions", "primitive", "states", "light")}
    out["waypoints"] = {p: d[f"waypoints/{p}"] for p in wp.POLICIES}
    out["attrs"], out["plan"] = d["attrs"], d["plan"]
    return out


def content_sha256(path: str | Path) -> str:
    """A digest of what a dataset holds: the same for two collections with the same demos, in the same order and
    split, under the same file attributes (all but the per-collection `content_id`). It combines the digests the
    file stores (each demo's arrays, its frames by their CRC-32s, its attributes), so it reads no arrays; readers
    check those digests against the data as they read it."""
    with _open(path) as (f, info):
        return content_digest(path, f, info)


def content_digest(path, f: h5py.File, info: FileInfo) -> str:
    """`content_sha256` of a file already open and validated (no second open)."""
    attrs = _attrs(str(path), f)
    for key in ("content_id", "file_sha256"):
        attrs.pop(key)
    attrs.pop("made_with", None)  # files collected before it have none
    demos = []
    for name in info.demos:
        where = _where(path, name)
        demo_attrs = _attrs(where, f["data"][name])
        demos.append([name, *(_attr(where, demo_attrs, key, str) for key in _SIGNATURES)])
    return _digest(attrs, {"masks": info.masks, "demos": demos})


def read_thresholds(path: str | Path) -> tuple[wp.WaypointThresholds, float]:
    """The waypoint thresholds a dataset was labelled with, and the dt (s per step) they were applied at."""
    with _open(path) as (_, info):
        return info.thresholds, info.dt
