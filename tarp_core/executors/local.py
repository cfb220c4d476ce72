"""The local executors of recipe jobs: this process (one worker) or a pool of spawned processes. Each runs
units of jobs through the one job body, tarp_core.executors.jobs.run_jobs; `make_executor` picks the
executor a run's context names (tarp_core.executors.ray_cluster for Ray).
"""

from __future__ import annotations

import multiprocessing
import os
import signal
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import List

from tarp_core.executors.jobs import JobResult, run_jobs
from tarp_core.workers import exit_with_parent


class InProcess:
    """The executor of one worker: runs each submitted unit here, when it is waited for."""

    parallel = False

    def __init__(self):
        self._queue = []

    @property
    def busy(self) -> bool:
        return bool(self._queue)

    @property
    def free(self) -> int:
        return 0 if self._queue else 1

    def submit(self, unit, inputs, context, progress) -> None:
        self._queue.append((unit, inputs, context, progress))

    def wait_one(self) -> List[JobResult]:
        unit, inputs, context, progress = self._queue.pop(0)
        return run_jobs(unit, inputs, context, progress)

    def close(self) -> None:
        self._queue.clear()


# A recipe closed with jobs running asks their workers to stop this often, this many times: a SIGINT that
# lands while Python runs a garbage-collection callback is swallowed there (seen: sqlalchemy's), so one
# may not be enough; the gap leaves an interrupted job time to record itself before the next.
INTERRUPT_EVERY_S, INTERRUPT_TRIES = 15.0, 8


def _start_worker() -> None:
    """A pool worker's initializer: it ends with its parent, and ignores SIGINT while it waits for a job
    (a KeyboardInterrupt there would kill it and break the pool)."""
    exit_with_parent()
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _run_interruptibly(unit, inputs, context) -> List[JobResult]:
    """run_jobs, with SIGINT its KeyboardInterrupt while it runs: the run in progress records itself
    interrupted."""
    signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        return run_jobs(unit, inputs, context)
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)


class Pool:
    """`workers` spawned processes (no forked torch or renderer state) that end with this one."""

    parallel = True

    def __init__(self, workers: int):
        spawn = multiprocessing.get_context("spawn")
        self._pool = ProcessPoolExecutor(max_workers=workers, mp_context=spawn, initializer=_start_worker)
        self._workers = workers
        self._futures = set()

    @property
    def busy(self) -> bool:
        return bool(self._futures)

    @property
    def free(self) -> int:
        return self._workers - len(self._futures)

    def submit(self, unit, inputs, context, progress) -> None:
        self._futures.add(self._pool.submit(_run_interruptibly, unit, inputs, context))  # progress stays there

    def wait_one(self) -> List[JobResult]:
        finished, _ = wait(self._futures, return_when=FIRST_COMPLETED)
        future = next(iter(finished))
        self._futures.discard(future)
        return future.result()

    def close(self) -> None:
        """Wait for the workers to end. Closed with jobs still running (the recipe was interrupted: Ctrl-C,
        or a SIGTERM that reached this process alone), their workers are interrupted first, so that their
        runs record themselves interrupted and continue on the next `experiment run`, instead of this
        process waiting until they finish."""
        running = [future for future in self._futures if not future.done()]
        for _ in range(INTERRUPT_TRIES if running else 0):
            # ProcessPoolExecutor names its processes only in this attribute; idle workers ignore SIGINT.
            for process in list((getattr(self._pool, "_processes", None) or {}).values()):
                if process.is_alive():
                    os.kill(process.pid, signal.SIGINT)
            wait(running, timeout=INTERRUPT_EVERY_S)
            running = [future for future in running if not future.done()]
            if not running:
                break
        self._pool.shutdown(wait=True, cancel_futures=True)


def make_executor(context):
    """The executor `context` asks for: Ray, a pool of context["workers"] processes, or this process."""
    if context.get("executor") == "ray":
        from tarp_core.executors.ray_cluster import RayExecutor

        return RayExecutor()
    return Pool(context["workers"]) if context["workers"] > 1 else InProcess()
