"""`make test` refuses notebooks committed with outputs; the committed ones are clean."""
from __future__ import annotations

import json
from pathlib import Path

from pivot_r import notebook_check

NOTEBOOKS = Path(__file__).resolve().parent.parent / "notebooks"


def test_committed_notebooks_have_no_outputs():
    assert sorted(NOTEBOOKS.glob("*.ipynb")), "no notebooks found"
    assert notebook_check.main([str(NOTEBOOKS)]) == 0


def test_a_notebook_with_outputs_fails(tmp_path):
    nb = json.loads((NOTEBOOKS / "01_environment.ipynb").read_text())
    code = next(c for c in nb["cells"] if c["cell_type"] == "code")
    code["execution_count"] = 1
    code["outputs"] = [{"output_type": "stream", "name": "stdout", "text": ["hi\n"]}]
    (tmp_path / "dirty.ipynb").write_text(json.dumps(nb))
    assert notebook_check.main([str(tmp_path)]) == 1
    assert notebook_check.dirty_cells(tmp_path / "dirty.ipynb")
