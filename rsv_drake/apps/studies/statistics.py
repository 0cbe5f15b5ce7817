"""Summaries, tests, effect sizes and multiple-comparison correction of study results (numpy and
scipy only).

Every test checks first that its sample sizes and assumptions allow it and, when they do not,
returns a :class:`TestResult` with ``p`` None and ``not_run`` saying why, instead of a p-value
that means nothing (two values per group make Brown-Forsythe's within-group spread zero and its
statistic infinite: that is a degenerate test, not a significant one).

- :func:`summarize`: mean and SD (ddof 1) of volumes, mean and SD of the absolute error in % of
  the ground truth, signed mean error, n.
- Tests (:class:`TestResult`): :func:`brown_forsythe_test` (equal variances, robust; all groups
  or two), :func:`f_variance_test` (equal variances of two normal samples),
  :func:`paired_location_test` (paired t-test of the differences where they look normal, else
  the Wilcoxon signed-rank test), :func:`independent_location_test` (Welch's t-test where both
  samples look normal, else Mann-Whitney U).
- Effect sizes with 95 % intervals (:class:`Effect`): :func:`sd_ratio` (bootstrap, or the F
  distribution for independent normal samples: :func:`sd_ratio_f_interval`),
  :func:`mean_difference` (paired or independent bootstrap), and :func:`bootstrap_effect` for any
  statistic of resampled units. Bootstraps are BCa (:func:`scipy.stats.bootstrap`) over *units*
  (placements, operators) with all of a unit's values resampled together, from a given seed.
- :func:`holm`: Holm's step-down adjusted p-values of a family of tests.
- :func:`decide`: "holds", "does not hold" or "not shown" for a claimed direction of an effect,
  from its test's Holm-adjusted p-value and its interval.

Values are given as arrays of shape (units,) or (units, repeats) with NaN (or None) for a value
that is missing; tests use the values present.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import asdict, dataclass, field

import numpy as np
from scipy import stats

ALPHA = 0.05  # level of every test and of the family (Holm)
CONFIDENCE = 0.95  # of every interval
MIN_N = 5  # values per group (pairs for paired tests) below which no test is run
MIN_UNITS_RELIABLE = 10  # bootstrap intervals over fewer units undercover: flagged approximate
LARGE_N = 30  # t-tests from this n on do not need normal data (central limit theorem)
N_RESAMPLES = 9999
ZERO_SPREAD_RTOL = 1e-9  # a spread below this times the data's scale is zero (rounding)

HOLDS, DOES_NOT_HOLD, NOT_SHOWN = "holds", "does not hold", "not shown"


@dataclass(frozen=True)
class TestResult:
    """One test's outcome; ``p`` is None exactly when ``not_run`` says why."""

    __test__ = False  # not a pytest class

    test: str  # the test run (or the one that would have been), e.g. "Brown-Forsythe"
    n: tuple[int, ...]  # values per group (pairs for a paired test)
    p: float | None = None  # raw two-sided p-value
    statistic: float | None = None
    not_run: str | None = None  # why the test was not run
    notes: tuple[str, ...] = ()  # caveats: ties, why a fallback test ran

    def to_dict(self) -> dict:
        """As in the study's JSON (tuples as lists)."""
        return _json_ready(asdict(self))


@dataclass(frozen=True)
class Effect:
    """An effect size with its interval; ``estimate`` is None exactly when ``not_computed``."""

    name: str  # e.g. "SD ratio shadow / both"
    null: float  # the value of no effect (1 for a ratio, 0 for a difference)
    n: tuple[int, ...]  # units per group the interval resampled (or values, for the F interval)
    estimate: float | None = None
    low: float | None = None  # CONFIDENCE interval
    high: float | None = None
    method: str = ""  # how the interval was computed
    p: float | None = None  # bootstrap p-value of the null (where the effect has no other test)
    not_computed: str | None = None
    notes: tuple[str, ...] = field(default_factory=tuple)

    def to_dict(self) -> dict:
        """As in the study's JSON (tuples as lists)."""
        return _json_ready(asdict(self))


# ---------------------------------------------------------------------------------------------
# helpers


def _json_ready(d: dict) -> dict:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}


