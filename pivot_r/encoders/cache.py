"""The feature cache: a dataset's frames through a frozen image encoder, once, stored as fp16 tokens.

Training then reads tokens instead of pixels: `CachedFrames` is a frame source for
`pivot_r.training.samples.WaypointDataset(path, frames=CachedFrames(...))`, whose items' "rgb" become
(h, num_tokens, dim) float16 tokens and "waypoint_rgb" (num_tokens, dim).

Layout (one HDF5 file, default data/cache/<dataset stem>.<encoder name>.h5):
    /demo_N/tokens   (T+1, num_tokens, dim) float16   every frame of the demo (M_t may be frame T)
    file attributes: format, encoder (its spec), checkpoint (sha256 of its weights or "random:<seed>"),
        dataset_content_id, num_tokens, dim, num_demos, complete
A cache names what it was computed from, and `CachedFrames` refuses (DatasetError) one computed from another
encoder, another checkpoint or another collection of the dataset: stale features would train silently wrong.
A feature cache at the path, current or stale, is derived data and is reused or rebuilt; any other file there (the
training dataset itself, a text file) is never replaced: `check_cache_path` refuses it (OutputError) before any work.

Building is resumable per demo: demos are written into a hidden partial file that is renamed into place when
every demo is in, so an interrupted build never leaves a cache under the final name, and the next build
encodes only the demos still missing. A lock file makes concurrent builders (one per torchrun rank) wait for
one another instead of writing the same file.
"""
from __future__ import annotations

import fcntl
import os
import re
from contextlib import contextmanager
from pathlib import Path

import h5py
import numpy as np

from pivot_r.core.config import DATA_DIR
from pivot_r.core.outputs import OutputError, check_creatable
from pivot_r.dataset.hdf5 import DatasetError, file_info, open_dataset
from pivot_r.dataset.frame_source import HDF5Frames
from pivot_r.encoders.base import ImageEncoder

FORMAT = "pivot_r.feature_cache"
VERSION = 1


