"""The episode log `<out>/episodes.jsonl`: one JSON record per finished episode, appended under a lock and
fsynced by the process that ran it, so a killed run loses only the episodes in flight. The first line is a
header naming the policy and every setting that changes results; a log of another run is refused, and so is a log
with a record that lacks what a summary reads (RECORD_FIELDS) or that repeats an episode with another outcome.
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
# What every episode record holds (pivot_r.evaluation.runner writes them), with its type: what summaries, tables and
# replays read. parser_error is None or the first error's text.
RECORD_FIELDS = {"key": str, "level": int, "skill": str, "episode": int, "seed": int, "success": bool, "steps": int,
                 "parser_failures": int, "parser_errors": int, "parser_error": (str, type(None)),
                 "policy_privileged": bool, "ms": dict, "policy_timings": dict}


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


def check_record(entry: dict, where: str) -> None:
    """Refuse (EvaluationError, one line) an episode record that lacks a field a summary reads, holds one of another
    type, or whose key is not its level/skill/episode."""
    from pivot_r.evaluation.runner import TIMING_KEYS  # here: the runner imports this module

    missing = [k for k in RECORD_FIELDS if k not in entry]
    wrong = [k for k, kind in RECORD_FIELDS.items() if k in entry and
             (not isinstance(entry[k], kind) or (kind is int and isinstance(entry[k], bool)))]
    missing += [f"ms.{k}" for k in TIMING_KEYS if isinstance(entry.get("ms"), dict) and k not in entry["ms"]]
    if missing or wrong:
        detail = "; ".join(part for part in (f"lacks {', '.join(missing)}" if missing else "",
                                             f"has a wrong type of {', '.join(wrong)}" if wrong else "") if part)
        raise EvaluationError(f"{where} is not a complete episode record ({detail}); the log is damaged (delete it "
                              "to start over)")
    if entry["key"] != f"{entry['level']}/{entry['skill']}/{entry['episode']}":
        raise EvaluationError(f"{where}: its key {entry['key']!r} is not its level/skill/episode "
                              f"({entry['level']}/{entry['skill']}/{entry['episode']}); the log is damaged (delete it "
                              "to start over)")


def outcome(record: dict) -> dict:
    """A record without what depends on the machine (TIMING_FIELDS): what two plays of an episode must agree on."""
    return {k: v for k, v in record.items() if k not in TIMING_FIELDS}


def read_log(path) -> tuple[dict | None, dict[str, dict], int]:
    """(header, records by episode key, bytes of complete lines). A torn last line (a write cut off by a
    crash) is not counted; a damaged line before it is an error, and so is an incomplete record (`check_record`).
    An episode logged twice with the same outcome (a worker that died after logging it, retried) keeps its first
    record; twice with another outcome, the log is refused: which one is right cannot be told."""
    path = Path(path)
    if not path.exists():
        return None, {}, 0
    raw = path.read_bytes()
    header, records, good = None, {}, 0
    first_line: dict[str, int] = {}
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
            check_record(entry, f"{path}: line {number}")
            key = entry["key"]
            if key not in records:
                records[key], first_line[key] = entry, number
            elif outcome(records[key]) != outcome(entry):
                a, b = outcome(records[key]), outcome(entry)
                differ = "; ".join(f"{k} {a.get(k)!r} then {b.get(k)!r}" for k in sorted(set(a) | set(b))
                                   if a.get(k) != b.get(k))
                raise EvaluationError(f"{path}: line {number} logs episode {key} again, with another outcome than "
                                      f"line {first_line[key]} ({differ}); the log is damaged or two runs wrote it "
                                      "(delete it to start over)")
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