def _clean(values) -> np.ndarray:
    a = np.asarray([np.nan if v is None else v for v in np.ravel(values)], dtype=float)
    return a[np.isfinite(a)]


def _units(values) -> np.ndarray:
    """Values as a float array of shape (units, repeats), None -> NaN."""
    a = np.asarray(
        [[np.nan if v is None else v for v in np.atleast_1d(row)] for row in values], dtype=float
    )
    return a.reshape(len(values), -1) if a.size else np.zeros((0, 1))


def _p(value) -> float | None:
    v = float(value)
    return v if np.isfinite(v) else None


def _zero_spread(x: np.ndarray, scale: float) -> bool:
    return x.size < 2 or float(np.std(x)) <= ZERO_SPREAD_RTOL * max(scale, 1e-300)


def _scale(*samples) -> float:
    s = [float(np.max(np.abs(x))) for x in samples if x.size]
    return max(s) if s and max(s) > 0 else 1.0


def _too_few(names, samples, minimum: int = MIN_N, what: str = "values") -> str | None:
    few = [f"{n} in {name}" for name, n in zip(names, (x.size for x in samples), strict=True)]
    if any(x.size < minimum for x in samples):
        return f"too few {what} ({', '.join(few)}; needs {minimum} per group)"
    return None


def normality(x) -> tuple[bool, float | None]:
    """Shapiro-Wilk: (whether normality is not rejected at :data:`ALPHA`, its p-value); a
    sample of fewer than 3 values, or with no spread, cannot be checked: (False, None)."""
    x = _clean(x)
    if x.size < 3 or _zero_spread(x, _scale(x)):
        return False, None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        p = float(stats.shapiro(x).pvalue)
    return p >= ALPHA, p


def _not_normal(names, samples) -> str | None:
    bad = []
    for name, x in zip(names, samples, strict=True):
        ok, p = normality(x)
        if not ok:
            bad.append(f"{name} (Shapiro-Wilk p = {format_p(p)})" if p is not None else name)
    return f"not normal: {', '.join(bad)}" if bad else None


def format_p(p: float | None) -> str:
    """A p-value in scientific notation, never rounded to 0 (``-`` when there is none)."""
    if p is None or not np.isfinite(p):
        return "-"
    if p <= 0.0:
        return f"< {np.finfo(float).tiny:.1e}"  # underflow: smaller than any double
    return f"{p:.2e}"


# ---------------------------------------------------------------------------------------------
# summaries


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


# ---------------------------------------------------------------------------------------------
# tests


def brown_forsythe_test(samples: dict[str, list]) -> TestResult:
    """Brown-Forsythe test of equal variances (Levene's test on the absolute deviations from each
    group's median; robust to non-normal volumes) of two or more groups.

    Not run when a group has fewer than :data:`MIN_N` values or when the absolute deviations of a
    group have no spread (every group of two values; a group of equal values): the statistic's
    denominator is then zero, or zero up to rounding, and any p-value is an artefact.
    """
    names = list(samples)
    s = [_clean(samples[k]) for k in names]
    n = tuple(int(x.size) for x in s)
    name = "Brown-Forsythe"
    if len(s) < 2:
        return TestResult(name, n, not_run="fewer than two groups")
    reasons = [r] if (r := _too_few(names, s)) else []
    # groups of fewer than 2 values are too few; of 2 or more, degenerate without spread
    dev = [np.abs(x - np.median(x)) if x.size >= 2 else None for x in s]
    flat = [
        k for k, d in zip(names, dev, strict=True) if d is not None and _zero_spread(d, _scale(*s))
    ]
    if flat:
        reasons.append(
            f"degenerate: |value - median| has no spread within {', '.join(flat)} "
            "(statistic infinite)"
        )
    if reasons:
        return TestResult(name, n, not_run="; ".join(reasons))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = stats.levene(*s, center="median")
    return TestResult(name, n, p=_p(r.pvalue), statistic=float(r.statistic))


