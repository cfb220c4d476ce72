"""Aggregate performance over runs and tasks, as rliable defines it (Agarwal et al. 2021, "Deep RL at
the edge of the statistical precipice"), and the learning-efficiency measure behind the paper's
"double the efficiency".

Scores come as strata: one 1-d array of run scores per task (tasks may have different numbers of
runs). On normalised scores (1 = the best return reached on the task):

- interquartile mean (IQM): the mean of the middle 50% of all run x task scores (a 25% trimmed
  mean, int(0.25 n) scores cut from each end, as scipy.stats.trim_mean does);
- mean: the mean over tasks of each task's mean score;
- optimality gap: the mean of max(gamma - score, 0) over all scores, gamma = 1;
- stratified-bootstrap confidence intervals: each resample draws, within every task separately, as
  many runs as the task has, with replacement; the interval is the percentile interval of the
  statistic over the resamples. Tasks are never mixed.
"""

from typing import Callable, List, NamedTuple, Optional, Sequence

import numpy as np

DEFAULT_RESAMPLES = 2000
DEFAULT_RNG_SEED = 0  # fixed, so the same runs always give the same interval
IQM_CUT = 0.25
GAMMA = 1.0


class Estimate(NamedTuple):
    """A point estimate and its confidence interval (NaN bounds when nothing can be resampled)."""

    value: float
    lo: float
    hi: float


def _rows(strata) -> List[np.ndarray]:
    """Strata as (n_resamples, n_runs) arrays; plain 1-d strata become one row."""
    out = []
    for s in strata:
        s = np.asarray(s, dtype=np.float64)
        out.append(s[None, :] if s.ndim == 1 else s)
    if not out or any(s.shape[1] == 0 for s in out):
        raise ValueError("every task needs at least one score")
    return out


# Each statistic takes strata as (n_resamples, n_runs_of_task) arrays and returns (n_resamples,).

def iqm_of(strata) -> np.ndarray:
    scores = np.sort(np.concatenate(_rows(strata), axis=1), axis=1)
    cut = int(IQM_CUT * scores.shape[1])
    return scores[:, cut:scores.shape[1] - cut].mean(axis=1)


def mean_of(strata) -> np.ndarray:
    return np.mean([s.mean(axis=1) for s in _rows(strata)], axis=0)


def optimality_gap_of(strata, gamma: float = GAMMA) -> np.ndarray:
    scores = np.concatenate(_rows(strata), axis=1)
    return np.maximum(gamma - scores, 0.0).mean(axis=1)


def iqm(strata) -> float:
    """Interquartile mean of all scores of all tasks."""
    return float(iqm_of(strata)[0])


def aggregate_mean(strata) -> float:
    """Mean over tasks of the tasks' mean scores."""
    return float(mean_of(strata)[0])


def optimality_gap(strata, gamma: float = GAMMA) -> float:
    """Mean shortfall from `gamma` over all scores (scores above gamma count as gamma)."""
    return float(optimality_gap_of(strata, gamma)[0])


def stratified_resamples(strata: Sequence, n_resamples: int = DEFAULT_RESAMPLES,
                         seed: int = DEFAULT_RNG_SEED) -> List[np.ndarray]:
    """One (n_resamples, n_runs) array per task: that task's runs drawn with replacement."""
    rng = np.random.default_rng(seed)
    out = []
    for s in strata:
        s = np.asarray(s, dtype=np.float64).ravel()
        if s.size == 0:
            raise ValueError("every task needs at least one score")
        out.append(s[rng.integers(0, s.size, size=(n_resamples, s.size))])
    return out


def stratified_bootstrap(strata: Sequence, statistic: Callable, confidence: float = 0.95,
                         n_resamples: int = DEFAULT_RESAMPLES, seed: int = DEFAULT_RNG_SEED) -> Estimate:
    """`statistic` of the strata and its stratified-bootstrap percentile interval.

    With one run in every task nothing can be resampled: the bounds are NaN.
    """
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence}")
    value = float(statistic(strata)[0])
    if all(np.asarray(s).size == 1 for s in strata):
        return Estimate(value, float("nan"), float("nan"))
    resampled = statistic(stratified_resamples(strata, n_resamples, seed))
    tail = (1.0 - confidence) / 2.0 * 100.0
    lo, hi = np.percentile(resampled, [tail, 100.0 - tail])
    return Estimate(value, float(lo), float(hi))


def first_step_reaching(steps, values, target: float) -> Optional[float]:
    """The first step whose value is at least `target` (an evaluation step, no interpolation), or None."""
    steps, values = np.asarray(steps, dtype=np.float64), np.asarray(values, dtype=np.float64)
    hit = np.flatnonzero(values >= target)
    return float(steps[hit[0]]) if hit.size else None


def steps_to_value(steps, values, target: Optional[float]) -> tuple:
    """(step, reached): the first evaluation step of a curve at or above `target` (an int when whole),
    and whether it got there; (None, None) when there is no target to reach."""
    if target is None:
        return None, None
    step = first_step_reaching(steps, values, target)
    if step is None:
        return None, False
    return (int(step) if float(step).is_integer() else step), True


def steps_to_fraction(curves: dict, fraction: float = 0.8) -> tuple:
    """Learning efficiency: for each method, the first env step at which its mean-over-seeds curve
    reaches `fraction` of the best method's final value.

    `curves` maps method -> (steps, mean values). Returns (target, {method: step or None}); None means
    the curve never reached the target. The best final value must be positive for a fraction of it
    to mean anything; otherwise the target is None and so is every step.
    """
    if not 0.0 < fraction <= 1.0:
        raise ValueError(f"fraction must lie in (0, 1], got {fraction}")
    finals = {m: float(np.asarray(v)[-1]) for m, (s, v) in curves.items() if np.asarray(v).size}
    if not finals or max(finals.values()) <= 0:
        return None, {m: None for m in curves}
    target = fraction * max(finals.values())
    return target, {m: first_step_reaching(s, v, target) if np.asarray(v).size else None
                    for m, (s, v) in curves.items()}
