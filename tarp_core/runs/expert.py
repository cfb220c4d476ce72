"""An expert-training run: state-based SAC experts, one per task, trained in lockstep into weight files.

    outcome = run(ExpertSpec("dmc", tasks=("stand", "walk"), overrides={"steps": 20000}), store)

Weights go to `out` (default: the package's shipped weights folder), the training state to `state`
(default <workspace>/checkpoints/expert-<suite>-<tasks>-seed<seed>/: each task's resume checkpoint of the
off-policy loop in <state>/<task>/). An unfinished run that wrote that state continues from it, in the
same run. With `reuse`, a completed run of this
spec's key whose weight files are all still here is the outcome ("reused").

    rows = evaluate("dmc", ["walk"], episodes=10, store=store)   # tarp expert eval: the shipped experts' returns

The suite is resolved here; the learner gets one state-observing env pair per task (in this process:
state envs render nothing) and, per task, a view of the open store run (`TaskRun`).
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
    state: Optional[str] = None        # training-state folder; given, another run's state is refused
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
    from tarp_core.envs.members import EnvSpec, MemberEnvs
    from tarp_core.rl.expert_training import member_seeds, train_experts
    from tarp_core.rl.resume_state import RESUME_FILE

    device = resolve_device(spec.device)  # a missing GPU is refused before anything starts
    suite = get_suite(spec.suite)
    tasks = [suite.check_task(t) for t in spec.tasks]
    if not tasks:
        raise BadInput(f"name a task to train; accepted: {', '.join(suite.tasks)}")
    if suite.discrete:
        raise BadInput(f"SAC experts need continuous actions; suite {spec.suite} has discrete ones (its experts "
                       "are scripted: tarp collect --policy expert)")
    paths = weight_paths(spec)
    if spec.reuse:
        found = finished_run(store, key(spec), lambda record: all(os.path.isfile(p) for p in paths.values()))
        if found is not None:
            return Outcome(found, "reused", {t: {"path": str(p)} for t, p in paths.items()})
    config = expert_config(spec.overrides)
    default_state = spec.path("checkpoints", f"expert-{spec.suite}-{'-'.join(tasks)}-seed{spec.seed}")
    state = spec.path(spec.state) if spec.state is not None else default_state
    active, state, resumed = open_expert_run(store, state, config, explicit=spec.state is not None,
                                             suite=spec.suite, tasks=tasks, seed=spec.seed, method=spec.method)
    repeat = suite.action_repeat
    seeds = member_seeds(spec.seed, tasks)
    options = {"action_repeat": repeat}
    train = [EnvSpec(spec.suite, t, s, None, "state", options=options) for t, s in zip(tasks, seeds)]
    evaluation = [EnvSpec(spec.suite, t, s + 500, None, "state", options=options) for t, s in zip(tasks, seeds)]
    with active as run_, MemberEnvs(train, evaluation, workers=False) as envs:
        run_.update_config(describe_device(device))
        result = train_experts(envs, spec.suite, tasks, config, out_dir(spec), [TaskRun(run_, t, repeat) for t in tasks],
                               [state / t for t in tasks], resumed, seed=spec.seed, repeat=repeat,
                               progress=progress, threads=spec.threads, overwrite=spec.overwrite, device=device)
        for info in result.values():
            run_.add_artifact("checkpoint", info["path"])
        for task in tasks:  # done: nothing continues it (an unfinished run keeps its checkpoints)
            (state / task / RESUME_FILE).unlink(missing_ok=True)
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


class TaskRun:
    """One task's view of the expert run its tasks share, as the off-policy loop logs to a member's run:
    its metrics go in as `<task>/<name>` (eval/return as <task>/eval_return) at agent steps (the loop
    logs env steps: `repeat` of them per agent step); everything else is the run's."""

    def __init__(self, run, task: str, repeat: int):
        self._run, self._task, self._repeat = run, task, int(repeat)

    def log(self, env_steps: int, values) -> None:
        self._run.log(env_steps // self._repeat, {f"{self._task}/{_metric_name(k)}": v for k, v in values.items()})

    def truncate_metrics(self, after_env_steps: int) -> int:
        return self._run.truncate_metrics(after_env_steps // self._repeat if after_env_steps >= 0 else -1)

    def __getattr__(self, name):  # id, config, flush, ... : the shared run's
        return getattr(self._run, name)


def _metric_name(name: str) -> str:
    """eval/return -> eval_return, train/return -> train_return (an expert run's names); others as they are."""
    return name.replace("/", "_", 1) if name.startswith(("eval/", "train/")) else name


def open_expert_run(store, state, config: Dict, explicit: bool, suite: str, tasks: Sequence[str],
                    seed: int, method: str = METHOD) -> Tuple[object, Path, bool]:
    """(the store run that trains into the state folder `state`, the folder it uses, whether it continues).

    The unfinished expert run of this store that wrote the checkpoints in `state` with this config is
    resumed; otherwise a new run starts. Checkpoints of any other run (another store's, a completed run's,
    another config's) are refused in one line when the folder was `explicit`, and otherwise make the new
    run use a fresh folder beside it, <folder>-run<id>-<store uid>.
    """
    path = Path(state)
    if path.is_file():  # a state file of tarp before experts trained on the off-policy loop
        raise BadInput(f"{path} is a file; an expert's training state is a folder (each task's checkpoint in "
                       "<folder>/<task>/): name another")
    try:
        resume_id = ownership.owner_to_resume(store, saved_identity(path), config, path, "expert")
        taken = False
    except BadInput:
        if explicit:
            raise
        resume_id, taken = None, True
    if resume_id is not None:
        return store.resume_run(resume_id, config=config), path, True
    run = store.start_run(kind="expert", method=method, suite=suite, task=",".join(tasks), seed=seed, config=config)
    if taken:
        uid = ownership.store_uid(store) or "local"
        path = path.with_name(f"{path.name}-run{run.id}-{uid[:8]}")
    return run, path, False


def saved_identity(state) -> Optional[Dict]:
    """None when the state folder holds no task's resume checkpoint, else the identity its first one
    carries ({} for none); an unreadable checkpoint is BadInput."""
    from tarp_core.checkpoint_identity import IDENTITY_KEY
    from tarp_core.rl.resume_state import RESUME_FILE, load_resume_state

    found = sorted(Path(state).glob(f"*/{RESUME_FILE}")) if Path(state).is_dir() else []
    if not found:
        return None
    return dict(load_resume_state(found[0]).get(IDENTITY_KEY) or {})
