"""Summaries and tests of study results."""

from __future__ import annotations

import numpy as np
import pytest

from rsv_drake.apps.studies.statistics import (
    brown_forsythe,
    f_test,
    independent_tests,
    paired_tests,
    summarize,
    variance_tests,
)


def test_summarize_numbers():
    s = summarize([27.0, 30.0, 33.0, None], truth_ml=30.0)
    assert s["n"] == 3
    assert s["mean_ml"] == pytest.approx(30.0)
    assert s["sd_ml"] == pytest.approx(3.0)
    assert s["mean_abs_error_percent"] == pytest.approx(20.0 / 3.0)
    assert s["mean_error_percent"] == pytest.approx(0.0)
    assert summarize([], 30.0)["mean_ml"] is None and summarize([], 30.0)["n"] == 0


def test_variance_tests_tell_wide_from_narrow():
    rng = np.random.default_rng(1)
    narrow, wide = rng.normal(30, 1, 40), rng.normal(30, 4, 40)
    assert brown_forsythe(narrow, wide) < 1e-4
    assert f_test(narrow, wide) < 1e-4
    assert f_test(narrow, wide) == pytest.approx(f_test(wide, narrow))
    assert brown_forsythe(narrow, rng.normal(30, 1, 40)) > 0.01
    v = variance_tests({"none": wide, "both": narrow}, reference="both")
    assert v["vs_reference"]["none"]["f_test_p"] < 1e-4
    assert brown_forsythe([1.0], [2.0, 3.0]) is None


def test_f_test_keeps_a_tiny_p_value_instead_of_rounding_it_to_zero():
    # SDs 1.15 and 0.018 ml over 37 and 36 values, as in a QuickNAT ablation: the ratio of the
    # variances is about 4000, and 1 - cdf rounds to 0 there
    rng = np.random.default_rng(2)
    wide, narrow = rng.normal(29, 1.15, 37), rng.normal(30, 0.018, 36)
    p = f_test(wide, narrow)
    assert 0.0 < p < 1e-30
    assert p == pytest.approx(f_test(narrow, wide), rel=1e-9)
    # against the closed form of the two-sided p-value
    from scipy import stats

    ratio = wide.var(ddof=1) / narrow.var(ddof=1)
    assert p == pytest.approx(2.0 * stats.f.sf(ratio, 36, 35), rel=1e-9)


def test_paired_and_independent_tests():
    a = [5.0, 6.0, 7.0, 8.0, 9.0, 10.0]
    b = [1.0, 2.0, 2.5, 3.0, 4.5, 5.0]
    p = paired_tests(a, b)
    assert p["n_pairs"] == 6 and p["mean_difference"] == pytest.approx(4.5)
    assert p["t_test_p"] < 0.001 and p["wilcoxon_p"] < 0.05
    assert paired_tests([1.0, None], [2.0, 3.0])["t_test_p"] is None  # one pair left
    i = independent_tests(a, b)
    assert i["welch_t_p"] < 0.01 and i["mann_whitney_p"] < 0.05
