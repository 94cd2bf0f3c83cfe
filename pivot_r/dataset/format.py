"""The demonstration dataset: one self-describing HDF5 file, written and read with every check.

Written by `pivot_r.dataset.writer.DatasetWriter`, read by `pivot_r.dataset.hdf5`; the training samples of it
(history windows, waypoint frames) are `pivot_r.training.samples.WaypointDataset`.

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
import re
import zlib
from contextlib import contextmanager

import h5py
import numpy as np

from pivot_r.dataset import waypoints as wp

FORMAT_VERSION = 2
LIBVER = ("v110", "v110")  # the first HDF5 format with checksummed metadata; readable by HDF5 >= 1.10
DEMO_SPLITS = ("train", "valid")
_DEMO_NAME = re.compile(r"demo_(0|[1-9][0-9]*)")
_RESERVED_ATTRS = ("plan", "num_samples", "sha256", "attrs_sha256")  # written by DatasetWriter itself
_SIGNATURES = ("sha256", "attrs_sha256")                             # not returned as metadata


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


@contextmanager
def _guarded(where: str, what: str):
    try:
        yield
    except DatasetError:
        raise
    except Exception as e:
        raise DatasetError(f"{where}: {what} (corrupt or truncated file?): {type(e).__name__}: {e}") from e


def _attrs(where: str, obj) -> dict:
    """All attributes of an object, read now, so that a corrupt one fails here and not later.
    Strings come back as str (they are stored as fixed-length UTF-8 bytes)."""
    with _guarded(where, "cannot read attributes"):
        out = {k: obj.attrs[k] for k in obj.attrs.keys()}
        return {k: v.decode("utf-8") if isinstance(v, bytes) else v for k, v in out.items()}
