"""Corruption campaign: attack copies of a small dataset and check that reading never serves bad data.

    python -m pivot_r.experiments.corruption --out data/results/corruption.json

It collects a small dataset (and a second one, to replace the first under an open reader), then
damages copies of it: truncations, 1-byte and 8-byte flips at random offsets over the whole file,
zeroed 4 KB blocks, deleted arrays, wrong shapes and dtypes, out-of-range values, and a file replaced
under an open `WaypointDataset`. Each damaged copy is read in full (the `WaypointDataset` index, every
item, `load_demo` of every demo) and classified:

    detected        reading raised DatasetError
    raw_exception   reading raised anything else, crashed the process or hung
    harmless        reading succeeded and everything read equals the pristine copy
    silently_wrong  reading succeeded but something differs from the pristine copy

The goal is 0 raw_exception and 0 silently_wrong. Each trial runs in a forked child, so a crash or
hang inside the HDF5 library is counted (as raw_exception) rather than ending the campaign.

    python -m pivot_r.experiments.corruption --checkpoints      # -> data/results/corruption_checkpoints.json

does the same for a policy checkpoint (issue 29, "checkpoints that cannot lie"): it collects 3 demos and
trains a tiny real checkpoint with `python -m pivot_r.train` (smoke preset), then damages copies of it:
truncations, an empty file, a zeroed file and zeroed 4 KB blocks, seeded 1-byte flips in the model's weight
bytes and anywhere in the file, foreign files (a dict, the state_dict alone, a list, text, the HDF5 dataset and
cache, a SimCLIP checkpoint, a plain zip, a folder), hostile pickles whose loading would run code, a
checkpoint from before digests, edits saved without a new digest and another version. Each copy is loaded
through `load_checkpoint` in a forked child and classified refused / raw_exception / harmless / silent (see
CKPT_OUTCOMES below); the first copy of each attack is also handed to `python -m pivot_r.evaluate --ckpt` and
`python -m pivot_r.train --resume`, which must exit with status 1 and one stderr line naming the file. The
goal is 0 raw_exception, 0 silent and every command-line check as expected.
"""
from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import pickle
import shutil
import struct
import subprocess
import sys
import tempfile
import time
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import h5py
import numpy as np
import torch

from pivot_r.core.io import save_torch, write_json
from pivot_r.core.command import recorded_command
from pivot_r.dataset import hdf5 as data
from pivot_r.dataset import format as dataset_format
from pivot_r.dataset.frame_source import HDF5Frames
from pivot_r.training.checkpoint import DIGEST_KEY, CheckpointError, load_checkpoint, save_checkpoint
from pivot_r.training.samples import WaypointDataset
from pivot_r.core.config import RESULTS_DIR

OUTCOMES = ("detected", "raw_exception", "harmless", "silently_wrong")
BLOCK = 4096


# ------------------------------------------------------------------------------------- reading everything
def full_read(path: Path, ds: WaypointDataset | None = None) -> dict:
    """Everything a user can read from the file, through the public API."""
    ds = ds if ds is not None else WaypointDataset(path, "pac+rsc", history=3, demo_split=None)
    try:
        items = [ds[i] for i in range(len(ds))]
    finally:
        if isinstance(ds.frames, HDF5Frames):
            ds.frames.close()
    with data.open_dataset(path) as f:
        names = data.demo_names(f)
        splits = {s: data.demo_names(f, s) for s in data.DEMO_SPLITS}
    return {"index": list(ds.index), "items": items, "splits": splits, "thresholds": data.read_thresholds(path),
            "demos": {n: data.load_demo(path, n) for n in names}}


def same(a, b) -> bool:
    """Exact equality of nested read results: same types, dtypes, shapes and bytes."""
    if isinstance(a, torch.Tensor):
        a = a.numpy()
    if isinstance(b, torch.Tensor):
        b = b.numpy()
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return (isinstance(a, np.ndarray) and isinstance(b, np.ndarray) and a.dtype == b.dtype
                and a.shape == b.shape and a.tobytes() == b.tobytes())
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return type(a) is type(b) and len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    return type(a) is type(b) and a == b


def classify(read: Callable[[], dict], reference: dict) -> tuple[str, str]:
    try:
        result = read()
    except data.DatasetError as e:
        return "detected", str(e)
    except Exception as e:  # the very thing this campaign looks for: any error that is not a DatasetError
        return "raw_exception", f"{type(e).__name__}: {e}"
    return ("harmless", "") if same(result, reference) else ("silently_wrong", "read succeeded with other values")


