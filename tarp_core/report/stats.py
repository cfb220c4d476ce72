"""Aggregate statistics over seeds: percentile-bootstrap confidence intervals (of a mean, and of a ratio
of two groups' means) and normalised AUC."""

from typing import NamedTuple

import numpy as np

DEFAULT_RESAMPLES = 2000
DEFAULT_RNG_SEED = 0  # fixed, so the same runs always give the same band


class MeanCI(NamedTuple):
    """Mean over seeds and the bootstrap interval around it (NaN bounds when it is undefined)."""

    mean: np.ndarray
    lo: np.ndarray
    hi: np.ndarray


def bootstrap_ci(samples, confidence: float = 0.95, n_resamples: int = DEFAULT_RESAMPLES,
                 seed: int = DEFAULT_RNG_SEED) -> MeanCI:
    """Mean over axis 0 (the seeds) with a percentile-bootstrap interval.

    `samples` is `(n_seeds,)` or `(n_seeds, n_steps)`. Seeds are resampled with replacement
    `n_resamples` times; the interval is the (1-c)/2 and (1+c)/2 percentiles of the resampled means.
    With a single seed there is nothing to resample and the bounds are NaN.
    """
    samples = np.asarray(samples, dtype=np.float64)
    if samples.ndim == 0 or samples.shape[0] == 0:
        raise ValueError("bootstrap_ci needs at least one sample")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence}")
    mean = samples.mean(axis=0)
    n = samples.shape[0]
    if n == 1:
        nan = np.full_like(mean, np.nan)
        return MeanCI(mean, nan, nan.copy())
    resampled = resampled_means(samples, n_resamples, seed)
    tail = (1.0 - confidence) / 2.0 * 100.0
    lo, hi = np.percentile(resampled, [tail, 100.0 - tail], axis=0)
    return MeanCI(mean, lo, hi)


def resampled_means(samples, n_resamples: int = DEFAULT_RESAMPLES, seed: int = DEFAULT_RNG_SEED) -> np.ndarray:
    """`(n_resamples,) + samples.shape[1:]`: the means over axis 0 of `n_resamples` draws of the seeds
    with replacement (the core of every percentile bootstrap here)."""
    samples = np.asarray(samples, dtype=np.float64)
    n = samples.shape[0]
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, n, size=(n_resamples, n))
    # How often each seed is drawn in each resample; the resampled means are then one matmul,
    # without materialising an (n_resamples, n_seeds, n_steps) array.
    counts = np.zeros((n_resamples, n))
    np.add.at(counts, (np.arange(n_resamples)[:, None], idx), 1.0)
    return (counts @ samples.reshape(n, -1) / n).reshape((n_resamples,) + samples.shape[1:])


def ratio_ci(numerator, denominator, confidence: float = 0.95, n_resamples: int = DEFAULT_RESAMPLES,
             seed: int = DEFAULT_RNG_SEED) -> tuple:
    """(mean(numerator) / mean(denominator), lo, hi): a ratio of means over two independent groups of
    seeds, with a percentile-bootstrap interval that resamples the seeds of each group on its own.

    The ratio is None when the denominator's mean is not positive; the bounds are None when either
    group has a single seed (nothing to resample) or some resampled denominator is not positive.
    """
    num, den = (np.asarray(x, dtype=np.float64).ravel() for x in (numerator, denominator))
    if num.size == 0 or den.size == 0:
        raise ValueError("ratio_ci needs at least one sample on each side")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence}")
    if den.mean() <= 0:
        return None, None, None
    ratio = float(num.mean() / den.mean())
    if num.size == 1 or den.size == 1:
        return ratio, None, None
    # Different streams for the two groups, so their draws are independent.
    tops, bottoms = resampled_means(num, n_resamples, seed), resampled_means(den, n_resamples, seed + 1)
    if np.any(bottoms <= 0):
        return ratio, None, None
    tail = (1.0 - confidence) / 2.0 * 100.0
    lo, hi = np.percentile(tops / bottoms, [tail, 100.0 - tail])
    return ratio, float(lo), float(hi)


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
