"""The episode log `<out>/episodes.jsonl`: one JSON record per finished episode, appended under a lock and
fsynced by the process that ran it, so a killed run loses only the episodes in flight. The first line is a
header naming the policy and every setting that changes results; a log of another run is refused.
"""
from __future__ import annotations

import fcntl
import json
import os
from pathlib import Path

from pivot_r.core.workpool import PoolError

LOG_NAME = "episodes.jsonl"
LOG_FORMAT = 1
# what results.json keeps of every episode (column by column), so its failures can be analysed where the episode
# log, which is not committed, is not there (viz.training.read_episodes)
OUTCOME_KEYS = ("key", "level", "skill", "seed", "target", "direction", "success", "steps", "furthest_primitive",
                "hand_offset_cm", "closest_cm", "still_steps", "final_yaw_deg")
# Fields of an episode record that depend on the machine, not on the episode: left out of comparisons.
TIMING_FIELDS = ("ms", "policy_timings", "seconds")


class EvaluationError(PoolError):
    """The run cannot go on: another evaluator holds --out, its log belongs to another run, or is damaged."""


# ----------------------------------------------------------------------------------------- the log
def append_record(path, record: dict) -> None:
    """Append one episode as one JSON line: a single write under an exclusive flock, then fsync, so lines
    from several workers never interleave and a finished episode survives any later kill."""
    line = (json.dumps(record, separators=(",", ":")) + "\n").encode()
    fd = os.open(path, os.O_WRONLY | os.O_APPEND)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        view = memoryview(line)
        while view:
            view = view[os.write(fd, view):]
        os.fsync(fd)
    finally:
        os.close(fd)  # releases the flock


def read_log(path) -> tuple[dict | None, dict[str, dict], int]:
    """(header, records by episode key, bytes of complete lines). A torn last line (a write cut off by a
    crash) is not counted; a damaged line before it is an error. A repeated episode keeps its first record."""
    path = Path(path)
    if not path.exists():
        return None, {}, 0
    raw = path.read_bytes()
    header, records, good = None, {}, 0
    lines = raw.split(b"\n")
    for number, line in enumerate(lines, 1):
        last = number == len(lines)  # the text after the final newline: empty, or a torn write
        if last and line:
            break
        if not line:
            continue
        try:
            entry = json.loads(line)
        except ValueError:
            raise EvaluationError(f"{path}: line {number} is not JSON; the log is damaged (delete it to start over)")
        if number == 1:
            if not isinstance(entry, dict) or "header" not in entry:
                raise EvaluationError(f"{path}: its first line is not an evaluation log header")
            header = entry["header"]
        elif isinstance(entry, dict) and isinstance(entry.get("key"), str):
            records.setdefault(entry["key"], entry)
        else:
            raise EvaluationError(f"{path}: line {number} is not an episode record; the log is damaged")
        good += len(line) + 1
    return header, records, good


def open_log(path, header: dict) -> dict[str, dict]:
    """Start a log with `header`, or resume one written with the same header; returns its records.

    Call while holding the output lock (no writer is running): it cuts off a torn last line so the
    next record starts on a line of its own.
    """
    path = Path(path)
    found, records, good = read_log(path)
    if found is None:
        if path.exists() and path.stat().st_size:
            raise EvaluationError(f"{path}: holds no complete header line; delete it to start over")
        with open(path, "wb") as f:
            f.write((json.dumps({"header": header}) + "\n").encode())
            f.flush()
            os.fsync(f.fileno())
        return {}
    if found != header:
        differ = sorted(k for k in set(found) | set(header) if found.get(k) != header.get(k))
        detail = "; ".join(f"{k}: log {found.get(k)!r}, this run {header.get(k)!r}" for k in differ)
        raise EvaluationError(f"{path} was written by a different evaluation ({detail}); use another --out, or "
                              "delete the log to start over")
    if path.stat().st_size > good:
        os.truncate(path, good)
    return records