# ------------------------------------------------------------------------------------------------ attacks
@dataclass
class Trial:
    attack: str
    label: str                                   # what exactly was done, for the failure list
    damage: Callable[[Path], None] | None = None  # damages the copy in place
    read: Callable[[Path], dict] | None = None    # how to read it (default: full_read)


def _truncate(n: int):
    def damage(p: Path):
        with open(p, "r+b") as fh:
            fh.truncate(n)
    return damage


def _xor(offset: int, mask: np.ndarray):
    def damage(p: Path):
        with open(p, "r+b") as fh:
            fh.seek(offset)
            old = np.frombuffer(fh.read(len(mask)), np.uint8)
            fh.seek(offset)
            fh.write((old ^ mask[:len(old)]).tobytes())
    return damage


def _zero(offset: int, size: int):
    def damage(p: Path):
        with open(p, "r+b") as fh:
            fh.seek(offset)
            fh.write(b"\x00" * size)
    return damage


def _h5(edit: Callable[[h5py.File], None], resign: bool = False):
    """An edit through h5py. With `resign`, the file's digests are recomputed afterwards, as a buggy
    writer would produce them: then only the format rules (dtype, shape, range) can catch the damage."""
    def damage(p: Path):
        with h5py.File(p, "a") as f:
            edit(f)
            if resign:
                dataset_format.resign(f)
    return damage


def _replace_dataset(key: str, make: Callable[[np.ndarray], np.ndarray]):
    def edit(f: h5py.File):
        old = f[key][()]
        del f[key]
        f.create_dataset(key, data=make(old), fletcher32=True)
    return edit


def _set(key: str, index, value):
    def edit(f: h5py.File):
        f[key][index] = value
    return edit


def _delete(key: str):
    def edit(f: h5py.File):
        del f[key]
    return edit


def _objects(path: Path) -> list[str]:
    """Every dataset of the first demo, the masks, and some whole groups: what deletion attacks."""
    with h5py.File(path, "r") as f:
        keys: list[str] = []

        def visit(key, obj):
            if isinstance(obj, h5py.Dataset):
                keys.append(f"data/demo_0/{key}")
        f["data/demo_0"].visititems(visit)
        groups = ["data/demo_0/waypoints", "data/demo_0/obs", f"data/demo_{len(f['data']) - 1}", "mask"]
        return sorted(keys) + ["mask/train", "mask/valid"] + groups


def _swap_in(replacement: Path, p: Path) -> None:
    """Atomically put a copy of `replacement` at `p`, as a re-collection to the same --out would."""
    shutil.copy(replacement, p.with_suffix(".new"))
    os.replace(p.with_suffix(".new"), p)


def _replaced_under_reader(replacement: Path):
    """Index the file, then replace it with another collection before any item is read."""
    def read(p: Path) -> dict:
        ds = WaypointDataset(p, "pac+rsc", history=3, demo_split=None)
        _swap_in(replacement, p)
        return full_read(p, ds)
    return read


def _replaced_after_fork(replacement: Path):
    """Read an item (the file is open), replace the file, then read on as a forked DataLoader worker."""
    def read(p: Path) -> dict:
        ds = WaypointDataset(p, "pac+rsc", history=3, demo_split=None)
        ds[0]
        _swap_in(replacement, p)
        ds.frames._pid = -1  # what a worker forked from this process would see
        return full_read(p, ds)
    return read


