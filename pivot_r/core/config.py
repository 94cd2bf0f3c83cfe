"""Project-wide switches, read in exactly one place.

`PIVOT_R_SMOKE=1` shrinks every loop, dataset and model so the whole test suite (and every notebook)
runs in minutes on two CPU cores. Everything that has a "smoke size" asks `SMOKE` here.
"""
from __future__ import annotations

import os
from pathlib import Path

SMOKE: bool = os.environ.get("PIVOT_R_SMOKE", "0").strip().lower() not in ("", "0", "false", "no")

# data/ at the repository root: generated datasets, caches, checkpoints (git-ignored) and
# data/results/*.json (small committed result files that README tables come from).
ROOT = Path(__file__).resolve().parents[2]  # pivot_r/core/config.py -> the repository
DATA_DIR = Path(os.environ.get("PIVOT_R_DATA", ROOT / "data"))
RESULTS_DIR = DATA_DIR / "results"


def smoke_or(full, smoke):
    """`full` normally, `smoke` under PIVOT_R_SMOKE=1 (one call per size keeps both visible)."""
    return smoke if SMOKE else full
