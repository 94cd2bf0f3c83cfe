"""What a command writes, checked before it starts any work, and how it refuses: in one line.

Every command (`collect`, `train`, `evaluate`, `parse`, `pipeline`, `bench`) checks each of its outputs before the
work that would fill them: a path that cannot be written is refused at once rather than after hours, and an
existing file is never replaced without being asked to (`--force`, or `--resume` where a run continues). A file or
run folder has one writer at a time (`OutputLock`). Bad input is one line on stderr (`ArgumentParser.error`, exit
status 2; a run that cannot go on exits 1), never a traceback.
"""
from __future__ import annotations

import argparse
import fcntl
import os
import tempfile
from pathlib import Path


class OutputError(ValueError):
    """An output that cannot, or may not, be written: refused before any work starts."""


class OutputBusy(RuntimeError):
    """Another process holds the output's lock."""


# --------------------------------------------------------------------------------------------- paths
def _writable(folder: Path) -> bool:
    """Can a file be made in `folder`? Tried, not asked: os.access says yes to root even on a read-only mount."""
    try:
        fd, probe = tempfile.mkstemp(dir=folder, prefix=".pivot_r-write-check.", suffix=".tmp")
    except OSError:
        return False
    os.close(fd)
    os.unlink(probe)
    return True


def check_creatable(path, flag: str) -> Path:
    """Refuse a path whose folder cannot be made or written into: its nearest existing ancestor must be a folder
    this process can write (the folders between are made later, by the work)."""
    path = Path(path)
    ancestor = path.absolute().parent
    while not ancestor.exists():
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise OutputError(f"{flag} {path}: cannot create its folder, {ancestor} is a file")
    if not _writable(ancestor):
        raise OutputError(f"{flag} {path}: folder {ancestor} is not writable")
    return path


def check_output_file(path, flag: str, *, force: bool = False, suffixes: tuple[str, ...] = (),
                      exists: str = "") -> Path:
    """A file a command will write: not a folder, with one of `suffixes` (when given), in a folder that can be
    written, and not there yet unless `force` (`exists` says what would be lost, e.g. " (a dataset)")."""
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"{flag} {path} is an existing directory; name a file")
    if suffixes and path.suffix.lower() not in suffixes:
        raise OutputError(f"{flag} must end in {' or '.join(suffixes)}, not {str(path)!r}")
    if path.exists() and not force:
        raise OutputError(f"{flag} {path} exists{exists}: pass --force to replace it, or choose another {flag}")
    return check_creatable(path, flag)


def check_output_folder(path, flag: str) -> Path:
    """A folder a command will write into: a folder (or nothing yet) that this process can write."""
    path = Path(path)
    if path.exists():
        if not path.is_dir():
            raise OutputError(f"{flag} {path} is a file; name a folder")
        if not _writable(path):
            raise OutputError(f"{flag} {path}: folder {path} is not writable")
        return path
    return check_creatable(path, flag)


# ---------------------------------------------------------------------------------------------- lock
class OutputLock:
    """An exclusive, non-blocking flock on `<out>.lock`, held for the whole run: a second writer is refused
    (`error`, saying `holder` is writing) instead of interleaving its output with the first's.

    The lock file is removed on release so a finished run leaves only its output. Removing a lock file
    is safe only because `acquire` checks, once it holds the lock, that the path still names the file it
    locked: otherwise it locked a file a previous holder had just unlinked, and it tries again.
    """

    error: type[Exception] = OutputBusy
    holder = "another process"

    def __init__(self, out, holder: str | None = None):
        self.out = Path(out)
        self.path = self.out.with_name(self.out.name + ".lock")
        self.holder = holder or self.holder
        self.fd: int | None = None

    def acquire(self) -> "OutputLock":
        for _ in range(100):
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                raise self.error(f"{self.holder} is writing {self.out} (lock {self.path})") from None
            try:
                same = os.path.samestat(os.fstat(fd), os.stat(self.path))
            except FileNotFoundError:
                same = False
            if same:
                self.fd = fd
                return self
            os.close(fd)  # we locked a file that its holder unlinked on release: lock the new one
        raise self.error(f"could not take the lock {self.path}")

    def release(self) -> None:
        if self.fd is None:
            return
        try:
            self.path.unlink(missing_ok=True)  # while still holding it: see the class docstring
        finally:
            os.close(self.fd)
            self.fd = None

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()


# ------------------------------------------------------------------------------------------ messages
def one_line(message) -> str:
    """A message as one line (a message that spans lines is joined)."""
    return " ".join(str(message).split())


class ArgumentParser(argparse.ArgumentParser):
    """argparse whose errors are one line, `prog: error: message`, with exit status 2 (`--help` gives the usage)."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {one_line(message)}\n")
