"""The package as pip sees it: every console script resolves, and every declared dependency is pinned."""
from __future__ import annotations

import importlib
import re
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]


@pytest.mark.parametrize("name, target", sorted(PROJECT["scripts"].items()))
def test_console_scripts_resolve(name, target):
    module, func = target.split(":")
    assert callable(getattr(importlib.import_module(module), func)), name


def _name(requirement: str) -> str:
    return re.split(r"[<>=~!\[ ;]", requirement, maxsplit=1)[0].lower().replace("_", "-")


def test_every_dependency_is_pinned_in_requirements():
    pins = {_name(line) for line in (ROOT / "requirements.txt").read_text().splitlines()
            if "==" in line and not line.lstrip().startswith("#")}
    declared = PROJECT["dependencies"] + [r for extra in PROJECT["optional-dependencies"].values() for r in extra]
    missing = sorted({_name(r) for r in declared} - pins)
    assert not missing, f"declared in pyproject.toml but not pinned in requirements.txt: {missing}"