def f_variance_test(a, b, names: tuple[str, str] = ("a", "b")) -> TestResult:
    """Two-sided F test of equal variances of two independent normal samples.

    Not run with fewer than :data:`MIN_N` values in a group, with no spread in a group, or when
    Shapiro-Wilk rejects normality of a group (the F test is not robust to non-normal data: use
    :func:`brown_forsythe_test`).
    """
    s = [_clean(a), _clean(b)]
    n = tuple(int(x.size) for x in s)
    name = "F test"
    if reason := _too_few(names, s):
        return TestResult(name, n, not_run=reason)
    flat = [k for k, x in zip(names, s, strict=True) if _zero_spread(x, _scale(*s))]
    if flat:
        return TestResult(name, n, not_run=f"degenerate: no spread within {', '.join(flat)}")
    if reason := _not_normal(names, s):
        return TestResult(name, n, not_run=f"{reason} (the F test needs normal samples)")
    f = s[0].var(ddof=1) / s[1].var(ddof=1)
    dfa, dfb = n[0] - 1, n[1] - 1
    # the upper tail from sf, not 1 - cdf: for a large ratio 1 - cdf rounds to 0
    tail = min(stats.f.cdf(f, dfa, dfb), stats.f.sf(f, dfa, dfb))
    return TestResult(name, n, p=_p(min(1.0, 2.0 * tail)), statistic=float(f))


def _pairs(a, b) -> tuple[np.ndarray, np.ndarray]:
    x, y = _units(a).ravel(), _units(b).ravel()
    if x.size != y.size:
        raise ValueError(f"paired samples differ in length: {x.size} and {y.size}")
    keep = np.isfinite(x) & np.isfinite(y)
    return x[keep], y[keep]


def _rank_ties(x: np.ndarray) -> int:
    _, counts = np.unique(x, return_counts=True)
    return int(counts[counts > 1].sum())


def paired_location_test(a, b) -> TestResult:
    """Test of a zero mean (or pseudo-median) of the paired differences a - b, pairs with a
    missing value dropped.

    The paired t-test where the differences look normal (Shapiro-Wilk not rejected) or there are
    at least :data:`LARGE_N` pairs; the Wilcoxon signed-rank test otherwise. Not run with fewer
    than :data:`MIN_N` pairs, when the differences have no spread (t is infinite), or when the
    Wilcoxon test's smallest possible p-value exceeds :data:`ALPHA` (fewer than 6 non-zero
    differences).
    """
    x, y = _pairs(a, b)
    d = x - y
    n = (int(d.size),)
    if d.size < MIN_N:
        return TestResult(
            "paired t",
            n,
            not_run=f"too few pairs ({d.size}; needs {MIN_N})",
        )
    if _zero_spread(d, _scale(x, y)):
        return TestResult(
            "paired t", n, not_run="degenerate: the paired differences have no spread"
        )
    normal, p_sw = normality(d)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if normal or d.size >= LARGE_N:
            r = stats.ttest_rel(x, y)
            why = (
                f"differences normal (Shapiro-Wilk p = {format_p(p_sw)})"
                if normal
                else f"{d.size} pairs (central limit theorem)"
            )
            return TestResult(
                "paired t", n, p=_p(r.pvalue), statistic=float(r.statistic), notes=(why,)
            )
        notes = [
            "differences not normal "
            f"(Shapiro-Wilk p = {format_p(p_sw)}): Wilcoxon signed-rank instead of t"
        ]
        nz = d[np.abs(d) > ZERO_SPREAD_RTOL * _scale(x, y)]
        if 2.0 / 2.0**nz.size > ALPHA:
            return TestResult(
                "Wilcoxon signed-rank",
                n,
                not_run=f"{nz.size} non-zero differences: its smallest p-value, "
                f"{2.0 / 2.0**nz.size:.3g}, cannot reach {ALPHA}",
                notes=tuple(notes),
            )
        if nz.size < d.size:
            notes.append(f"{d.size - nz.size} zero differences dropped")
        if ties := _rank_ties(np.abs(nz)):
            notes.append(f"{ties} tied |differences|: normal approximation")
        r = stats.wilcoxon(nz)
        return TestResult(
            "Wilcoxon signed-rank",
            n,
            p=_p(r.pvalue),
            statistic=float(r.statistic),
            notes=tuple(notes),
        )


