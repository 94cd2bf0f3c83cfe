"""A process pool that survives its workers dying, and never hangs: results come back in job order.

A worker is an object built once in its process, `make_worker(*args)`, with `run(job) -> result` and `close()`;
it holds what is costly to build (an env, a policy) for all the jobs that process runs, so no module keeps
worker state in globals. `ordered_results` runs the same worker in this process when one worker is asked for.
Used by collection (`pivot_r.dataset.collect`), evaluation (`pivot_r.evaluation.workers`) and frame banks
(`pivot_r.encoders.frames`); any picklable jobs and an importable `make_worker` will do.
"""
from __future__ import annotations

import heapq
import multiprocessing as mp
import multiprocessing.connection
import os
import signal
import sys
import time
import traceback
from collections import defaultdict
from pathlib import Path

from tqdm import tqdm

# Test-only hooks: a worker SIGKILLs itself on the job with this index (its position in the job list),
# every time, or only the first time when a marker file path is given (the marker records "done once"
# across processes, since the retry runs in a fresh one).
KILL_EPISODE_ENV = "PIVOT_R_TEST_KILL_EPISODE"
KILL_MARKER_ENV = "PIVOT_R_TEST_KILL_MARKER"


class PoolError(RuntimeError):
    """A job cannot be done: its worker died twice, it raised, or a worker could not start."""


def say(message: str) -> None:
    """A note on stderr that does not garble the progress bar, named after the command that runs the pool."""
    prog = os.path.basename(sys.argv[0]) if sys.argv and sys.argv[0] else "pivot_r"
    prog = {"__main__.py": "pivot_r", "-c": "pivot_r"}.get(prog, prog.removesuffix(".py"))
    tqdm.write(f"{prog}: {message}", file=sys.stderr)  # beside the progress bar, not through it


def _test_kill_hook(index: int) -> None:
    """Test only: die like a worker the kernel killed for memory, on the chosen job."""
    if os.environ.get(KILL_EPISODE_ENV) != str(index):
        return
    marker = os.environ.get(KILL_MARKER_ENV)
    if marker:
        if os.path.exists(marker):
            return  # already died once on it: let the retry live
        Path(marker).touch()
    os.kill(os.getpid(), signal.SIGKILL)