def make_trials(pristine: Path, replacement: Path, flips: int = 30, zero_blocks: int | None = None,
                truncations: int | None = None, seed: int = 0) -> list[Trial]:
    """All attacks. `flips` seeds per flip attack; `zero_blocks` / `truncations` cap those (None: all)."""
    size = pristine.stat().st_size
    trials: list[Trial] = []
    lengths = sorted({0, 1, 8, 96, 512, 2048, BLOCK, size // 10, size // 4, size // 2, 3 * size // 4,
                      size - BLOCK, size - 512, size - 8, size - 1})
    lengths = [n for n in lengths if 0 <= n < size]
    if truncations is not None:
        lengths = [lengths[i] for i in np.linspace(0, len(lengths) - 1, truncations).round().astype(int)]
    trials += [Trial("truncate", f"to {n} of {size} bytes", _truncate(n)) for n in lengths]
    for width, attack in ((1, "flip_1_byte"), (8, "flip_8_bytes")):
        for s in range(flips):
            rng = np.random.default_rng([seed, width, s])
            offset = int(rng.integers(0, size - width + 1))
            mask = rng.integers(1, 256, width).astype(np.uint8)  # nonzero: every byte really changes
            trials.append(Trial(attack, f"seed {s}: offset {offset} xor {mask.tolist()}", _xor(offset, mask)))
    offsets = list(range(0, size, BLOCK))
    if zero_blocks is not None and zero_blocks < len(offsets):
        offsets = [offsets[i] for i in np.linspace(0, len(offsets) - 1, zero_blocks).round().astype(int)]
    trials += [Trial("zero_4k_block", f"at {o}", _zero(o, BLOCK)) for o in offsets]
    trials += [Trial("delete", key, _h5(_delete(key))) for key in _objects(pristine)]
    semantic = {
        "actions_shape_T_6": _replace_dataset("data/demo_0/actions", lambda a: a[:, :6]),
        "state_shape_T+1_3": _replace_dataset("data/demo_0/obs/state", lambda a: a[:, :3]),
        "nan_action": _set("data/demo_0/actions", (3, 2), np.nan),
        "primitive_minus_1": _set("data/demo_0/primitive", 0, -1),
        "float_waypoints": _replace_dataset("data/demo_0/waypoints/pac+rsc", lambda a: a.astype(np.float64)),
    }
    for attack, edit in semantic.items():
        trials.append(Trial(attack, "as edited", _h5(edit)))
        trials.append(Trial(attack, "edited, digests recomputed", _h5(edit, resign=True)))
    trials.append(Trial("replaced_under_reader", "before the first item", read=_replaced_under_reader(replacement)))
    trials.append(Trial("replaced_under_reader", "open, then a forked worker", read=_replaced_after_fork(replacement)))
    return trials


# ------------------------------------------------------------------------------------------------ running
_REFERENCE: dict | None = None  # the pristine read, inherited by the forked children


def _child(conn, trial: Trial, copy: Path) -> None:
    read = trial.read or full_read
    conn.send(classify(lambda: read(copy), _REFERENCE))
    conn.close()


def fresh_copy(pristine: Path, copy: Path) -> None:
    """`copy` as a byte copy of `pristine`, whatever an earlier trial left there (a folder, say)."""
    if copy.is_dir():
        shutil.rmtree(copy)
    shutil.copy(pristine, copy)


def run_trial(trial: Trial, pristine: Path, workdir: Path, timeout: float = 60.0, name: str = "attacked.hdf5",
              child_main: Callable = _child) -> tuple[str, str]:
    """Damage a fresh copy (workdir/name) and read it in a forked child (`child_main(conn, trial, copy)` sends
    back (outcome, message)); a crash or a hang counts as raw_exception."""
    copy = workdir / name
    fresh_copy(pristine, copy)
    if trial.damage is not None:
        trial.damage(copy)
    ctx = mp.get_context("fork")
    parent, child = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=child_main, args=(child, trial, copy))
    proc.start()
    child.close()
    try:
        if parent.poll(timeout):
            return parent.recv()
        return "raw_exception", f"no answer within {timeout:.0f} s (hang?)"
    except EOFError:
        proc.join(5)
        return "raw_exception", f"reader process died (exit code {proc.exitcode})"
    finally:
        if proc.is_alive():
            proc.kill()
        proc.join()
        parent.close()


def run_campaign(pristine: Path, replacement: Path, workdir: Path, **trial_options) -> dict:
    global _REFERENCE
    pristine, replacement, workdir = Path(pristine), Path(replacement), Path(workdir)
    _REFERENCE = full_read(pristine)
    tally = Tally(OUTCOMES, "detected", ("raw_exception", "silently_wrong"), f"{workdir / 'attacked.hdf5'}: ", 160)
    for trial in make_trials(pristine, replacement, **trial_options):
        tally.add(trial, *run_trial(trial, pristine, workdir))
    return {"attacks": tally.counts, "totals": tally.totals(), "failures": tally.failures, "examples": tally.examples,
            "dataset": {"file": pristine.name, "bytes": pristine.stat().st_size}}


