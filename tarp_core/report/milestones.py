"""The transfer table's study columns: each method's return at chosen env steps (--at), and how it
compares with a reference method such as scratch (--reference).

- At a step, a seed's value is the mean of its evaluations within +-10% of the step (window_mean: at
  100,000 those at 90,000-110,000), since one evaluation is a noisy read-out (issue 33: scratch returned
  63, 52 and 69.6 at 180k, 190k and 200k). A seed with no evaluation in the window is missing there.
  The mean is over the seeds that have one, with a 95% Student-t interval (stats.mean_ci), and the row
  says how many of its seeds that is.
- Against the reference: the ratio of the row's mean at each step to the reference's mean at the same
  step on the same (suite, task), with a t interval on the log-ratio over both groups' seeds
  (stats.ratio_ci; none when a mean is <= 0); and the first evaluation step at which the row's
  mean-over-seeds curve (aggregate_table.mean_curve) reaches the reference's final mean return (the
  transfer table's "return @ last step" of the reference). The mean curve spans the steps all the row's
  seeds cover, so "not reached by N" names where that ends. Like the aggregate table's steps to X%,
  that step is read off the mean curve and has no interval.
- One evaluation's spread at a step (`spreads`, the runs' `eval/return_std`: the standard deviation of
  one evaluation's episodes): its mean over every evaluation of every seed in the step's window, so a
  reader sees how far one evaluation's mean may lie from the policy's (about sd / sqrt(episodes)).
"""

from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np

from tarp_core.errors import BadInput
from tarp_core.report.aggregate import steps_to_value
from tarp_core.report.aggregate_table import mean_curve
from tarp_core.report.curves import CurveGroup, SeedCurve, check_reference
from tarp_core.report.stats import mean_ci, ratio_ci
from tarp_core.report.tables import fmt_steps

WINDOW_PERCENT = 10  # --at STEP reads each seed's evaluations within +-10% of STEP


@dataclass
class AtStep:
    """A row's value at one env step, and its ratio to the reference method's value there."""

    step: int
    seeds: int                 # seeds with an evaluation in the step's window
    seeds_total: int           # seeds of the row
    mean: Optional[float] = None
    ci_lo: Optional[float] = None
    ci_hi: Optional[float] = None
    ratio: Optional[float] = None  # mean / the reference's mean (None: no reference, or its mean is <= 0)
    ratio_ci_lo: Optional[float] = None
    ratio_ci_hi: Optional[float] = None
    spread: Optional[float] = None  # mean std of one evaluation's episodes in the window (None: not logged)


def parse_steps(text: Optional[str], option: str = "--at") -> list:
    """`"100000,200000"` (also 100k, 1e5) -> [100000, 200000], sorted, duplicates dropped; None or blank
    -> []. Anything that is not a whole number of steps >= 0 is BadInput."""
    if text is None or not text.strip():
        return []
    steps = set()
    for part in (p.strip() for p in text.split(",")):
        if not part:
            continue
        try:
            value = float(part[:-1]) * 1000 if part[-1] in "kK" else float(part)
        except ValueError:
            value = None
        if value is None or not np.isfinite(value) or value < 0 or not value.is_integer():
            raise BadInput(f"bad env step {part!r} in {option} {text!r}; expected whole numbers >= 0 like "
                           "100000,200000")
        steps.add(int(value))
    return sorted(steps)


def window(step: float, percent: float = WINDOW_PERCENT) -> tuple:
    """(first, last) env step of the window around `step`, both included: 100000 -> (90000, 110000)."""
    # Whole percentages keep the bounds exact for whole steps (100000 * 1.1 is 110000.00000000001).
    return step * (100 - percent) / 100, step * (100 + percent) / 100


def window_mean(curve: SeedCurve, step: float) -> Optional[float]:
    """The mean of the curve's evaluations inside window(step); None when it has none there."""
    first, last = window(step)
    inside = (curve.steps >= first) & (curve.steps <= last)
    return float(curve.values[inside].mean()) if inside.any() else None


def seed_values(group: CurveGroup, step: float) -> np.ndarray:
    """The window means at `step` of the group's seeds that have an evaluation in its window."""
    found = [window_mean(c, step) for c in group.curves]
    return np.array([v for v in found if v is not None], dtype=np.float64)


def _num(x) -> Optional[float]:
    return None if x is None or not np.isfinite(x) else float(x)


def window_spread(group: CurveGroup, step: float, spreads: dict) -> Optional[float]:
    """The mean of `spreads` (run id -> (steps, eval/return_std)) over the group's evaluations in window(step)."""
    first, last = window(step)
    found = []
    for curve in group.curves:
        steps, values = spreads.get(curve.run_id, ((), ()))
        steps, values = np.asarray(steps, np.float64), np.asarray(values, np.float64)
        found.extend(values[(steps >= first) & (steps <= last) & np.isfinite(values)])
    return float(np.mean(found)) if found else None


