"""Offline data collection: run a behaviour policy in a suite's env and write one dataset file per task.

The run layer's collect: it builds the env (tarp_core.envs) and the policy (tarp_core.policies) and
writes through the data layer (tarp_core.data: the file format, the file's path, the episode seeds).

    outcomes = run(CollectSpec("dmc", tasks=("walk",), policy="expert", episodes=20, workers=2), store)
    path = collect("dmc", "walk", "expert", episodes=20, workers=2)   # one task, no spec

Files land in <workspace>/<out>/<suite>/<task>-<policy>.h5 (out: "datasets"), or at `out` itself when
it names one .h5 file of one task. With `reuse`, a task whose completed collection (this spec's key)
left its file here is reused, and any other continues a partial file or finds a finished one.

Episode `i` is always reset with the seed `episode_seed(seed, i)`, so the file's contents depend on
the seed and the episode count, not on how many workers collected it or whether it was resumed.
With `workers > 1`, worker processes (tarp_core.workers.WorkerProcess, spawned, one render thread each)
are sent the next episode index whenever they are free and send finished episodes back; the parent
writes them in index order.
"""

from __future__ import annotations

import os
import sys
import time
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Tuple

import numpy as np

from tarp_core.data.datasets import dataset_path, episode_seed
from tarp_core.paths import DATASETS
from tarp_core.data.hdf5 import (PARTIAL_SUFFIX, SUPERVISION, DatasetWriter, Episode, action_space_dict,
                                 dataset_checksum, open_dataset)
from tarp_core.errors import BadInput, unknown
from tarp_core.progress import ProgressFn, no_progress
from tarp_core.runs.spec import Outcome, RunOptions, finished_run
from tarp_core.store.keys import run_key

