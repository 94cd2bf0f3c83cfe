"""The worker processes of an evaluation: each builds one `EpisodeRunner` and logs every episode it finishes.
The pool (`pivot_r.core.workpool.OrderedPool`) retries an episode whose worker died once, then fails the run.
"""
from __future__ import annotations

import os

from pivot_r.core.workpool import OrderedPool
from pivot_r.evaluation.episodes import EpisodeJob
from pivot_r.evaluation.log import append_record
from pivot_r.evaluation.runner import EpisodeRunner

_RUNNER: EpisodeRunner | None = None
_LOG: str | None = None
_PARENT: int | None = None


def _init_worker(settings: dict) -> None:
    global _RUNNER, _LOG, _PARENT
    _PARENT = os.getppid()
    _LOG = settings["log"]
    _RUNNER = EpisodeRunner(settings)


def _run_logged(job: EpisodeJob) -> dict:
    record, _ = _RUNNER.run(job)
    # A worker whose parent was killed is adopted by another process: its run is over, and a restarted
    # run may be playing this very episode, so it must not log it a second time.
    if _PARENT is None or os.getppid() == _PARENT:
        append_record(_LOG, record)
    return record


def _close_worker() -> None:
    global _RUNNER
    if _RUNNER is not None:
        _RUNNER.close()
        _RUNNER = None


def play(jobs: list[EpisodeJob], settings: dict, workers: int):
    """Yield each job's record once it is logged. One worker runs here, in this process."""
    if workers > 1:
        with OrderedPool(jobs, _init_worker, _run_logged, _close_worker, (settings,), workers) as pool:
            for _, record in pool.results():
                yield record
        return
    global _RUNNER, _LOG, _PARENT
    _RUNNER, _LOG, _PARENT = EpisodeRunner(settings), settings["log"], None
    try:
        for job in jobs:
            yield _run_logged(job)
    finally:
        _close_worker()
