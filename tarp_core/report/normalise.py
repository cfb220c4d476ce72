"""Meta-World's way of reporting (paper section 5 and appendix A): each task's curves divided by the
best policy's return on that task, then averaged over the target tasks.

"Best policy" is the highest evaluation return any reported run reached on that task (any method,
seed or step), so 1.0 is the best the compared runs did. The average over tasks is taken per method
and per seed: a seed's normalised curves on every task are interpolated onto their common steps and
averaged, and those per-seed means are the "seeds" of the aggregate row.
"""

from collections import defaultdict
from typing import Dict, List, Tuple

import numpy as np

from tarp_core.report.curves import CurveGroup, SeedCurve, align

ALL_TASKS = "mean over tasks"


def best_returns(groups: List[CurveGroup]) -> Dict[Tuple[str, str], float]:
    """(suite, task) -> the highest value of any curve on that task."""
    best: Dict[Tuple[str, str], float] = {}
    for g in groups:
        for c in g.curves:
            key = (g.suite, g.task)
            best[key] = max(best.get(key, -np.inf), float(np.max(c.values)))
    return best


def normalise_by_best(groups: List[CurveGroup]) -> Tuple[List[CurveGroup], Dict[Tuple[str, str], float]]:
    """Copies of the groups with every curve divided by its task's best return (tasks whose best is
    not positive are left as they are: a ratio to them means nothing). Returns (groups, best)."""
    best = best_returns(groups)
    out = []
    for g in groups:
        scale = best.get((g.suite, g.task), 0.0)
        curves = [SeedCurve(c.run_id, c.seed, c.steps, c.values / scale if scale > 0 else c.values)
                  for c in g.curves]
        out.append(CurveGroup(g.suite, g.task, g.label, g.method, g.finetune, curves, g.statuses.copy(),
                              g.excluded.copy(), list(g.no_data), algo=g.algo))
    return out, best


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
