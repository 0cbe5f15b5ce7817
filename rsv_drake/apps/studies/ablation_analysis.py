"""The ablation's statistics (Table I): comparisons, effect sizes, the Holm family, the paper's
findings decided, and the placements each finding needs (power).

The settings are scanned from the same placements, so every comparison is paired by placement:
the SD ratios and mean-|error| differences have BCa bootstrap intervals that resample placements
(all settings of a placement together). The tests, one per comparison and chosen before looking
at the data:

- SDs: Brown-Forsythe (robust to non-normal volumes). It treats the settings as independent
  samples; the settings of a placement are positively correlated if anything, which makes it
  conservative here.
- mean |error|: paired t-test of the per-placement differences where they look normal, else
  the Wilcoxon signed-rank test (:func:`~.statistics.paired_location_test`).
- an omnibus Brown-Forsythe over all settings.

All tests that ran form one family, Holm-corrected (:func:`~.statistics.holm`). A finding holds
when its tests' Holm p-values are below 0.05 *and* its intervals lie on the claimed side; it
does not hold when both show the opposite; otherwise it is not shown, with the reason.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rsv_drake.apps.studies import power as pw
from rsv_drake.apps.studies import statistics as st
from rsv_drake.apps.studies.jobs import derive_seed

SD_COMPARISONS = (
    ("none", "both"),
    ("shadow", "both"),
    ("centering", "both"),
    ("centering", "none"),
    ("shadow", "none"),
)
ERROR_COMPARISONS = (
    ("none", "both"),
    ("shadow", "both"),
    ("centering", "both"),
    ("centering", "none"),
)


def sd_id(a: str, b: str) -> str:
    return f"sd:{a}/{b}"


def error_id(a: str, b: str) -> str:
    return f"abs_error:{a}-{b}"


OMNIBUS_ID = "sd:all"


@dataclass(frozen=True)
class Finding:
    """A claim of the paper's Sec. IV-B and Table I, as comparisons and claimed directions."""

    name: str
    claim: str  # in words
    parts: tuple[tuple[str, str], ...]  # (comparison id, "greater" or "less" than its null)


FINDINGS = (
    Finding(
        "both_lowest_sd",
        "both corrections give the smallest SD",
        (
            (sd_id("none", "both"), "greater"),
            (sd_id("shadow", "both"), "greater"),
            (sd_id("centering", "both"), "greater"),
        ),
    ),
    Finding(
        "centering_worse_than_none_sd",
        "centering alone has a larger SD than none",
        ((sd_id("centering", "none"), "greater"),),
    ),
    Finding(
        "centering_worse_than_none_error",
        "centering alone has a larger mean |error| than none",
        ((error_id("centering", "none"), "greater"),),
    ),
    Finding(
        "shadow_better_than_none_sd",
        "shadow prevention has a smaller SD than none",
        ((sd_id("shadow", "none"), "less"),),
    ),
    Finding(
        "both_better_than_shadow_sd",
        "both corrections have a smaller SD than shadow prevention alone",
        ((sd_id("shadow", "both"), "greater"),),
    ),
)


def _arr(values) -> np.ndarray:
    return np.array([np.nan if v is None else v for v in values], dtype=float)


def _present(values) -> np.ndarray:
    a = _arr(values)
    return a[np.isfinite(a)]


def _note(effect, n, most: int, what: str) -> str | None:
    """Why a comparison has no sample size (None: it has one)."""
    if effect is None:
        return f"no pilot effect (needs 2 placements with {what})"
    if n is None:
        null = 1.0 if what == "SDs" else 0.0
        return "no effect" if np.isclose(effect, null) else f"more than {most} placements"
    return None


def comparisons(settings) -> list[tuple[str, str, str, str]]:
    """(id, kind, a, b) of the comparisons the settings allow, the omnibus first."""
    out = [(OMNIBUS_ID, "sd_all", "", "")] if len(settings) > 2 else []
    out += [(sd_id(a, b), "sd", a, b) for a, b in SD_COMPARISONS if {a, b} <= set(settings)]
    out += [
        (error_id(a, b), "abs_error", a, b) for a, b in ERROR_COMPARISONS if {a, b} <= set(settings)
    ]
    return out


