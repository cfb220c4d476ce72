"""Which of a recipe's runs a store already holds, found by key as the runner would find them; nothing runs.

    for state in recipe_status(recipe, "medium", store, root="study"):
        print(state.job.key, state.state, state.run_id)

Each job's spec is built by the runner's own stages (tarp_core.recipes.specs.stage), from what the jobs
before it gave (a collection's file, a pretraining's run id), and its key looked up:

    done        the store holds a completed run of the key (the runner reuses it)
    unfinished  a run of the key stopped (interrupted, failed, abandoned, or still running): the runner
                continues it where its kind resumes, else makes it again
    todo        no run of the key: the runner makes it
    waiting     a job it needs is not done, so its key is not known yet

Works on a copy of a study's store without its files (the datasets are known to the store by path).
"""

from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Optional

from tarp_core.recipes.recipe import Job, Recipe, plan

STATES = ("done", "unfinished", "todo", "waiting")


@dataclass(frozen=True)
class JobState:
    job: Job
    state: str
    run_id: Optional[int] = None
    step: Optional[int] = None  # an unfinished run's last logged step (it continues from its last checkpoint)
    output: object = None       # a done job's: what its run gives the jobs after it (a file, a run id)


def recipe_status(recipe: Recipe, scale: str, store, root=".") -> List[JobState]:
    """The state of every job of `recipe` at `scale` in `store` (see the module docstring), in plan order."""
    context = {"root": str(Path(root).resolve()), "threads": 1, "device": "cpu", "workers": 1}
    return job_states(plan(recipe, scale), store, context)


def job_states(jobs: List[Job], store, context: Dict) -> List[JobState]:
    """The state of each of `jobs` (a plan, in its order: every job after the jobs it needs) in `store`,
    their specs built with the runner's `context`."""
    from tarp_core.recipes import specs
    from tarp_core.runs.spec import stored_state

    outputs: Dict[str, object] = {}
    states: List[JobState] = []
    for job in jobs:
        needed = [k for keys in job.needs.values() for k in keys]
        if any(k not in outputs for k in needed):
            states.append(JobState(job, "waiting"))
            continue
        inputs = {name: [outputs[k] for k in keys] for name, keys in job.needs.items()}
        stage = specs.stage(job.stage)
        spec = stage.spec([job], inputs, context)
        stored = stored_state(store, stage.key(spec, job, store))
        if stored["state"] == "done":
            outputs[job.key] = stage.output(spec, job, stored["run_id"], store)
            states.append(JobState(job, "done", stored["run_id"], output=outputs[job.key]))
        elif stored["state"] == "new":
            states.append(JobState(job, "todo"))
        else:
            logged = store.last_metrics(stored["run_id"])
            states.append(JobState(job, "unfinished", stored["run_id"],
                                   max((m.step for m in logged.values()), default=0)))
    return states
