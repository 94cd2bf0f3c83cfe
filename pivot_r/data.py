"""The demonstration dataset: one self-describing HDF5 file, written and read with every check.

The torch view of it (history windows, waypoint frames) is `pivot_r.dataset.WaypointDataset`.

Layout (robomimic-like; every array is written with the fletcher32 checksum filter):
    /data/demo_N/obs/rgb        (T+1, H, W, 3) uint8  one frame per chunk, gzip; H = W = env_config image_size
    /data/demo_N/obs/rgb_crc32  (T+1,) uint32        CRC-32 of each frame's raw bytes
    /data/demo_N/obs/state      (T+1, 7) float32     S = (x, y, z, roll, pitch, yaw, gripper opening)
    /data/demo_N/actions        (T, 7) float32       clean expert actions in [-1, 1]
    /data/demo_N/primitive      (T,) int16           index into the demo's plan (attribute "plan", JSON)
    /data/demo_N/states         (T+1, nq) float64    MuJoCo qpos, for replays (MeshCat) and analysis
    /data/demo_N/light          (T+1, 4) float32     key light: diffuse intensity, direction (x, y, z)
    /data/demo_N/waypoints/<p>  (T,) int32           M_t frame index in (t, T] for each labelling policy p
    demo attributes: instruction, level, skill, target, second, direction, seed, variation, table,
        phrasing (which instruction templates: "train" or "test"), plan, num_samples (T),
        sha256 (JSON: digest of every array but obs/rgb), attrs_sha256 (digest of the other attributes)
    /mask/train, /mask/valid    the demo split: demo names
    file attributes: format_version, content_id (uuid4 hex, new at every collection), env_config (JSON),
        primitives (JSON), waypoint_thresholds (JSON, with the dt they were applied at), num_demos, nq,
        made_with (JSON: the CPU and the numpy, MuJoCo, h5py and torch versions; files before it have none),
        file_sha256 (digest of the other file attributes and the masks)

`content_id` tells one collection from another; `content_sha256(path)` tells whether two files hold the same
data (the same seed on the same machine gives the same digest; other CPUs can keep other demos, which is why
`made_with` is recorded and left out of the digest).

Two different "splits" exist and are named apart: the *demo split* (`demo_split`, the masks above:
which demos train and which validate) and the *phrasing* (the instruction templates a demo was
phrased with, the demo attribute "phrasing").

Reading never trusts the file. HDF5's checksums cover the arrays (fletcher32) and the file's structure
(the v1.10 format checksums its metadata), and this module's own digests cover what HDF5 leaves
unchecked (string attributes) or could mislocate (a chunk served from the wrong place). Every dtype,
shape and value range is checked too, so a writer bug is caught as well as a flipped bit. Every failure
is a `DatasetError` naming the file, the demo and the array.

Writes go to a temporary file in the same folder that is renamed into place only when complete, so an
interrupted collection never leaves a partial file under the final name.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import re
import tempfile
import uuid
import zlib
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Iterator

import h5py
import numpy as np

from . import primitives as prims
from . import provenance
from . import waypoints as wp

FORMAT_VERSION = 2
LIBVER = ("v110", "v110")  # the first HDF5 format with checksummed metadata; readable by HDF5 >= 1.10
DEMO_SPLITS = ("train", "valid")
_DEMO_NAME = re.compile(r"demo_(0|[1-9][0-9]*)")
_RESERVED_ATTRS = ("plan", "num_samples", "sha256", "attrs_sha256")  # written by DatasetWriter itself
_SIGNATURES = ("sha256", "attrs_sha256")                             # not returned as metadata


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


# ------------------------------------------------------------------------------------ shared definitions
def array_specs(T: int, image_size: int, nq: int) -> dict[str, tuple[np.dtype, tuple[int, ...]]]:
    """Every array of a demo with T actions: its exact dtype and shape."""
    specs = {
        "obs/rgb": (np.uint8, (T + 1, image_size, image_size, 3)),
        "obs/rgb_crc32": (np.uint32, (T + 1,)),
        "obs/state": (np.float32, (T + 1, 7)),
        "actions": (np.float32, (T, 7)),
        "primitive": (np.int16, (T,)),
        "states": (np.float64, (T + 1, nq)),
        "light": (np.float32, (T + 1, 4)),
    }
    specs.update({f"waypoints/{p}": (np.int32, (T,)) for p in wp.POLICIES})
    return {k: (np.dtype(d), s) for k, (d, s) in specs.items()}


def frame_crc32(frames: np.ndarray) -> np.ndarray:
    """CRC-32 of each frame's bytes: lets a reader check any single frame it reads, on its own."""
    return np.array([zlib.crc32(np.ascontiguousarray(x).tobytes()) for x in frames], dtype=np.uint32)


def _sha256(a: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()


def _plain(v):
    """An attribute value as plain JSON data, so that its digest does not depend on numpy types."""
    if isinstance(v, np.ndarray):
        return [_plain(x) for x in v.tolist()]
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, bytes):
        return {"bytes": v.hex()}
    if v is None or isinstance(v, (str, int, float, bool)):
        return v
    raise TypeError(f"unexpected attribute value of type {type(v).__name__}")