def _worker_main(conn, make_worker, args) -> None:
    """A worker process: `make_worker(*args)` once, then its `run(job)` for each job the parent sends, until None."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle: it stops the workers
    try:
        worker = make_worker(*args)
    except BaseException:
        conn.send(("init_error", None, traceback.format_exc()))
        return
    try:
        while True:
            try:
                message = conn.recv()
            except EOFError:  # the parent is gone: nobody wants the results
                return
            if message is None:
                return
            index, job = message
            _test_kill_hook(index)
            try:
                reply = ("ok", index, worker.run(job))
            except Exception:
                reply = ("error", index, traceback.format_exc())
            conn.send(reply)
    except (BrokenPipeError, ConnectionResetError):
        return
    finally:
        worker.close()


def _death(process) -> str:
    code = process.exitcode
    if code is not None and code < 0:
        name = signal.Signals(-code).name
        hint = " (killed: out of memory?)" if -code == signal.SIGKILL else ""
        return f"signal {name}{hint}"
    return f"exit code {code}"


class OrderedPool:
    """Worker processes that each run one job at a time, with results handed back in job order.

    Not multiprocessing.Pool (its imap waits forever for a worker killed by SIGKILL) nor
    ProcessPoolExecutor (one death breaks the whole pool without saying whose job it was, and it cannot
    stop running workers on Ctrl-C). Here every worker is a process with its own pipe: the parent waits
    on all pipes and process sentinels at once, so a death is seen at once and is pinned on exactly
    the job that worker held. That job is retried once in a fresh worker; a second death fails the run.
    """

    def __init__(self, jobs: list, make_worker, args: tuple, n_workers: int):
        """`make_worker(*args)` builds a worker in each process (importable: workers are spawned)."""
        self.jobs, self.n_workers = jobs, n_workers
        self.worker_args = (make_worker, args)
        self.ctx = mp.get_context("spawn")  # fork would copy the parent's MuJoCo/EGL state
        self.workers: dict = {}            # process -> [pipe end, index of the job it holds or None]
        self.deaths: dict[int, int] = defaultdict(int)
        # Look-ahead: jobs run at most this far past the next one to hand back, which bounds the demos
        # held in memory while an early, slow episode is still running.
        self.window = 2 * n_workers

    def _start(self):
        parent_end, child_end = self.ctx.Pipe()
        process = self.ctx.Process(target=_worker_main, args=(child_end, *self.worker_args), daemon=True)
        process.start()
        child_end.close()  # only the child holds it now: its death ends the pipe
        self.workers[process] = [parent_end, None]
        return process

    def _dispatch(self, process, pending: list, next_out: int) -> None:
        conn, held = self.workers[process]
        if held is None and pending and pending[0] < next_out + self.window:
            index = heapq.heappop(pending)  # the earliest job first: it is the one the output waits for
            conn.send((index, self.jobs[index]))
            self.workers[process][1] = index

    def _on_message(self, process, results: dict) -> None:
        conn = self.workers[process][0]
        kind, index, payload = conn.recv()
        if kind == "init_error":
            raise PoolError(f"a worker could not build the environment:\n{payload}")
        if kind == "error":
            raise PoolError(f"{self.jobs[index]} raised:\n{payload}")
        results[index] = payload
        self.workers[process][1] = None

    def _on_death(self, process, pending: list) -> None:
        conn, held = self.workers.pop(process)
        conn.close()
        process.join(timeout=5)  # its pipe is closed, so it is dead or exiting; make sure
        if process.is_alive():
            process.kill()
            process.join()
        if held is None:
            return  # idle: nothing lost; a replacement starts if there is work left
        self.deaths[held] += 1
        job = self.jobs[held]
        if self.deaths[held] > 1:
            raise PoolError(f"a worker died twice on {job}, {_death(process)}: giving up")
        say(f"the worker running {job} died, {_death(process)}: retrying it once in a fresh worker")
        heapq.heappush(pending, held)

    def results(self):
        """Yield (job, result) in job order; raise PoolError when a job cannot be done."""
        pending, results, next_out = list(range(len(self.jobs))), {}, 0  # pending: a heap of job indices
        while next_out < len(self.jobs):
            while len(self.workers) < min(self.n_workers, len(pending) + self._busy()):
                self._start()
            for process in list(self.workers):
                self._dispatch(process, pending, next_out)
            by_handle = {}
            for process, (conn, _) in self.workers.items():
                by_handle[conn] = by_handle[process.sentinel] = process
            ready = mp.connection.wait(list(by_handle))
            for process in {by_handle[h] for h in ready}:
                # A reply first, even if the worker died right after sending it (its death is handled
                # on the next round). No reply means its pipe closed or its process ended: a death.
                conn = self.workers[process][0]
                if conn.poll():
                    try:
                        self._on_message(process, results)
                        continue
                    except (EOFError, ConnectionResetError):  # the pipe closed, maybe halfway through a reply
                        pass
                elif process.is_alive():
                    continue
                self._on_death(process, pending)
            while next_out in results:
                yield self.jobs[next_out], results.pop(next_out)
                next_out += 1

    def _busy(self) -> int:
        return sum(held is not None for _, held in self.workers.values())

    def close(self) -> None:
        """Stop every worker: politely when idle, by force otherwise. Never leaves one running."""
        for process, (conn, _) in self.workers.items():
            try:
                conn.send(None)
            except OSError:
                pass
        deadline = time.time() + 10
        for process in self.workers:
            process.join(timeout=max(0.0, deadline - time.time()) if self._all_idle() else 0)
            if process.is_alive():
                process.terminate()
                process.join(timeout=5)
            if process.is_alive():
                process.kill()
                process.join()
        for conn, _ in self.workers.values():
            conn.close()
        self.workers.clear()

    def _all_idle(self) -> bool:
        return self._busy() == 0

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def ordered_results(jobs: list, make_worker, args: tuple, n_workers: int):
    """Yield (job, result) in job order: over `n_workers` processes, or in this process when it is 1 (no start-up
    cost, and no separate worker whose death could be survived)."""
    if n_workers > 1:
        with OrderedPool(jobs, make_worker, args, n_workers) as pool:
            yield from pool.results()
        return
    worker = make_worker(*args)
    try:
        for job in jobs:
            yield job, worker.run(job)
    finally:
        worker.close()
