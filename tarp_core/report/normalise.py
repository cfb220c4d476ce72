"""Normalised scores (paper section 5 and appendix A): each task's curves divided by a reference
return on that task, then averaged over the target tasks.

The reference is fixed per task, so adding or filtering runs never moves another run's score:

- "expert" (the default): the expert's evaluated return, as the store recorded it: the latest
  `tarp expert eval` of the task (an expert run with method "eval", its expert/mean_return), else
  the latest full-episode collection of the task with the expert policy (a collect run with method
  "expert" and no max_steps: the mean of its episode/return rows).
- "best": the paper's convention for Meta-World, the highest evaluation return any reported run
  reached on the task (any method, seed or step), so 1.0 is the best the compared runs did; it moves
  with the runs shown.

`references(groups, by, store, strict)` gives one `Reference` per (suite, task); with "expert", a
task without an expert reference is a BadInput naming the command that records one when `strict`,
else it falls back to "best" and its Reference says so. The average over tasks is taken per method
and per seed: a seed's normalised curves on every task are interpolated onto their common steps
and averaged, and those per-seed means are the "seeds" of the aggregate row.
"""

from collections import defaultdict
from dataclasses import dataclass
from typing import Dict, List, Optional, Tuple

import numpy as np

from tarp_core.errors import BadInput, unknown
from tarp_core.report.curves import CurveGroup, SeedCurve, align

ALL_TASKS = "mean over tasks"
NORMALISE_BY = ("expert", "best")
EXPERT_EVAL_METHOD = "eval"          # the method of the expert runs `tarp expert eval` records
EXPERT_RETURN_KEY = "expert/mean_return"
EPISODE_RETURN_KEY = "episode/return"  # what a collect run logs per episode


@dataclass(frozen=True)
class Reference:
    """What a task's scores are divided by."""

    suite: str
    task: str
    value: float
    by: str                        # "expert" or "best"
    source: str                    # where the value comes from, for the table's notes
    run_id: Optional[int] = None

    def describe(self) -> str:
        return f"{self.suite}/{self.task} {self.by} {self.value:.1f} ({self.source})"

    def to_json(self) -> dict:
        return {"by": self.by, "value": self.value, "source": self.source, "run_id": self.run_id}


def best_references(groups: List[CurveGroup]) -> Dict[Tuple[str, str], Reference]:
    """(suite, task) -> the highest value any curve reached on that task, and the run that reached it."""
    best: Dict[Tuple[str, str], Tuple[float, int]] = {}
    for g in groups:
        for c in g.curves:
            key, top = (g.suite, g.task), float(np.max(c.values))
            if key not in best or top > best[key][0]:
                best[key] = (top, c.run_id)
    return {(s, t): Reference(s, t, v, "best", f"best run {run_id}", run_id) for (s, t), (v, run_id) in best.items()}


def expert_reference(store, suite: str, task: str) -> Optional[Reference]:
    """The expert's evaluated return on (suite, task) as the store recorded it (see the module
    docstring), or None when it holds none."""
    evaluated = [r for r in store.list_runs(kind="expert", suite=suite, task=task, status="completed")
                 if r.method == EXPERT_EVAL_METHOD]
    for run in reversed(evaluated):
        rows = store.metrics(run.id, EXPERT_RETURN_KEY)
        if rows:
            episodes = run.config.get("episodes")
            return Reference(suite, task, rows[-1].value, "expert",
                             f"expert eval run {run.id}" + (f", {episodes} episodes" if episodes else ""), run.id)
    collected = [r for r in store.list_runs(kind="collect", suite=suite, task=task, method="expert",
                                            status="completed") if r.config.get("max_steps") is None]
    for run in reversed(collected):
        rows = store.metrics(run.id, EPISODE_RETURN_KEY)
        if rows:
            return Reference(suite, task, float(np.mean([m.value for m in rows])), "expert",
                             f"expert data, collect run {run.id}, {len(rows)} episodes", run.id)
    return None


def references(groups: List[CurveGroup], by: str = "expert", store=None,
               strict: bool = False) -> Dict[Tuple[str, str], Reference]:
    """(suite, task) -> the Reference each task of `groups` is divided by (see the module docstring)."""
    if by not in NORMALISE_BY:
        raise unknown("normalisation reference", by, NORMALISE_BY)
    best = best_references(groups)
    if by == "best":
        return best
    out = {}
    for (suite, task) in sorted({(g.suite, g.task) for g in groups if g.task != ALL_TASKS}):
        found = expert_reference(store, suite, task) if store is not None else None
        if found is None:
            how = f"`tarp expert eval --env {suite} --task {task}` records one"
            if strict:
                raise BadInput(f"no expert reference for {suite}/{task} in the store: {how} (or a full-episode "
                               f"`tarp collect --policy expert`); or normalise by the best run with "
                               f"--normalise-by best")
            if (suite, task) not in best:
                continue  # no curve on the task: nothing to divide
            fallback = best[(suite, task)]
            found = Reference(suite, task, fallback.value, "best",
                              f"{fallback.source}; no expert reference: {how}", fallback.run_id)
        out[(suite, task)] = found
    return out


def normalise(groups: List[CurveGroup], refs: Dict[Tuple[str, str], Reference]) -> List[CurveGroup]:
    """Copies of the groups with every curve divided by its task's reference (tasks whose reference
    is not positive are left as they are: a ratio to them means nothing)."""
    out = []
    for g in groups:
        ref = refs.get((g.suite, g.task))
        scale = ref.value if ref is not None else 0.0
        curves = [SeedCurve(c.run_id, c.seed, c.steps, c.values / scale if scale > 0 else c.values)
                  for c in g.curves]
        out.append(CurveGroup(g.suite, g.task, g.label, g.method, g.finetune, curves, g.statuses.copy(),
                              g.excluded.copy(), list(g.no_data), algo=g.algo))
    return out


def reference_kind(refs) -> str:
    """"expert", "best", or "expert, best" when some tasks fell back to the best run."""
    kinds = sorted({r.by for r in refs}, key=NORMALISE_BY.index)
    return ", ".join(kinds) if kinds else "-"


def average_over_tasks(groups: List[CurveGroup]) -> List[CurveGroup]:
    """One group per (suite, method label) whose seed curves are that seed's mean over the tasks.

    Only suites with more than one task, and only seeds that have a curve on every task of the suite,
    contribute; the aggregate's task is ALL_TASKS.
    """
    tasks_of = defaultdict(set)
    for g in groups:
        tasks_of[g.suite].add(g.task)
    by_method = defaultdict(list)
    for g in groups:
        if len(tasks_of[g.suite]) > 1:
            by_method[(g.suite, g.label)].append(g)
    out = []
    for (suite, label), members in sorted(by_method.items()):
        tasks = tasks_of[suite]
        per_seed = defaultdict(dict)
        for g in members:
            for c in g.curves:
                per_seed[c.seed][g.task] = c
        curves = []
        for seed, by_task in sorted(per_seed.items(), key=lambda kv: (kv[0] is None, kv[0])):
            if set(by_task) != tasks:
                continue
            aligned = align([by_task[t] for t in sorted(tasks)])
            if aligned.grid.size:
                curves.append(SeedCurve(-1, seed, aligned.grid, aligned.values.mean(0)))
        aggregate = CurveGroup(suite, ALL_TASKS, label, members[0].method, members[0].finetune, curves,
                               member_runs=sorted(r for g in members for r in g.run_ids), algo=members[0].algo)
        for g in members:
            aggregate.statuses.update(g.statuses)
            aggregate.excluded.update(g.excluded)
        out.append(aggregate)
    return out