def at_steps(group: CurveGroup, steps: Sequence[int], reference: Optional[CurveGroup] = None,
             confidence: float = 0.95, spreads: Optional[dict] = None, ratio_above: float = 0.0) -> list:
    """One AtStep per step; ratios only when `reference` (another group on the same task) is given, spreads
    only with `spreads`. The ratio is of the gains above `ratio_above`: (mean - ratio_above) / (the
    reference's mean - ratio_above), for returns that go below 0 (a random policy's return as the floor)."""
    out = []
    for step in steps:
        values = seed_values(group, step)
        at = AtStep(int(step), seeds=int(values.size), seeds_total=len(group.curves),
                    spread=window_spread(group, step, spreads) if spreads else None)
        if values.size:
            at.mean, at.ci_lo, at.ci_hi = map(_num, mean_ci(values, confidence))
        if reference is not None and reference is not group and values.size:
            base = seed_values(reference, step)
            if base.size:
                at.ratio, at.ratio_ci_lo, at.ratio_ci_hi = map(
                    _num, ratio_ci(values - ratio_above, base - ratio_above, confidence))
        elif reference is group and values.size:
            at.ratio = 1.0  # the reference against itself: exactly 1, no interval
        out.append(at)
    return out


def steps_to_reach(group: CurveGroup, target: Optional[float]) -> tuple:
    """(step or None, reached): the first evaluation step of the group's mean curve at or above
    `target`. reached is None when there is nothing to measure (no target, or no common curve)."""
    curve = mean_curve(group.curves)
    return steps_to_value(*curve, target) if curve is not None else (None, None)


def add_study_columns(rows: Sequence, groups: Sequence[CurveGroup], steps: Sequence[int] = (),
                      reference: Optional[str] = None, confidence: float = 0.95,
                      spreads: Optional[dict] = None, ratio_above: float = 0.0) -> None:
    """Fill the --at and --reference fields of the report rows (tables.ReportRow), which correspond
    one to one to `groups`. The reference is looked up per (suite, task); a task without it leaves
    the reference fields of its rows empty. `spreads` (run id -> (steps, eval/return_std)) adds each
    step's spread of one evaluation; `ratio_above` is the floor of the ratios (at_steps)."""
    if reference is not None:
        check_reference(groups, reference)
    refs = {(g.suite, g.task): g for g in groups if reference is not None and g.label == reference and g.curves}
    for row, group in zip(rows, groups):
        ref = refs.get((group.suite, group.task))
        row.at = at_steps(group, steps, ref, confidence, spreads, ratio_above)
        if reference is None:
            continue
        row.reference_method = reference
        row.ratio_above = float(ratio_above)
        if ref is None:
            continue
        ref_curve = mean_curve(ref.curves)
        if ref_curve is not None:
            row.reference_final_step = int(ref_curve[0][-1]) if float(ref_curve[0][-1]).is_integer() \
                else float(ref_curve[0][-1])
            row.reference_final_return = float(ref_curve[1][-1])
        row.steps_to_reference, row.reached_reference = steps_to_reach(group, row.reference_final_return)


def describe_reference(rows: Sequence) -> Optional[str]:
    """One line naming each task's reference target: "scratch's final return: dmc/run 60.0 at 200,000"."""
    targets = sorted({(r.suite or "-", r.task or "-", r.reference_final_return, r.reference_final_step)
                      for r in rows if r.reference_final_return is not None})
    if not targets:
        return None
    method = next(r.reference_method for r in rows if r.reference_method)
    return f"{method}'s final return (mean over seeds at its last common step): " + "; ".join(
        f"{s}/{t} {value:.1f} at {step:,}" for s, t, value, step in targets)


def describe_at(rows: Sequence) -> Optional[str]:
    """The table's note on its --at columns (None without them): how a seed's value at a step is read,
    each step's window, and which intervals the columns give."""
    steps = [a.step for a in rows[0].at] if rows else []
    if not steps:
        return None
    spans = "; ".join(f"{s:,}: " + "-".join(fmt_steps(b) for b in window(s)) for s in steps)
    floor = next((r.ratio_above for r in rows if r.reference_method), 0.0)
    gains = (f" of the gains above {floor:g}, (mean - ({floor:g})) / (the reference's mean - ({floor:g})), with"
             if floor else "")
    ratio = (f", ratios{gains} a t interval on the log-ratio (Welch df; none where a mean is <= {floor:g})"
             if any(r.reference_method for r in rows) else "")
    return (f"--at columns: each seed's window mean of evaluations within ±{WINDOW_PERCENT}% of each step "
            f"({spans}), then the mean over those seeds with a 95% Student-t interval{ratio}")
