"""Power and sample sizes of the studies' tests (numpy and scipy only).

How many units (placements, values per group) a comparison needs for its test to reject at level
``alpha`` with probability ``power``, given the effect it is to show:

- SD ratio rho = sigma_a / sigma_b, equal n per group: the two-sided F test of equal variances
  (normal values) rejects when s_a^2 / s_b^2 is above f_(1 - alpha/2) or below f_(alpha/2) of
  F(n - 1, n - 1); s_a^2 / s_b^2 is rho^2 F(n - 1, n - 1), so

      power(n) = P(F(n-1, n-1) > f_(1-alpha/2) / rho^2) + P(F(n-1, n-1) < f_(alpha/2) / rho^2)

  (:func:`power_sd_ratio_f`; its large-sample form is n = 1 + ((z_(1-alpha/2) + z_power) /
  ln rho)^2, :func:`n_sd_ratio_approx`). The Brown-Forsythe test the reports use is less
  powerful on normal data: :func:`power_brown_forsythe` simulates it.
- Mean difference delta of paired values whose differences have SD sigma_d: the paired t-test's
  statistic is noncentral t with n - 1 degrees of freedom and noncentrality delta sqrt(n) /
  sigma_d (:func:`power_paired_t`; large-sample form n = ((z_(1-alpha/2) + z_power) sigma_d /
  delta)^2 + z_(1-alpha/2)^2 / 2, :func:`n_paired_t_approx`).

:func:`smallest_n` searches the smallest n whose power reaches the target.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable

import numpy as np
from scipy import stats

from rsv_drake.apps.studies.statistics import MIN_N

POWER = 0.8
N_MAX = 100_000  # the largest n the exact searches try
N_MAX_SIMULATED = 1000  # the largest n the simulated Brown-Forsythe search tries


def power_sd_ratio_f(n: int, ratio: float, alpha: float) -> float:
    """Power of the two-sided F test of equal variances, n values per group, true SD ratio."""
    if n < 2:
        return 0.0
    df = n - 1
    r2 = ratio**2
    hi, lo = stats.f.isf(alpha / 2, df, df), stats.f.ppf(alpha / 2, df, df)
    return float(stats.f.sf(hi / r2, df, df) + stats.f.cdf(lo / r2, df, df))


def power_paired_t(n: int, delta: float, sd_diff: float, alpha: float) -> float:
    """Power of the two-sided paired t-test: n pairs, true mean difference ``delta``, SD of the
    differences ``sd_diff``."""
    if n < 2 or sd_diff <= 0:
        return 0.0
    df = n - 1
    nc = delta * math.sqrt(n) / sd_diff
    t = stats.t.isf(alpha / 2, df)
    return float(stats.nct.sf(t, df, nc) + stats.nct.cdf(-t, df, nc))


def power_brown_forsythe(
    n: int, ratio: float, alpha: float, *, reps: int = 2000, seed: int = 0
) -> float:
    """Power of the Brown-Forsythe test, n normal values per group with SD ratio ``ratio``,
    simulated (``reps`` draws from ``seed``: the same draws for every n, so the power is smooth
    in n). Below :data:`~.statistics.MIN_N` values the reports do not run the test: power 0."""
    if n < MIN_N:
        return 0.0
    rng = np.random.default_rng(seed)
    a = rng.standard_normal((reps, n)) * ratio
    b = rng.standard_normal((reps, n))
    # Levene's statistic on the absolute deviations from the medians, two groups (vectorized
    # over the draws; scipy.stats.levene gives the same, a draw at a time)
    za = np.abs(a - np.median(a, axis=1, keepdims=True))
    zb = np.abs(b - np.median(b, axis=1, keepdims=True))
    ma, mb = za.mean(axis=1), zb.mean(axis=1)
    m = (ma + mb) / 2
    between = n * ((ma - m) ** 2 + (mb - m) ** 2)
    within = ((za - ma[:, None]) ** 2).sum(axis=1) + ((zb - mb[:, None]) ** 2).sum(axis=1)
    w = (2 * n - 2) * between / within
    return float(np.mean(stats.f.sf(w, 1, 2 * n - 2) < alpha))


def smallest_n(
    power_of: Callable[[int], float],
    target: float = POWER,
    n_max: int = N_MAX,
    n_min: int = MIN_N,
):
    """Smallest n from ``n_min`` (the reports run no test on fewer values) to ``n_max`` with
    ``power_of(n) >= target`` (power increasing in n), or None when ``n_max`` falls short."""
    lo, hi = n_min - 1, n_min
    while power_of(hi) < target:
        if hi >= n_max:
            return None
        lo, hi = hi, min(2 * hi, n_max)
    while hi - lo > 1:  # power(lo) < target <= power(hi)
        mid = (lo + hi) // 2
        if power_of(mid) >= target:
            hi = mid
        else:
            lo = mid
    return hi


def n_for_sd_ratio(ratio: float, alpha: float, power: float = POWER, n_max: int = N_MAX):
    """Values per group the F test needs to show SD ratio ``ratio`` (None: ratio 1, or more
    than ``n_max``)."""
    if not np.isfinite(ratio) or ratio <= 0 or math.isclose(ratio, 1.0):
        return None
    return smallest_n(lambda n: power_sd_ratio_f(n, ratio, alpha), power, n_max)


@functools.lru_cache(maxsize=256)  # a pure function of its arguments, and slow
def n_for_brown_forsythe(
    ratio: float,
    alpha: float,
    power: float = POWER,
    *,
    n_max: int = N_MAX_SIMULATED,
    seed: int = 0,
):
    """Values per group the Brown-Forsythe test needs for SD ratio ``ratio`` on normal values,
    simulated (None: ratio 1, or more than ``n_max``)."""
    if not np.isfinite(ratio) or ratio <= 0 or math.isclose(ratio, 1.0):
        return None
    return smallest_n(
        lambda n: power_brown_forsythe(n, ratio, alpha, seed=seed), power, n_max, n_min=MIN_N
    )


def n_for_paired_t(
    delta: float, sd_diff: float, alpha: float, power: float = POWER, n_max: int = N_MAX
):
    """Pairs the paired t-test needs to show mean difference ``delta`` (None: no effect, no
    spread, or more than ``n_max``)."""
    if not (np.isfinite(delta) and np.isfinite(sd_diff)) or delta == 0 or sd_diff <= 0:
        return None
    return smallest_n(lambda n: power_paired_t(n, delta, sd_diff, alpha), power, n_max)


def n_sd_ratio_approx(ratio: float, alpha: float, power: float = POWER) -> float:
    """Large-sample n per group for SD ratio ``ratio``: 1 + ((z_(1-a/2) + z_power) / ln ratio)^2
    (var ln s^2 ~ 2 / (n - 1))."""
    z = stats.norm.isf(alpha / 2) + stats.norm.ppf(power)
    return 1.0 + (z / math.log(ratio)) ** 2


def n_paired_t_approx(delta: float, sd_diff: float, alpha: float, power: float = POWER) -> float:
    """Large-sample pairs for a paired mean difference: ((z_(1-a/2) + z_power) sd / delta)^2 +
    z_(1-a/2)^2 / 2."""
    za = stats.norm.isf(alpha / 2)
    z = za + stats.norm.ppf(power)
    return (z * sd_diff / delta) ** 2 + za**2 / 2


def folded_normal_mean(mu: float, sd: float) -> float:
    """E|X| for X ~ N(mu, sd^2): the mean absolute error of normal values whose error has mean
    ``mu`` and SD ``sd``."""
    if sd <= 0:
        return abs(mu)
    return float(
        sd * math.sqrt(2 / math.pi) * math.exp(-(mu**2) / (2 * sd**2))
        + mu * (1 - 2 * stats.norm.cdf(-mu / sd))
    )
