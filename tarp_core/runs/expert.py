"""An expert-training run: state-based SAC experts, one per task, trained in lockstep into weight files.

    outcome = run(ExpertSpec("dmc", tasks=("stand", "walk"), overrides={"steps": 20000}), store)

Weights go to `out` (default: the package's shipped weights folder), the training state to `state`
(default <workspace>/checkpoints/expert-<suite>-<tasks>-seed<seed>/train.pt). An unfinished run that
wrote that state file continues from it, in the same run. With `reuse`, a completed run of this
spec's key whose weight files are all still here is the outcome ("reused").

    rows = evaluate("dmc", ["walk"], episodes=10, store=store)   # tarp expert eval: the shipped experts' returns

The suite is resolved here, and the learners get its state-observing envs (`state_envs`) and the
open store run.
"""

from __future__ import annotations

import os
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence, Tuple

from tarp_core import checkpoint_identity as ownership
from tarp_core.errors import BadInput
from tarp_core.progress import ProgressFn, no_progress
from tarp_core.runs.spec import ComputeOptions, Outcome, finished_run
from tarp_core.store.keys import run_key

METHOD = "sac-state"


@dataclass(frozen=True)
class ExpertSpec(ComputeOptions):
    suite: str
    tasks: Tuple[str, ...]
    seed: int = 0
    overrides: Dict = field(default_factory=dict)  # --set values, steps, stop_at_return
    out: Optional[str] = None          # weights folder (default: the shipped weights folder)
    state: Optional[str] = None        # training-state file; given, another run's file is refused
    method: str = METHOD               # how the run is recorded (recipes' partially trained experts: "partial")
    overwrite: bool = False            # replace existing weights even by a worse expert

    kind = "expert"
    TUPLE_FIELDS = ("tasks",)


def out_dir(spec: ExpertSpec) -> Path:
    from tarp_core.policies.expert import WEIGHTS_DIR

    return spec.path(spec.out) if spec.out is not None else WEIGHTS_DIR


def weight_paths(spec: ExpertSpec) -> Dict[str, Path]:
    """{task: the weights file training writes} (train_experts' names)."""
    return {task: out_dir(spec) / f"{spec.suite}-{task}.pt" for task in spec.tasks}


def key(spec: ExpertSpec) -> str:
    from tarp_core.config import expert_config
    from tarp_core.store import normalize_config

    config = normalize_config(expert_config(spec.overrides))
    return run_key("expert", spec.method, spec.suite, ",".join(spec.tasks), spec.seed, config)


def run(spec: ExpertSpec, store, progress: ProgressFn = no_progress) -> Outcome:
    """Train the experts (or, with `reuse`, find them); the outcome's result is
    {task: {"path", "eval_return", "agent_steps"}} ({task: {"path"}} when reused)."""
    from tarp_core.config import expert_config
    from tarp_core.devices import describe_device, resolve_device
    from tarp_core.envs import get_suite
    from tarp_core.rl.expert_training import train_experts

    device = resolve_device(spec.device)  # a missing GPU is refused before anything starts
    suite = get_suite(spec.suite)
    tasks = [suite.check_task(t) for t in spec.tasks]
    if not tasks:
        raise BadInput(f"name a task to train; accepted: {', '.join(suite.tasks)}")
    paths = weight_paths(spec)
    if spec.reuse:
        found = finished_run(store, key(spec), lambda record: all(os.path.isfile(p) for p in paths.values()))
        if found is not None:
            return Outcome(found, "reused", {t: {"path": str(p)} for t, p in paths.items()})
    config = expert_config(spec.overrides)
    default_state = spec.path("checkpoints", f"expert-{spec.suite}-{'-'.join(tasks)}-seed{spec.seed}", "train.pt")
    state = spec.path(spec.state) if spec.state is not None else default_state
    active, state = open_expert_run(store, state, config, explicit=spec.state is not None, suite=spec.suite,
                                    tasks=tasks, seed=spec.seed, method=spec.method)
    with active as run_:
        run_.update_config(describe_device(device))
        result = train_experts(spec.suite, tasks, config, out_dir(spec), seed=spec.seed, run=run_, progress=progress,
                               threads=spec.threads, overwrite=spec.overwrite, state_path=state, device=spec.device,
                               make_env=state_envs(suite))
        for info in result.values():
            run_.add_artifact("checkpoint", info["path"])
        run_.update_config({"results": result})
    return Outcome(run_.id, "done", result)