def analyse(vols: dict[str, list], abs_err: dict[str, list], *, seed: int) -> dict:
    """Tests, effects, Holm-adjusted p-values and findings of the ablation.

    Args:
        vols: per setting, the thyroid volume (ml) of each placement (None where it failed),
            placements in the same order for every setting.
        abs_err: per setting, the absolute error (% of the truth) of each placement.
        seed: the run's seed (the bootstraps derive theirs from it and the comparison).
    Returns:
        ``{"alpha", "confidence", "correction", "family_size", "comparisons": [...],
        "findings": {name: {...}}}``; each comparison has id, kind, a, b, label, test
        (:class:`~.statistics.TestResult` as a dict), p_holm, effect
        (:class:`~.statistics.Effect` as a dict, None for the omnibus).
    """
    settings = list(vols)
    rows = []
    for cid, kind, a, b in comparisons(settings):
        bseed = derive_seed(seed, "bootstrap", cid)
        if kind == "sd_all":
            test = st.brown_forsythe_test(vols)
            effect = None
            label = f"equal SDs, all {len(settings)} settings"
        elif kind == "sd":
            test = st.brown_forsythe_test({a: vols[a], b: vols[b]})
            effect = st.sd_ratio(
                _arr(vols[a]),
                _arr(vols[b]),
                name=f"SD ratio {a} / {b}",
                seed=bseed,
                paired=True,
                unit="placements",
            )
            label = f"SD {a} vs {b}"
        else:
            test = st.paired_location_test(abs_err[a], abs_err[b])
            effect = st.mean_difference(
                _arr(abs_err[a]),
                _arr(abs_err[b]),
                name=f"mean |error| {a} - {b} (% points)",
                seed=bseed,
                paired=True,
                unit="placements",
            )
            label = f"mean |error| {a} vs {b}"
        rows.append(
            {
                "id": cid,
                "kind": kind,
                "a": a,
                "b": b,
                "label": label,
                "test": test.to_dict(),
                "effect": None if effect is None else effect.to_dict(),
            }
        )
    adjusted = st.holm({r["id"]: r["test"]["p"] for r in rows})
    for r in rows:
        r["p_holm"] = adjusted[r["id"]]
    by_id = {r["id"]: r for r in rows}
    return {
        "alpha": st.ALPHA,
        "confidence": st.CONFIDENCE,
        "correction": "Holm, over every test that ran",
        "family_size": sum(p is not None for p in adjusted.values()),
        "family_planned": len(rows),
        "comparisons": rows,
        "findings": decide_findings(by_id),
    }


def decide_findings(by_id: dict[str, dict]) -> dict:
    """Each finding whose comparisons exist: verdict, why, and the comparisons it rests on."""
    out = {}
    for f in FINDINGS:
        if not all(cid in by_id for cid, _ in f.parts):
            continue
        parts = [
            st.decide(
                by_id[cid]["p_holm"],
                by_id[cid]["effect"],
                direction,
                not_run=by_id[cid]["test"]["not_run"],
            )
            for cid, direction in f.parts
        ]
        verdict, why = parts[0] if len(parts) == 1 else st.combine(parts)
        out[f.name] = {
            "claim": f.claim,
            "verdict": verdict,
            "why": why,
            "comparisons": [cid for cid, _ in f.parts],
        }
    return out


# ---------------------------------------------------------------------------------------------
# the paper's effects and power


def paper_effect(cid: str, paper_table: dict, truth_ml: float) -> float:
    """The paper's value of a comparison's effect: the SD ratio from Table I, or the mean
    |error| difference (% points) of normal volumes with Table I's means and SDs
    (:func:`~.power.folded_normal_mean`; the paper reports no |errors|)."""
    kind, pair = cid.split(":")
    if kind == "sd":
        a, b = pair.split("/")
        return paper_table[a][1] / paper_table[b][1]
    a, b = pair.split("-")

    def mae(s):
        m, sd = paper_table[s]
        return 100.0 * pw.folded_normal_mean(m - truth_ml, sd) / truth_ml

    return mae(a) - mae(b)


