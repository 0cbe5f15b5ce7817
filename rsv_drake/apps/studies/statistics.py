"""Summaries and statistical tests of study results (plain numpy / scipy).

- :func:`summarize`: mean and SD (ddof 1) of volumes, mean and SD of the absolute error in % of
  the ground truth, signed mean error, n.
- :func:`variance_tests`: Brown-Forsythe (Levene with medians; robust to non-normal volumes)
  across all groups, and per group against a reference both Brown-Forsythe and the two-sided F
  test of equal variances.
- :func:`paired_tests`: paired t-test and Wilcoxon signed-rank test of paired samples (the
  absolute errors of two settings on the same placements, or of two methods by the same operator
  and repetition).
- :func:`independent_tests`: Welch's t-test and Mann-Whitney U of two independent samples.

Tests that the sample sizes do not allow (fewer than 2 values, all differences zero) give
``None`` p-values instead of failing.
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy import stats


def _clean(values) -> np.ndarray:
    a = np.asarray([v for v in values if v is not None], dtype=float)
    return a[np.isfinite(a)]


def _p(value) -> float | None:
    v = float(value)
    return v if np.isfinite(v) else None


def summarize(volumes_ml, truth_ml: float) -> dict:
    """Mean / SD of volumes (ml) and of the absolute error (% of ``truth_ml``); n."""
    v = _clean(volumes_ml)
    n = int(v.size)
    if n == 0:
        return {
            "mean_ml": None,
            "sd_ml": None,
            "mean_abs_error_percent": None,
            "sd_abs_error_percent": None,
            "mean_error_percent": None,
            "n": 0,
        }
    err = 100.0 * (v / truth_ml - 1.0)
    return {
        "mean_ml": float(v.mean()),
        "sd_ml": float(v.std(ddof=1)) if n > 1 else 0.0,
        "mean_abs_error_percent": float(np.abs(err).mean()),
        "sd_abs_error_percent": float(np.abs(err).std(ddof=1)) if n > 1 else 0.0,
        "mean_error_percent": float(err.mean()),
        "n": n,
    }


def f_test(a, b) -> float | None:
    """Two-sided F test of equal variances (normal samples); p-value."""
    a, b = _clean(a), _clean(b)
    if a.size < 2 or b.size < 2:
        return None
    va, vb = a.var(ddof=1), b.var(ddof=1)
    if va == 0 and vb == 0:
        return None
    if vb == 0:
        return 0.0
    f = va / vb
    dfa, dfb = a.size - 1, b.size - 1
    # the upper tail from sf, not 1 - cdf: for a large ratio 1 - cdf rounds to 0
    tail = min(stats.f.cdf(f, dfa, dfb), stats.f.sf(f, dfa, dfb))
    return _p(min(1.0, 2.0 * tail))


def brown_forsythe(*samples) -> float | None:
    """Brown-Forsythe test of equal variances (Levene, median centred); p-value."""
    s = [_clean(x) for x in samples]
    if len(s) < 2 or any(x.size < 2 for x in s):
        return None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return _p(stats.levene(*s, center="median").pvalue)


def variance_tests(groups: dict[str, list], reference: str) -> dict:
    """Equal-variance tests: all groups together and each group against ``reference``."""
    out = {
        "test": "Brown-Forsythe (all groups); Brown-Forsythe and two-sided F test vs reference",
        "reference": reference,
        "all_groups_p": brown_forsythe(*groups.values()),
        "vs_reference": {},
    }
    for name, values in groups.items():
        if name == reference:
            continue
        out["vs_reference"][name] = {
            "brown_forsythe_p": brown_forsythe(values, groups[reference]),
            "f_test_p": f_test(values, groups[reference]),
        }
    return out


def paired_tests(a, b) -> dict:
    """Paired t-test and Wilcoxon signed-rank of a - b (pairs with a missing value dropped)."""
    pairs = [(x, y) for x, y in zip(a, b, strict=True) if x is not None and y is not None]
    x = np.array([p[0] for p in pairs], dtype=float)
    y = np.array([p[1] for p in pairs], dtype=float)
    out = {
        "n_pairs": int(x.size),
        "mean_difference": float((x - y).mean()) if x.size else None,
        "t_test_p": None,
        "wilcoxon_p": None,
    }
    if x.size < 2 or np.allclose(x, y):
        return out
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        out["t_test_p"] = _p(stats.ttest_rel(x, y).pvalue)
        try:
            out["wilcoxon_p"] = _p(stats.wilcoxon(x, y).pvalue)
        except ValueError:
            pass
    return out


def independent_tests(a, b) -> dict:
    """Welch's t-test and Mann-Whitney U (two-sided) of two independent samples."""
    a, b = _clean(a), _clean(b)
    out = {"n": [int(a.size), int(b.size)], "welch_t_p": None, "mann_whitney_p": None}
    if a.size < 2 or b.size < 2:
        return out
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        out["welch_t_p"] = _p(stats.ttest_ind(a, b, equal_var=False).pvalue)
        out["mann_whitney_p"] = _p(stats.mannwhitneyu(a, b, alternative="two-sided").pvalue)
    return out