class Tally:
    """Outcomes per attack, up to three distinct messages of the expected outcome per attack, and every failure."""

    def __init__(self, outcomes: tuple, expected: str, failing: tuple, strip: str, width: int):
        self.outcomes, self.expected, self.failing, self.strip, self.width = outcomes, expected, failing, strip, width
        self.counts: dict[str, dict[str, int]] = {}
        self.examples: dict[str, list[str]] = {}
        self.failures: list[dict] = []

    def add(self, trial, outcome: str, message: str) -> None:
        c = self.counts.setdefault(trial.attack, {"trials": 0, **{o: 0 for o in self.outcomes}})
        c["trials"] += 1
        c[outcome] += 1
        seen = self.examples.setdefault(trial.attack, [])
        kind = message.replace(self.strip, "")[:self.width]  # without the temporary path
        if outcome == self.expected and len(seen) < 3 and kind not in seen:
            seen.append(kind)
        if outcome in self.failing:
            self.failures.append({"attack": trial.attack, "trial": trial.label, "outcome": outcome, "message": message})

    def totals(self) -> dict[str, int]:
        return {"trials": sum(c["trials"] for c in self.counts.values()),
                **{o: sum(c[o] for c in self.counts.values()) for o in self.outcomes}}


def format_table(report: dict) -> str:
    head = f"{'attack':24s} {'trials':>6s} " + " ".join(f"{o:>14s}" for o in OUTCOMES)
    rows = [head, "-" * len(head)]
    for name, c in [*report["attacks"].items(), ("total", report["totals"])]:
        rows.append(f"{name:24s} {c['trials']:6d} " + " ".join(f"{c[o]:14d}" for o in OUTCOMES))
    return "\n".join(rows)


def build_inputs(workdir: Path) -> tuple[Path, Path]:
    """The pristine dataset and a second collection to replace it with."""
    from pivot_r.dataset.collect import collect

    pristine, replacement = Path(workdir) / "pristine.hdf5", Path(workdir) / "replacement.hdf5"
    for seed, out in ((0, pristine), (1, replacement)):
        summary = collect(levels=[1], skills=["pick", "push_front"], episodes=1, seed=seed, out=out,
                          image_size=32, valid_fraction=0.5, progress=False)
        if summary["kept"] < 1:
            raise RuntimeError(f"the expert kept no demo for the campaign's dataset: {summary}")
    return pristine, replacement


# ------------------------------------------------------------------------------- checkpoints (--checkpoints)
# The policy checkpoint campaign: a tiny real checkpoint (collected, cached and trained by the project's own
# command lines), damaged in every way issue 29 lists, each copy loaded through `load_checkpoint` (the one
# reader of policy checkpoints) in a forked child, and the first copy of each attack also handed to the real
# command lines (`python -m pivot_r.evaluate --ckpt`, `python -m pivot_r.train --resume`).
#     refused        load_checkpoint raised CheckpointError, one line naming the file
#     raw_exception  anything else: another exception, a CheckpointError of several lines or not naming the
#                    file, a crash or a hang of the loader
#     harmless       it loaded, and everything in it equals the pristine checkpoint
#     silent         it loaded with other content, or loading ran code the file carried
CKPT_OUTCOMES = ("refused", "raw_exception", "harmless", "silent")
CKPT_NAME = "last.pt"
RAN_MARKER = "code_ran.marker"  # the hostile pickles create this file when they are unpickled
_CKPT_REFERENCE: dict | None = None  # the pristine checkpoint, inherited by the forked children


class _Hostile:
    """Unpickled, it opens (creates) the marker file: any code run at load time would be as easy."""

    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):
        return open, (self.marker, "w")


def _write_bytes(data: bytes):
    def damage(p: Path):
        p.write_bytes(data)
    return damage


def _copy_from(source: Path):
    def damage(p: Path):
        shutil.copy(source, p)
    return damage


def _torch_saved(make: Callable[[], object]):
    """Replace the file by what torch.save writes for `make()` (save_torch: the project's own writer)."""
    def damage(p: Path):
        save_torch(make(), p)
    return damage


def _zero_file(p: Path) -> None:
    p.write_bytes(bytes(p.stat().st_size))


def _a_folder(p: Path) -> None:
    p.unlink()
    p.mkdir()


def _plain_zip(p: Path) -> None:
    with zipfile.ZipFile(p, "w") as z:
        z.writestr("notes.txt", "a zip archive, but not torch's")


def _tensors(value, where: str = ""):
    """(path, tensor) of every tensor in a nested checkpoint."""
    if isinstance(value, torch.Tensor):
        yield where, value
    elif isinstance(value, dict):
        for k, v in value.items():
            yield from _tensors(v, f"{where}.{k}" if where else str(k))
    elif isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            yield from _tensors(v, f"{where}[{i}]")


