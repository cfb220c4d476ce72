"""Statistics over seeds: confidence intervals of a mean and of a ratio of two groups' means, and the
normalised AUC.

Studies here have 3-10 seeds, too few for a percentile bootstrap: the resampled means of 3 values never
leave the values' own range, so its interval is far narrower than the truth allows (issue 33: scratch's
3 seeds at 100k gave [35.1, 49.6], exactly their minimum and maximum). The intervals below are t-based
instead and hold near their nominal coverage from n = 3 (tests/test_intervals.py simulates it;
docs/results.md has the table):

- a mean over seeds: Student-t, mean +- t(n-1) * s / sqrt(n);
- a ratio of two independent groups' means: a t interval on the log-ratio, exponentiated. By the delta
  method var(log mean) ~ s^2 / (n * mean^2) on each side; the degrees of freedom are Welch-Satterthwaite's.
  The log keeps the interval positive and asymmetric, as a ratio's is.

rliable's stratified bootstrap of IQM and optimality gap over many runs and tasks is aggregate.py's.
"""

from typing import NamedTuple

import numpy as np
from scipy import stats as scipy_stats


class MeanCI(NamedTuple):
    """Mean over seeds and the interval around it (NaN bounds when it is undefined)."""

    mean: np.ndarray
    lo: np.ndarray
    hi: np.ndarray


class RatioCI(NamedTuple):
    """mean(numerator) / mean(denominator) and its interval (NaN where undefined, see ratio_ci)."""

    ratio: np.ndarray
    lo: np.ndarray
    hi: np.ndarray


def _check_confidence(confidence: float) -> None:
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence}")


def _seeds_first(samples, name: str) -> np.ndarray:
    samples = np.asarray(samples, dtype=np.float64)
    if samples.ndim == 0 or samples.shape[0] == 0:
        raise ValueError(f"{name} needs at least one sample")
    return samples


def mean_ci(samples, confidence: float = 0.95) -> MeanCI:
    """Mean over axis 0 (the seeds) with a Student-t interval, mean +- t(n-1) * s / sqrt(n).

    `samples` is `(n_seeds,)` or `(n_seeds, n_steps)` (each column on its own). With a single seed
    there is no spread to measure and the bounds are NaN; seeds that agree exactly give lo = hi = mean.
    """
    samples = _seeds_first(samples, "mean_ci")
    _check_confidence(confidence)
    mean = samples.mean(axis=0)
    n = samples.shape[0]
    if n == 1:
        nan = np.full_like(mean, np.nan)
        return MeanCI(mean, nan, nan.copy())
    half = scipy_stats.t.ppf((1.0 + confidence) / 2.0, n - 1) * samples.std(axis=0, ddof=1) / np.sqrt(n)
    return MeanCI(mean, mean - half, mean + half)


def ratio_ci(numerator, denominator, confidence: float = 0.95) -> RatioCI:
    """mean(numerator) / mean(denominator) over two independent groups of seeds (axis 0 of each), with a
    t interval on the log-ratio: exp(log r +- t(df) * se), se^2 = s_a^2/(n_a m_a^2) + s_b^2/(n_b m_b^2),
    df by Welch-Satterthwaite.

    A mean <= 0 has no logarithm: the ratio is NaN when the denominator's mean is <= 0, and the bounds
    are NaN when either mean is <= 0 (the table shows the ratio alone, or "-"). The bounds are also NaN
    when a group has a single seed (its spread is unknown); both groups without spread give lo = hi.
    """
    num, den = _seeds_first(numerator, "ratio_ci"), _seeds_first(denominator, "ratio_ci")
    _check_confidence(confidence)
    if num.shape[1:] != den.shape[1:]:
        raise ValueError(f"ratio_ci needs groups of the same trailing shape, got {num.shape} and {den.shape}")
    m_a, m_b = num.mean(axis=0), den.mean(axis=0)
    n_a, n_b = num.shape[0], den.shape[0]
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(m_b > 0, m_a / m_b, np.nan)
        if n_a == 1 or n_b == 1:
            nan = np.full_like(ratio, np.nan)
            return RatioCI(ratio[()], nan[()], nan.copy()[()])
        v_a = num.var(axis=0, ddof=1) / (n_a * m_a ** 2)
        v_b = den.var(axis=0, ddof=1) / (n_b * m_b ** 2)
        v = v_a + v_b
        df = v ** 2 / (v_a ** 2 / (n_a - 1) + v_b ** 2 / (n_b - 1))
        half = np.where(v > 0, scipy_stats.t.ppf((1.0 + confidence) / 2.0, df) * np.sqrt(v), 0.0)
        log_ratio = np.log(ratio)
        positive = (m_a > 0) & (m_b > 0)
        lo = np.where(positive, np.exp(log_ratio - half), np.nan)
        hi = np.where(positive, np.exp(log_ratio + half), np.nan)
    return RatioCI(ratio[()], lo[()], hi[()])  # [()]: scalars for 1-d groups, as mean_ci gives


def normalised_auc(steps, values) -> float:
    """Trapezoid area under `values` over `steps`, divided by the step span: a step-weighted mean return.

    A curve with one point has no span; its value is returned.
    """
    steps = np.asarray(steps, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64)
    if steps.shape != values.shape or steps.ndim != 1 or steps.size == 0:
        raise ValueError("normalised_auc needs two equal-length, non-empty 1-d arrays")
    if steps.size == 1:
        return float(values[0])
    span = steps[-1] - steps[0]
    if span <= 0:
        raise ValueError("steps must increase")
    # Trapezoid rule written out (np.trapz was renamed across numpy versions).
    area = float(np.sum((values[1:] + values[:-1]) * np.diff(steps)) / 2.0)
    return area / float(span)
