"""What the two corruption campaigns share: a trial, byte-level damage, a reader in a forked child, the tally.

`pivot_r.experiments.corruption` attacks a dataset (data/results/corruption.json) and
`pivot_r.experiments.corruption_checkpoints` a policy checkpoint (data/results/corruption_checkpoints.json).
Each damages fresh copies of a pristine file, reads every copy in a forked child with a reader of its own
(`run_trial`), so that a crash or a hang inside a library is counted rather than ending the campaign, and
counts the outcomes per attack (`Tally`). This module measures nothing itself and has no command.
"""
from __future__ import annotations

import argparse
import multiprocessing as mp
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pivot_r.core.io import write_json

BLOCK = 4096


@dataclass
class Trial:
    attack: str
    label: str                                   # what exactly was done, for the failure list
    damage: Callable[[Path], None] | None = None  # damages the copy in place
    read: Callable[[Path], dict] | None = None    # how to read it (default: the campaign's reader)


# ------------------------------------------------------------------------------------------ byte damage
def truncate(n: int):
    def damage(p: Path):
        with open(p, "r+b") as fh:
            fh.truncate(n)
    return damage


def xor(offset: int, mask: np.ndarray):
    def damage(p: Path):
        with open(p, "r+b") as fh:
            fh.seek(offset)
            old = np.frombuffer(fh.read(len(mask)), np.uint8)
            fh.seek(offset)
            fh.write((old ^ mask[:len(old)]).tobytes())
    return damage


def zero(offset: int, size: int):
    def damage(p: Path):
        with open(p, "r+b") as fh:
            fh.seek(offset)
            fh.write(b"\x00" * size)
    return damage


def spread(items: list, count: int) -> list:
    """`count` of `items`, evenly spread from the first to the last (repeating some when `count` is larger)."""
    return [items[i] for i in np.linspace(0, len(items) - 1, count).round().astype(int)]


# ------------------------------------------------------------------------------------------------ running
def fresh_copy(pristine: Path, copy: Path) -> None:
    """`copy` as a byte copy of `pristine`, whatever an earlier trial left there (a folder, say)."""
    if copy.is_dir():
        shutil.rmtree(copy)
    shutil.copy(pristine, copy)


def run_trial(trial: Trial, pristine: Path, workdir: Path, child_main: Callable, timeout: float = 60.0,
              name: str = "attacked.hdf5") -> tuple[str, str]:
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


# ------------------------------------------------------------------------------------------ command line
def campaign_parser(prog: str, doc: str, default_out: str) -> argparse.ArgumentParser:
    """The options both campaigns take."""
    p = argparse.ArgumentParser(prog=prog, description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default=None,
                   help=f"where to write the JSON report (default: data/results/{default_out})")
    p.add_argument("--flips", type=int, default=30, help="seeds per flip attack")
    p.add_argument("--zero-blocks", type=int, default=None, help="at most this many zeroed blocks (default: all)")
    p.add_argument("--seed", type=int, default=0, help="seed of the flip offsets")
    p.add_argument("--truncations", type=int, default=None, help="at most this many truncations (default: all)")
    return p


def checked_options(p: argparse.ArgumentParser, args: argparse.Namespace) -> dict:
    """The checked options of the campaign's trial maker."""
    if args.flips < 1 or any(n is not None and n < 1 for n in (args.zero_blocks, args.truncations)):
        p.error("--flips, --zero-blocks and --truncations must be >= 1")
    return {"flips": args.flips, "zero_blocks": args.zero_blocks, "truncations": args.truncations, "seed": args.seed}


def write_report(out: Path, report: dict, table: str) -> int:
    """Write the JSON report, print its table and failures; exit status 1 when anything failed."""
    out.parent.mkdir(parents=True, exist_ok=True)
    write_json(out, report, indent=2)
    print(table)
    for failure in report["failures"]:
        print(f"{failure['outcome']}: {failure['attack']} ({failure['trial']}): {failure['message']}")
    print(f"-> {out}")
    return 0 if not report["failures"] else 1