def tensor_records(path: Path, ck: dict) -> list[dict]:
    """The tensor storages of a torch archive: each record's name, where its bytes lie in the file, their count,
    and the checkpoint entry they hold (None where the bytes match no single tensor, e.g. two zero vectors)."""
    by_bytes: dict[bytes, list[str]] = {}
    for where, t in _tensors(ck):
        by_bytes.setdefault(t.detach().contiguous().reshape(-1).view(torch.uint8).numpy().tobytes(), []).append(where)
    records = []
    with zipfile.ZipFile(path) as z, open(path, "rb") as fh:
        for info in z.infolist():
            if info.filename.split("/", 1)[-1].startswith("data/") and info.compress_type == zipfile.ZIP_STORED:
                fh.seek(info.header_offset + 26)
                name_len, extra_len = struct.unpack("<HH", fh.read(4))
                offset = info.header_offset + 30 + name_len + extra_len
                fh.seek(offset)
                owners = by_bytes.get(fh.read(info.file_size), [])
                records.append({"record": info.filename, "offset": offset, "bytes": info.file_size,
                                "tensor": owners[0] if len(owners) == 1 else None})
    return records


def make_checkpoint_trials(pristine: Path, foreign: dict[str, Path], workdir: Path, flips: int = 30,
                           zero_blocks: int | None = None, truncations: int | None = None,
                           seed: int = 0) -> list[Trial]:
    """All checkpoint attacks. `foreign`: real files of other kinds (dataset, cache, metrics, encoder)."""
    ck = load_checkpoint(pristine)
    size = pristine.stat().st_size
    marker = workdir / RAN_MARKER
    trials: list[Trial] = []
    lengths = sorted({1, 8, 64, 512, BLOCK, size // 10, size // 4, size // 2, 3 * size // 4, size - BLOCK,
                      size - 512, size - 22, size - 8, size - 1})
    lengths = [n for n in lengths if 0 < n < size]
    if truncations is not None:
        lengths = [lengths[i] for i in np.linspace(0, len(lengths) - 1, truncations).round().astype(int)]
    trials += [Trial("truncated", f"to {n} of {size} bytes", _truncate(n)) for n in lengths]
    trials.append(Trial("empty", "0 bytes", _truncate(0)))
    trials.append(Trial("zeroed_file", f"all {size} bytes zero", _zero_file))
    offsets = list(range(0, size, BLOCK))
    if zero_blocks is not None and zero_blocks < len(offsets):
        offsets = [offsets[i] for i in np.linspace(0, len(offsets) - 1, zero_blocks).round().astype(int)]
    trials += [Trial("zeroed_4k_block", f"at {o}", _zero(o, BLOCK)) for o in offsets]
    weights = [r for r in tensor_records(pristine, ck) if (r["tensor"] or "").startswith("model_state.")]
    weight_bytes = np.array([r["bytes"] for r in weights], dtype=np.float64)
    for s in range(flips):
        rng = np.random.default_rng([seed, 1, s])
        r = weights[int(rng.choice(len(weights), p=weight_bytes / weight_bytes.sum()))]
        at = int(rng.integers(0, r["bytes"]))
        mask = np.array([rng.integers(1, 256)], dtype=np.uint8)  # nonzero: the byte really changes
        trials.append(Trial("flip_weight_byte", f"seed {s}: {r['tensor']} byte {at} (file offset {r['offset'] + at}) "
                                                f"xor {int(mask[0])}", _xor(r["offset"] + at, mask)))
    for s in range(flips):
        rng = np.random.default_rng([seed, 2, s])
        offset, mask = int(rng.integers(0, size)), np.array([rng.integers(1, 256)], dtype=np.uint8)
        trials.append(Trial("flip_any_byte", f"seed {s}: offset {offset} xor {int(mask[0])}", _xor(offset, mask)))
    trials += [
        Trial("foreign_dict", "torch.save of a dict of tensors", _torch_saved(lambda: {"weights": torch.ones(3)})),
        Trial("foreign_dict", "torch.save of the model's state_dict alone", _torch_saved(lambda: ck["model_state"])),
        Trial("foreign_list", "torch.save of a list of tensors",
              _torch_saved(lambda: list(ck["model_state"].values()))),
        Trial("foreign_text", "a JSON file (the run's metrics.json)", _copy_from(foreign["text"])),
        Trial("foreign_text", "a line of text", _write_bytes(b"not a checkpoint\n")),
        Trial("foreign_hdf5", "the training dataset (HDF5)", _copy_from(foreign["dataset"])),
        Trial("foreign_hdf5", "the feature cache (HDF5)", _copy_from(foreign["cache"])),
        Trial("foreign_torch_file", "a SimCLIP encoder checkpoint", _copy_from(foreign["encoder"])),
        Trial("foreign_torch_file", "a zip archive that is not torch's", _plain_zip),
        Trial("not_a_file", "a folder where the checkpoint should be", _a_folder),
        Trial("hostile_pickle", "the checkpoint with an object whose unpickling runs code, torch.save'd",
              _torch_saved(lambda: {**ck, "extra": _Hostile(marker)})),
        Trial("hostile_pickle", "a bare pickle whose unpickling runs code",
              _write_bytes(pickle.dumps(_Hostile(marker), protocol=2))),
        Trial("predates_digest", "version 1, as train wrote it before digests",
              _torch_saved(lambda: {**{k: v for k, v in ck.items() if k != DIGEST_KEY}, "version": 1})),
        Trial("edited_not_resigned", "one weight changed by 1e-3, saved again with the old digest",
              _torch_saved(lambda: _edited_weight(ck))),
        Trial("edited_not_resigned", "step changed, saved again with the old digest",
              _torch_saved(lambda: {**ck, "step": ck["step"] + 1})),
        Trial("other_version", "version 3, signed", lambda p: save_checkpoint({**ck, "version": 3}, p)),
    ]
    return trials


