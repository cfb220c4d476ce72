"""The job body every executor runs: `run_jobs(jobs, inputs, context)` makes one recipe job's run (or one seed
batch of transfer jobs) in this process, through its stage (tarp_core.recipes.specs.stage: the spec, the
run, what the run gives later jobs), holding the jobs' claims in the store. The local executors (tarp_core.executors.local) call it here or in a pool process, the
Ray executor as a task.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from typing import Dict, List, Optional

from tarp_core.errors import BadInput
from tarp_core.progress import ProgressFn, no_progress
from tarp_core.recipes import specs
from tarp_core.recipes.claims import claimed
from tarp_core.recipes.recipe import Job


@dataclass
class JobResult:
    key: str
    stage: str
    status: str            # done | reused | failed | blocked
    output: object = None  # a dataset path, a run id, {task: expert path}
    run_id: Optional[int] = None
    seconds: float = 0.0
    error: Optional[str] = None


def _check_inputs_visible(inputs: List[Dict]) -> None:
    """The files earlier jobs made must be visible here (on a cluster: a filesystem every node shares)."""
    import socket

    for named in inputs:
        for values in named.values():
            for value in values:
                if isinstance(value, str) and os.path.isabs(value) and not os.path.exists(value):
                    raise BadInput(f"input {value} is not visible on node {socket.gethostname()}: the workspace "
                                   "must be on a filesystem every node shares")


def run_jobs(jobs: List[Job], inputs: List[Dict], context: Dict, progress: ProgressFn = no_progress) -> List[JobResult]:
    """Run one job, or one batch of transfer jobs that differ only in their seed, in this process, holding
    their claims in the store (another runner of the same jobs waits, then reuses what this one made).
    Errors become failed JobResults (the jobs that need them are blocked); interruptions propagate."""
    import torch

    from tarp_core.memory import keep_freed_memory
    from tarp_core.store import Store

    keep_freed_memory()  # a pool worker or Ray task is a process of its own (tarp_core/memory.py)
    previous_threads = torch.get_num_threads()  # restored: in-process jobs share the caller's torch
    torch.set_num_threads(context["threads"])
    started = time.monotonic()
    try:
        _check_inputs_visible(inputs)
        store = Store(context["store_url"])
        with claimed(store, [job.key for job in jobs]):
            stage = specs.stage(jobs[0].stage)
            spec = stage.spec(jobs, inputs[0], context)
            outcomes = [(o.status, stage.output(spec, job, o.run_id, store), o.run_id)
                        for job, o in zip(jobs, stage.run(spec, store, progress))]
    except KeyboardInterrupt:
        raise
    except Exception as err:  # noqa: BLE001 - recorded, and the jobs that need it are blocked
        message = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        return [JobResult(j.key, j.stage, "failed", seconds=time.monotonic() - started, error=message) for j in jobs]
    finally:
        torch.set_num_threads(previous_threads)
    seconds = time.monotonic() - started
    return [JobResult(j.key, j.stage, status, output, run_id, seconds)
            for j, (status, output, run_id) in zip(jobs, outcomes)]
