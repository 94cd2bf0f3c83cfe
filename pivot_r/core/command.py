"""The command line a result records, so that anyone can run it again: `python -m <module> <arguments>`.

Arguments are shell-quoted, so a recorded command pastes into a shell as it was typed.
"""
from __future__ import annotations

import shlex
import sys
from typing import Sequence


def recorded_command(module: str, argv: Sequence | None = None) -> str:
    """`python -m module` with `argv` (default: this process's own arguments)."""
    args = sys.argv[1:] if argv is None else [str(a) for a in argv]
    return shlex.join(["python", "-m", module, *args])
