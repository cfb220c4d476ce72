"""The aggregate table: one row per (suite, method label), over every seed and task of the suite.

A run's score is its curve's value at the last step all seeds of its (task, method) group reached
(the transfer table's "return @ last step"). Scores are normalised by each task's reference return
(normalise.py: the expert's evaluated return, or the best reported run), unless asked not to; each
row names the reference it used. The tasks are the strata of the bootstrap (aggregate.py). Learning
efficiency is measured on the mean-over-seeds curve: the task's own on a one-task suite, else the
per-seed mean over the suite's normalised task curves. With a reference method (--reference), the
same curves also give the first env step at which each method reaches the reference's final score
on it (aggregate.steps_to_value; no interval, as for steps to X%).
"""

import json
import math
from collections import defaultdict
from dataclasses import asdict, dataclass, field
from typing import Optional, Sequence

import numpy as np

from tarp_core.report.aggregate import (DEFAULT_RESAMPLES, DEFAULT_RNG_SEED, iqm_of, mean_of, optimality_gap_of,
                                        steps_to_fraction, steps_to_value, stratified_bootstrap)
from tarp_core.report.curves import CurveGroup, align, check_reference
from tarp_core.report.style import label_key
from tarp_core.report.normalise import ALL_TASKS, average_over_tasks, best_references, reference_kind
from tarp_core.report.normalise import normalise as normalise_curves
from tarp_core.report.tables import digits_for, fmt_ci, markdown_table, records_csv

DEFAULT_FRACTION = 0.8

FIELDS = ("suite", "method", "tasks", "runs", "normalised", "reference",
          "iqm", "iqm_ci_lo", "iqm_ci_hi", "mean", "mean_ci_lo", "mean_ci_hi",
          "optimality_gap", "optimality_gap_ci_lo", "optimality_gap_ci_hi",
          "fraction", "steps_to_fraction", "steps_measured", "steps_to_fraction_by_task",
          "reference_method", "reference_final", "steps_to_reference", "reached_reference", "run_ids")


@dataclass
class AggregateRow:
    suite: str
    method: str
    tasks: int
    runs: int
    normalised: bool
    iqm: float
    iqm_ci_lo: Optional[float]
    iqm_ci_hi: Optional[float]
    mean: float
    mean_ci_lo: Optional[float]
    mean_ci_hi: Optional[float]
    optimality_gap: Optional[float] = None  # only on scores where 1 is the best (normalised, success)
    optimality_gap_ci_lo: Optional[float] = None
    optimality_gap_ci_hi: Optional[float] = None
    fraction: float = DEFAULT_FRACTION
    steps_to_fraction: Optional[float] = None  # None: never reached, or not measured (below)
    steps_measured: bool = False  # False: no curve to measure (on a suite of several tasks, no seed
    #                              with a run on every task)
    steps_to_fraction_by_task: dict = field(default_factory=dict)
    run_ids: list = field(default_factory=list)
    reference: Optional[str] = None  # what the scores were divided by: expert, best ("expert, best": some of each)
    reference_method: Optional[str] = None  # --reference: the method whose final score is the target
    reference_final: Optional[float] = None  # its mean curve's final value (normalised when the scores are)
    steps_to_reference: Optional[float] = None
    reached_reference: Optional[bool] = None  # None: not measured (no curve here or for the reference)


def _num(x) -> Optional[float]:
    return None if x is None or math.isnan(float(x)) else float(x)


def _step(x):
    return None if x is None else (int(x) if float(x).is_integer() else float(x))


def final_scores(group: CurveGroup) -> np.ndarray:
    """Each seed's value at the last step all seeds of the group reached (empty if none overlap)."""
    aligned = align(group.curves)
    return aligned.values[:, -1] if aligned.grid.size else np.empty(0)


def mean_curve(curves) -> Optional[tuple]:
    aligned = align(curves)
    return (aligned.grid, aligned.values.mean(axis=0)) if aligned.grid.size else None


def efficiency_curves(norm_groups: Sequence[CurveGroup], suite: str) -> dict:
    """label -> mean-over-seeds curve for the suite's steps-to-X% (see the module docstring)."""
    groups = [g for g in norm_groups if g.suite == suite]
    if len({g.task for g in groups}) > 1:
        groups = average_over_tasks(groups)
    return {g.label: c for g in groups if (c := mean_curve(g.curves)) is not None}


def task_efficiency(groups: Sequence[CurveGroup], fraction: float) -> dict:
    """(suite, label) -> {task: steps to `fraction` of the best final on that task}."""
    out = defaultdict(dict)
    for (suite, task) in sorted({(g.suite, g.task) for g in groups}):
        curves = {g.label: c for g in groups if g.suite == suite and g.task == task
                  and (c := mean_curve(g.curves)) is not None}
        _, steps = steps_to_fraction(curves, fraction)
        for label, step in steps.items():
            out[(suite, label)][task] = _step(step)
    return out


