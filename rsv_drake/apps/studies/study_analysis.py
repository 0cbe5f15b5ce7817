"""The user study's statistics (Table II): comparisons, effect sizes, the Holm family and the
paper's findings decided.

Each simulated operator measures with both methods several times, so the unit of the intervals
is the operator: the BCa bootstraps resample operators with all their repetitions and both
methods together (within each group when comparing groups). The tests, one per comparison:

- robotic vs conventional, per group: mean |error| by the paired test of the (operator,
  repetition) pairs (:func:`~.statistics.paired_location_test`); SD by Brown-Forsythe.
- experts vs non-experts, per method: volumes by Welch's t-test or Mann-Whitney
  (:func:`~.statistics.independent_location_test`).
- the narrowing of the expert/non-expert gap, |gap conventional| - |gap robotic|: its bootstrap
  p-value (operators resampled within each group).

The tests take an operator's repetitions as independent values, as the paper's analysis would;
where operators differ (the conventional method's personal caliper bias) that overstates the
evidence, which the operator-resampling intervals do not. A finding needs both: its Holm-adjusted
p-value below 0.05 and its interval on the claimed side.
"""

from __future__ import annotations

import numpy as np

from rsv_drake.apps.studies import statistics as st
from rsv_drake.apps.studies.jobs import derive_seed

GROUPS = ("experts", "non_experts")
GAP_ID = "gap_reduction"


def error_id(g: str) -> str:
    return f"abs_error:{g}:conventional-robotic"


def sd_id(g: str) -> str:
    return f"sd:{g}:robotic/conventional"


def gap_id(m: str) -> str:
    return f"gap:{m}"


FINDINGS = {
    # name: (claim, [(comparison id, direction)])
    **{
        f"robot_beats_conventional_{g}": (
            f"the robot's mean |error| is smaller than the conventional one ({g})",
            [(error_id(g), "greater")],
        )
        for g in GROUPS
    },
    **{
        f"robot_smaller_sd_{g}": (
            f"the robot's volumes have a smaller SD than the conventional ones ({g})",
            [(sd_id(g), "less")],
        )
        for g in GROUPS
    },
    "robot_removes_expert_gap": (
        "the robot narrows the expert/non-expert gap in mean volume (|gap conventional| - "
        "|gap robotic| > 0; 'marginal' would need an equivalence margin the paper does not give)",
        [(GAP_ID, "greater")],
    ),
}


def matrix(rows: list[dict], group: str, method: str, key: str, operators, reps: int):
    """(operators, repetitions) array of ``key`` (NaN where missing or failed)."""
    out = np.full((len(operators), reps), np.nan)
    pos = {o: i for i, o in enumerate(operators)}
    for r in rows:
        if r["group"] == group and r["method"] == method and r[key] is not None:
            out[pos[r["operator"]], r["repetition"]] = r[key]
    return out


