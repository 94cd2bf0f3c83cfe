"""The worker processes of an evaluation: each builds one `EpisodeRunner` and logs every episode it finishes.
The pool (`pivot_r.core.workpool`) retries an episode whose worker died once, then fails the run.
"""
from __future__ import annotations

import multiprocessing as mp
import os

from pivot_r.core.workpool import ordered_results
from pivot_r.evaluation.episodes import EpisodeJob
from pivot_r.evaluation.log import append_record
from pivot_r.evaluation.runner import EpisodeRunner


class LoggingWorker:
    """Plays episodes and appends each record to the run's log as soon as it is finished."""

    def __init__(self, settings: dict):
        self.runner, self.log = EpisodeRunner(settings), settings["log"]
        self.parent = os.getppid() if mp.parent_process() is not None else None  # set in a pool's worker only

    def run(self, job: EpisodeJob) -> dict:
        record, _ = self.runner.run(job)
        # A worker whose parent was killed is adopted by another process: its run is over, and a restarted
        # run may be playing this very episode, so it must not log it a second time.
        if self.parent is None or os.getppid() == self.parent:
            append_record(self.log, record)
        return record

    def close(self) -> None:
        self.runner.close()


def play(jobs: list[EpisodeJob], settings: dict, workers: int):
    """Yield each job's record once it is logged. One worker runs here, in this process."""
    for _, record in ordered_results(jobs, LoggingWorker, (settings,), workers):
        yield record