def state_envs(suite) -> Callable:
    """`make_env(task, seed)` of `suite` (a name or a tarp_core.envs Suite): the task's env observing the
    state, as expert training and evaluation step it."""
    from tarp_core.envs import get_suite

    resolved = get_suite(suite) if isinstance(suite, str) else suite

    def make_env(task: str, seed: int):
        resolved.check_task(task)
        return resolved.make_env(task, seed=seed, observation="state")

    return make_env


def evaluate(suite: str, tasks: Sequence[str], episodes: int = 10, seed: int = 12345, store=None,
             progress: ProgressFn = no_progress) -> List[Dict]:
    """Mean return of each task's expert (`tarp_core.policies.get_expert`) over `episodes` fresh episodes
    (seeds seed, seed + 1, ...; the expert reads the state, so no frames are rendered).

    With `store`, each task is recorded as an expert run with method "eval" (its episode/return per
    episode and expert/mean_return): the fixed reference normalised report scores divide by
    (tarp_core/report/normalise.py). Returns [{"task", "episodes", "mean_return", "std_return",
    "min_return", "run_id"}] (tarp_core.rl.expert_training.evaluate_expert's rows).
    """
    from tarp_core.envs import get_suite
    from tarp_core.policies import get_expert
    from tarp_core.report.normalise import EXPERT_EVAL_METHOD
    from tarp_core.rl.expert_training import evaluate_expert

    resolved = get_suite(suite)
    tasks = [resolved.check_task(t) for t in tasks]
    if episodes < 1:
        raise BadInput(f"--episodes must be at least 1, got {episodes}")
    make_env = state_envs(resolved)
    rows = []
    for task in tasks:
        policy = get_expert(suite, task)
        active = (store.start_run(kind="expert", method=EXPERT_EVAL_METHOD, suite=suite, task=task, seed=int(seed),
                                  config={"episodes": int(episodes), "policy": "expert"})
                  if store is not None else None)
        with (active if active is not None else nullcontext()):
            rows.append(evaluate_expert(task, policy, make_env, episodes, seed, run=active, progress=progress))
    return rows


def open_expert_run(store, state_path, config: Dict, explicit: bool, suite: str, tasks: Sequence[str],
                    seed: int, method: str = METHOD) -> Tuple[object, Path]:
    """(the store run that trains into `state_path`, the state path it uses).

    The unfinished expert run of this store that wrote `state_path` with this config is resumed;
    otherwise a new run starts. A state file of any other run (another store's, a completed run's,
    another config's) is refused in one line when the path was `explicit`, and otherwise makes the
    new run use a fresh path beside it, <folder>-run<id>-<store uid>/<name>.
    """
    path = Path(state_path)
    try:
        resume_id = ownership.owner_to_resume(store, _saved_identity(path), config, path, "expert")
        taken = False
    except BadInput:
        if explicit:
            raise
        resume_id, taken = None, True
    if resume_id is not None:
        return store.resume_run(resume_id, config=config), path
    run = store.start_run(kind="expert", method=method, suite=suite, task=",".join(tasks), seed=seed, config=config)
    if taken:
        uid = ownership.store_uid(store) or "local"
        path = path.parent.with_name(f"{path.parent.name}-run{run.id}-{uid[:8]}") / path.name
    return run, path


def _saved_identity(path):
    from tarp_core.rl.expert_training import saved_identity

    return saved_identity(path)