def sanitise(name: str) -> str:
    """An encoder spec as a file-name part: "simclip:/a/b.pt" -> "simclip_a_b.pt"."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("_") or "encoder"


def default_path(dataset_path: str | Path, encoder: ImageEncoder | None) -> Path:
    """data/cache/<dataset stem>.<encoder name>.h5 (`<encoder>` literally when no encoder is given)."""
    name = sanitise(encoder.name) if encoder is not None else "<encoder>"
    return DATA_DIR / "cache" / f"{Path(dataset_path).stem}.{name}.h5"


def content_id_of(dataset_path: str | Path) -> str:
    with open_dataset(dataset_path) as f:
        return file_info(dataset_path, f).content_id


def _attrs(encoder: ImageEncoder, content_id: str) -> dict:
    return {"format": FORMAT, "version": VERSION, "encoder": encoder.name, "checkpoint": encoder.checkpoint,
            "dataset_content_id": content_id, "num_tokens": encoder.num_tokens, "dim": encoder.dim}


def is_feature_cache(path: str | Path) -> bool:
    """Is the file at `path` a feature cache (of any dataset and encoder)? Its format attribute says."""
    try:
        with h5py.File(path, "r") as f:
            fmt = f.attrs.get("format")
    except (OSError, ValueError):
        return False
    return (fmt.decode() if isinstance(fmt, bytes) else fmt) == FORMAT


def _refuse_foreign(out: Path, dataset_path: Path, flag: str) -> None:
    if out.is_dir():
        raise OutputError(f"{flag} {out} is an existing directory; name a file")
    if not out.exists():
        return
    if dataset_path.exists() and os.path.samefile(out, dataset_path):
        raise OutputError(f"{flag} {out} is the training dataset; a feature cache is a file of its own (default "
                          f"{default_path(dataset_path, None)})")
    if not is_feature_cache(out):
        raise OutputError(f"{flag} {out} exists and is not a feature cache, so it is not replaced; name another "
                          f"{flag} (or the default, without it), or move the file away")


def check_cache_path(out_path: str | Path, dataset_path: str | Path, flag: str = "--cache") -> Path:
    """Refuse, before any work, a cache path that could not be written or that names anything but a feature cache
    (a feature cache there, of this dataset and encoder or stale, is reused or rebuilt)."""
    out = Path(out_path)
    _refuse_foreign(out, Path(dataset_path), flag)
    return check_creatable(out, flag)


@contextmanager
def _locked(path: Path):
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_name(f".{path.name}.lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def _demo_lengths(dataset_path: Path) -> tuple[str, list[tuple[str, int]]]:
    from pivot_r.dataset.hdf5 import read_demo

    with open_dataset(dataset_path) as f:
        info = file_info(dataset_path, f)
        return info.content_id, [(name, read_demo(dataset_path, f, name, info)["T"] + 1) for name in info.demos]


def build_cache(dataset_path: str | Path, encoder: ImageEncoder, out_path: str | Path | None = None,
                batch_size: int = 64, progress: bool = True, max_demos: int | None = None) -> Path:
    """Encode every frame of every demo (both demo splits) and write the cache; returns its path.

    A complete, current cache at `out_path` is returned as it is, a stale one rebuilt; any other file there is
    refused (OutputError), never replaced. `max_demos` stops after that many demos in all (the partial file stays,
    and the next call resumes it): for tests of resumption.
    """
    from tqdm.auto import tqdm

    dataset_path = Path(dataset_path)
    out = Path(out_path) if out_path is not None else default_path(dataset_path, encoder)
    check_cache_path(out, dataset_path, "cache path")  # before the lock file and any folder are made
    content_id, demos = _demo_lengths(dataset_path)
    want = _attrs(encoder, content_id)
    with _locked(out):
        _refuse_foreign(out, dataset_path, "cache path")  # again under the lock: another process may have written it
        if out.exists() and _matches(out, want):
            return out
        partial = out.with_name(f".{out.name}.partial")
        if partial.exists() and not _matches(partial, want, complete=False):
            partial.unlink()  # made from another encoder or dataset: start again
        frames = HDF5Frames(dataset_path, content_id)
        try:
            with h5py.File(partial, "a") as f:
                f.attrs.update({**want, "complete": False})
                done = {n for n in f if f[n].attrs.get("done", False)}
                for n in [n for n in f if n not in done]:
                    del f[n]  # written when the last build stopped
                todo = [(n, T) for n, T in demos if n not in done]
                if max_demos is not None:
                    todo = todo[:max(0, max_demos - len(done))]
                bar = tqdm(total=sum(T for _, T in todo), unit="frame", desc=f"cache {out.name}", disable=not progress)
                for name, T in todo:
                    ds = f.create_dataset(f"{name}/tokens", (T, encoder.num_tokens, encoder.dim), np.float16,
                                          chunks=(1, encoder.num_tokens, encoder.dim), fletcher32=True)
                    for i in range(0, T, batch_size):
                        idx = np.arange(i, min(T, i + batch_size))
                        ds[i:i + len(idx)] = encoder.encode_numpy(frames.read(name, idx), batch_size).astype(np.float16)
                        bar.update(len(idx))
                    f[name].attrs["done"] = True
                    f.flush()
                bar.close()
                finished = all(n in f and f[n].attrs.get("done", False) for n, _ in demos)
                if finished:
                    f.attrs.update({"complete": True, "num_demos": len(demos)})
        finally:
            frames.close()
        if finished:
            os.replace(partial, out)
    return out


def _matches(path: Path, want: dict, complete: bool = True) -> bool:
    try:
        with h5py.File(path, "r") as f:
            attrs = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()}
    except OSError:
        return False
    same = all(_plain(attrs.get(k)) == v for k, v in want.items())
    return same and (bool(attrs.get("complete")) or not complete)


def _plain(v):
    return v.item() if isinstance(v, np.generic) else v


class CachedFrames:
    """A frame source of cached tokens: `read(demo_name, indices) -> (n, num_tokens, dim) float16`.

    It is checked against what the caller expects (the dataset's content id, the encoder's name and checkpoint)
    when made and again whenever the file is (re)opened, e.g. in a DataLoader worker after a fork.
    """

    def __init__(self, cache_path: str | Path, dataset_content_id: str, encoder_name: str, checkpoint: str):
        self.path = Path(cache_path)
        self.expected = {"dataset_content_id": dataset_content_id, "encoder": encoder_name, "checkpoint": checkpoint}
        self._file: h5py.File | None = None
        self._pid = os.getpid()
        self._open()

    def _open(self) -> h5py.File:
        if self._file is not None and self._pid != os.getpid():
            self._file = None  # inherited through a fork: never use it here
        if self._file is None:
            if not self.path.exists():
                raise DatasetError(f"{self.path}: no such feature cache (build it with "
                                   "pivot_r.encoders.cache.build_cache or open_cache)")
            try:
                f = h5py.File(self.path, "r")
            except OSError as e:
                raise DatasetError(f"{self.path}: cannot be read as a feature cache: {e}") from e
            attrs = {k: _plain(v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()}
            problem = None
            if attrs.get("format") != FORMAT or attrs.get("version") != VERSION or not attrs.get("complete"):
                problem = f"is not a complete feature cache of version {VERSION}"
            else:
                wrong = {k: (attrs.get(k), v) for k, v in self.expected.items() if attrs.get(k) != v}
                if wrong:
                    problem = "is stale: " + "; ".join(f"{k} is {got!r}, expected {exp!r}" for k, (got, exp) in wrong.items())
            if problem:
                f.close()
                raise DatasetError(f"{self.path}: {problem}; rebuild it with pivot_r.encoders.cache.build_cache")
            self.num_tokens, self.dim = int(attrs["num_tokens"]), int(attrs["dim"])
            self._file, self._pid = f, os.getpid()
        return self._file

    def read(self, demo, indices) -> np.ndarray:
        name = demo if isinstance(demo, str) else str(demo.name).rsplit("/", 1)[-1]
        f = self._open()
        if name not in f:
            raise DatasetError(f"{self.path}: has no tokens for {name!r}")
        ds = f[name]["tokens"]
        indices = np.asarray(indices, dtype=np.int64)
        if indices.ndim != 1 or np.any(indices < 0) or np.any(indices >= len(ds)):
            raise IndexError(f"{self.path}: {name}: frame indices {indices.tolist()} outside 0..{len(ds) - 1}")
        unique, inverse = np.unique(indices, return_inverse=True)
        try:
            got = ds[unique]  # h5py verifies each chunk's fletcher32 checksum as it reads it
        except OSError as e:
            raise DatasetError(f"{self.path}: {name}: tokens fail to read (corrupt file?): {e}") from e
        return got[inverse]

    def close(self) -> None:
        if self._file is not None and self._pid == os.getpid():
            try:
                self._file.close()
            except Exception:
                pass
        self._file = None

    def __getstate__(self):
        state = dict(self.__dict__)
        state["_file"] = None
        return state

    def __del__(self):
        if os is not None:  # at interpreter exit the os module may be gone first: h5py closes the file then
            self.close()


def open_cache(dataset_path: str | Path, encoder: ImageEncoder, out_path: str | Path | None = None,
               batch_size: int = 64, progress: bool = True) -> CachedFrames:
    """The cache of `dataset_path` under `encoder`, built when missing and rebuilt when stale (it is derived
    data, named by dataset and encoder, so a stale one at the default path is always safe to replace)."""
    path = build_cache(dataset_path, encoder, out_path, batch_size, progress)
    return CachedFrames(path, content_id_of(dataset_path), encoder.name, encoder.checkpoint)
