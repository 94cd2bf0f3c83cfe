"""Fail if a committed notebook carries outputs or execution counts (they must be stripped)."""
from __future__ import annotations

import json
import sys
from pathlib import Path


def dirty_cells(path: Path) -> list[int]:
    nb = json.loads(path.read_text())
    return [i for i, c in enumerate(nb.get("cells", []))
            if c.get("cell_type") == "code" and (c.get("outputs") or c.get("execution_count") is not None)]


def main(argv=None) -> int:
    folder = Path((argv or sys.argv[1:] or ["notebooks"])[0])
    notebooks = sorted(folder.glob("*.ipynb"))
    bad = {p: dirty_cells(p) for p in notebooks}
    bad = {p: cells for p, cells in bad.items() if cells}
    for p, cells in bad.items():
        print(f"{p}: code cells {cells} have outputs; run `make strip` before committing", file=sys.stderr)
    if not bad:
        print(f"{len(notebooks)} notebooks, all without outputs")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