def _set_attr(obj, key: str, value) -> None:
    """Write an attribute; strings as fixed-length UTF-8, never variable-length: those live in HDF5's
    global heap, which has no checksum, and a damaged global heap can hang the HDF5 library."""
    if isinstance(value, str):
        raw = value.encode("utf-8")
        obj.attrs.create(key, np.bytes_(raw), dtype=h5py.string_dtype("utf-8", max(1, len(raw))))
    elif isinstance(value, (list, tuple, np.ndarray)) and np.asarray(value).dtype.kind in "OUS":
        raise ValueError(f"attribute {key!r}: store a list of strings as one JSON string")
    else:
        obj.attrs[key] = value


def _digest(attrs: dict, extra: dict | None = None) -> str:
    blob = json.dumps({"attrs": {k: _plain(v) for k, v in attrs.items()}, "extra": extra or {}}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()


def _dt_of(env_config: dict) -> float:
    """Seconds per control step. The env guarantees frame_skip * timestep == 1 / control_hz."""
    hz = env_config.get("control_hz")
    if isinstance(hz, bool) or not isinstance(hz, (int, float)) or not math.isfinite(hz) or hz <= 0:
        raise ValueError(f"env_config['control_hz'] must be a positive number, not {hz!r}")
    step = env_config.get("timestep")
    if step is not None and (isinstance(step, bool) or not isinstance(step, (int, float))
                             or not math.isfinite(step) or step <= 0):
        raise ValueError(f"env_config['timestep'] must be a positive number, not {step!r}")
    return 1.0 / hz


def _image_size_of(env_config: dict) -> int:
    size = env_config.get("image_size")
    if isinstance(size, bool) or not isinstance(size, int) or size < 1:
        raise ValueError(f"env_config['image_size'] must be a positive integer, not {size!r}")
    return size


# ------------------------------------------------------------------------------------------------ writing
def _sign_demo(g: h5py.Group) -> None:
    """Store digests of a demo's arrays (all but the frames, which have per-frame CRCs) and attributes."""
    digests = {}

    def visit(key, obj):
        if isinstance(obj, h5py.Dataset) and key != "obs/rgb":
            digests[key] = _sha256(obj[()])
    g.visititems(visit)
    _set_attr(g, "sha256", json.dumps(digests, sort_keys=True))
    if "attrs_sha256" in g.attrs:
        del g.attrs["attrs_sha256"]
    _set_attr(g, "attrs_sha256", _digest(_attrs(g.name, g)))  # digest what a reader will read back


def _sign_file(f: h5py.File) -> None:
    """Store a digest of the file attributes and the demo split masks."""
    if "file_sha256" in f.attrs:
        del f.attrs["file_sha256"]
    masks = {s: [n.decode() for n in f[f"mask/{s}"][()]] for s in DEMO_SPLITS if f"mask/{s}" in f}
    _set_attr(f, "file_sha256", _digest(_attrs(f.filename, f), masks))


def resign(f: h5py.File) -> None:
    """Recompute every digest of a file opened for writing, after an edit: what a buggy writer would leave.
    The corruption campaign and the tests use it, so that only the format rules can catch their damage."""
    for name in f["data"]:
        _sign_demo(f["data"][name])
    _sign_file(f)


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


# ----------------------------------------------------------------------------------- guarded HDF5 access
# A corrupt file can make h5py, numpy or json raise almost anything (OSError, KeyError, ValueError,
# TypeError, UnicodeDecodeError, RuntimeError ...), so every access to the file goes through these
# helpers, which turn whatever it raised into a DatasetError that says where.
def _where(path, demo: str | None = None, array: str | None = None) -> str:
    return ": ".join(str(x) for x in (path, demo, array) if x is not None)


@contextmanager
def _guarded(where: str, what: str):
    try:
        yield
    except DatasetError:
        raise
    except Exception as e:
        raise DatasetError(f"{where}: {what} (corrupt or truncated file?): {type(e).__name__}: {e}") from e


def _child(where: str, parent, key: str, kind=h5py.Dataset):
    """parent[key], which must exist and be a dataset (or group)."""
    with _guarded(where, f"cannot look up {key}"):
        if key not in parent:
            raise DatasetError(f"{where}: missing {key}")
        obj = parent[key]
    if not isinstance(obj, kind):
        raise DatasetError(f"{where}: {key} is not a {'group' if kind is h5py.Group else 'dataset'}")
    return obj


def _attrs(where: str, obj) -> dict:
    """All attributes of an object, read now, so that a corrupt one fails here and not later.
    Strings come back as str (they are stored as fixed-length UTF-8 bytes)."""
    with _guarded(where, "cannot read attributes"):
        out = {k: obj.attrs[k] for k in obj.attrs.keys()}
        return {k: v.decode("utf-8") if isinstance(v, bytes) else v for k, v in out.items()}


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
