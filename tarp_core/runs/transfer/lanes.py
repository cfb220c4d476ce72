"""A transfer's seeds in lanes: processes side by side, each training its share of the seeds as one batch.

    outcomes = run_in_lanes(spec, store, lanes=default_lanes(spec))

On a CPU the SAC update is compute-bound: one batch of five seeds ran at 0.85x the env steps of two single-seed
processes on 2 cores (docs/results.md, "The heavy paths"), so by default the seeds go in as many lanes as the
machine has cores that nothing else keeps busy (one per seed at most); on a GPU the batch pays, and one lane
holds them all. A seed learns the same alone and in a batch (tests/test_transfer_resume.py: exactly for the
oracle and frozen features, to float tolerance where the encoder trains), so the lanes change the time, not
the learning. Each lane is a spawned process that ends with this one; its progress reaches `progress` here.
Resumed runs (`resume_in_lanes`) continue in the batches they trained in, side by side the same way.
"""

from __future__ import annotations

import dataclasses
import multiprocessing
import os
import threading
from concurrent.futures import ProcessPoolExecutor
from typing import List, Optional, Sequence

from tarp_core.progress import ProgressFn, no_progress
from tarp_core.runs.spec import Outcome


SAMPLE_S = 0.3  # how long the machine's CPU use is watched to count the busy cores


def free_cores() -> int:
    """Cores this process may use that other processes do not keep busy now, at least 1."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return max(1, cores - int(round(busy_cores(cores))))


def busy_cores(cores: int) -> float:
    """How many cores are busy: the share of non-idle time in /proc/stat over SAMPLE_S (this process sleeps
    meanwhile), times `cores`; elsewhere the 1-minute load average (which lags the machine by minutes)."""
    import time

    try:
        first = _cpu_ticks()
        time.sleep(SAMPLE_S)
        second = _cpu_ticks()
    except OSError:
        return os.getloadavg()[0] if hasattr(os, "getloadavg") else 0.0
    total = sum(b - a for a, b in zip(first, second))
    idle = (second[3] - first[3]) + (second[4] - first[4])  # idle and iowait
    return cores * (total - idle) / total if total > 0 else 0.0


def _cpu_ticks() -> List[int]:
    """user, nice, system, idle, iowait, irq, softirq, steal: the machine's CPU time so far, in ticks."""
    with open("/proc/stat") as fh:
        fields = fh.readline().split()
    return [int(v) for v in fields[1:9]]


def default_lanes(spec, cores: Optional[int] = None) -> int:
    """One lane per seed up to the free cores on a CPU; one lane on a GPU."""
    from tarp_core.devices import resolve_device

    if resolve_device(spec.device).type != "cpu":
        return 1
    return max(1, min(len(spec.seeds), free_cores() if cores is None else int(cores)))


def lane_seeds(seeds: Sequence[int], lanes: int) -> List[tuple]:
    """`seeds` in `lanes` contiguous groups of sizes differing by at most one, in order."""
    lanes = max(1, min(int(lanes), len(seeds)))
    size, extra = divmod(len(seeds), lanes)
    groups, start = [], 0
    for lane in range(lanes):
        stop = start + size + (lane < extra)
        groups.append(tuple(seeds[start:stop]))
        start = stop
    return groups


def run_in_lanes(spec, store, lanes: int, progress: ProgressFn = no_progress, checked=None) -> List[Outcome]:
    """transfer.run(spec) with its seeds split over `lanes` processes (1: in this process); one Outcome per seed,
    in seed order. `checked` is transfer.check(spec, store), done here when not given: bad input is refused
    before any lane starts."""
    from tarp_core.encoder_sources import is_policy_transfer
    from tarp_core.runs import transfer

    checked = checked or transfer.check(spec, store)
    groups = lane_seeds(spec.seeds, lanes)
    if len(groups) == 1:
        return transfer.run(spec, store, progress, checked)
    if is_policy_transfer(spec.encoder) and checked.representation.encoder is None:
        transfer.ensure_policy(spec, checked.config, store, progress)  # pretrained once, before the lanes look
    threads = _threads(spec.threads)
    jobs = [(_transfer_lane, (dataclasses.replace(spec, seeds=group, threads=threads),)) for group in groups]
    outcomes = {seed: Outcome(run_id, status) for lane in _in_processes(jobs, len(jobs), store, progress)
                for seed, run_id, status in lane}
    return [outcomes[seed] for seed in spec.seeds]