# Set for worker processes before they start: one render thread and one math thread per worker.
WORKER_ENV = {"LP_NUM_THREADS": "0", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
WORKER_FINISH_S = 30.0  # how long a finished collection waits for its workers to exit by themselves


@dataclass
class CollectPlan:
    """A checked collection: every name resolved and the output file's state known."""

    suite: str
    task: str
    policy_spec: str
    episodes: int
    path: Path
    seed: int = 0
    workers: int = 1
    resume: bool = False
    force: bool = False
    distractors: str = "images"
    supervision: str = "rewards"
    max_steps: Optional[int] = None
    already_complete: bool = False  # --resume found the final file finished: nothing to do
    env_options: dict = field(default_factory=dict)  # make's image_size / frame_stack / action_repeat
    attrs: dict = field(default_factory=dict, repr=False)


@dataclass
class CollectResult:
    path: Path
    suite: str
    task: str
    policy: str
    episodes: int
    steps: int
    mean_return: Optional[float]
    size_bytes: int
    checksum: str
    collected: int                  # episodes collected by this call (0 when already complete)
    success_rate: Optional[float] = None  # episodes with any success flag set; None without success data
    run_id: Optional[int] = None
    dataset_id: Optional[int] = None

    def as_dict(self) -> dict:
        d = asdict(self)
        d["path"] = str(self.path)
        return d


# ---------------------------------------------------------------------------------------------
# planning: everything that can be wrong with the request is found before anything is written

def _build(suite: str, task: str, policy_spec: str, seed: int, distractors: str, env_options=None):
    """The env and the behaviour policy for one task (BadInput for unknown names). `env_options` are
    make's observation settings (image_size, frame_stack, action_repeat; tarp_core.envs.ENV_OPTIONS)."""
    from tarp_core.envs import make
    from tarp_core.policies import make_policy

    env = make(suite, task, seed=seed, distractors=distractors, **(env_options or {}))
    try:
        policy = make_policy(policy_spec, suite=suite, task=task, env=env, seed=seed)
    except BaseException:
        env.close()
        raise
    return env, policy


def _dataset_attrs(plan: CollectPlan, env, suite_info) -> dict:
    stacked = env.observation_space.shape  # (frame_stack*C, H, W)
    channels = suite_info.channels
    return {
        "suite": plan.suite, "task": plan.task, "policy": plan.policy_spec, "seed": plan.seed,
        "image_shape": (int(stacked[1]), int(stacked[2]), channels),
        "action_space": action_space_dict(env.action_space),
        "distractors": getattr(env, "distractors", None) or plan.distractors,  # what the env shows (doom: none)
        "supervision": plan.supervision,
        "frame_stack": int(stacked[0]) // channels,
        "action_repeat": int(getattr(env, "action_repeat", suite_info.action_repeat)),
        "max_steps": plan.max_steps,
        "episode_seeds": "numpy.random.SeedSequence([seed, episode_index]).generate_state(1)[0]",
    }


def plan_collection(suite: str, task: str, policy_spec: str, episodes: int, out_dir=None,
                    seed: int = 0, workers: int = 1, resume: bool = False, force: bool = False,
                    distractors: str = "images", supervision: str = "rewards",
                    max_steps: Optional[int] = None, out_path=None, env_options=None) -> CollectPlan:
    """Check a collection request (names, counts, the output file) without writing anything.

    `out_path` names the file exactly; otherwise it is `dataset_path(out_dir, suite, task, policy_spec)`
    (one of the two must be given: no folder defaults to the working directory).
    Builds the env and policy once, so an unknown env, task or policy (or missing expert weights)
    is a BadInput here.
    """
    from tarp_core.envs import get_suite

    suite_info = get_suite(suite)
    suite_info.check_task(task)
    if supervision not in SUPERVISION:
        raise unknown("supervision", supervision, SUPERVISION)
    if int(episodes) < 1:
        raise BadInput(f"episodes must be at least 1, got {episodes}")
    if int(workers) < 1:
        raise BadInput(f"workers must be at least 1, got {workers}")
    if max_steps is not None and int(max_steps) < 1:
        raise BadInput(f"max_steps must be at least 1, got {max_steps}")
    if out_path is None and out_dir is None:
        raise TypeError("plan_collection needs out_dir or out_path (the run layer passes its workspace's)")
    path = Path(out_path) if out_path is not None else dataset_path(out_dir, suite, task, policy_spec)
    plan = CollectPlan(suite=suite, task=task, policy_spec=policy_spec, episodes=int(episodes), path=path,
                       seed=int(seed), workers=int(workers), resume=resume, force=force,
                       distractors=distractors, supervision=supervision,
                       max_steps=None if max_steps is None else int(max_steps),
                       env_options=dict(env_options or {}))

    env, _policy = _build(suite, task, policy_spec, seed, distractors, plan.env_options)
    try:
        plan.attrs = _dataset_attrs(plan, env, suite_info)
    finally:
        env.close()

    partial = Path(str(path) + PARTIAL_SUFFIX)
    if path.exists() and not force:
        if not resume:
            raise BadInput(f"{path} already exists; pass --resume to keep it or --force to overwrite it")
        if partial.exists():
            raise BadInput(f"both {path} and {partial} exist; pass --force to recollect, "
                           f"or remove one of them")
        with open_dataset(path) as ds:
            if ds.num_episodes < plan.episodes:
                raise BadInput(f"{path} is finished with {ds.num_episodes} episodes, fewer than the "
                               f"{plan.episodes} asked for; pass --force to recollect it")
        plan.already_complete = True
    elif partial.exists() and not force:
        if not resume:
            raise BadInput(f"an interrupted collection left {partial}; pass --resume to continue it "
                           f"or --force to start over")
        DatasetWriter.check_resumable(path, plan.attrs)
    return plan


# ---------------------------------------------------------------------------------------------
# one episode

def run_episode(env, policy, seed: int, supervision: str = "rewards",
                max_steps: Optional[int] = None) -> Tuple[Episode, float]:
    """Roll out one episode from `env.reset(seed=seed)`; return it and its return.

    Frames are stored as (H, W, C) uint8; with "demonstrations" supervision the rewards are not kept.
    When the env reports `info["success"]`, the episode keeps one success flag per frame (a frame
    whose info lacks it counts as 0).
    """
    obs, info = env.reset(seed=seed)  # a seeded reset does not depend on earlier episodes
    policy.reset(seed)
    channels = None
    discrete = not hasattr(env.action_space, "low")

    def frame_of(obs, info):
        nonlocal channels
        frame = info.get("frame")
        if frame is None:  # no single frame in info: the newest frame is the stack's last C channels
            channels = channels or 3
            frame = obs[-channels:]
        return np.ascontiguousarray(np.asarray(frame, np.uint8).transpose(1, 2, 0))

    frames, states, backgrounds = [frame_of(obs, info)], [info["state"]], [info["background_id"]]
    successes = [info.get("success")]
    actions, rewards, terminations, truncations = [], [], [], []
    while True:
        action = policy.act(obs, info)
        obs, reward, terminated, truncated, info = env.step(action)
        actions.append(action)
        rewards.append(reward)
        frames.append(frame_of(obs, info))
        states.append(info["state"])
        backgrounds.append(info["background_id"])
        successes.append(info.get("success"))
        if max_steps is not None and len(actions) >= max_steps:
            truncated = True
        terminations.append(bool(terminated))
        truncations.append(bool(truncated) and not terminated)
        if terminated or truncated:
            break

    if discrete:
        actions = np.asarray(actions, np.int64).reshape(len(actions))
    else:
        actions = np.asarray(actions, np.float32).reshape((len(actions),) + tuple(env.action_space.shape))
    return Episode(
        observations=np.stack(frames),
        actions=actions,
        rewards=np.asarray(rewards, np.float32) if supervision == "rewards" else None,
        terminations=np.asarray(terminations, bool),
        truncations=np.asarray(truncations, bool),
        states=np.asarray(np.stack(states), np.float32),
        background_ids=np.asarray(backgrounds, np.int32),
        seed=seed,
        successes=(None if all(v is None for v in successes)
                   else np.array([0.0 if v is None else float(v) for v in successes], np.float32)),
    ), float(np.sum(rewards, dtype=np.float64))


# ---------------------------------------------------------------------------------------------
# workers

def _serve_episodes(conn, plan_fields: dict) -> None:
    """A collection worker (a WorkerProcess): build env and policy, then collect each episode index it is
    sent, until None."""
    from tarp_core.workers import serve

    os.environ.update(WORKER_ENV)

    def build():
        if "torch" in sys.modules:
            sys.modules["torch"].set_num_threads(1)
        return _build(plan_fields["suite"], plan_fields["task"], plan_fields["policy_spec"], plan_fields["seed"],
                      plan_fields["distractors"], plan_fields["env_options"])

    def episode(built, index):
        env, policy = built
        ep, ret = run_episode(env, policy, episode_seed(plan_fields["seed"], index), plan_fields["supervision"],
                              plan_fields["max_steps"])
        return index, ep, ret

    serve(conn, build, episode, lambda built: built[0].close())


@contextmanager
def _environ(values: dict):
    saved = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _episodes_in_process(plan: CollectPlan, indices):
    env, policy = _build(plan.suite, plan.task, plan.policy_spec, plan.seed, plan.distractors, plan.env_options)
    try:
        for index in indices:
            ep, ret = run_episode(env, policy, episode_seed(plan.seed, index), plan.supervision, plan.max_steps)
            yield index, ep, ret
    finally:
        env.close()


def _episodes_from_workers(plan: CollectPlan, indices, workers: int):
    """Yield (index, episode, return) in index order from `workers` spawned processes (WorkerProcess), each
    sent the next index as soon as it is free (episodes differ in length)."""
    import multiprocessing as mp
    from multiprocessing.connection import wait

    from tarp_core.workers import WorkerDied, WorkerProcess

    fields = dict(suite=plan.suite, task=plan.task, policy_spec=plan.policy_spec, seed=plan.seed,
                  distractors=plan.distractors, supervision=plan.supervision, max_steps=plan.max_steps,
                  env_options=plan.env_options)
    context = mp.get_context("spawn")
    with _environ(WORKER_ENV):
        pool = [WorkerProcess(context, _serve_episodes, (fields,), name=f"collection worker {w} for {plan.task}")
                for w in range(workers)]
    todo, pending, working = iter(indices), {}, {w.conn: w for w in pool}  # working: built or collecting
    finish_s = 0.0  # on an error or Ctrl-C the workers are stopped at once
    try:
        for index in indices:
            while index not in pending:
                for conn in wait(list(working)):
                    worker = working[conn]
                    try:
                        done = worker.recv()  # None: its env is built; else an episode
                    except WorkerDied as err:
                        raise RuntimeError(f"{err}; finished episodes are kept in the partial file") from None
                    if done is not None:
                        pending[done[0]] = done[1:]
                    following = next(todo, None)
                    if following is None:
                        worker.send(None)  # nothing left for it: it closes its env and exits
                        del working[conn]
                    else:
                        worker.send(following)
            ep, ret = pending.pop(index)
            yield index, ep, ret
        finish_s = WORKER_FINISH_S  # one still building its env (more workers than episodes) may finish
    finally:
        for worker in pool:
            worker.close(timeout=finish_s)


# ---------------------------------------------------------------------------------------------
# the collection

def _summary(plan: CollectPlan, returns_this_call, collected: int) -> CollectResult:
    with open_dataset(plan.path) as ds:
        episodes, steps = ds.num_episodes, ds.num_steps
        if ds.has_rewards:
            mean_return = float(np.mean(ds.episode_returns()))
        else:
            mean_return = float(np.mean(returns_this_call)) if returns_this_call else None
        successes = ds.episode_successes()
    return CollectResult(path=plan.path, suite=plan.suite, task=plan.task, policy=plan.policy_spec,
                         episodes=episodes, steps=steps, mean_return=mean_return,
                         size_bytes=plan.path.stat().st_size, checksum=dataset_checksum(plan.path),
                         collected=collected,
                         success_rate=None if successes is None else float(np.mean(successes)))


def _register(store, result: CollectResult, supervision: str, run_id: Optional[int]) -> None:
    result.run_id = run_id
    result.dataset_id = store.register_dataset(
        result.path, result.suite, result.task, result.policy, result.episodes, result.steps,
        result.size_bytes, result.checksum, collect_run_id=run_id, supervision=supervision)


def run_collection(plan: CollectPlan, store=None, progress: ProgressFn = no_progress) -> CollectResult:
    """Carry out a plan from `plan_collection`; record it as a "collect" run when `store` is given."""
    phase = f"collect {plan.task}"
    if plan.already_complete:
        result = _summary(plan, [], collected=0)
        progress(phase, result.episodes, result.episodes)
        if store is not None and store.get_dataset(plan.path) is None:
            _register(store, result, plan.supervision, None)
        return result

    config = {**_keyed_config(plan.episodes, plan.distractors, plan.supervision, plan.max_steps, plan.path,
                              plan.env_options), "workers": plan.workers, "resume": plan.resume}
    run_ctx = (store.run(kind="collect", method=plan.policy_spec, suite=plan.suite, task=plan.task,
                         seed=plan.seed, config=config) if store is not None else _no_run())
    with run_ctx as run:
        writer = DatasetWriter(plan.path, plan.attrs, resume=plan.resume and not plan.force)
        returns, start_steps, started = [], writer.num_steps, time.monotonic()
        try:
            first = writer.num_episodes
            indices = list(range(first, plan.episodes))
            progress(phase, first, plan.episodes)
            workers = min(plan.workers, len(indices))
            source = (_episodes_from_workers(plan, indices, workers) if workers > 1
                      else _episodes_in_process(plan, indices))
            for index, ep, ret in source:
                writer.add_episode(ep)
                returns.append(ret)
                if run is not None:
                    metrics = {"episode/return": ret, "episode/steps": ep.num_steps}
                    if ep.succeeded is not None:
                        metrics["episode/success"] = float(ep.succeeded)
                    run.log(index, metrics)
                rate = (writer.num_steps - start_steps) / max(time.monotonic() - started, 1e-9)
                progress(phase, writer.num_episodes, plan.episodes, steps_per_s=rate, ret=ret)
        except BaseException:
            writer.abort()
            raise
        writer.close()
        result = _summary(plan, returns, collected=len(returns))
        if store is not None:
            run.update_config({"episodes_in_file": result.episodes, "steps": result.steps})
            _register(store, result, plan.supervision, run.id)
    return result


@contextmanager
def _no_run():
    yield None


def collect(suite: str, task: str, policy_spec: str, episodes: int, out_dir=None, seed: int = 0,
            workers: int = 1, resume: bool = False, distractors: str = "images", supervision: str = "rewards",
            store=None, progress: ProgressFn = no_progress, max_steps: Optional[int] = None,
            force: bool = False, out_path=None, env_options=None) -> Path:
    """Collect `episodes` episodes of `task` with `policy_spec` into one dataset file; return its path.

    See `plan_collection` for the checks and `run_collection` for the store record.
    """
    plan = plan_collection(suite, task, policy_spec, episodes, out_dir=out_dir, seed=seed, workers=workers,
                           resume=resume, force=force, distractors=distractors, supervision=supervision,
                           max_steps=max_steps, out_path=out_path, env_options=env_options)
    return run_collection(plan, store=store, progress=progress).path


def _keyed_config(episodes, distractors, supervision, max_steps, path, env_options) -> dict:
    """The entries of a collect run's config that say what it collects (the rest: how, and what came of it)."""
    return {"episodes": int(episodes), "distractors": distractors, "supervision": supervision,
            "max_steps": None if max_steps is None else int(max_steps), "path": str(Path(path).resolve()),
            **{f"env.{k}": v for k, v in dict(env_options or {}).items()}}


# ---------------------------------------------------------------------------------------------
# the spec

@dataclass(frozen=True)
class CollectSpec(RunOptions):
    suite: str
    tasks: Tuple[str, ...]
    policy: str = "expert"             # expert, random, noisy:<std>, checkpoint:<path>
    episodes: int = 20
    seed: int = 0
    workers: int = 1
    distractors: str = "images"
    supervision: str = "rewards"
    max_steps: Optional[int] = None
    env_options: Dict = field(default_factory=dict)  # image_size, frame_stack, action_repeat
    out: str = DATASETS                # folder (relative: under the workspace), or one .h5 file of one task
    resume: bool = False
    force: bool = False

    kind = "collect"
    TUPLE_FIELDS = ("tasks",)

    def __post_init__(self):
        super().__post_init__()
        object.__setattr__(self, "env_options", dict(self.env_options or {}))


def output_path(spec: CollectSpec, task: str) -> Path:
    out = spec.path(spec.out)
    if out.suffix == ".h5":
        if len(spec.tasks) != 1:
            raise BadInput(f"--out {spec.out} names one file, but {len(spec.tasks)} tasks are collected; "
                           f"give a folder instead")
        return out
    return dataset_path(out, spec.suite, task, spec.policy)


def key(spec: CollectSpec, task: str) -> str:
    """The key of the collection of `task`: what it collects, where to, with which policy and seed."""
    from tarp_core.store import normalize_config

    config = _keyed_config(spec.episodes, spec.distractors, spec.supervision, spec.max_steps,
                           output_path(spec, task), spec.env_options)
    return run_key("collect", spec.policy, spec.suite, task, spec.seed, normalize_config(config))


def run(spec: CollectSpec, store, progress: ProgressFn = no_progress) -> List[Outcome]:
    """Collect every task (each request checked, names, policies and files, before anything is written);
    one Outcome per task, its result the CollectResult."""
    outcomes: Dict[str, Outcome] = {}
    if spec.reuse:
        for task in spec.tasks:
            path = output_path(spec, task)
            found = finished_run(store, key(spec, task), lambda record: path.is_file())
            if found is not None:
                kept = CollectPlan(spec.suite, task, spec.policy, spec.episodes, path)
                outcomes[task] = Outcome(found, "reused", _summary(kept, [], collected=0))
    plans = {task: plan_collection(spec.suite, task, spec.policy, spec.episodes, seed=spec.seed,
                                   workers=spec.workers, resume=spec.resume or spec.reuse, force=spec.force,
                                   distractors=spec.distractors, supervision=spec.supervision,
                                   max_steps=spec.max_steps, out_path=output_path(spec, task),
                                   env_options=spec.env_options)
             for task in spec.tasks if task not in outcomes}
    for task, plan in plans.items():
        result = run_collection(plan, store=store, progress=progress)
        status = "reused" if plan.already_complete else "done"
        outcomes[task] = Outcome(result.run_id, status, result)
    return [outcomes[task] for task in spec.tasks]