def independent_location_test(a, b, names: tuple[str, str] = ("a", "b")) -> TestResult:
    """Two-sided test of equal location of two independent samples.

    Welch's t-test where both samples look normal or each has at least :data:`LARGE_N` values;
    Mann-Whitney U otherwise. Not run with fewer than :data:`MIN_N` values in a group, with no
    spread in either group, or when Mann-Whitney's smallest p-value exceeds :data:`ALPHA`.
    """
    s = [_clean(a), _clean(b)]
    n = tuple(int(x.size) for x in s)
    if reason := _too_few(names, s):
        return TestResult("Welch t", n, not_run=reason)
    if all(_zero_spread(x, _scale(*s)) for x in s):
        return TestResult("Welch t", n, not_run="degenerate: no spread in either group")
    not_normal = _not_normal(names, s)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if not not_normal or min(n) >= LARGE_N:
            r = stats.ttest_ind(s[0], s[1], equal_var=False)
            why = (
                "both normal (Shapiro-Wilk)"
                if not not_normal
                else f"{not_normal}, but at least {LARGE_N} values each"
            )
            return TestResult(
                "Welch t", n, p=_p(r.pvalue), statistic=float(r.statistic), notes=(why,)
            )
        notes = [f"{not_normal}: Mann-Whitney U instead of Welch t"]
        smallest = 2.0 / math.comb(n[0] + n[1], n[0])
        if smallest > ALPHA:
            return TestResult(
                "Mann-Whitney U",
                n,
                not_run=f"its smallest p-value, {smallest:.3g}, cannot reach {ALPHA}",
                notes=tuple(notes),
            )
        if ties := _rank_ties(np.concatenate(s)):
            notes.append(f"{ties} tied values: normal approximation with tie correction")
        r = stats.mannwhitneyu(s[0], s[1], alternative="two-sided")
        return TestResult(
            "Mann-Whitney U", n, p=_p(r.pvalue), statistic=float(r.statistic), notes=tuple(notes)
        )


# ---------------------------------------------------------------------------------------------
# effect sizes and intervals


def sd_ratio_f_interval(a, b, confidence: float = CONFIDENCE) -> tuple[float, float, float]:
    """SD ratio sd(a) / sd(b) of two independent normal samples and its interval from the F
    distribution: s_a^2 / s_b^2 / (sigma_a^2 / sigma_b^2) ~ F(n_a - 1, n_b - 1).

    Returns (ratio, low, high).
    """
    a, b = _clean(a), _clean(b)
    dfa, dfb = a.size - 1, b.size - 1
    f = a.var(ddof=1) / b.var(ddof=1)
    q = (1.0 - confidence) / 2.0
    low = f / stats.f.ppf(1.0 - q, dfa, dfb)
    high = f / stats.f.ppf(q, dfa, dfb)
    return float(np.sqrt(f)), float(np.sqrt(low)), float(np.sqrt(high))