def plan(
    vols: dict[str, list],
    abs_err: dict[str, list],
    *,
    paper_table: dict,
    paper_truth_ml: float,
    power: float = pw.POWER,
) -> dict:
    """Placements each finding needs, at the paper's effect and at the pilot's.

    Args:
        vols, abs_err: the pilot (as for :func:`analyse`; placements with a value in some
            setting count).
        paper_table: Table I, setting -> (mean ml, SD ml).
        paper_truth_ml: the paper's ground truth (ml).
    Returns:
        ``{"alpha", "family_size", "power", "n_pilot", "rows": [...], "findings": {name: {...}}}``:
        per comparison the test, the paper's and the pilot's effect and the placements needed
        (the F test's exact power and the simulated Brown-Forsythe's for SDs, the paired t-test
        for mean |errors|); per finding the largest over its comparisons (None: never, or more
        than the search's maximum).
    """
    settings = list(vols)
    family = len(comparisons(settings))
    alpha = st.ALPHA / max(family, 1)  # Holm's first step: the smallest p must beat alpha / m
    n_pilot = int(
        sum(any(vols[s][i] is not None for s in settings) for i in range(len(vols[settings[0]])))
    )
    rows = {}
    for cid, kind, a, b in comparisons(settings):
        if kind == "sd_all":
            continue
        row = {
            "id": cid,
            "kind": kind,
            "paper_effect": paper_effect(cid, paper_table, paper_truth_ml),
        }
        if kind == "sd":
            x, y = _present(vols[a]), _present(vols[b])
            ours = (
                float(x.std(ddof=1) / y.std(ddof=1))
                if min(x.size, y.size) >= 2 and y.std() > 0
                else None
            )
            row.update(test="Brown-Forsythe (F test)", pilot_effect=ours, null=1.0)
            for which, r in (("paper", row["paper_effect"]), ("pilot", ours)):
                row[f"n_{which}_f"] = None if r is None else pw.n_for_sd_ratio(r, alpha, power)
                row[f"n_{which}_bf"] = (
                    None if r is None else pw.n_for_brown_forsythe(r, alpha, power)
                )
                row[f"note_{which}"] = _note(r, row[f"n_{which}_bf"], pw.N_MAX_SIMULATED, "SDs")
        else:
            xa, xb = _arr(abs_err[a]), _arr(abs_err[b])
            d = (xa - xb)[np.isfinite(xa) & np.isfinite(xb)]
            sd_d = float(d.std(ddof=1)) if d.size >= 2 else None
            ours = float(d.mean()) if d.size else None
            row.update(test="paired t", pilot_effect=ours, null=0.0, pilot_sd_diff=sd_d)
            for which, delta in (("paper", row["paper_effect"]), ("pilot", ours)):
                n = None
                if delta is not None and sd_d:
                    n = pw.n_for_paired_t(delta, sd_d, alpha, power)
                row[f"n_{which}_f"] = n
                row[f"n_{which}_bf"] = None
                row[f"note_{which}"] = (
                    "needs the pilot's SD of the paired differences (2 placements or more)"
                    if not sd_d
                    else _note(delta, n, pw.N_MAX, "|errors|")
                )
        rows[cid] = row
    findings = {}
    for f in FINDINGS:
        if not all(cid in rows for cid, _ in f.parts):
            continue
        entry = {}
        for which in ("paper", "pilot"):
            ns, notes = [], []
            for cid, direction in f.parts:
                r = rows[cid]
                e = r[f"{which}_effect"]
                key = f"n_{which}_bf" if r["kind"] == "sd" else f"n_{which}_f"
                if r[f"note_{which}"]:
                    notes.append(f"{cid}: {r[f'note_{which}']}")
                    ns.append(None)
                elif (direction == "greater") != (e > r["null"]):
                    notes.append(f"{cid}: the {which}'s effect {e:.3g} points the other way")
                    ns.append(None)
                else:
                    ns.append(r[key])
            entry[f"n_{which}"] = None if None in ns else max(ns)
            entry[f"why_{which}"] = "; ".join(notes)
        findings[f.name] = entry
    return {
        "alpha": alpha,
        "family_size": family,
        "power": power,
        "n_pilot": n_pilot,
        "rows": list(rows.values()),
        "findings": findings,
    }


# ---------------------------------------------------------------------------------------------
# report blocks


