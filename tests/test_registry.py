"""The results registry names every committed result, and data/results/INDEX.md is what it generates."""
from __future__ import annotations

import pytest

from pivot_r.core import registry


def test_every_result_file_is_registered_and_every_entry_exists():
    assert registry.unregistered() == []
    absent = [r.path for r in registry.RESULTS if not (registry.results_dir() / r.path).exists()]
    assert absent == []


def test_compared_with_names_a_registered_result():
    for r in registry.RESULTS:
        assert r.compared_with is None or r.compared_with in registry.BY_PATH, r


def test_an_unknown_kind_is_refused():
    with pytest.raises(ValueError, match="is not one of"):
        registry.Result("x.json", "main", "a kind the protocol does not know")


def test_a_new_file_is_reported_until_registered(tmp_path):
    (tmp_path / "eval" / "cpu").mkdir(parents=True)
    (tmp_path / "eval" / "cpu" / "results.json").write_text("{}")
    (tmp_path / "mystery.json").write_text("{}")
    assert registry.unregistered(tmp_path) == ["mystery.json"]


def test_the_index_is_up_to_date():
    index = registry.results_dir() / "INDEX.md"
    assert index.read_text() == registry.index_markdown(), "run `python -m pivot_r.core.registry`"