def build_aggregate_rows(groups: Sequence[CurveGroup], fraction: float = DEFAULT_FRACTION,
                         normalise: bool = True, gap: bool = True, confidence: float = 0.95,
                         n_resamples: int = DEFAULT_RESAMPLES, seed: int = DEFAULT_RNG_SEED,
                         refs: Optional[dict] = None, already_normalised: bool = False,
                         reference: Optional[str] = None) -> list:
    """Rows over the per-task groups of `groups` (averages over tasks are ignored). `gap` says whether
    an optimality gap (gamma = 1) means something on these scores. `refs` ((suite, task) ->
    normalise.Reference, from `normalise.references`) are what normalised scores divide by; by default
    the best reported run on each task. `already_normalised`: the groups' curves were divided by
    `refs` already (a normalised transfer_report's groups). `reference`: a method label whose final
    score on the efficiency curves each row's steps_to_reference is measured against (BadInput when no
    group has it)."""
    groups = [g for g in groups if g.task != ALL_TASKS]
    if reference is not None:
        check_reference(groups, reference)
    refs = best_references(groups) if refs is None else refs
    norm_groups = groups if already_normalised else normalise_curves(groups, refs)
    scored = norm_groups if normalise or already_normalised else groups
    normalise = normalise or already_normalised
    by_task = task_efficiency(groups, fraction)
    strata, runs = defaultdict(list), defaultdict(list)
    for g in scored:
        scores = final_scores(g)
        if scores.size:
            strata[(g.suite, g.label)].append(scores)
            runs[(g.suite, g.label)] += [c.run_id for c in g.curves]
    rows = []
    for suite in sorted({s for s, _ in strata}):
        curves = efficiency_curves(norm_groups, suite)
        _, steps = steps_to_fraction(curves, fraction) if curves else (None, {})
        target = curves[reference][1][-1] if reference in curves else None
        for label in sorted((l for s, l in strata if s == suite), key=label_key):
            tasks = strata[(suite, label)]
            est = {name: stratified_bootstrap(tasks, stat, confidence, n_resamples, seed)
                   for name, stat in (("iqm", iqm_of), ("mean", mean_of), ("gap", optimality_gap_of))}
            row = AggregateRow(suite, label, tasks=len(tasks), runs=int(sum(t.size for t in tasks)),
                               normalised=normalise,
                               iqm=est["iqm"].value, iqm_ci_lo=_num(est["iqm"].lo), iqm_ci_hi=_num(est["iqm"].hi),
                               mean=est["mean"].value, mean_ci_lo=_num(est["mean"].lo),
                               mean_ci_hi=_num(est["mean"].hi), fraction=fraction,
                               steps_to_fraction=_step(steps.get(label)), steps_measured=label in steps,
                               steps_to_fraction_by_task=by_task.get((suite, label), {}),
                               run_ids=sorted(runs[(suite, label)]),
                               reference=reference_kind(r for (s, _), r in refs.items() if s == suite)
                               if normalise else None)
            if reference is not None:
                row.reference_method = reference
                row.reference_final = _num(target)
                if label in curves and target is not None:
                    row.steps_to_reference, row.reached_reference = steps_to_value(*curves[label], target)
            if gap:
                row.optimality_gap = est["gap"].value
                row.optimality_gap_ci_lo, row.optimality_gap_ci_hi = _num(est["gap"].lo), _num(est["gap"].hi)
            rows.append(row)
    return rows


# --- forms ---

def to_records(rows: Sequence[AggregateRow]) -> list:
    return [{k: asdict(r)[k] for k in FIELDS} for r in rows]


def _fmt_steps(step, measured: bool) -> str:
    if not measured:
        return "-"
    return "never" if step is None else f"{int(step):,}"


def steps_title(fraction: float) -> str:
    return f"env steps to {fraction * 100:g}% of best final"


def _fmt_reached(r: AggregateRow) -> str:
    if r.reached_reference is None:
        return "-"
    return f"{int(r.steps_to_reference):,}" if r.reached_reference else "not reached"


def aggregate_cells(rows: Sequence[AggregateRow]) -> tuple:
    """(titles, rows of strings, numeric column indices) of the plain table; a column of the env steps
    to the reference's final score when the rows were built with one."""
    fraction = rows[0].fraction if rows else DEFAULT_FRACTION
    scale = f"score / {rows[0].reference} return " if rows and rows[0].normalised else ""
    reference = next((r.reference_method for r in rows if r.reference_method), None)
    titles = ["suite", "method", "tasks", "runs", f"IQM {scale or 'score '}[95% CI]",
              f"mean {scale or 'score '}[95% CI]", "optimality gap [95% CI]", steps_title(fraction)]
    if reference:
        titles.append(f"env steps to {reference}'s final score")
    body = []
    for r in rows:
        digits = 3 if r.normalised else digits_for([r.mean])
        body.append([r.suite or "-", r.method or "-", str(r.tasks), str(r.runs),
                     fmt_ci(r.iqm, r.iqm_ci_lo, r.iqm_ci_hi, digits),
                     fmt_ci(r.mean, r.mean_ci_lo, r.mean_ci_hi, digits),
                     fmt_ci(r.optimality_gap, r.optimality_gap_ci_lo, r.optimality_gap_ci_hi, 3),
                     _fmt_steps(r.steps_to_fraction, r.steps_measured)] + ([_fmt_reached(r)] if reference else []))
    return titles, body, set(range(2, len(titles)))


def format_aggregate_csv(rows: Sequence[AggregateRow]) -> str:
    return records_csv(to_records(rows), FIELDS)


def format_aggregate_json(rows: Sequence[AggregateRow], **extra) -> str:
    return json.dumps({**extra, "rows": to_records(rows)}, indent=2)


def format_aggregate_markdown(rows: Sequence[AggregateRow]) -> str:
    titles, body, numeric = aggregate_cells(rows)
    return markdown_table(titles, body, numeric)
