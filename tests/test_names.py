"""The names typed once in `pivot_r.core.names` are the names of the registries they stand for."""
from __future__ import annotations

from pivot_r.core.names import MODEL_NAMES, VARIATION_NAMES
from pivot_r.models import MODELS
from pivot_r.sim.tasks import VARIATIONS


def test_model_names_are_the_model_registry():
    assert MODEL_NAMES == tuple(MODELS)


def test_variation_names_are_the_env_variations():
    assert VARIATION_NAMES == tuple(VARIATIONS)
