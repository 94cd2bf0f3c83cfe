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
The policy checkpoint campaign is `pivot_r.experiments.corruption_checkpoints`; what both share is in
`pivot_r.experiments.attacks`.
"""
from __future__ import annotations

import os
import shutil
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

import h5py
import numpy as np
import torch

from pivot_r.core.command import recorded_command
from pivot_r.core.config import RESULTS_DIR
from pivot_r.dataset import format as dataset_format
from pivot_r.dataset import hdf5 as data
from pivot_r.dataset.frame_source import HDF5Frames
from pivot_r.experiments.attacks import (BLOCK, Tally, Trial, campaign_parser, checked_options, run_trial,
                                         spread, truncate, write_report, xor, zero)
from pivot_r.training.samples import WaypointDataset

OUTCOMES = ("detected", "raw_exception", "harmless", "silently_wrong")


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
        lengths = spread(lengths, truncations)
    trials += [Trial("truncate", f"to {n} of {size} bytes", truncate(n)) for n in lengths]
    for width, attack in ((1, "flip_1_byte"), (8, "flip_8_bytes")):
        for s in range(flips):
            rng = np.random.default_rng([seed, width, s])
            offset = int(rng.integers(0, size - width + 1))
            mask = rng.integers(1, 256, width).astype(np.uint8)  # nonzero: every byte really changes
            trials.append(Trial(attack, f"seed {s}: offset {offset} xor {mask.tolist()}", xor(offset, mask)))
    offsets = list(range(0, size, BLOCK))
    if zero_blocks is not None and zero_blocks < len(offsets):
        offsets = spread(offsets, zero_blocks)
    trials += [Trial("zero_4k_block", f"at {o}", zero(o, BLOCK)) for o in offsets]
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


def run_campaign(pristine: Path, replacement: Path, workdir: Path, **trial_options) -> dict:
    global _REFERENCE
    pristine, replacement, workdir = Path(pristine), Path(replacement), Path(workdir)
    _REFERENCE = full_read(pristine)
    tally = Tally(OUTCOMES, "detected", ("raw_exception", "silently_wrong"), f"{workdir / 'attacked.hdf5'}: ", 160)
    for trial in make_trials(pristine, replacement, **trial_options):
        tally.add(trial, *run_trial(trial, pristine, workdir, _child))
    return {"attacks": tally.counts, "totals": tally.totals(), "failures": tally.failures, "examples": tally.examples,
            "dataset": {"file": pristine.name, "bytes": pristine.stat().st_size}}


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


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    p = campaign_parser("python -m pivot_r.experiments.corruption", __doc__, "corruption.json")
    args = p.parse_args(argv)
    options = checked_options(p, args)
    out = Path(args.out or RESULTS_DIR / "corruption.json")
    with tempfile.TemporaryDirectory(prefix="pivot_r_corruption_") as tmp:
        pristine, replacement = build_inputs(Path(tmp))
        report = run_campaign(pristine, replacement, Path(tmp), **options)
    report["command"] = recorded_command("pivot_r.experiments.corruption", argv)
    return write_report(out, report, format_table(report))


if __name__ == "__main__":
    sys.exit(main())