def resume_in_lanes(run_ids: Sequence[int], store, workspace: str, lanes: Optional[int] = None,
                    progress: ProgressFn = no_progress, device: str = "cpu") -> List[int]:
    """transfer.resume(run_ids): the batches they continue in (learners.plan_resume), side by side in
    up to `lanes` processes (default: one per batch up to the free cores on a CPU, one on a GPU); the run ids
    in the order the batches list them. Everything is checked before any lane starts."""
    from tarp_core.devices import resolve_device
    from tarp_core.runs.spec import workspace_path
    from tarp_core.runs.transfer.learners import plan_resume, resume_runs

    checkpoints = workspace_path(workspace, "checkpoints")
    batches = plan_resume(run_ids, store, checkpoints)
    if lanes is None:
        lanes = 1 if resolve_device(device).type != "cpu" else min(len(batches), free_cores())
    if lanes <= 1 or len(batches) <= 1:
        return resume_runs(run_ids, store, progress, checkpoint_root=checkpoints, device=device, batches=batches)
    jobs = [(_resume_lane, (batch, checkpoints, device, _threads(None))) for batch in batches]
    return [run_id for lane in _in_processes(jobs, lanes, store, progress) for run_id in lane]


def _threads(threads: Optional[int]) -> int:
    """The torch threads a lane sets: a spawned process has torch's default (every core), not this one's."""
    import torch

    return int(threads) if threads is not None else torch.get_num_threads()


def _in_processes(jobs: Sequence[tuple], workers: int, store, progress: ProgressFn) -> List:
    """Each job, (a module-level function, its arguments), run in a spawned process as function(*arguments,
    store, progress) with a store of its own at `store.url`, at most `workers` at once; their results in
    order. Each process ends with this one; its progress reaches `progress` here; a job's failure is raised
    here, after the others end."""
    spawn = multiprocessing.get_context("spawn")
    messages = spawn.Queue()  # handed to each process as it starts (no manager process: one would outlive
    # this one when it is killed)
    relay = threading.Thread(target=_relay, args=(messages, progress), daemon=True)
    relay.start()
    try:
        with ProcessPoolExecutor(max_workers=workers, mp_context=spawn, initializer=_start_lane,
                                 initargs=(messages,)) as pool:
            futures = [pool.submit(_job, function, arguments, store.url) for function, arguments in jobs]
            results = [f.result() for f in futures]
    finally:
        messages.put(None)
        relay.join()
        messages.close()
    return results


_MESSAGES = None  # in a lane process: the queue its progress goes to


def _start_lane(messages) -> None:
    """A lane process's initializer: it ends with its parent, and reports progress to `messages`."""
    global _MESSAGES
    from tarp_core.workers import exit_with_parent

    exit_with_parent()
    _MESSAGES = messages


def _job(function, arguments: tuple, url: str):
    """One job's body in its own process, against the store at `url`."""
    from tarp_core.store import Store

    def progress(phase, done, total=None, **fields):
        _MESSAGES.put((phase, done, total, fields))

    store = Store(url)
    try:
        return function(*arguments, store, progress)
    finally:
        store.close()


def _transfer_lane(spec, store, progress) -> List[tuple]:
    """A lane's seeds as one batch: (seed, run id, status) for each."""
    from tarp_core.runs import transfer

    return [(seed, o.run_id, o.status) for seed, o in zip(spec.seeds, transfer.run(spec, store, progress))]


def _resume_lane(batch, checkpoints, device: str, threads: int, store, progress) -> List[int]:
    """One planned resume batch, continued with `threads` torch threads."""
    import torch

    from tarp_core.runs.transfer.learners import resume_batch

    torch.set_num_threads(threads)
    return resume_batch(batch, store, progress, checkpoint_root=checkpoints, device=device)


def _relay(messages, progress: ProgressFn) -> None:
    while True:
        message = messages.get()
        if message is None:
            return
        phase, done, total, fields = message
        progress(phase, done, total, **fields)
