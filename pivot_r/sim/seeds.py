"""Episode seeds: every MiniWave episode's seed is derived from a seed base and what the episode is.

A seed then depends only on (base, level, skill, k), not on when, where or in which order the episode runs, so a
larger collection or evaluation holds a smaller one. Collection and evaluation use different bases, and the
evaluator refuses any episode whose seed the policy's training data holds.
"""
from __future__ import annotations

import numpy as np

from pivot_r.sim.skills import SKILLS

TRAINING_SEED_BASE = 0        # `python -m pivot_r.collect --seed` default
# Evaluation seed sets (docs/design.md §15): every screen, ablation and choice is made on `dev`; `test` is for the
# run of record only, and no choice may be made on it.
DEV_SEED_BASE = 10_000        # `python -m pivot_r.evaluate` default
TEST_SEED_BASE = 20_000       # `python -m pivot_r.evaluate --seed-set test`
SEED_SETS = {"dev": DEV_SEED_BASE, "test": TEST_SEED_BASE}


def seed_set(base: int) -> str:
    """The name of the evaluation seed set whose base is `base`, or "other" (a diagnostic's own base)."""
    return next((name for name, b in SEED_SETS.items() if b == base), "other")


def episode_seed(base: int, level: int, skill: str, episode: int) -> int:
    """The seed of the `episode`-th episode of (level, skill) under seed base `base`."""
    return int(np.random.SeedSequence([base, level, SKILLS.index(skill), episode]).generate_state(1)[0])
