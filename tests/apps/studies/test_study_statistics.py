"""Summaries, tests, intervals, Holm and decisions of study results, against scipy and closed
forms on data with a known answer."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from rsv_drake.apps.studies import statistics as st
from rsv_drake.apps.studies.statistics import (
    DOES_NOT_HOLD,
    HOLDS,
    NOT_SHOWN,
    brown_forsythe_test,
    decide,
    f_variance_test,
    format_p,
    holm,
    independent_location_test,
    mean_difference,
    paired_location_test,
    sd_ratio,
    sd_ratio_f_interval,
    summarize,
)


def test_summarize_numbers():
    s = summarize([27.0, 30.0, 33.0, None], truth_ml=30.0)
    assert s["n"] == 3
    assert s["mean_ml"] == pytest.approx(30.0)
    assert s["sd_ml"] == pytest.approx(3.0)
    assert s["mean_abs_error_percent"] == pytest.approx(20.0 / 3.0)
    assert s["mean_error_percent"] == pytest.approx(0.0)
    assert summarize([], 30.0)["mean_ml"] is None and summarize([], 30.0)["n"] == 0


def test_brown_forsythe_is_scipys_levene_with_medians_where_it_may_run():
    rng = np.random.default_rng(1)
    narrow, wide = rng.normal(30, 1, 40), rng.normal(30, 4, 40)
    r = brown_forsythe_test({"narrow": narrow, "wide": wide})
    ref = stats.levene(narrow, wide, center="median")
    assert r.not_run is None
    assert r.p == pytest.approx(ref.pvalue, rel=1e-12) and r.p < 1e-4
    assert r.statistic == pytest.approx(ref.statistic)
    same = brown_forsythe_test({"a": narrow, "b": rng.normal(30, 1, 40)})
    assert same.p > 0.01
    c = rng.normal(30, 2, 40)
    three = brown_forsythe_test({"a": narrow, "b": wide, "c": c})
    assert three.n == (40, 40, 40)
    assert three.p == pytest.approx(stats.levene(narrow, wide, c, center="median").pvalue)


def test_two_values_per_group_make_brown_forsythe_degenerate_not_significant():
    # the 2-placement ablation: |x - median| is the same for both values of a group, so
    # the within-group spread is zero and scipy returns a p-value near 0 (or 0)
    groups = {
        "none": [31.93, 28.41],
        "shadow": [30.22, 30.30],
        "centering": [29.10, 33.70],
        "both": [30.01, 30.20],
    }
    assert stats.levene(*groups.values(), center="median").pvalue < 1e-10
    r = brown_forsythe_test(groups)
    assert r.p is None and r.statistic is None
    assert "too few values" in r.not_run and "degenerate" in r.not_run
    # enough values but one group of equal values: degenerate alone
    rng = np.random.default_rng(0)
    r = brown_forsythe_test({"a": rng.normal(0, 1, 8), "b": [3.0] * 8})
    assert r.p is None and r.not_run.startswith("degenerate") and "within b" in r.not_run
    assert (
        "needs 5 per group" in brown_forsythe_test({"a": [1, 2, 3, 4], "b": [1, 2, 5, 9]}).not_run
    )


def test_f_test_matches_the_closed_form_and_keeps_tiny_p_values():
    # SDs 1.15 and 0.018 ml over 37 and 36 values, as in a QuickNAT ablation: the ratio of the
    # variances is about 4000, and 1 - cdf rounds to 0 there
    rng = np.random.default_rng(2)
    wide, narrow = rng.normal(29, 1.15, 37), rng.normal(30, 0.018, 36)
    r = f_variance_test(wide, narrow)
    assert 0.0 < r.p < 1e-30
    assert r.p == pytest.approx(f_variance_test(narrow, wide).p, rel=1e-9)
    ratio = wide.var(ddof=1) / narrow.var(ddof=1)
    assert r.p == pytest.approx(2.0 * stats.f.sf(ratio, 36, 35), rel=1e-9)
    assert format_p(r.p) == f"{r.p:.2e}" and "e-" in format_p(r.p)


def test_f_test_needs_normal_samples():
    rng = np.random.default_rng(3)
    skewed = rng.exponential(1.0, 60)
    r = f_variance_test(skewed, rng.normal(0, 1, 60), ("skewed", "normal"))
    assert r.p is None and "not normal: skewed (Shapiro-Wilk p = " in r.not_run


def test_paired_test_is_t_for_normal_differences_and_wilcoxon_otherwise():
    rng = np.random.default_rng(4)
    a = rng.normal(10, 2, 20)
    b = a - 1.0 + rng.normal(0, 1, 20)
    r = paired_location_test(a, b)
    assert r.test == "paired t" and r.p == pytest.approx(stats.ttest_rel(a, b).pvalue)
    # skewed differences: Wilcoxon signed-rank, as scipy computes it
    d = rng.exponential(1.0, 20) ** 3
    r = paired_location_test(d, np.zeros(20))
    assert r.test == "Wilcoxon signed-rank"
    assert r.p == pytest.approx(stats.wilcoxon(d).pvalue) and "Shapiro-Wilk" in r.notes[0]
    # five skewed pairs: Wilcoxon's smallest two-sided p is 2 / 2**5 = 0.0625 > 0.05
    r = paired_location_test(d[:4].tolist() + [1e4], [0.0] * 5)
    assert r.p is None and "cannot reach 0.05" in r.not_run
    # constant differences: t would be infinite
    r = paired_location_test([1.0, 2, 3, 4, 5, 6], [0.0, 1, 2, 3, 4, 5])
    assert r.p is None and r.not_run.startswith("degenerate")
    r = paired_location_test([1.0, None, 3, 4], [2.0, 3.0, 4, 5])
    assert r.n == (3,) and "too few pairs (3" in r.not_run


def test_independent_test_is_welch_for_normal_samples_and_mann_whitney_otherwise():
    rng = np.random.default_rng(5)
    a, b = rng.normal(30, 1, 15), rng.normal(31, 2, 21)
    r = independent_location_test(a, b)
    assert r.test == "Welch t"
    assert r.p == pytest.approx(stats.ttest_ind(a, b, equal_var=False).pvalue)
    c = rng.exponential(1.0, 15) ** 3
    r = independent_location_test(c, b)
    assert r.test == "Mann-Whitney U"
    assert r.p == pytest.approx(stats.mannwhitneyu(c, b, alternative="two-sided").pvalue)
    assert independent_location_test([1.0, 2.0], [3.0, 4.0, 5.0]).p is None


def test_holm_against_a_hand_computed_example():
    # sorted 0.005, 0.01, 0.03, 0.04 (m = 4): 4 x 0.005 = 0.02, 3 x 0.01 = 0.03,
    # 2 x 0.03 = 0.06, max(1 x 0.04, 0.06) = 0.06; a test not run stays out of m
    adj = holm({"a": 0.01, "b": 0.04, "c": 0.03, "d": None, "e": 0.005})
    assert adj == pytest.approx({"a": 0.03, "b": 0.06, "c": 0.06, "d": None, "e": 0.02})
    assert holm({"x": 0.3, "y": 0.9}) == pytest.approx({"x": 0.6, "y": 0.9})
    assert holm({"x": 0.7, "y": 0.8}) == pytest.approx({"x": 1.0, "y": 1.0})  # capped at 1
    assert holm({}) == {} and holm({"x": None}) == {"x": None}


def test_sd_ratio_f_interval_inverts_scipys_f_test():
    rng = np.random.default_rng(6)
    a, b = rng.normal(0, 2, 25), rng.normal(0, 1, 31)
    r, lo, hi = sd_ratio_f_interval(a, b)
    f = a.var(ddof=1) / b.var(ddof=1)
    assert r == pytest.approx(np.sqrt(f))
    # at the interval's ends the one-sided F probabilities of the observed ratio are 2.5 %
    assert stats.f.sf(f / lo**2, 24, 30) == pytest.approx(0.025, rel=1e-9)
    assert stats.f.cdf(f / hi**2, 24, 30) == pytest.approx(0.025, rel=1e-9)
    # the sd_ratio effect picks it for independent normal samples
    e = sd_ratio(a, b, name="r", seed=0, paired=False)
    assert e.method.startswith("F distribution") and (e.low, e.high) == pytest.approx((lo, hi))


def test_bootstrap_intervals_agree_with_closed_forms_on_normal_data():
    rng = np.random.default_rng(7)
    a, b = rng.normal(30, 2, 300), rng.normal(30, 1, 300)
    # SD ratio, independent: the F interval
    _, lo, hi = sd_ratio_f_interval(a, b)
    e = sd_ratio(a, b, name="r", seed=1, paired=False, f_if_normal=False)
    assert e.method.startswith("BCa bootstrap")
    assert e.low == pytest.approx(lo, rel=0.04) and e.high == pytest.approx(hi, rel=0.04)
    # paired mean difference: the paired t interval
    x = rng.normal(10, 3, 300)
    y = x - 0.5 + rng.normal(0, 1, 300)
    ci = stats.ttest_rel(x, y).confidence_interval()
    e = mean_difference(x, y, name="d", seed=2, paired=True)
    width = ci.high - ci.low
    assert abs(e.low - ci.low) < 0.1 * width and abs(e.high - ci.high) < 0.1 * width
    # independent mean difference: Welch's interval
    ci = stats.ttest_ind(a, b, equal_var=False).confidence_interval()
    e = mean_difference(a, b, name="d", seed=3, paired=False)
    width = ci.high - ci.low
    assert abs(e.low - ci.low) < 0.1 * width and abs(e.high - ci.high) < 0.1 * width


def test_bootstrap_is_seeded_and_refuses_too_few_units_or_no_spread():
    rng = np.random.default_rng(8)
    a, b = rng.normal(0, 2, 12), rng.normal(0, 1, 12)
    one = sd_ratio(a, b, name="r", seed=5, paired=True)
    assert one == sd_ratio(a, b, name="r", seed=5, paired=True)
    assert one.low != sd_ratio(a, b, name="r", seed=6, paired=True).low
    assert one.notes == ()  # 12 placements: not flagged approximate
    few = sd_ratio(a[:6], b[:6], name="r", seed=5, paired=True)
    assert few.low is not None and "undercovers" in few.notes[0]
    assert (
        "too few units (2"
        in sd_ratio([1.0, 2], [3.0, 5], name="r", seed=0, paired=True).not_computed
    )
    flat = sd_ratio(a, np.full(12, 3.0), name="r", seed=0, paired=True)
    assert flat.estimate is None and flat.not_computed
    # a unit with repeats (an operator's repetitions) moves as one
    e = mean_difference(
        np.arange(18.0).reshape(6, 3), np.zeros((6, 3)), name="d", seed=0, paired=True
    )
    assert e.estimate == pytest.approx(8.5) and e.n == (6,)


def test_decide_holds_does_not_hold_or_not_shown():
    below = {"estimate": 0.5, "low": 0.3, "high": 0.8, "null": 1.0, "not_computed": None}
    spans = {"estimate": 0.9, "low": 0.6, "high": 1.3, "null": 1.0, "not_computed": None}
    assert decide(0.01, below, "less")[0] == HOLDS
    assert decide(0.01, below, "greater")[0] == DOES_NOT_HOLD
    verdict, why = decide(0.2, below, "less")
    assert verdict == NOT_SHOWN and "Holm p = 2.00e-01 >= 0.05" in why
    assert decide(0.01, spans, "less")[0] == NOT_SHOWN  # test and interval disagree
    verdict, why = decide(None, below, "less", not_run="too few values")
    assert verdict == NOT_SHOWN and why == "test not run: too few values"
    none = {"estimate": None, "low": None, "high": None, "null": 1.0, "not_computed": "few"}
    assert decide(0.01, none, "less") == (NOT_SHOWN, "no interval: few")
    assert st.combine([(HOLDS, "a"), (NOT_SHOWN, "b")])[0] == NOT_SHOWN
    assert st.combine([(HOLDS, "a"), (DOES_NOT_HOLD, "b")])[0] == DOES_NOT_HOLD
    assert st.combine([(HOLDS, "a"), (HOLDS, "b")])[0] == HOLDS


def test_p_values_are_printed_in_scientific_notation_never_zero():
    assert format_p(1.26e-57) == "1.26e-57"
    assert format_p(0.0) == "< 2.2e-308"
    assert format_p(0.5) == "5.00e-01"
    assert format_p(None) == "-"
