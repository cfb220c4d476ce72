"""The report's intervals at 3-10 seeds (issue 33): Student-t for a mean over seeds, a t interval on the
log-ratio for a ratio of two groups' means. Their 95% intervals cover the truth close to 95% of the time
on simulated seeds (tarp_core/report/coverage.py), where the percentile bootstrap they replace could not
leave the seeds' own range."""

import numpy as np
import pytest
from scipy import stats as scipy_stats

from tarp_core.report.coverage import (DISTRIBUTIONS, coverage_markdown, coverage_table, mean_coverage,
                                       ratio_coverage)
from tarp_core.report.stats import mean_ci, ratio_ci

NORMAL, SKEWED = DISTRIBUTIONS[0], DISTRIBUTIONS[1:]


@pytest.fixture(scope="module")
def table():
    return {(c.distribution, c.method_seeds, c.reference_seeds): c for c in coverage_table()}


@pytest.mark.parametrize("n", [3, 5, 10])
def test_normal_seeds_are_covered_93_to_97_percent_of_the_time(table, n):
    case = table[(NORMAL.name, n, n)]
    assert case.trials >= 4000
    assert 0.93 <= case.mean <= 0.97
    assert 0.93 <= case.ratio <= 0.97


def test_the_ratio_of_5_seeds_to_3_as_in_the_walker_study(table):
    assert 0.93 <= table[(NORMAL.name, 5, 3)].ratio <= 0.97


@pytest.mark.parametrize("dist", SKEWED, ids=[d.name for d in SKEWED])
@pytest.mark.parametrize("n", [3, 5, 10])
def test_skewed_seeds_are_covered_at_least_88_percent_of_the_time(table, dist, n):
    case = table[(dist.name, n, n)]
    assert 0.88 <= case.mean <= 0.99
    assert 0.88 <= case.ratio <= 0.99


def test_the_simulation_catches_an_interval_that_is_too_narrow():
    """A normal (z) interval with the seeds' sd ignores how uncertain that sd is at 3 seeds: the same
    simulation finds it well short of 95%, so the bounds above can fail."""
    def z_interval(samples):
        mean = samples.mean(axis=0)
        half = scipy_stats.norm.ppf(0.975) * samples.std(axis=0, ddof=1) / np.sqrt(samples.shape[0])
        return mean, mean - half, mean + half

    def z_ratio(a, b):
        _, lo_a, hi_a = z_interval(a)
        return None, lo_a / b.mean(axis=0), hi_a / b.mean(axis=0)  # ignores the reference's spread

    assert mean_coverage(NORMAL, 3, interval=z_interval) < 0.90
    assert ratio_coverage(NORMAL, 3, 3, interval=z_ratio) < 0.90


def test_at_3_seeds_the_interval_reaches_beyond_the_seeds_range():
    # scratch's returns at 100k in the walker study: the percentile bootstrap gave [35.1, 49.6], their min and max
    scratch = np.array([49.6, 35.1, 49.3])
    mean, lo, hi = mean_ci(scratch)
    half = scipy_stats.t.ppf(0.975, 2) * scratch.std(ddof=1) / np.sqrt(3)
    assert (lo, hi) == (pytest.approx(mean - half), pytest.approx(mean + half))
    assert lo < scratch.min() - 10 and hi > scratch.max() + 10
    # so for any 3 seeds that differ: the mean is at most 2 / sqrt(3) sds from a seed, t(2) * s / sqrt(3) is 2.5
    rng = np.random.default_rng(7)
    seeds = rng.lognormal(3.8, 0.3, size=(3, 1000))
    _, lo, hi = mean_ci(seeds)
    assert np.all(lo < seeds.min(axis=0)) and np.all(hi > seeds.max(axis=0))
    # tarp-bc's 5 seeds over scratch's 3 at 100k: the bootstrap gave 2.28 [1.78, 2.92]. The ratio's
    # interval now holds scratch's uncertainty too: wider than tarp-bc's own interval over scratch's mean.
    tarp_bc = np.array([70.7, 100.6, 127.8, 117.8, 92.6])
    ratio, r_lo, r_hi = ratio_ci(tarp_bc, scratch)
    _, a_lo, a_hi = mean_ci(tarp_bc)
    assert ratio == pytest.approx(2.28, abs=0.01)
    assert r_lo < min(1.78, a_lo / scratch.mean()) and r_hi > max(2.92, a_hi / scratch.mean())


def test_mean_ci_per_column_one_seed_and_no_spread():
    curves = np.array([[0.0, 10.0, 20.0], [0.0, 14.0, 30.0], [0.0, 12.0, 40.0]])
    band = mean_ci(curves)
    np.testing.assert_allclose(band.mean, [0.0, 12.0, 30.0])
    np.testing.assert_allclose(band.hi - band.mean, scipy_stats.t.ppf(0.975, 2) * curves.std(axis=0, ddof=1)
                               / np.sqrt(3))
    assert band.lo[0] == band.hi[0] == 0.0  # seeds that agree: no width
    narrow = mean_ci(curves, confidence=0.5)
    assert np.all(narrow.hi[1:] - narrow.lo[1:] < band.hi[1:] - band.lo[1:])
    one = mean_ci(np.array([[1.0, 2.0]]))
    np.testing.assert_array_equal(one.mean, [1.0, 2.0])
    assert np.isnan(one.lo).all() and np.isnan(one.hi).all()
    with pytest.raises(ValueError, match="confidence must lie in"):
        mean_ci([1.0, 2.0], confidence=1.0)
    with pytest.raises(ValueError, match="at least one sample"):
        mean_ci([])


def test_ratio_ci_by_hand_and_where_it_is_undefined():
    num, den = np.array([90.0, 100.0, 110.0]), np.array([45.0, 50.0, 55.0, 50.0])
    ratio, lo, hi = ratio_ci(num, den)
    v_a, v_b = num.var(ddof=1) / (3 * 100.0 ** 2), den.var(ddof=1) / (4 * 50.0 ** 2)
    df = (v_a + v_b) ** 2 / (v_a ** 2 / 2 + v_b ** 2 / 3)
    half = scipy_stats.t.ppf(0.975, df) * np.sqrt(v_a + v_b)
    assert ratio == pytest.approx(2.0)
    assert (lo, hi) == (pytest.approx(2.0 * np.exp(-half)), pytest.approx(2.0 * np.exp(half)))
    assert lo * hi == pytest.approx(ratio ** 2)  # symmetric on the log scale
    assert np.isnan(ratio_ci(num, [0.0, 0.0]).ratio)  # a ratio to nothing means nothing
    negative = ratio_ci([-1.0, -3.0], den)  # a mean <= 0 has no log: the ratio, no interval
    assert negative.ratio == pytest.approx(-2.0 / 50.0) and np.isnan(negative.lo) and np.isnan(negative.hi)
    single = ratio_ci(num, [5.0])
    assert single.ratio == pytest.approx(20.0) and np.isnan(single.lo)
    same = ratio_ci([4.0, 4.0], [2.0, 2.0])
    assert same == (2.0, 2.0, 2.0)


def test_the_coverage_table_prints_as_markdown():
    rows = coverage_table(sizes=((3, 3),), trials=200)
    text = coverage_markdown(rows)
    lines = text.splitlines()
    assert lines[0].startswith("| seeds drawn from | seeds (method / reference) | mean of the reference's seeds")
    assert len(lines) == 2 + len(DISTRIBUTIONS) and "| normal | 3 / 3 |" in text and text.endswith("% |\n")