def paper_texts(paper_table: dict, paper_truth_ml: float, settings) -> dict[str, str]:
    """Per finding, the paper's Table I figures it rests on."""
    out = {}
    for f in FINDINGS:
        parts = []
        for cid, _ in f.parts:
            kind, pair = cid.split(":")
            if kind == "sd":
                a, b = pair.split("/")
                if not {a, b} <= set(settings):
                    break
                parts.append(
                    f"SD {a} {paper_table[a][1]:.2f} vs {b} {paper_table[b][1]:.2f} ml "
                    f"(ratio {paper_effect(cid, paper_table, paper_truth_ml):.2f})"
                )
            else:
                a, b = pair.split("-")
                if not {a, b} <= set(settings):
                    break
                parts.append(
                    f"means {a} {paper_table[a][0]:.2f}, {b} {paper_table[b][0]:.2f} ml; mean "
                    f"|error| not reported (~{paper_effect(cid, paper_table, paper_truth_ml):.2f} "
                    "% points if normal)"
                )
        else:
            out[f.name] = "; ".join(parts) + "; no test"
    return out


def our_texts(analysis: dict, findings: dict) -> dict[str, str]:
    """Per finding, our effects (with intervals) it rests on."""
    from rsv_drake.apps.studies.report import interval_text

    by_id = {c["id"]: c for c in analysis["comparisons"]}
    return {
        name: "; ".join(
            f"{by_id[cid]['effect']['name']} {interval_text(by_id[cid]['effect'])}"
            for cid in f["comparisons"]
        )
        for name, f in findings.items()
    }


def power_blocks(p: dict, *, heading: bool = True) -> list:
    """The power section: placements each finding needs, at the paper's and the pilot's
    effects, with the formulas used; none without comparisons (one setting)."""
    if not p["rows"]:
        return []
    rows = []
    for r in p["rows"]:
        sd = r["kind"] == "sd"

        def ns(which, r=r, sd=sd):
            if r[f"note_{which}"] and (r[f"{which}_effect"] is None or not sd):
                return r[f"note_{which}"]
            f = "-" if r[f"n_{which}_f"] is None else str(r[f"n_{which}_f"])
            if not sd:
                return f
            bf = r[f"note_{which}"] or str(r[f"n_{which}_bf"])
            return f"{f} / {bf}"

        rows.append(
            [
                r["id"],
                r["test"],
                f"{r['paper_effect']:.3g}",
                ns("paper"),
                "-" if r["pilot_effect"] is None else f"{r['pilot_effect']:.3g}",
                ns("pilot"),
            ]
        )
    finding_rows = [
        [
            name,
            "-" if e["n_paper"] is None else e["n_paper"],
            "-" if e["n_pilot"] is None else e["n_pilot"],
            "; ".join(f"{who}: {e[f'why_{who}']}" for who in ("paper", "pilot") if e[f"why_{who}"])
            or "-",
        ]
        for name, e in p["findings"].items()
    ]
    text = (
        f"Placements each finding needs for power {p['power']:.0%} at level alpha / m = "
        f"{st.ALPHA} / {p['family_size']} = {p['alpha']:.3g} (the bar Holm's first step sets, so "
        "conservative), at the paper's effect (Table I) and at the pilot's: the "
        f"{p['n_pilot']} placements of this store with every setting stored. "
        "SD ratios rho, normal volumes, n per setting: the F test's exact power, power(n) = "
        "P(F(n-1, n-1) > f_(1-alpha/2) / rho^2) + P(F(n-1, n-1) < f_(alpha/2) / rho^2) "
        "(about 1 + ((z_(1-alpha/2) + z_power) / ln rho)^2), then (after /) the "
        "Brown-Forsythe test this report runs, simulated (2000 draws of normal volumes; it "
        "needs more); the findings use the latter. Mean |error| differences delta: the paired "
        "t-test, noncentral t with n - 1 degrees of freedom and noncentrality delta sqrt(n) / "
        "sigma_d, sigma_d the SD of the pilot's paired differences (the paper gives none; the "
        "paper's delta is that of normal volumes with Table I's means and SDs). Effects and "
        "sigma_d from a pilot of a few placements are very uncertain: plan again after ten."
    )
    blocks = [("h", "Power: placements needed", 2)] if heading else []
    return blocks + [
        ("p", text),
        (
            "table",
            [
                "comparison",
                "test",
                "paper effect",
                "n (F / BF) at the paper's",
                "pilot effect",
                "n (F / BF) at the pilot's",
            ],
            rows,
        ),
        (
            "table",
            ["finding", "placements (paper's effect)", "placements (pilot's)", "why"],
            finding_rows,
        ),
    ]
