"""How many robot-state-change (RSC) frames each primitive of the demonstrations has, beside its completion frames.

The expert decelerates into each goal and goes on without stopping, so the hand rarely comes to rest: if `rsc`
waypoints lose in the ablation table, is it because they are few here (a property of this expert), or for the
paper's reason? `python -m pivot_r.experiments.rsc_frames` reads every demo of a dataset and counts, per
primitive (close to, grasp, move up, ...):

- `pac`: its completion frames (one per executed primitive; the last one's is the demo's final frame);
- `rsc`: the RSC frames that fall while it runs (`pivot_r.dataset.waypoints.rsc_frames`: the hand comes to rest,
  or the gripper starts to move), and how many of them are not within one frame of a completion frame
  (`rsc_only`: what `rsc` adds to `pac`);
- `rsc_per_primitive`: RSC frames per executed primitive, and the share of primitives with none at all, whose
  steps then all point at a later waypoint.

Writes data/results/rsc_frames.json.
"""
from __future__ import annotations

import argparse
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

from pivot_r.core.command import recorded_command
from pivot_r.core.config import DATA_DIR, RESULTS_DIR
from pivot_r.core.io import write_json
from pivot_r.dataset import waypoints as wp
from pivot_r.dataset.hdf5 import _names, _open, read_demo


def count(path: str | Path) -> dict:
    """Per primitive name: executed primitives, completion frames, RSC frames, RSC frames away from a completion."""
    per = defaultdict(lambda: {"primitives": 0, "pac": 0, "rsc": 0, "rsc_only": 0, "without_rsc": 0})
    demos = 0
    with _open(path) as (f, info):
        for name in _names(info, None):
            d = read_demo(path, f, name, info)
            primitive, T = d["primitive"].astype(np.int64), d["T"]
            rsc = wp.rsc_frames(d["obs/state"], info.dt, info.thresholds)
            rsc = rsc[rsc < T]     # rsc_frames adds the final frame, as every policy does: not a state change
            pac = wp.pac_frames(primitive)
            owner = primitive[rsc - 1]                          # frame k follows action k-1: its primitive
            near_pac = np.abs(rsc[:, None] - pac[None, :]).min(1) <= 1   # pac always holds the final frame
            for index in np.unique(primitive):
                row = per[d["plan"][index].name]
                mine = owner == index
                row["primitives"] += 1
                row["pac"] += int(np.sum(primitive[pac - 1] == index))
                row["rsc"] += int(mine.sum())
                row["rsc_only"] += int((mine & ~near_pac).sum())
                row["without_rsc"] += int(not mine.any())
            demos += 1
    for row in per.values():
        row["rsc_per_primitive"] = round(row["rsc"] / row["primitives"], 3)
        row["share_without_rsc"] = round(row["without_rsc"] / row["primitives"], 3)
    totals = {k: sum(r[k] for r in per.values()) for k in ("primitives", "pac", "rsc", "rsc_only", "without_rsc")}
    return {"demos": demos, "dt": info.dt, "per_primitive": dict(sorted(per.items())), "totals": totals}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m pivot_r.experiments.rsc_frames", description=__doc__.split("\n\n")[0])
    p.add_argument("--dataset", type=Path, default=DATA_DIR / "miniwave.hdf5")
    p.add_argument("--out", type=Path, default=RESULTS_DIR / "rsc_frames.json")
    args = p.parse_args(argv)
    t0 = time.time()
    report = count(args.dataset)
    report.update(dataset=args.dataset.name, command=recorded_command("pivot_r.experiments.rsc_frames", argv),
                  runtime_s=round(time.time() - t0, 1))
    for name, row in report["per_primitive"].items():
        print(f"{name:>10}: {row['primitives']:5d} executed, {row['rsc']:5d} RSC frames "
              f"({row['rsc_per_primitive']:.2f} each, {row['share_without_rsc']:.0%} with none), "
              f"{row['rsc_only']:5d} away from a completion")
    print(f"-> {write_json(args.out, report)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
