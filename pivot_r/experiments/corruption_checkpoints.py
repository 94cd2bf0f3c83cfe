"""Checkpoint corruption campaign: attack copies of a policy checkpoint and check that loading never serves bad
content (issue 29, "checkpoints that cannot lie").

    python -m pivot_r.experiments.corruption_checkpoints      # -> data/results/corruption_checkpoints.json

It collects 3 demos and trains a tiny real checkpoint with `python -m pivot_r.train` (smoke preset), then damages
copies of it: truncations, an empty file, a zeroed file and zeroed 4 KB blocks, seeded 1-byte flips in the model's
weight bytes and anywhere in the file, foreign files (a dict, the state_dict alone, a list, text, the HDF5 dataset
and cache, a SimCLIP checkpoint, a plain zip, a folder), hostile pickles whose loading would run code, a
checkpoint from before digests, edits saved without a new digest and another version. Each copy is loaded
through `load_checkpoint` (the one reader of policy checkpoints) in a forked child and classified:

    refused        load_checkpoint raised CheckpointError, one line naming the file
    raw_exception  anything else: another exception, a CheckpointError of several lines or not naming the
                   file, a crash or a hang of the loader
    harmless       it loaded, and everything in it equals the pristine checkpoint
    silent         it loaded with other content, or loading ran code the file carried

The first copy of each attack is also handed to the real command lines, `python -m pivot_r.evaluate --ckpt` and
`python -m pivot_r.train --resume` (`pivot_r.experiments.checkpoint_cli`), which must exit with status 1 and one
stderr line naming the file. The goal is 0 raw_exception, 0 silent and every command-line check as expected.
"""
from __future__ import annotations

import json
import pickle
import shutil
import struct
import sys
import tempfile
import time
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from pivot_r.core.command import recorded_command
from pivot_r.core.config import RESULTS_DIR
from pivot_r.core.io import save_torch
from pivot_r.experiments.attacks import (BLOCK, Tally, Trial, campaign_parser, checked_options, run_trial,
                                         spread, truncate, write_report, xor, zero)
from pivot_r.experiments.checkpoint_cli import CKPT_NAME, build_checkpoint, cli_checks
from pivot_r.experiments.corruption import same
from pivot_r.training.checkpoint import DIGEST_KEY, CheckpointError, load_checkpoint, save_checkpoint

CKPT_OUTCOMES = ("refused", "raw_exception", "harmless", "silent")
RAN_MARKER = "code_ran.marker"  # the hostile pickles create this file when they are unpickled
_CKPT_REFERENCE: dict | None = None  # the pristine checkpoint, inherited by the forked children


# ------------------------------------------------------------------------------------------------ attacks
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
        lengths = spread(lengths, truncations)
    trials += [Trial("truncated", f"to {n} of {size} bytes", truncate(n)) for n in lengths]
    trials.append(Trial("empty", "0 bytes", truncate(0)))
    trials.append(Trial("zeroed_file", f"all {size} bytes zero", _zero_file))
    offsets = list(range(0, size, BLOCK))
    if zero_blocks is not None and zero_blocks < len(offsets):
        offsets = spread(offsets, zero_blocks)
    trials += [Trial("zeroed_4k_block", f"at {o}", zero(o, BLOCK)) for o in offsets]
    weights = [r for r in tensor_records(pristine, ck) if (r["tensor"] or "").startswith("model_state.")]
    weight_bytes = np.array([r["bytes"] for r in weights], dtype=np.float64)
    for s in range(flips):
        rng = np.random.default_rng([seed, 1, s])
        r = weights[int(rng.choice(len(weights), p=weight_bytes / weight_bytes.sum()))]
        at = int(rng.integers(0, r["bytes"]))
        mask = np.array([rng.integers(1, 256)], dtype=np.uint8)  # nonzero: the byte really changes
        trials.append(Trial("flip_weight_byte", f"seed {s}: {r['tensor']} byte {at} (file offset {r['offset'] + at}) "
                                                f"xor {int(mask[0])}", xor(r["offset"] + at, mask)))
    for s in range(flips):
        rng = np.random.default_rng([seed, 2, s])
        offset, mask = int(rng.integers(0, size)), np.array([rng.integers(1, 256)], dtype=np.uint8)
        trials.append(Trial("flip_any_byte", f"seed {s}: offset {offset} xor {int(mask[0])}", xor(offset, mask)))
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
    outcome, message = run_trial(trial, pristine, workdir, _checkpoint_child, name=CKPT_NAME)
    if marker.exists():
        marker.unlink()
        return "silent", f"loading ran code the file carried ({outcome}: {message})"
    return outcome, message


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
    p = campaign_parser("python -m pivot_r.experiments.corruption_checkpoints", __doc__,
                        "corruption_checkpoints.json")
    p.add_argument("--cli-checks", type=int, default=None,
                   help="run the command lines on the first trial of this many attacks (default: all; "
                        "0: none, nor the control)")
    args = p.parse_args(argv)
    options = checked_options(p, args)
    if args.cli_checks is not None and args.cli_checks < 0:
        p.error("--cli-checks takes a count >= 0")
    out = Path(args.out or RESULTS_DIR / "corruption_checkpoints.json")
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="pivot_r_corruption_") as tmp:
        run = build_checkpoint(Path(tmp))
        report = run_checkpoint_campaign(run, Path(tmp), cli_attacks=args.cli_checks, **options)
    report["command"] = recorded_command("pivot_r.experiments.corruption_checkpoints", argv)
    report["runtime_s"] = round(time.perf_counter() - t0, 1)
    return write_report(out, report, format_checkpoint_table(report))


if __name__ == "__main__":
    sys.exit(main())
