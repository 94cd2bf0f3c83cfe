"""Files written whole or not at all: write a temporary file beside the target, then rename it over the target.

A reader (or a rerun after a kill) sees the old file or the new one, never half of one: a rename within a folder
is atomic on POSIX file systems.
"""
from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path


def _umask() -> int:
    mask = os.umask(0)  # the only way to read it is to set it, so put it straight back
    os.umask(mask)
    return mask


def write_text(path, text: str) -> Path:
    """Write `text` (UTF-8) to `path` whole or not at all; the parent folder is created if missing."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes owner-only files; results are meant to be read by anyone
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_json(path, payload, indent: int = 1) -> Path:
    return write_text(path, json.dumps(payload, indent=indent) + "\n")


def save_torch(obj, path) -> Path:
    """torch.save, atomically. torch names the archive inside the file after the file, so the temporary file keeps
    one fixed name (the same object then gives the same bytes whenever it is saved, which matters where a file's
    hash is its identity: SimCLIP checkpoints); it lives in a folder of its own, so two writers never collide."""
    import torch

    path = Path(path)
    folder = Path(tempfile.mkdtemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp"))
    tmp = folder / f".{path.name}.tmp"
    try:
        torch.save(obj, tmp)
        with open(tmp, "rb") as f:  # on disk before the rename: a crash then leaves the old file, not a zeroed one
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
        folder.rmdir()
    return path
