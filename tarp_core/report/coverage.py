"""How often stats.py's 95% intervals cover the truth, on simulated seeds: the check that they hold at
the 3-10 seeds a study has (tests/test_intervals.py asserts it; scripts/interval_coverage.py prints the
table docs/results.md gives).

Each trial draws two independent groups of seeds, a method's and a reference's, from a distribution
whose means are known, and asks whether the mean interval covers the reference's true mean and the
ratio interval the true ratio (2). The distributions are the study's (docs/studies/walker-study.db, at
100k and 200k env steps): a reference with coefficient of variation 0.2 and a method at twice its mean
with 0.25, normal; and lognormal seeds with sigma 0.3 (the study's most skewed groups have a log-sd of
0.3) and 0.5 (more skewed than any of them).
"""

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from tarp_core.report.stats import mean_ci, ratio_ci

TRUE_RATIO = 2.0
REFERENCE_MEAN = 50.0
DEFAULT_TRIALS = 4000
DEFAULT_SEED = 0
# (seeds of the method, seeds of the reference); 5 against 3 is the walker study's tarp-bc vs scratch.
DEFAULT_SIZES = ((3, 3), (5, 5), (10, 10), (5, 3))


KINDS = ("normal", "lognormal")


@dataclass(frozen=True)
class SeedDistribution:
    """A way to draw groups of seeds with a known mean. A spread is the coefficient of variation
    (normal) or the sigma of the log (lognormal); the method's and the reference's may differ."""

    name: str
    kind: str               # one of KINDS
    reference_spread: float
    method_spread: float

    def draw(self, rng: np.random.Generator, mean: float, spread: float, shape) -> np.ndarray:
        if self.kind == "normal":
            return rng.normal(mean, spread * mean, size=shape)
        # exp(N(mu, sigma)) has mean exp(mu + sigma^2 / 2): mu is set so that it is `mean`.
        return rng.lognormal(np.log(mean) - spread ** 2 / 2, spread, size=shape)

    def stream(self, seed: int, *parts: int) -> np.random.Generator:
        """A generator of its own for each case, so a case's numbers do not depend on the others."""
        return np.random.default_rng([seed, KINDS.index(self.kind), round(1000 * self.reference_spread), *parts])


# The method's seeds spread a little more than the reference's, as tarp-bc's (CV 0.22 at 100k) did
# against scratch's (0.18).
DISTRIBUTIONS = (
    SeedDistribution("normal", "normal", 0.2, 0.25),
    SeedDistribution("lognormal, sigma 0.3", "lognormal", 0.3, 0.3),
    SeedDistribution("lognormal, sigma 0.5", "lognormal", 0.5, 0.5),
)


@dataclass
class Coverage:
    distribution: str
    method_seeds: int
    reference_seeds: int
    mean: float    # share of trials whose mean interval (of the reference's seeds) covered its true mean
    ratio: float   # share of trials whose ratio interval covered TRUE_RATIO
    trials: int


def covered(lo, hi, truth) -> float:
    """The share of intervals [lo, hi] holding `truth` (an undefined interval, NaN, does not)."""
    lo, hi = np.asarray(lo), np.asarray(hi)
    return float(np.mean((lo <= truth) & (truth <= hi)))


def mean_coverage(dist: SeedDistribution, seeds: int, trials: int = DEFAULT_TRIALS, seed: int = DEFAULT_SEED,
                  interval: Callable = mean_ci) -> float:
    """Coverage of `interval` (samples (seeds, trials) -> (mean, lo, hi)) for the reference's mean."""
    rng = dist.stream(seed, seeds)
    _, lo, hi = interval(dist.draw(rng, REFERENCE_MEAN, dist.reference_spread, (seeds, trials)))
    return covered(lo, hi, REFERENCE_MEAN)


def ratio_coverage(dist: SeedDistribution, method_seeds: int, reference_seeds: int,
                   trials: int = DEFAULT_TRIALS, seed: int = DEFAULT_SEED, interval: Callable = ratio_ci) -> float:
    """Coverage of `interval` (method's, reference's samples -> (ratio, lo, hi)) for TRUE_RATIO."""
    rng = dist.stream(seed, method_seeds, reference_seeds)
    method = dist.draw(rng, TRUE_RATIO * REFERENCE_MEAN, dist.method_spread, (method_seeds, trials))
    reference = dist.draw(rng, REFERENCE_MEAN, dist.reference_spread, (reference_seeds, trials))
    _, lo, hi = interval(method, reference)
    return covered(lo, hi, TRUE_RATIO)


def coverage_table(sizes: Sequence = DEFAULT_SIZES, trials: int = DEFAULT_TRIALS,
                   seed: int = DEFAULT_SEED) -> list:
    """One Coverage per distribution and (method seeds, reference seeds); the mean's coverage is of
    the reference's group, so it depends on its size alone."""
    return [Coverage(d.name, a, b, mean_coverage(d, b, trials, seed), ratio_coverage(d, a, b, trials, seed), trials)
            for d in DISTRIBUTIONS for a, b in sizes]


def coverage_markdown(rows: Sequence[Coverage]) -> str:
    """The table as docs/results.md gives it."""
    from tarp_core.report.tables import markdown_table

    titles = ["seeds drawn from", "seeds (method / reference)", "mean of the reference's seeds: Student-t",
              "ratio: t on the log-ratio"]
    body = [[r.distribution, f"{r.method_seeds} / {r.reference_seeds}", f"{r.mean:.1%}", f"{r.ratio:.1%}"]
            for r in rows]
    return markdown_table(titles, body, {1, 2, 3})