def analyse(rows: list[dict], *, methods, repetitions: int, seed: int) -> dict:
    """Tests, effects, Holm-adjusted p-values and findings of the study.

    Args:
        rows: the measurements (group, operator, repetition, method, volume_ml,
            error_percent).
        methods: the methods run; repetitions: per operator and method.
        seed: the run's seed (the bootstraps derive theirs from it and the comparison).
    Returns:
        As :func:`~.ablation_analysis.analyse`.
    """
    ops = {
        g: sorted({r["operator"] for r in rows if r["group"] == g}, key=lambda o: int(o[1:]))
        for g in GROUPS
    }
    groups = [g for g in GROUPS if ops[g]]

    def vol(g, m):
        return matrix(rows, g, m, "volume_ml", ops[g], repetitions)

    def err(g, m):
        return np.abs(matrix(rows, g, m, "error_percent", ops[g], repetitions))

    out = []

    def add(cid, label, test, effect):
        out.append(
            {
                "id": cid,
                "label": label,
                "test": test.to_dict(),
                "effect": None if effect is None else effect.to_dict(),
            }
        )

    both = {"conventional", "robotic"} <= set(methods)
    if both:
        for g in groups:
            c, r = err(g, "conventional"), err(g, "robotic")
            add(
                error_id(g),
                f"{g}: mean |error| conventional vs robotic",
                st.paired_location_test(c.ravel(), r.ravel()),
                st.mean_difference(
                    c,
                    r,
                    name="mean |error| conventional - robotic (% points)",
                    seed=derive_seed(seed, "bootstrap", error_id(g)),
                    paired=True,
                    unit="operators",
                ),
            )
            vc, vr = vol(g, "conventional"), vol(g, "robotic")
            add(
                sd_id(g),
                f"{g}: SD robotic vs conventional",
                st.brown_forsythe_test({"robotic": vr.ravel(), "conventional": vc.ravel()}),
                st.sd_ratio(
                    vr,
                    vc,
                    name="SD ratio robotic / conventional",
                    seed=derive_seed(seed, "bootstrap", sd_id(g)),
                    paired=True,
                    unit="operators",
                ),
            )
    if len(groups) == 2:
        for m in methods:
            e, n = vol("experts", m), vol("non_experts", m)
            add(
                gap_id(m),
                f"{m}: volumes experts vs non-experts",
                st.independent_location_test(e.ravel(), n.ravel(), ("experts", "non_experts")),
                st.mean_difference(
                    e,
                    n,
                    name="mean volume experts - non-experts (ml)",
                    seed=derive_seed(seed, "bootstrap", gap_id(m)),
                    paired=False,
                    unit="operators",
                ),
            )
        if both:
            # a unit is an operator with both methods' repetitions: [conventional | robotic]
            ue = np.hstack([vol("experts", "conventional"), vol("experts", "robotic")])
            un = np.hstack([vol("non_experts", "conventional"), vol("non_experts", "robotic")])
            k = repetitions

            def narrowing(i, j):
                a, b = ue[np.asarray(i, dtype=np.intp)], un[np.asarray(j, dtype=np.intp)]
                with np.errstate(all="ignore"):
                    gc = _mean2(a[..., :k]) - _mean2(b[..., :k])
                    gr = _mean2(a[..., k:]) - _mean2(b[..., k:])
                return np.abs(gc) - np.abs(gr)

            eff = st.bootstrap_effect(
                "|gap conventional| - |gap robotic| (ml)",
                narrowing,
                (ue, un),
                null=0.0,
                seed=derive_seed(seed, "bootstrap", GAP_ID),
                unit="operators",
                p_value=True,
            )
            test = st.TestResult(
                "bootstrap",
                eff.n,
                p=eff.p,
                not_run=eff.not_computed,
                notes=("p: twice the share of resampled narrowings on the far side of 0",),
            )
            add(GAP_ID, "narrowing of the expert/non-expert gap", test, eff)
    adjusted = st.holm({c["id"]: c["test"]["p"] for c in out})
    for c in out:
        c["p_holm"] = adjusted[c["id"]]
    by_id = {c["id"]: c for c in out}
    findings = {}
    for name, (claim, parts) in FINDINGS.items():
        if not all(cid in by_id for cid, _ in parts):
            continue
        ((cid, direction),) = parts
        c = by_id[cid]
        verdict, why = st.decide(c["p_holm"], c["effect"], direction, not_run=c["test"]["not_run"])
        findings[name] = {"claim": claim, "verdict": verdict, "why": why, "comparisons": [cid]}
    return {
        "alpha": st.ALPHA,
        "confidence": st.CONFIDENCE,
        "correction": "Holm, over every test that ran",
        "family_size": sum(p is not None for p in adjusted.values()),
        "family_planned": len(out),
        "comparisons": out,
        "findings": findings,
    }


def _mean2(x: np.ndarray) -> np.ndarray:
    """Mean over the last two axes (units, repetitions), NaN ignored."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return np.nanmean(x.reshape(*x.shape[:-2], -1), axis=-1)


def paper_texts(paper: dict) -> dict[str, str]:
    """Per finding, the paper's Table II figures."""
    out = {}
    for g in GROUPS:
        c, r = paper[g]["conventional"], paper[g]["robotic"]
        out[f"robot_beats_conventional_{g}"] = (
            f"mean |error| {c['error']:.2f} +/- {c['error_sd']:.2f} % conventional vs "
            f"{r['error']:.2f} +/- {r['error_sd']:.2f} % robotic (improvement "
            f"{paper[g]['improvement_percent']} %); 'significant', no test named"
        )
        out[f"robot_smaller_sd_{g}"] = (
            f"SD {r['sd_ml']:.2f} robotic vs {c['sd_ml']:.2f} ml conventional (ratio "
            f"{r['sd_ml'] / c['sd_ml']:.2f}); no test"
        )
    gc = abs(
        paper["experts"]["conventional"]["mean_ml"]
        - paper["non_experts"]["conventional"]["mean_ml"]
    )
    gr = abs(paper["experts"]["robotic"]["mean_ml"] - paper["non_experts"]["robotic"]["mean_ml"])
    out["robot_removes_expert_gap"] = (
        f"gap {gc:.2f} ml conventional, {gr:.2f} ml robotic (narrowing {gc - gr:.2f} ml); "
        "'marginal', no test"
    )
    return out
