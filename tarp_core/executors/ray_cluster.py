"""Recipe jobs as Ray tasks: on the cluster at `address`, or on a local Ray instance started (and stopped)
here when there is none. Ray is an optional extra (`pip install 'tarp[ray]'`).

Each task is one unit of `tarp_core.executors.jobs.run_jobs` (one job, or one seed batch of transfers),
asks for the CPUs its torch threads use and, with `--device cuda`, a GPU share (`--gpus-per-job`), reaches the store through its URL and the workspace through a
path every node must see (a shared filesystem). A task whose worker dies is retried by Ray; the retry
waits for the dead worker's claim to expire, then continues the run from its checkpoint where its kind
keeps one (transfers, pretraining). The driver's MUJOCO_GL and TARP_* variables (but TARP_DB) travel to the workers.
"""

import os
from typing import Dict, List, Optional

from tarp_core.errors import BadInput

RETRIES = 3  # a task is retried this often when its worker process dies


def _env_vars() -> Dict[str, str]:
    """What the tasks' runtime environment carries (Ray shows it on its dashboard): never TARP_DB, whose URL
    may hold a password (the tasks get the store URL without one), nor PGPASSWORD."""
    return {k: v for k, v in os.environ.items()
            if (k.startswith("TARP_") and k != "TARP_DB") or k in ("MUJOCO_GL", "LP_NUM_THREADS")}


def connect(address: Optional[str]) -> bool:
    """ray.init against `address` (None: a local instance started here); True when this call started Ray."""
    try:
        import ray
    except ImportError:
        raise BadInput("--executor ray needs Ray: pip install 'tarp[ray]'") from None
    if ray.is_initialized():
        return False
    try:
        ray.init(address=address, include_dashboard=False, log_to_driver=False, configure_logging=False,
                 runtime_env={"env_vars": _env_vars()})
    except ConnectionError as err:
        raise BadInput(f"no Ray cluster at {address}: {str(err).splitlines()[0]}") from None
    return True


GPU_STAGES = ("expert", "pretrain", "transfer", "probe", "saliency")  # collections step envs on CPUs


def task_resources(unit, context) -> Dict[str, float]:
    """What one task asks of the cluster: the CPUs its torch threads use and, for a run that uses the GPU,
    the recipe's GPU share (Ray then sets CUDA_VISIBLE_DEVICES for the task)."""
    gpus = context.get("gpus_per_job", 0.0) if any(job.stage in GPU_STAGES for job in unit) else 0.0
    return {"num_cpus": context["threads"], "num_gpus": gpus}


class RayExecutor:
    """Units of jobs as Ray tasks (progress stays on the workers)."""

    parallel = True

    def __init__(self):
        import ray

        from tarp_core.executors.jobs import run_jobs

        self._ray = ray
        self._task = ray.remote(max_retries=RETRIES)(run_jobs)
        self._refs = []

    @property
    def busy(self) -> bool:
        return bool(self._refs)

    @property
    def free(self) -> int:
        return 1 << 30  # the cluster queues what it cannot place yet

    def submit(self, unit, inputs, context, progress) -> None:
        self._refs.append(self._task.options(**task_resources(unit, context), name=f"tarp {unit[0].key}")
                          .remote(unit, inputs, context))

    def wait_one(self) -> List:
        done, self._refs = self._ray.wait(self._refs, num_returns=1)
        return self._ray.get(done[0])

    def close(self) -> None:
        for ref in self._refs:
            self._ray.cancel(ref, force=True)
        self._refs = []
