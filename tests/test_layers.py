"""The package's layers, and the direction its imports point (docs/design.md §2).

Each folder of `pivot_r/` is one layer. A module may import its own layer and the layers below it, never one
above: the simulator knows nothing of datasets, the networks nothing of the simulator. The top-level modules
(`pivot_r.collect`, `pivot_r.train`, ...), `experiments/`, `viz/` and `bench/` sit above everything.
"""
from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "pivot_r"

# lowest first; a layer may import any layer before it
LAYERS = ("core", "sim", "expert", "dataset", "encoders", "inputs", "models", "vlm", "training", "evaluation")
TOP = ("experiments", "viz", "bench")  # above every layer (and one another: plots read evaluation logs)
# Modules that rank with a lower layer than their folder's: the MeshCat viewer imports only core (evaluation writes
# replays with it), so it ranks with core.
RANKED_WITH = {"pivot_r.viz.meshcat_viewer": "core"}


def rank(module: str) -> int:
    parts = module.split(".")
    if module in RANKED_WITH:
        return LAYERS.index(RANKED_WITH[module])
    if len(parts) == 1:  # `pivot_r` itself only picks the GL backend and registers the env
        return -1
    return LAYERS.index(parts[1]) if parts[1] in LAYERS else len(LAYERS)  # TOP folders and CLI modules


def module_name(path: Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = list(rel.parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported(path: Path) -> set[str]:
    """Every pivot_r module a file imports, at the top or inside a function."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("pivot_r"):
            out.add(node.module)
            out.update(f"{node.module}.{a.name}" for a in node.names)  # `from pivot_r.sim import env`
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names if a.name.startswith("pivot_r"))
    return out


def known(module: str) -> str | None:
    """The longest prefix of `module` that is a real module or package (drops imported names)."""
    parts = module.split(".")
    while parts:
        base = PACKAGE.parent.joinpath(*parts)
        if base.with_suffix(".py").is_file() or (base / "__init__.py").is_file():
            return ".".join(parts)
        parts.pop()
    return None


def test_every_folder_is_a_named_layer():
    folders = {p.name for p in PACKAGE.iterdir() if (p / "__init__.py").is_file()}
    assert folders == set(LAYERS) | set(TOP)


def test_imports_point_down():
    wrong = []
    for path in sorted(PACKAGE.rglob("*.py")):
        me = module_name(path)
        if me == "pivot_r" or rank(me) >= len(LAYERS):
            continue
        for target in sorted({known(m) for m in imported(path)} - {None, "pivot_r"}):
            if rank(target) > rank(me):
                wrong.append(f"{me} imports {target}")
    assert not wrong, "\n".join(wrong)


@pytest.mark.parametrize("module, forbidden", [
    ("pivot_r.core", ("torch", "mujoco", "h5py")),
    ("pivot_r.core.workpool", ("torch", "mujoco")),
    ("pivot_r.sim.env", ("torch",)),
    ("pivot_r.models", ("mujoco",)),
    ("pivot_r.vlm", ("torch", "mujoco")),
])
def test_a_layer_loads_only_what_it_needs(module, forbidden):
    """What a layer does not import at the top, it must not pull in through another module either."""
    code = f"import sys, {module}; print(','.join(m for m in {forbidden!r} if m in sys.modules))"
    loaded = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert not loaded, f"import {module} loads {loaded}"