def _edited_weight(ck: dict) -> dict:
    state = dict(ck["model_state"])
    name = next(k for k, v in state.items() if v.is_floating_point() and v.numel())
    t = state[name].clone()
    t.view(-1)[0] += 1e-3
    return {**ck, "model_state": {**state, name: t}}


def classify_checkpoint(path: Path, reference: dict) -> tuple[str, str]:
    try:
        ck = load_checkpoint(path)
    except CheckpointError as e:
        message = str(e)
        if "\n" in message or str(path) not in message:
            return "raw_exception", f"unclear CheckpointError: {message!r}"
        return "refused", message
    except Exception as e:  # the very thing this campaign looks for
        return "raw_exception", f"{type(e).__name__}: {e}"
    return ("harmless", "") if same(ck, reference) else ("silent", "loaded with other content than the pristine")


def _address_space_limit(extra: int = 4 << 30) -> None:
    """Cap the child's address space a few GB above what it has: a damaged size field then fails to allocate
    instead of filling a shared machine's memory."""
    try:
        import resource

        vm = next(int(l.split()[1]) * 1024 for l in open("/proc/self/status") if l.startswith("VmSize:"))
        resource.setrlimit(resource.RLIMIT_AS, (vm + extra, resource.getrlimit(resource.RLIMIT_AS)[1]))
    except (OSError, ValueError, StopIteration, ImportError):
        pass


def _checkpoint_child(conn, trial: Trial, copy: Path) -> None:
    _address_space_limit()
    conn.send(classify_checkpoint(copy, _CKPT_REFERENCE))
    conn.close()


def run_checkpoint_trial(trial: Trial, pristine: Path, workdir: Path) -> tuple[str, str]:
    marker = workdir / RAN_MARKER
    marker.unlink(missing_ok=True)
    outcome, message = run_trial(trial, pristine, workdir, name=CKPT_NAME, child_main=_checkpoint_child)
    if marker.exists():
        marker.unlink()
        return "silent", f"loading ran code the file carried ({outcome}: {message})"
    return outcome, message


# ----------------------------------------------------------------------------------- the command lines
def _cli(cmd: list[str], path: Path, expect_rc: int, timeout: float = 600) -> dict:
    """Run a command line on a checkpoint; a refusal must be exit status 1 and one stderr line naming the file."""
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)
    except subprocess.TimeoutExpired:
        return {"rc": None, "stderr": [f"no exit within {timeout:.0f} s"], "ok": False}
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    if expect_rc == 0:  # a good file: it runs (its stderr is progress bars; the last line is kept)
        return {"rc": r.returncode, "stderr": lines[-1:], "ok": r.returncode == 0}
    ok = r.returncode == expect_rc and len(lines) == 1 and "Traceback" not in r.stderr and str(path) in lines[0]
    return {"rc": r.returncode, "stderr": lines if len(lines) <= 3 else [*lines[:1], "...", *lines[-2:]], "ok": ok}


