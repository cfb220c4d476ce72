"""Carry out a recipe's plan: each job is a spec of the run layer (tarp_core.runs) that makes one run in
the store, unless the store already holds a completed run of the spec's key whose files are still here
(then that run is reused; an unfinished one continues from its checkpoint), so an interrupted recipe
resumes where it stopped. Every run the recipe made or reused is tagged recipe=<name> and
<name>/<axis>=<variant>.

A completed run that no job still to run needs is reused even where its files are gone (`_settled`).

The runner schedules: jobs start as their inputs are ready, in the order `_priorities` gives, in units
(`_units`: a transfer's seeds as batches that fit in memory); tarp_core.recipes.specs turns a job into its
run spec and the executors (tarp_core.executors) run the units. Files land under `root` (see
tarp_core.recipes.specs for where).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Dict, List, Optional

from tarp_core.encoder_sources import trains_encoder
from tarp_core.errors import BadInput, unknown
from tarp_core.executors.jobs import JobResult, run_jobs
from tarp_core.executors.local import make_executor
from tarp_core.progress import ProgressFn, no_progress
from tarp_core.recipes import specs
from tarp_core.recipes.recipe import Job, Recipe, plan
from tarp_core.store.engine import absolute_url

LogFn = Callable[[str], None]
QUICK_STAGES = ("expert", "collect", "probe", "saliency")  # minutes (or upstream of everything): start first


@dataclass
class RecipeResult:
    recipe: str
    scale: str
    jobs: List[JobResult] = field(default_factory=list)

    @property
    def failed(self) -> List[JobResult]:
        return [j for j in self.jobs if j.status in ("failed", "blocked")]

    def counts(self) -> Dict[str, int]:
        out: Dict[str, int] = {}
        for j in self.jobs:
            out[j.status] = out.get(j.status, 0) + 1
        return out


def run_recipe(recipe: Recipe, scale: str, store, workers: int = 1, threads: Optional[int] = None,
               root: Path = Path("."), progress: ProgressFn = no_progress, log: LogFn = lambda line: None,
               executor: str = "local", address: Optional[str] = None, device: str = "cpu",
               gpus_per_job: Optional[float] = None) -> RecipeResult:
    """Run every job of `recipe` at `scale`; `workers` processes run a stage's independent jobs at once
    (collections use them as collection workers instead); each run uses `threads` torch threads (default 1:
    two threads stall whenever another job holds a core). A failed job blocks the jobs that need it, not the others; the result
    lists both. `executor` "ray" runs every job as a Ray task on the cluster at `address` (None: a local
    Ray instance started and stopped here; see tarp_core.executors.ray_cluster). `device` is every run's
    (cpu, cuda[:N], auto: as on each command); on Ray each task asks for `gpus_per_job` GPUs (default 1
    when `device` names CUDA, else none; a fraction packs several jobs on one GPU)."""
    from tarp_core.executors import EXECUTORS

    if executor not in EXECUTORS:
        raise unknown("executor", executor, EXECUTORS)
    if address is not None and executor != "ray":
        raise BadInput("--address is for --executor ray")
    if workers < 1:
        raise BadInput(f"--workers must be >= 1, got {workers}")
    if threads is not None and threads < 1:
        raise BadInput(f"--threads must be >= 1, got {threads}")
    if gpus_per_job is not None and executor != "ray":
        raise BadInput("--gpus-per-job is for --executor ray")
    if gpus_per_job is not None and gpus_per_job < 0:
        raise BadInput(f"--gpus-per-job must be at least 0, got {gpus_per_job}")
    if executor != "ray":  # on a cluster the workers' GPUs count, not the driver's
        from tarp_core.devices import resolve_device

        resolve_device(device)  # an unknown name, or CUDA missing here, before anything starts
    if gpus_per_job is None:
        gpus_per_job = 1.0 if device.strip().lower().startswith("cuda") else 0.0
    jobs = plan(recipe, scale)
    context = {"store_url": worker_store_url(store.url), "root": str(Path(root).resolve()), "workers": workers,
               "threads": threads or 1, "executor": executor, "device": device, "gpus_per_job": gpus_per_job}
    started_ray = False
    if executor == "ray":
        from tarp_core.executors.ray_cluster import connect

        started_ray = connect(address)
    try:
        return _run_stages(recipe, scale, jobs, store, context, progress, log)
    finally:
        if started_ray:
            import ray

            ray.shutdown()


def worker_store_url(url) -> str:
    """The store URL the jobs get, in their arguments: absolute, and without a password, which would show in
    Ray's task arguments and dashboard. A PostgreSQL password reaches the workers as libpq's PGPASSWORD:
    set here for the processes this command starts (a pool, a local Ray instance); on a cluster's worker
    nodes it comes from their environment or ~/.pgpass (README, "Scaling out")."""
    from tarp_core.store.engine import password_of, without_password

    password = password_of(url)
    if password is not None:
        os.environ["PGPASSWORD"] = password
    return without_password(absolute_url(url))


def _run_stages(recipe, scale, jobs, store, context, progress, log) -> RecipeResult:
    """Run the jobs as their inputs become ready (not stage by stage): a transfer starts as soon as the
    pretraining run it needs is done. Collections run here, one at a time (they use the workers as
    collection workers); the rest go to the executor: this process (one worker), a process pool, or Ray."""
    result = RecipeResult(recipe.name, scale)
    outputs: Dict[str, JobResult] = {}
    by_key = {j.key: j for j in jobs}
    total = len(jobs)
    inputs = lambda job: {name: [outputs[k].output for k in keys] for name, keys in job.needs.items()}  # noqa: E731
    needs = lambda job: [k for keys in job.needs.values() for k in keys]  # noqa: E731

    def record(done: JobResult) -> None:
        outputs[done.key] = done
        if done.run_id is not None:
            store.tag_run(done.run_id, {"recipe": recipe.name,
                                        **{f"{recipe.name}/{k}": v for k, v in by_key[done.key].tags.items()}})
        what = {"done": f"done in {done.seconds:.0f} s", "reused": "reused", "failed": f"FAILED: {done.error}",
                "blocked": f"blocked: {done.error}"}[done.status]
        log(f"[{len(outputs)}/{total}] {done.key}: {what}" + (f" (run {done.run_id})" if done.run_id else ""))

    pending, executor, priority = list(jobs), make_executor(context), _priorities(jobs)
    for job, state in _settled(jobs, store, context):
        pending.remove(job)
        record(JobResult(job.key, job.stage, "reused", state.output, state.run_id))
    looked_up = set()  # pretraining jobs whose finished run the driver looked for
    try:
        while pending or executor.busy:
            for job in list(pending):
                failed = [k for k in needs(job) if k in outputs and outputs[k].status in ("failed", "blocked")]
                if failed:
                    pending.remove(job)
                    record(JobResult(job.key, job.stage, "blocked", error=f"needs {failed[0]}, which failed"))
            ready = sorted((j for j in pending if all(k in outputs and outputs[k].status in ("done", "reused")
                                                      for k in needs(j))), key=lambda j: priority[j.key])
            reused = [(j, found) for j in ready if j.stage == "pretrain" and j.key not in looked_up
                      and (found := _finished_pretraining(j, inputs(j), store, context)) is not None]
            looked_up.update(j.key for j in ready if j.stage == "pretrain")  # once: a miss runs as a job
            for job, found in reused:
                pending.remove(job)
                record(JobResult(job.key, job.stage, "reused", found, found))
            if reused:
                continue  # what they unblock is ready now
            collections = [j for j in ready if j.stage == "collect"]
            if collections and (executor.parallel or collections[0] is ready[0]):
                pending.remove(collections[0])  # collections run here, one at a time
                for done in run_jobs([collections[0]], [inputs(collections[0])], context, progress):
                    record(done)
                continue
            units = _units([j for j in ready if j.stage != "collect"], context["workers"] if executor.parallel else 1)
            # Only as many units as the executor has free slots, the first ready jobs first (_priorities).
            units = sorted(units, key=lambda unit: min(priority[j.key] for j in unit))[:executor.free]
            for unit in units:
                for job in unit:
                    pending.remove(job)
                executor.submit(unit, [inputs(job) for job in unit], context, progress)
            if not executor.busy:
                break
            for done in executor.wait_one():
                record(done)
    finally:
        executor.close()
    result.jobs = [outputs[j.key] for j in jobs]
    return result


def _priorities(jobs: List[Job]) -> Dict[str, tuple]:
    """The order in which ready jobs start when the slots are fewer: quick stages first (a probe that takes
    minutes never waits behind hours of transfer); then one comparison after another, in the order the
    recipe lists its transfer encoders, each pretraining just before its own transfers. So a long study
    fills in whole comparisons one at a time (the oracle, then tarp-bc's pretraining and its transfers,
    then scratch, ...) instead of pretraining every method before the first transfer starts."""
    lineage: Dict[str, int] = {}  # a transfer's source (its pretrain job's key, or a baseline) -> its place
    source = lambda job: job.needs.get("encoder", (job.params["source"],))[0]  # noqa: E731
    for job in jobs:
        if job.stage == "transfer":
            lineage.setdefault(source(job), len(lineage))
    order = {}
    for index, job in enumerate(jobs):
        if job.stage in QUICK_STAGES:
            order[job.key] = (0, 0, index)
        elif job.stage == "transfer":
            order[job.key] = (1, lineage[source(job)], index)
        else:  # a pretraining: with its encoder's transfers; one that no transfer uses, after them all
            order[job.key] = (1, lineage.get(job.key, len(lineage)), index)
    return order


def _units(jobs: List[Job], workers: int = 1) -> List[List[Job]]:
    """What runs as one call: the transfer jobs that differ only in their seed train as one batch
    (one SAC member per seed), split into `workers` batches so that every worker has one (on a CPU the
    update is compute-bound: two single-seed processes beat one batch of all seeds, docs/results.md);
    every other job alone, and so each seed of a PPO transfer (discrete actions: PPO trains one seed after
    another, so a batch would only delay the later seeds' starts)."""
    groups: Dict[str, List[Job]] = {}
    for job in jobs:
        if job.stage != "transfer":
            groups[job.key] = [job]
            continue
        shape = json.dumps({"params": {k: v for k, v in job.params.items() if k != "seed"},
                            "needs": job.needs}, sort_keys=True, default=str)
        groups.setdefault(shape, []).append(job)
    units = []
    for group in groups.values():
        size = -(-len(group) // max(1, min(workers, len(group))))  # ceil: `workers` batches at most
        size = min(size, _seeds_that_fit(group[0], workers))
        if group[0].stage == "transfer" and _one_seed_at_a_time(group[0]):
            size = 1
        units += [group[i:i + size] for i in range(0, len(group), size)]
    return units


def _one_seed_at_a_time(job: Job) -> bool:
    """Whether the transfer's learner trains its seeds one after another (PPO, on suites with discrete actions)."""
    from tarp_core.envs import get_suite

    return get_suite(job.params["suite"]).discrete


def _seeds_that_fit(job: Job, workers: int) -> int:
    """How many seeds of a transfer job one process holds in memory beside `workers` - 1 others: an encoder
    trained by RL replays whole frame stacks (tarp_core.rl.replay.FrameReplay: 3.7 GB per seed at the
    default 100,000 transitions of 64x64x9), so five scratch seeds in one process would not fit in 24 GiB.
    Frozen encoders and the oracle replay small vectors: no limit."""
    p = job.params
    if job.stage != "transfer" or not trains_encoder(p.get("source"), p.get("finetune")):
        return 1 << 30
    from tarp_core.config import SAC_COMMON
    from tarp_core.envs import get_suite

    suite = get_suite(p["suite"])
    size = int(p.get("overrides", {}).get("env.image_size", suite.image_size))
    stack = int(p.get("overrides", {}).get("env.frame_stack", suite.frame_stack))
    buffer = int(p.get("overrides", {}).get("sac.buffer_size", SAC_COMMON["sac.buffer_size"]))
    per_seed = buffer * size * size * suite.channels * (stack + 1)  # the stacks, and a checkpoint's single frames
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):  # no sysconf: no limit
        return 1 << 30
    return max(1, int(0.5 * total / max(workers, 1) // per_seed))


def _settled(jobs: List[Job], store, context) -> List[tuple]:
    """(job, its JobState) of the jobs the store holds completed that no job still to run needs, in plan
    order: they count as reused whether their files are here or not. So a study resumed from a copy of
    its store on a fresh machine remakes only the collections and pretrainings that a transfer or probe
    still to run needs (a pretraining is up to 2 h of a core), not every one whose files are gone."""
    from tarp_core.recipes.status import job_states

    states = job_states(jobs, store, context)
    needed = set()
    for job, state in zip(reversed(jobs), reversed(states)):  # a job's dependents come after it in a plan
        if state.state != "done" or job.key in needed:
            needed.add(job.key)
            needed.update(k for keys in job.needs.values() for k in keys)
    return [(job, state) for job, state in zip(jobs, states) if job.key not in needed]


def _finished_pretraining(job, inputs, store, context) -> Optional[int]:
    """The completed run of a pretraining job whose encoder is still here, looked up by the driver, so that
    a resumed study does not keep a finished pretraining (and the probes and transfers it unblocks) waiting
    for a slot behind hours of transfers."""
    from tarp_core.runs import pretrain

    return pretrain.finished(specs.pretrain_spec(job, inputs, context), store)
