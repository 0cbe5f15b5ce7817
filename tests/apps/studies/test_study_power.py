"""Power and sample sizes against published tables, closed forms and simulation."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from rsv_drake.apps.studies import power as pw


@pytest.mark.parametrize(("dz", "n"), [(0.2, 199), (0.5, 34), (0.8, 15)])
def test_paired_t_sample_sizes_match_gpower(dz, n):
    # G*Power 3, t tests - means: difference from constant (matched pairs), two-tailed,
    # alpha 0.05, power 0.8: dz 0.2 -> 199, 0.5 -> 34, 0.8 -> 15
    assert pw.n_for_paired_t(dz, 1.0, 0.05) == n
    assert pw.n_for_paired_t(-dz, 1.0, 0.05) == n  # two-sided
    assert pw.power_paired_t(n, dz, 1.0, 0.05) >= 0.8 > pw.power_paired_t(n - 1, dz, 1.0, 0.05)
    assert pw.n_paired_t_approx(dz, 1.0, 0.05) == pytest.approx(n, abs=1.5)


def test_f_test_power_matches_simulation_and_the_log_normal_approximation():
    rng = np.random.default_rng(0)
    n, ratio, alpha = 30, 1.6, 0.05
    a = rng.standard_normal((20000, n)) * ratio
    b = rng.standard_normal((20000, n))
    f = a.var(axis=1, ddof=1) / b.var(axis=1, ddof=1)
    p = 2 * np.minimum(stats.f.cdf(f, n - 1, n - 1), stats.f.sf(f, n - 1, n - 1))
    assert pw.power_sd_ratio_f(n, ratio, alpha) == pytest.approx(np.mean(p < alpha), abs=0.01)
    for r in (1.69, 0.47, 3.63):
        exact = pw.n_for_sd_ratio(r, 0.005)
        assert (
            pw.power_sd_ratio_f(exact, r, 0.005) >= 0.8 > pw.power_sd_ratio_f(exact - 1, r, 0.005)
        )
        # the large-sample form is a few values short at small n
        assert 0 <= exact - pw.n_sd_ratio_approx(r, 0.005) <= max(3, 0.1 * exact)
    assert pw.n_for_sd_ratio(1.0, 0.05) is None


def test_brown_forsythe_power_simulation_matches_scipy_and_needs_more_than_f():
    rng = np.random.default_rng(1)
    a, b = rng.standard_normal(12) * 2.0, rng.standard_normal(12)
    # the vectorized statistic is scipy's, one draw at a time
    za, zb = np.abs(a - np.median(a)), np.abs(b - np.median(b))
    m = (za.mean() + zb.mean()) / 2
    w = 22 * 12 * ((za.mean() - m) ** 2 + (zb.mean() - m) ** 2)
    w /= ((za - za.mean()) ** 2).sum() + ((zb - zb.mean()) ** 2).sum()
    assert w == pytest.approx(stats.levene(a, b, center="median").statistic)
    assert pw.power_brown_forsythe(4, 5.0, 0.05) == 0.0  # the reports run no test below 5
    n_bf, n_f = pw.n_for_brown_forsythe(1.69, 0.005), pw.n_for_sd_ratio(1.69, 0.005)
    assert n_f < n_bf < 1.6 * n_f


def test_smallest_n_searches_the_boundary():
    assert pw.smallest_n(lambda n: n / 100, 0.8) == 80
    assert pw.smallest_n(lambda n: 1.0, 0.8) == 5  # never below the reports' minimum
    assert pw.smallest_n(lambda n: 0.1, 0.8, n_max=50) is None


def test_folded_normal_mean_is_scipys():
    for mu, sd in ((-0.71, 3.63), (1.89, 1.0), (0.0, 2.0)):
        assert pw.folded_normal_mean(mu, sd) == pytest.approx(
            stats.foldnorm.mean(abs(mu) / sd, scale=sd)
        )
    assert pw.folded_normal_mean(-2.0, 0.0) == 2.0
