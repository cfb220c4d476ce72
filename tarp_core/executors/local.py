"""The local executors of recipe jobs: this process (one worker) or a pool of spawned processes. Each runs
units of jobs through the one job body, tarp_core.executors.jobs.run_jobs; `make_executor` picks the
executor a run's context names (tarp_core.executors.ray_cluster for Ray).
"""

from __future__ import annotations

import multiprocessing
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


class Pool:
    """`workers` spawned processes (no forked torch or renderer state) that end with this one."""

    parallel = True

    def __init__(self, workers: int):
        spawn = multiprocessing.get_context("spawn")
        self._pool = ProcessPoolExecutor(max_workers=workers, mp_context=spawn, initializer=exit_with_parent)
        self._workers = workers
        self._futures = set()

    @property
    def busy(self) -> bool:
        return bool(self._futures)

    @property
    def free(self) -> int:
        return self._workers - len(self._futures)

    def submit(self, unit, inputs, context, progress) -> None:
        self._futures.add(self._pool.submit(run_jobs, unit, inputs, context))  # progress stays in the workers

    def wait_one(self) -> List[JobResult]:
        finished, _ = wait(self._futures, return_when=FIRST_COMPLETED)
        future = next(iter(finished))
        self._futures.discard(future)
        return future.result()

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


def make_executor(context):
    """The executor `context` asks for: Ray, a pool of context["workers"] processes, or this process."""
    if context.get("executor") == "ray":
        from tarp_core.executors.ray_cluster import RayExecutor

        return RayExecutor()
    return Pool(context["workers"]) if context["workers"] > 1 else InProcess()