def _gather(values: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """values (units, repeats) at unit indices idx (..., n) -> (..., n * repeats)."""
    idx = np.asarray(idx).astype(np.intp)
    g = values[idx]
    return g.reshape(*idx.shape[:-1], -1)


def _nanstd(x: np.ndarray) -> np.ndarray:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return np.nanstd(x, axis=-1, ddof=1)


def _nanmean(x: np.ndarray) -> np.ndarray:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return np.nanmean(x, axis=-1)


def bootstrap_effect(
    name: str,
    statistic,
    groups: tuple[np.ndarray, ...],
    *,
    null: float,
    seed: int,
    unit: str = "units",
    p_value: bool = False,
    n_resamples: int = N_RESAMPLES,
    confidence: float = CONFIDENCE,
) -> Effect:
    """BCa bootstrap interval of ``statistic(*groups_at_indices)`` resampling units.

    Args:
        name: the effect's name.
        statistic: a function of one index array per group (shape (..., n_g), vectorized over
            the leading axes) giving the effect (shape (...)).
        groups: one array of shape (units, repeats) per independently resampled group (a paired
            design is one group whose units carry every setting's values).
        null: the effect's value of no effect.
        seed: of the resampling (the interval is reproducible).
        unit: what a unit is, for the method text ("placements", "operators").
        p_value: also give the bootstrap p-value of ``null`` (2 x the smaller share of resampled
            effects on either side of it).
    Returns:
        The :class:`Effect`; not computed with fewer than :data:`MIN_N` units in a group, or
        when the statistic is undefined or constant over the resamples.
    """
    n = tuple(int(g.shape[0]) for g in groups)
    if min(n) < MIN_N:
        return Effect(
            name,
            null,
            n,
            not_computed=f"too few {unit} ({', '.join(map(str, n))}; needs {MIN_N})",
        )
    full = tuple(np.arange(k) for k in n)
    with np.errstate(all="ignore"):
        estimate = float(statistic(*full))
    if not np.isfinite(estimate):
        return Effect(name, null, n, not_computed="undefined on the data (no spread, or missing)")
    rng = np.random.default_rng(seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = stats.bootstrap(
            full,
            lambda *idx, axis=-1: statistic(*idx),
            n_resamples=n_resamples,
            vectorized=True,
            paired=False,
            confidence_level=confidence,
            method="BCa",
            rng=rng,
        )
    dist = np.asarray(r.bootstrap_distribution, dtype=float)
    low, high = float(r.confidence_interval.low), float(r.confidence_interval.high)
    if not (np.all(np.isfinite(dist)) and np.isfinite(low) and np.isfinite(high)):
        return Effect(
            name,
            null,
            n,
            estimate,
            not_computed="the bootstrap distribution is undefined or degenerate",
        )
    notes = ()
    if min(n) < MIN_UNITS_RELIABLE:
        notes = (f"fewer than {MIN_UNITS_RELIABLE} {unit}: the interval undercovers (approximate)",)
    p = None
    if p_value:
        p = float(min(1.0, 2.0 * min(np.mean(dist <= null), np.mean(dist >= null))))
        p = max(p, 1.0 / (n_resamples + 1))  # the resolution of the resampling
    return Effect(
        name,
        null,
        n,
        estimate,
        low,
        high,
        method=f"BCa bootstrap, {n_resamples} resamples of {unit}, seed {seed}",
        p=p,
        notes=notes,
    )


def sd_ratio(
    a, b, *, name: str, seed: int, paired: bool, unit: str = "units", f_if_normal: bool = True
) -> Effect:
    """SD ratio sd(a) / sd(b) (ddof 1 over all values present) with its interval.

    Args:
        a, b: values per unit, shape (units,) or (units, repeats); paired: the same units
            (placements) in both, resampled together.
        paired: whether a and b come from the same units.
        f_if_normal: for independent samples that both look normal, the exact interval from the
            F distribution (:func:`sd_ratio_f_interval`) instead of the bootstrap.
    """
    xa, xb = _units(a), _units(b)
    if paired:
        if xa.shape[0] != xb.shape[0]:
            raise ValueError("paired samples need the same units")
        return bootstrap_effect(
            name,
            lambda i: _nanstd(_gather(xa, i)) / _nanstd(_gather(xb, i)),
            (xa,),
            null=1.0,
            seed=seed,
            unit=unit,
        )
    ca, cb = _clean(xa), _clean(xb)
    if (
        f_if_normal
        and min(ca.size, cb.size) >= MIN_N
        and xa.shape[1] == xb.shape[1] == 1
        and normality(ca)[0]
        and normality(cb)[0]
    ):
        r, lo, hi = sd_ratio_f_interval(ca, cb)
        return Effect(
            name,
            1.0,
            (int(ca.size), int(cb.size)),
            r,
            lo,
            hi,
            method="F distribution (independent normal samples)",
        )
    return bootstrap_effect(
        name,
        lambda i, j: _nanstd(_gather(xa, i)) / _nanstd(_gather(xb, j)),
        (xa, xb),
        null=1.0,
        seed=seed,
        unit=unit,
    )


def mean_difference(a, b, *, name: str, seed: int, paired: bool, unit: str = "units") -> Effect:
    """Mean of a minus mean of b with a bootstrap interval.

    Paired (the same units): the mean of the differences of the pairs where both values are
    present, units resampled. Independent: mean(a) - mean(b), each group's units resampled.
    """
    xa, xb = _units(a), _units(b)
    if paired:
        if xa.shape != xb.shape:
            raise ValueError("paired samples need the same shape")
        d = xa - xb  # NaN where either is missing
        keep = np.isfinite(d).any(axis=1)
        d = d[keep]
        return bootstrap_effect(
            name,
            lambda i: _nanmean(_gather(d, i)),
            (d,),
            null=0.0,
            seed=seed,
            unit=unit,
        )
    return bootstrap_effect(
        name,
        lambda i, j: _nanmean(_gather(xa, i)) - _nanmean(_gather(xb, j)),
        (xa, xb),
        null=0.0,
        seed=seed,
        unit=unit,
    )


# ---------------------------------------------------------------------------------------------
# multiple comparisons and decisions


def holm(pvalues: dict[str, float | None]) -> dict[str, float | None]:
    """Holm's step-down adjusted p-values of a family of tests.

    The m tests that ran (p not None) sorted by p: p_adj(i) = max_{j <= i} min(1, (m - j + 1)
    p(j)). Rejecting where p_adj < alpha controls the family-wise error rate at alpha whatever
    the dependence between the tests. Tests that did not run (None) stay None and are not
    counted in m.
    """
    ran = sorted((p, k) for k, p in pvalues.items() if p is not None)
    m = len(ran)
    out: dict[str, float | None] = {k: None for k in pvalues}
    running = 0.0
    for j, (p, k) in enumerate(ran):
        running = max(running, min(1.0, (m - j) * p))
        out[k] = running
    return out


def decide(
    p_adjusted: float | None,
    effect: dict | Effect,
    claim: str,
    *,
    not_run: str | None = None,
    alpha: float = ALPHA,
) -> tuple[str, str]:
    """Whether a claimed direction of an effect is shown.

    Args:
        p_adjusted: the Holm-adjusted p-value of the claim's test (None: not run).
        effect: the effect (an :class:`Effect` or its dict) with its interval.
        claim: "less" (the effect is below its null: a ratio < 1, a difference < 0) or
            "greater".
        not_run: why the test did not run, for the reason.
    Returns:
        (verdict, why): :data:`HOLDS` when the adjusted p is below ``alpha`` and the interval
        lies on the claimed side of the null; :data:`DOES_NOT_HOLD` when both show the opposite
        direction; :data:`NOT_SHOWN` otherwise, with the reason.
    """
    e = effect.to_dict() if isinstance(effect, Effect) else effect
    if claim not in ("less", "greater"):
        raise ValueError(f"claim must be 'less' or 'greater', got {claim!r}")
    if p_adjusted is None:
        return NOT_SHOWN, f"test not run: {not_run or 'no p-value'}"
    if e.get("estimate") is None or e.get("low") is None:
        return NOT_SHOWN, f"no interval: {e.get('not_computed') or 'not computed'}"
    null, lo, hi = e["null"], e["low"], e["high"]
    below, above = hi < null, lo > null
    interval = f"{CONFIDENCE:.0%} interval [{lo:.3g}, {hi:.3g}]"
    if p_adjusted >= alpha:
        return NOT_SHOWN, f"Holm p = {format_p(p_adjusted)} >= {alpha}; {interval}"
    if (claim == "less" and below) or (claim == "greater" and above):
        return HOLDS, f"Holm p = {format_p(p_adjusted)}; {interval} excludes {null:g}"
    if (claim == "less" and above) or (claim == "greater" and below):
        return DOES_NOT_HOLD, (
            f"the opposite is shown: Holm p = {format_p(p_adjusted)}; {interval} excludes {null:g}"
        )
    return NOT_SHOWN, f"Holm p = {format_p(p_adjusted)} but the {interval} contains {null:g}"


def combine(verdicts: list[tuple[str, str]]) -> tuple[str, str]:
    """A claim made of several (all must hold): holds if all hold, does not hold if one does
    not, not shown otherwise; the reason lists the parts' reasons."""
    kinds = [v for v, _ in verdicts]
    why = "; ".join(f"[{v}] {w}" for v, w in verdicts)
    if all(k == HOLDS for k in kinds):
        return HOLDS, why
    if DOES_NOT_HOLD in kinds:
        return DOES_NOT_HOLD, why
    return NOT_SHOWN, why