def cli_checks(trial: Trial, pristine: Path, run: dict, workdir: Path, expect_rc: int = 1) -> dict:
    """The damaged copy as <out>/last.pt of a run folder: `evaluate --ckpt` on it and `train --resume` of it."""
    folder = workdir / "cli_run"
    folder.mkdir(exist_ok=True)
    copy = folder / CKPT_NAME
    fresh_copy(pristine, copy)
    if trial.damage is not None:
        trial.damage(copy)
    py = [sys.executable, "-m"]
    evaluate = _cli([*py, "pivot_r.evaluate", "--ckpt", str(copy), "--levels", "1", "--skills", "pick", "--episodes",
                     "1", "--workers", "1", "--out", str(workdir / "cli_eval")], copy, expect_rc)
    shutil.rmtree(workdir / "cli_eval", ignore_errors=True)
    resume = _cli([*py, "pivot_r.train", *run["train_args"], "--out", str(folder), "--resume"], copy, expect_rc)
    for check in (evaluate, resume):  # the report names the temporary folder <tmp>
        check["stderr"] = [line.replace(str(workdir), "<tmp>") for line in check["stderr"]]
    return {"trial": trial.label, "evaluate": evaluate, "train_resume": resume,
            "ok": evaluate["ok"] and resume["ok"]}


def train_arguments(dataset: Path, cache: Path, steps: int) -> list[str]:
    return ["--model", "pivot_r", "--preset", "smoke", "--dataset", str(dataset), "--cache", str(cache),
            "--image-encoder", "simclip:random", "--text-encoder", "minilm", "--steps", str(steps), "--threads", "1"]


def build_checkpoint(workdir: Path, steps: int = 2) -> dict:
    """A tiny real policy checkpoint: 3 level-1 pick demos collected at 32 px, then `python -m pivot_r.train`
    (the smoke preset, `steps` steps; it builds the feature cache), in a subprocess as a user runs it. Also the
    foreign files the attacks use: the dataset, the cache, the run's metrics.json and a SimCLIP checkpoint."""
    from pivot_r.dataset.collect import collect
    from pivot_r.encoders.simclip import DEFAULT_ARCH, SimCLIP, save_checkpoint as save_encoder

    workdir = Path(workdir)
    dataset, cache, out = workdir / "ckpt_data.hdf5", workdir / "ckpt_data.cache.h5", workdir / "ckpt_run"
    summary = collect(levels=[1], skills=["pick"], episodes=3, seed=0, out=dataset, image_size=32,
                      valid_fraction=0.34, progress=False)
    if summary["kept"] < 2:
        raise RuntimeError(f"the expert kept fewer than 2 demos for the checkpoint campaign: {summary}")
    args = train_arguments(dataset, cache, steps)
    r = subprocess.run([sys.executable, "-m", "pivot_r.train", *args, "--out", str(out)], capture_output=True,
                       text=True, timeout=1200, env={**os.environ, "OMP_NUM_THREADS": "1"})
    if r.returncode != 0:
        raise RuntimeError(f"training the campaign's checkpoint failed: {r.stderr[-2000:]}")
    encoder = save_encoder(SimCLIP(DEFAULT_ARCH, 0), workdir / "simclip_random.pt")
    return {"checkpoint": out / CKPT_NAME, "train_args": args, "steps": steps,
            "foreign": {"dataset": dataset, "cache": cache, "text": out / "metrics.json", "encoder": encoder}}


