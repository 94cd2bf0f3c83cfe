"""Files written whole or not at all: write a temporary file beside the target, then rename it over the target.

A reader (or a rerun after a kill) sees the old file or the new one, never half of one: a rename within a folder
is atomic on POSIX file systems.
"""
from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path


def write_text(path, text: str) -> Path:
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.chmod(tmp, 0o644)  # mkstemp makes 0600 files; results are meant to be read by anyone
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_json(path, payload, indent: int = 1) -> Path:
    return write_text(path, json.dumps(payload, indent=indent) + "\n")


def save_torch(obj, path) -> Path:
    """torch.save, atomically. The temporary name is fixed (not random) because torch names the archive inside
    the file after the file: the same object then gives the same bytes whenever it is saved, which matters where
    a file's hash is its identity (SimCLIP checkpoints). One writer per path, which every caller here is."""
    import torch

    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        torch.save(obj, tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path
