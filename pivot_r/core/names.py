"""The names that tables, pipelines and plots range over, typed once.

The registries they name (`pivot_r.models.MODELS`, `pivot_r.sim.tasks.VARIATIONS`) check against these in the
tests, so a model or a variation added in one place and not the other fails there.
"""
from __future__ import annotations

MODEL_NAMES: tuple[str, ...] = ("pivot_r", "rt1", "bcz", "gr1")   # PIVOT-R, then the baselines, in table order
VARIATION_NAMES: tuple[str, ...] = ("seen", "unseen_table", "changing_light", "more_distractors")