def run_checkpoint_campaign(run: dict, workdir: Path, cli_attacks: int | None = None, **trial_options) -> dict:
    """Every attack on copies of run["checkpoint"] (build_checkpoint's), and the command lines on the first
    trial of each attack (of the first `cli_attacks` attacks; None: all), plus the pristine file as a control."""
    global _CKPT_REFERENCE
    workdir = Path(workdir)
    pristine = Path(run["checkpoint"])
    _CKPT_REFERENCE = load_checkpoint(pristine)
    trials = make_checkpoint_trials(pristine, run["foreign"], workdir, **trial_options)
    tally = Tally(CKPT_OUTCOMES, "refused", ("raw_exception", "silent"), f"{workdir / CKPT_NAME}: ", 200)
    harmless = []
    for trial in trials:
        outcome, message = run_checkpoint_trial(trial, pristine, workdir)
        if outcome == "harmless":
            harmless.append({"attack": trial.attack, "trial": trial.label})
        tally.add(trial, outcome, message)
    failures = tally.failures
    cli: dict[str, dict] = {}
    if cli_attacks is None or cli_attacks > 0:
        cli["pristine (control)"] = cli_checks(Trial("control", "the pristine checkpoint"), pristine, run, workdir,
                                               expect_rc=0)
        firsts = list({t.attack: t for t in reversed(trials)}.values())[::-1]  # the first trial of each attack
        for trial in firsts[:cli_attacks]:
            cli[trial.attack] = cli_checks(trial, pristine, run, workdir)
        for name, check in cli.items():
            if not check["ok"]:
                failures.append({"attack": name, "trial": check["trial"], "outcome": "cli",
                                 "message": json.dumps({k: check[k] for k in ("evaluate", "train_resume")})})
    records = tensor_records(pristine, _CKPT_REFERENCE)
    weights = [r for r in records if (r["tensor"] or "").startswith("model_state.")]
    return {"attacks": tally.counts, "totals": tally.totals(), "failures": failures, "examples": tally.examples,
            "harmless": harmless,
            "cli": {"checked": len(cli), "ok": sum(c["ok"] for c in cli.values()), "runs": cli},
            "checkpoint": {"file": pristine.name, "bytes": pristine.stat().st_size, "model": "pivot_r",
                           "preset": "smoke", "train_steps": run["steps"], "tensor_records": len(records),
                           "weight_records": len(weights), "weight_bytes": sum(r["bytes"] for r in weights)}}


def format_checkpoint_table(report: dict) -> str:
    head = f"{'attack':22s} {'trials':>6s} " + " ".join(f"{o:>13s}" for o in CKPT_OUTCOMES)
    rows = [head, "-" * len(head)]
    for name, c in [*report["attacks"].items(), ("total", report["totals"])]:
        rows.append(f"{name:22s} {c['trials']:6d} " + " ".join(f"{c[o]:13d}" for o in CKPT_OUTCOMES))
    cli = report["cli"]
    rows.append(f"command lines (evaluate --ckpt, train --resume): {cli['ok']} of {cli['checked']} checks as expected")
    return "\n".join(rows)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    p = argparse.ArgumentParser(prog="python -m pivot_r.experiments.corruption", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoints", action="store_true",
                   help="attack a policy checkpoint instead of the dataset "
                        "(default --out: data/results/corruption_checkpoints.json)")
    p.add_argument("--out", default=None,
                   help="where to write the JSON report (default: data/results/corruption.json)")
    p.add_argument("--flips", type=int, default=30, help="seeds per flip attack")
    p.add_argument("--zero-blocks", type=int, default=None, help="at most this many zeroed blocks (default: all)")
    p.add_argument("--seed", type=int, default=0, help="seed of the flip offsets")
    p.add_argument("--truncations", type=int, default=None, help="at most this many truncations (default: all)")
    p.add_argument("--cli-checks", type=int, default=None,
                   help="--checkpoints: run the command lines on the first trial of this many attacks (default: all; "
                        "0: none, nor the control)")
    args = p.parse_args(argv)
    if args.flips < 1 or any(n is not None and n < 1 for n in (args.zero_blocks, args.truncations)):
        p.error("--flips, --zero-blocks and --truncations must be >= 1")
    if args.cli_checks is not None and (args.cli_checks < 0 or not args.checkpoints):
        p.error("--cli-checks takes a count >= 0, with --checkpoints")
    default_out = "corruption_checkpoints.json" if args.checkpoints else "corruption.json"
    out = Path(args.out or RESULTS_DIR / default_out)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="pivot_r_corruption_") as tmp:
        options = dict(flips=args.flips, zero_blocks=args.zero_blocks, truncations=args.truncations, seed=args.seed)
        if args.checkpoints:
            run = build_checkpoint(Path(tmp))
            report = run_checkpoint_campaign(run, Path(tmp), cli_attacks=args.cli_checks, **options)
        else:
            pristine, replacement = build_inputs(Path(tmp))
            report = run_campaign(pristine, replacement, Path(tmp), **options)
    report["command"] = recorded_command("pivot_r.experiments.corruption", argv)
    if args.checkpoints:
        report["runtime_s"] = round(time.perf_counter() - t0, 1)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_json(out, report, indent=2)
    print(format_checkpoint_table(report) if args.checkpoints else format_table(report))
    for failure in report["failures"]:
        print(f"{failure['outcome']}: {failure['attack']} ({failure['trial']}): {failure['message']}")
    print(f"-> {out}")
    return 0 if not report["failures"] else 1

if __name__ == "__main__":
    sys.exit(main())
