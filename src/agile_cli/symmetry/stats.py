"""The statistics of the symmetry report as small pure functions: Student t intervals,
the exact sign test, a permutation test (exact up to 200,000 splits: 10 seeds against 10), a conservative interval for a left/right
ratio, and the first run of consecutive significant epochs.

They know nothing of runs or epoch logs (`agile_cli.symmetry.report` applies them);
distributions come from scipy.stats.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats

CONFIDENCE = 0.95
# z for a two-sided 95% normal interval (the per-run interval).
Z_95 = 1.959963984540054


def t_quantile(p: float, df: float) -> float:
    """The t with P(T <= t) = p for Student's t with `df` > 0 degrees of freedom."""
    if not 0.0 < p < 1.0:
        raise ValueError(f"t_quantile: p must be in (0, 1), got {p}")
    if df <= 0:
        raise ValueError(f"t_quantile: df must be positive, got {df}")
    return float(stats.t.ppf(p, df))


@dataclass(frozen=True)
class MeanCI:
    """A sample mean with its two-sided t confidence interval (None for fewer than 2 values)."""

    mean: float
    low: float | None
    high: float | None
    n: int

    def excludes(self, value: float) -> int:
        """+1 if the interval lies above `value`, -1 if below, 0 if it contains it or is undefined."""
        if self.low is not None and self.low > value:
            return 1
        if self.high is not None and self.high < value:
            return -1
        return 0


def mean_ci(values: Sequence[float], confidence: float = CONFIDENCE) -> MeanCI:
    """mean +- t((1 + confidence) / 2, n - 1) * sd / sqrt(n), sd with n - 1 in the denominator."""
    n = len(values)
    if n == 0:
        raise ValueError("mean_ci: no values")
    mean = sum(values) / n
    if n < 2:
        return MeanCI(mean, None, None, n)
    sd = math.sqrt(sum((v - mean) ** 2 for v in values) / (n - 1))
    half = t_quantile(0.5 + confidence / 2.0, n - 1) * sd / math.sqrt(n)
    return MeanCI(mean, mean - half, mean + half, n)


def binomial_sign_test(k: int, n: int) -> float:
    """Exact two-sided p-value of k successes in n trials under p0 = 1/2 (the sign test)."""
    if not 0 <= k <= n:
        raise ValueError(f"binomial_sign_test: need 0 <= k <= n, got k={k}, n={n}")
    if n == 0:
        return 1.0
    return float(stats.binomtest(k, n, 0.5, alternative="two-sided").pvalue)


# Up to this many splits of the pooled values the permutation test enumerates every one
# (10 seeds against 10: C(20, 10) = 184,756); beyond it, MONTE_CARLO_RESAMPLES random ones.
EXACT_PERMUTATION_LIMIT = 200_000
MONTE_CARLO_RESAMPLES = 20_000


def permutation_p_value(a: Sequence[float], b: Sequence[float]) -> float | None:
    """Two-sided permutation test of a difference in means between two independent samples;
    None if either is empty.

    p = the share of the splits of the pooled values into groups of len(a) and len(b)
    whose |mean difference| is at least the observed one. Exact (every split) up to
    `EXACT_PERMUTATION_LIMIT` splits, which also covers a group of one seed; beyond it
    (k + 1) / (R + 1) over R random splits (seeded, so a report is reproducible).
    """
    if len(a) == 0 or len(b) == 0:
        return None
    # |mean difference| does not care which sample is which: a fixed order makes p(a, b) ==
    # p(b, a) on the Monte Carlo path too, and enumerating the smaller side keeps it small
    a, b = sorted([[float(v) for v in a], [float(v) for v in b]], key=lambda values: (len(values), values))
    pooled = np.asarray([*a, *b], dtype=float)
    n, k = len(pooled), len(a)
    total = pooled.sum()

    def abs_differences(sums_of_a: np.ndarray) -> np.ndarray:
        return np.abs(sums_of_a / k - (total - sums_of_a) / (n - k))

    observed = abs(np.mean(a) - np.mean(b))
    # a split with the same difference up to rounding counts as "at least as large"
    threshold = observed - 1e-12 * max(1.0, float(np.abs(pooled).max()))
    if math.comb(n, k) <= EXACT_PERMUTATION_LIMIT:
        members = np.array(list(itertools.combinations(range(n), k)), dtype=np.intp)
        return float(np.mean(abs_differences(pooled[members].sum(axis=1)) >= threshold))
    rng = np.random.default_rng(0)
    shuffled = rng.permuted(np.tile(pooled, (MONTE_CARLO_RESAMPLES, 1)), axis=1)
    hits = int(np.sum(abs_differences(shuffled[:, :k].sum(axis=1)) >= threshold))
    return (hits + 1) / (MONTE_CARLO_RESAMPLES + 1)


def run_ratio_interval(left: int, right: int, none: int, num_envs: int) -> tuple[float, float] | None:
    """Conservative 95% interval for one run's left/right ratio in one epoch, or None when
    the epoch has no left or right samples.

    Within an epoch the robots are independent of each other, so the left share
    p = L / (L + R) is a mean over n independent robots of each robot's share of
    left-commanded steps, a number in [0, 1] whose variance is at most 1/4 whatever the
    policy: p +- 1.96 * 0.5 / sqrt(n) is a 95% interval for p, mapped to the ratio by
    p / (1 - p). n is the number of robots times the share of steps with a side.
    """
    sided = left + right
    if sided == 0:
        return None
    n_eff = num_envs * sided / (sided + none)
    p = left / sided
    half = Z_95 * 0.5 / math.sqrt(n_eff)
    lo, hi = max(p - half, 0.0), min(p + half, 1.0)
    return lo / (1.0 - lo), (hi / (1.0 - hi) if hi < 1.0 else math.inf)


def first_persistent_epoch(epochs: Sequence[int], sides: Sequence[int], persist: int = 3) -> int | None:
    """The first epoch that starts `persist` consecutive epochs (by number) with the same
    nonzero side (+1: interval above 1.0, -1: below); None if there is none."""
    start, length, streak_side, previous = None, 0, 0, None
    for epoch, side in zip(epochs, sides):
        if side != 0 and side == streak_side and previous is not None and epoch == previous + 1:
            length += 1
        elif side != 0:
            start, length, streak_side = epoch, 1, side
        else:
            length, streak_side = 0, 0
        previous = epoch
        if length >= persist:
            return start
    return None
