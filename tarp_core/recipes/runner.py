"""Carry out a recipe's plan: each job is a spec of the run layer (tarp_core.runs) that makes one run in
the store, unless the store already holds a completed run of the spec's key whose files are still here
(then that run is reused; an unfinished one continues from its checkpoint), so an interrupted recipe
resumes where it stopped. Every run the recipe made or reused is tagged recipe=<name> and
<name>/<axis>=<variant>.

Files land under `root`: datasets/recipes/<scale>-<episodes>ep[-<max>steps][-demos]/<suite>/<task>-<policy>.h5 (the
same collection settings give the same file, so recipes share data), checkpoints/ for encoders and
checkpoints/recipes/partial-experts-<scale>/ for partially trained experts.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import re
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Dict, List, Optional

from tarp_core.errors import BadInput, unknown
from tarp_core.progress import ProgressFn, no_progress
from tarp_core.recipes.claims import claimed
from tarp_core.store.engine import absolute_url
from tarp_core.recipes.recipe import DEFAULT_DISTRACTORS, STAGES, Job, Recipe, plan
from tarp_core.workers import exit_with_parent

LogFn = Callable[[str], None]
QUICK_STAGES = ("expert", "collect", "probe", "saliency")  # minutes (or upstream of everything): start first


@dataclass
class JobResult:
    key: str
    stage: str
    status: str            # done | reused | failed | blocked
    output: object = None  # a dataset path, a run id, {task: expert path}
    run_id: Optional[int] = None
    seconds: float = 0.0
    error: Optional[str] = None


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

    pending, executor, priority = list(jobs), _executor(context), _priorities(jobs)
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


class _InProcess:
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


class _Pool:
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


def _executor(context):
    if context.get("executor") == "ray":
        from tarp_core.executors.ray_cluster import RayExecutor

        return RayExecutor()
    return _Pool(context["workers"]) if context["workers"] > 1 else _InProcess()


def _units(jobs: List[Job], workers: int = 1) -> List[List[Job]]:
    """What runs as one call: the transfer jobs that differ only in their seed train as one batch
    (one SAC member per seed), split into `workers` batches so that every worker has one (on a CPU the
    update is compute-bound: two single-seed processes beat one batch of all seeds, docs/results.md);
    every other job alone."""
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
        units += [group[i:i + size] for i in range(0, len(group), size)]
    return units


def _seeds_that_fit(job: Job, workers: int) -> int:
    """How many seeds of a transfer job one process holds in memory beside `workers` - 1 others: an encoder
    trained by RL replays whole frame stacks (tarp_core.rl.replay.FrameReplay: 3.7 GB per seed at the
    default 100,000 transitions of 64x64x9), so five scratch seeds in one process would not fit in 24 GiB.
    Frozen encoders and the oracle replay small vectors: no limit."""
    p = job.params
    if job.stage != "transfer" or not (p.get("finetune") or p.get("source") in ("scratch", "policy-transfer")):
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
            if len(jobs) == 1:
                outcomes = [RUNNERS[jobs[0].stage](jobs[0], inputs[0], store, context, progress)]
            else:
                outcomes = [(status, run_id, run_id) for status, run_id in
                            _transfer_batch(jobs, inputs[0], store, context, progress)]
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


# ---- one function per stage: (job, inputs, store, context, progress) -> (status, output, run id) ----------
# Each builds its kind's spec (tarp_core.runs) with reuse: a completed run of the spec's key whose files
# are still here is reused, an unfinished one continues from its checkpoint where its kind keeps one.

def expert_spec(job, inputs, context):
    from tarp_core.runs import expert

    p = job.params
    out = Path(context["root"]) / "checkpoints" / "recipes" / f"partial-experts-{p['scale']}"
    return expert.ExpertSpec(p["suite"], tuple(p["tasks"]), seed=0, overrides={"steps": p["steps"]}, out=str(out),
                             method="partial", threads=context["threads"], device=context["device"], reuse=True,
                             workspace=context["root"])


def _expert(job, inputs, store, context, progress):
    from tarp_core.runs import expert

    spec = expert_spec(job, inputs, context)
    outcome = expert.run(spec, store, progress)
    return outcome.status, {t: str(path) for t, path in expert.weight_paths(spec).items()}, outcome.run_id


def collect_spec(job, inputs, context):
    from tarp_core.runs import collect

    p = job.params
    policy = p["policy"]
    if policy == "partial":
        policy = "checkpoint:" + inputs["expert"][0][p["task"]]
    distractors = p.get("distractors", DEFAULT_DISTRACTORS)
    folder = (f"{p['scale']}-{p['episodes']}ep" + (f"-{p['max_steps']}steps" if p["max_steps"] else "")
              + ("-demos" if p["supervision"] == "demonstrations" else "")
              + (f"-{_path_safe(distractors)}" if distractors != DEFAULT_DISTRACTORS else ""))  # one per setting
    return collect.CollectSpec(p["suite"], (p["task"],), policy=policy, episodes=p["episodes"], seed=0,
                               workers=context["workers"], supervision=p["supervision"], max_steps=p["max_steps"],
                               distractors=distractors,
                               out=str(Path("datasets") / "recipes" / folder), reuse=True,
                               workspace=context["root"])


def _collect(job, inputs, store, context, progress):
    from tarp_core.runs import collect

    [outcome] = collect.run(collect_spec(job, inputs, context), store, progress)
    return outcome.status, str(outcome.result.path), outcome.run_id  # tagged with the recipe like every run


def pretrain_spec(job, inputs, context):
    from tarp_core.runs import pretrain

    p = job.params
    return pretrain.PretrainSpec(p["method"], suite=p["suite"], data=tuple(str(f) for f in inputs["files"]),
                                 overrides={**p["overrides"], "steps": p["steps"], "threads": context["threads"],
                                            "device": context["device"]},
                                 reuse=True, workspace=context["root"])


def _pretrain(job, inputs, store, context, progress):
    from tarp_core.runs import pretrain

    outcome = pretrain.run(pretrain_spec(job, inputs, context), store, progress)
    return outcome.status, outcome.run_id, outcome.run_id


def _finished_pretraining(job, inputs, store, context) -> Optional[int]:
    """The completed run of a pretraining job whose encoder is still here, looked up by the driver, so that
    a resumed study does not keep a finished pretraining (and the probes and transfers it unblocks) waiting
    for a slot behind hours of transfers."""
    from tarp_core.runs import pretrain

    return pretrain.finished(pretrain_spec(job, inputs, context), store)


def _path_safe(text: str) -> str:
    """A distractor spec as a folder-name part (a davis:<path> spec holds slashes)."""
    return re.sub(r"[^A-Za-z0-9@.]+", "-", text).strip("-")


def transfer_spec(jobs, inputs, context):
    """One spec of all the seeds of transfer jobs that differ only in the seed."""
    from tarp_core.runs import transfer

    p = jobs[0].params
    source = _external_under_root(p["source"], context)
    if "encoder" in jobs[0].needs:
        run_id = inputs["encoder"][0]
        source = f"policy-transfer:{run_id}" if source == "policy-transfer" else str(run_id)
    return transfer.TransferSpec(p["suite"], source, task=p["task"], seeds=tuple(j.params["seed"] for j in jobs),
                                 algo=None if p["algo"] == "sac" else p["algo"], size=p["size"],
                                 finetune=p["finetune"], distractors=p.get("distractors", DEFAULT_DISTRACTORS),
                                 overrides=p["overrides"],
                                 demos=tuple(str(f) for f in inputs.get("demos", ())), device=context["device"],
                                 features=p.get("features"), features_data=tuple(inputs.get("features_data", ())),
                                 reuse=True, workspace=context["root"])


def _transfer_batch(jobs, inputs, store, context, progress) -> List[tuple]:
    """(status, run id) of each job of a batch that differs only in the seed: one spec of all their seeds."""
    from tarp_core.runs import transfer

    return [(o.status, o.run_id) for o in transfer.run(transfer_spec(jobs, inputs, context), store, progress)]


def _transfer(job, inputs, store, context, progress):
    status, run_id = _transfer_batch([job], inputs, store, context, progress)[0]
    return status, run_id, run_id


def _analysed_encoder(job, inputs, context) -> str:
    """The encoder a probe or saliency job analyses: its pretrain job's run, a baseline (scratch) or an
    external encoder."""
    return str(inputs["encoder"][0]) if "encoder" in job.needs else _external_under_root(job.params["encoder"], context)


def _external_under_root(source: str, context) -> str:
    """A recipe's `file:PATH` with a relative PATH names a file under the recipe's root (--root)."""
    from pathlib import Path

    from tarp_core.external_encoders import FILE_PREFIX

    path = source[len(FILE_PREFIX):]
    if not source.startswith(FILE_PREFIX) or Path(path).is_absolute():
        return source
    return FILE_PREFIX + str(Path(context["root"]) / path)


def probe_spec(job, inputs, context):
    from tarp_core.runs import probe

    p = job.params
    overrides = {k: p[k] for k in ("steps", "seed") if p.get(k) is not None}
    return probe.ProbeSpec(_analysed_encoder(job, inputs, context), p["target"], data=tuple(str(f) for f in inputs["files"]),
                           overrides=overrides, threads=context["threads"], device=context["device"], reuse=True,
                           workspace=context["root"])


def _probe(job, inputs, store, context, progress):
    from tarp_core.runs import probe

    outcome = probe.run(probe_spec(job, inputs, context), store, progress)
    return outcome.status, outcome.run_id, outcome.run_id


def saliency_spec(job, inputs, context):
    from tarp_core.runs import saliency

    return saliency.SaliencySpec(_analysed_encoder(job, inputs, context), data=tuple(str(f) for f in inputs["files"]),
                                 frames=job.params["frames"], out="saliency", threads=context["threads"],
                                 device=context["device"], reuse=True, workspace=context["root"])


def _saliency(job, inputs, store, context, progress):
    from tarp_core.runs import saliency

    outcome = saliency.run(saliency_spec(job, inputs, context), store, progress)
    return outcome.status, outcome.run_id, outcome.run_id


RUNNERS = {"expert": _expert, "collect": _collect, "pretrain": _pretrain, "transfer": _transfer,
           "probe": _probe, "saliency": _saliency}
