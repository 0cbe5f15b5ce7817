"""The paper's user study (Table II): conventional 2D volumetry versus the robotic scan.

Simulated operators (:mod:`~.operators`), 5 experts and 7 non-experts, each do both
methods three times on the phantom:

- conventional: per lobe, 2D frames chosen and calipers placed as the group's behaviour says
  (:mod:`~.conventional`), V = 0.48 L W D per lobe, thyroid = right + left;
- robotic: per repetition the operator places the probe on each lobe (the group's
  ``OperatorModel``), the guided scan with both corrections runs from there, and the thyroid
  volume is the union of the two lobe masks.

Each lobe measurement and lobe scan is a job (stored under ``DIR/scans/``, resumable). Output:
``study.json`` with ``summary[group][method]`` (mean_ml, sd_ml, mean_abs_error_percent, n) for
groups experts / non_experts and methods conventional / robotic, ``improvement_percent`` per group
(the paper's "mean error improvement": 100 (e_conv - e_rob) / e_conv), the tests, the
measurements; ``study.csv``; ``study.md`` (or ``.html``) with Table II next to ours; box plots.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rsv_drake.apps.studies import report as rp
from rsv_drake.apps.studies.ablation import (
    check_weights,
    execute,
    prepare_out_dir,
    require_stored,
    truth_ml,
)
from rsv_drake.apps.studies.jobs import (
    ResultStore,
    conventional_job,
    derive_seed,
    job_id,
    scan_job,
    stored_digest,
    union_job,
)
from rsv_drake.apps.studies.operators import (
    CONVENTIONAL,
    GROUP_SIZES,
    GROUPS,
    PLACEMENT,
    REPETITIONS,
    operator_model_dict,
    parameters_table,
)
from rsv_drake.apps.studies.statistics import summarize
from rsv_drake.apps.studies.study_analysis import analyse, paper_texts
from rsv_drake.errors import RsvError

METHODS = ("conventional", "robotic")
# Table II of the paper: volume mean, SD (ml); mean error and SD (%); improvement (%)
PAPER_TABLE_II = {
    "experts": {
        "conventional": {"mean_ml": 23.75, "sd_ml": 4.83, "error": 20.85, "error_sd": 16.10},
        "robotic": {"mean_ml": 32.48, "sd_ml": 0.93, "error": 8.23, "error_sd": 3.10},
        "improvement_percent": 61,
    },
    "non_experts": {
        "conventional": {"mean_ml": 18.56, "sd_ml": 4.47, "error": 38.16, "error_sd": 14.89},
        "robotic": {"mean_ml": 31.48, "sd_ml": 1.29, "error": 5.76, "error_sd": 4.30},
        "improvement_percent": 85,
    },
}
GROUP_NAMES = {"experts": "experts", "non_experts": "non-experts"}


@dataclass
class StudyOptions:
    """What ``rsv study`` takes (see its --help)."""

    out_dir: Path
    segmenter: str = "quicknat"
    phantom: str | None = None  # default: the scenario's (cirs074)
    seed: int = 0
    group_sizes: dict = field(default_factory=lambda: dict(GROUP_SIZES))
    repetitions: int = REPETITIONS
    methods: tuple[str, ...] = METHODS
    max_sim_time_s: float = 240.0
    guidance: dict = field(default_factory=dict)
    weights: str | None = None
    executor: str = "local"
    workers: int | None = None
    address: str | None = None
    report_format: str = "md"
    progress: bool = True


def _operators(options: StudyOptions):
    """(group, operator label, index) for every simulated operator."""
    for group in GROUPS:
        for o in range(int(options.group_sizes.get(group, 0))):
            yield group, f"{'E' if group == 'experts' else 'N'}{o + 1}", o


def personal_bias_mm(seed: int, group: str, index: int) -> float:
    """An operator's own caliper bias (mm), drawn once from the group's between-operator SD."""
    sd = CONVENTIONAL[group].caliper_bias_between_sd_mm
    return float(
        np.random.default_rng(derive_seed(seed, "caliper-bias", group, index)).normal(0, sd)
    )


def study_jobs(options: StudyOptions, phantom: str) -> tuple[list[dict], list[dict]]:
    """(lobe jobs: conventional measurements and robotic scans, union jobs)."""
    jobs, unions = [], []
    for group, label, o in _operators(options):
        bias = personal_bias_mm(options.seed, group, o)
        for rep in range(options.repetitions):
            tags = {"group": group, "operator": label, "repetition": rep}
            if "conventional" in options.methods:
                for side in ("right", "left"):
                    jobs.append(
                        conventional_job(
                            name=f"{label}-r{rep}-{side}",
                            side=side,
                            behaviour=CONVENTIONAL[group].to_dict(),
                            seed=derive_seed(options.seed, "conventional", group, o, rep, side),
                            personal_bias_mm=bias,
                            phantom=phantom,
                            tags={**tags, "method": "conventional"},
                        )
                    )
            if "robotic" in options.methods:
                seed = derive_seed(options.seed, "robotic", group, o, rep)
                ids = []
                for side in ("right", "left"):
                    job = scan_job(
                        name=f"{label}-r{rep}-{side}",
                        side=side,
                        corrections="both",
                        seed=seed,
                        segmenter=options.segmenter,
                        phantom=phantom,
                        operator=operator_model_dict(PLACEMENT[group]),
                        guidance=options.guidance,
                        max_sim_time_s=options.max_sim_time_s,
                        weights=options.weights,
                        tags={**tags, "method": "robotic"},
                    )
                    jobs.append(job)
                    ids.append(job_id(job))
                unions.append(
                    union_job(
                        name=f"{label}-r{rep}",
                        scans=ids,
                        directory=str(Path(options.out_dir).resolve()),
                        tags={**tags, "method": "robotic"},
                    )
                )
    return jobs, unions


def _check(options: StudyOptions) -> None:
    if options.repetitions < 1:
        raise RsvError(f"--repetitions must be at least 1, got {options.repetitions}")
    if any(int(n) < 0 for n in options.group_sizes.values()) or not any(
        int(n) > 0 for n in options.group_sizes.values()
    ):
        raise RsvError("--experts and --non-experts must be >= 0 and not both 0")
    if not options.methods or not set(options.methods) <= set(METHODS):
        raise RsvError(f"--methods must be among {', '.join(METHODS)}")
    if options.report_format not in ("md", "html"):
        raise RsvError(f"--format must be md or html, got {options.report_format!r}")


def run_study(options: StudyOptions) -> dict:
    """Run (or resume) the study and write its report; returns the ``study.json`` data."""
    _check(options)
    if "robotic" in options.methods:
        check_weights(options.segmenter, options.weights)
    truth, phantom = truth_ml(options.phantom, ("right", "left"))
    out = prepare_out_dir(options.out_dir)
    jobs, unions = study_jobs(options, phantom)
    run = execute(options, jobs, unions, label="study lobe jobs", noun="jobs")
    data = collect(options, jobs, unions, truth, phantom)
    data["run"] = run
    write_outputs(data, out, options.report_format)
    return data


def report_study(options: StudyOptions) -> dict:
    """Rebuild the report from the results stored in ``options.out_dir``, running no job
    (``rsv study --report-only``); the options must be those of the run that filled it."""
    _check(options)
    truth, phantom = truth_ml(options.phantom, ("right", "left"))
    jobs, unions = study_jobs(options, phantom)
    require_stored(options.out_dir, jobs)
    data = collect(options, jobs, unions, truth, phantom)
    write_outputs(data, Path(options.out_dir), options.report_format)
    return data


def collect(options, jobs, unions, truth: float, phantom: str) -> dict:
    """Per-thyroid measurements, summary, improvement, tests."""
    store = ResultStore(options.out_dir)
    conv = {}
    for j in jobs:
        if j["kind"] == "conventional":
            t = j["tags"]
            conv.setdefault((t["group"], t["operator"], t["repetition"]), {})[j["side"]] = (
                store.result(job_id(j))
            )
    rows = []
    for (group, op, rep), lobes in conv.items():
        ok = all(r and r["status"] == "ok" for r in lobes.values()) and len(lobes) == 2
        row = {
            "group": group,
            "operator": op,
            "repetition": rep,
            "method": "conventional",
            "volume_ml": sum(r["volume_ml"] for r in lobes.values()) if ok else None,
        }
        for side, r in lobes.items():
            if r:
                row[f"{side}_ml"] = r["volume_ml"]
                row[f"{side}_lwd_mm"] = " x ".join(
                    f"{r[k]:.1f}" for k in ("length_mm", "width_mm", "depth_mm")
                )
                row[f"{side}_length_truncated"] = r["length_truncated"]
        rows.append(row)
    for u in unions:
        t = u["tags"]
        r = store.result(job_id(u))
        vol = r["volume_ml"] if r and r["status"] == "ok" else None
        row = {
            "group": t["group"],
            "operator": t["operator"],
            "repetition": t["repetition"],
            "method": "robotic",
            "volume_ml": vol,
        }
        if r and r["status"] == "ok":
            row["right_ml"], row["left_ml"] = r["lobe_volumes_ml"]
        rows.append(row)
    for row in rows:
        v = row["volume_ml"]
        row["error_percent"] = None if v is None else 100.0 * (v / truth - 1.0)
        row["ground_truth_ml"] = truth
    groups = [g for g in GROUPS if options.group_sizes.get(g, 0) > 0]

    def values(g, m, key="volume_ml"):
        return [r[key] for r in rows if r["group"] == g and r["method"] == m]

    summary = {g: {m: summarize(values(g, m), truth) for m in options.methods} for g in groups}
    improvement = {}
    for g in groups:
        try:
            ec = summary[g]["conventional"]["mean_abs_error_percent"]
            er = summary[g]["robotic"]["mean_abs_error_percent"]
            improvement[g] = None if ec is None or er is None or ec == 0 else 100 * (ec - er) / ec
        except KeyError:
            improvement[g] = None

    analysis = analyse(
        rows, methods=options.methods, repetitions=options.repetitions, seed=options.seed
    )
    gaps = {}
    for m in options.methods:
        a = summary.get("experts", {}).get(m, {}).get("mean_ml")
        b = summary.get("non_experts", {}).get(m, {}).get("mean_ml")
        gaps[m] = None if a is None or b is None else abs(a - b)
    return {
        "study": "user study",
        "phantom": phantom,
        "segmenter": options.segmenter,
        "seed": options.seed,
        "group_sizes": {g: int(options.group_sizes.get(g, 0)) for g in GROUPS},
        "repetitions": options.repetitions,
        "methods": list(options.methods),
        "ground_truth_ml": truth,
        "summary": summary,
        "improvement_percent": improvement,
        "expert_gap_ml": gaps,
        "findings": analysis.pop("findings"),
        "tests": analysis,
        "operator_parameters": parameters_table(),
        "paper": {"table_ii": PAPER_TABLE_II, "ground_truth_ml": 30.01},
        "measurements": rows,
        **stored_digest(store, jobs),
    }


def write_outputs(data: dict, out: Path, report_format: str = "md") -> dict[str, Path]:
    out = Path(out)
    paths = {
        "json": rp.write_json(data, out / "study.json"),
        "csv": rp.write_csv(data["measurements"], out / "study.csv"),
    }
    rows = data["measurements"]
    groups = {}
    for g in data["summary"]:
        for m in data["methods"]:
            groups[f"{GROUP_NAMES[g]}\n{m}"] = [
                r["volume_ml"] for r in rows if r["group"] == g and r["method"] == m
            ]
    paths["volumes_png"] = rp.box_plot(
        groups,
        out / "study_volumes.png",
        ylabel="thyroid volume (ml)",
        title=f"Conventional 2D vs robotic volumetry: {data['phantom']}",
        truth=data["ground_truth_ml"],
    )
    paths["report"] = rp.write_report(
        report_blocks(data, paths), out / f"study.{report_format}", "User study"
    )
    return paths


def _our_texts(analysis: dict, findings: dict) -> dict[str, str]:
    by_id = {c["id"]: c for c in analysis["comparisons"]}
    return {
        name: "; ".join(
            f"{by_id[c]['effect']['name']} {rp.interval_text(by_id[c]['effect'])}"
            for c in f["comparisons"]
        )
        for name, f in findings.items()
    }


def report_blocks(data: dict, paths: dict) -> list:
    s, gts = data["summary"], data["ground_truth_ml"]
    groups = list(s)
    header = [
        "",
        *(f"{GROUP_NAMES[g]} (ours)" for g in groups),
        *(f"{GROUP_NAMES[g]} (paper)" for g in groups),
    ]

    def vol(g, m):
        e = s[g].get(m)
        if not e or e["mean_ml"] is None:
            return "-"
        return f"{e['mean_ml']:.2f} +/- {e['sd_ml']:.2f} (n={e['n']})"

    def err(g, m):
        e = s[g].get(m)
        if not e or e["mean_abs_error_percent"] is None:
            return "-"
        return f"{e['mean_abs_error_percent']:.2f} +/- {e['sd_abs_error_percent']:.2f}"

    def pv(g, m):
        p = PAPER_TABLE_II[g][m]
        return f"{p['mean_ml']:.2f} +/- {p['sd_ml']:.2f}"

    def pe(g, m):
        p = PAPER_TABLE_II[g][m]
        return f"{p['error']:.2f} +/- {p['error_sd']:.2f}"

    table = []
    for m in data["methods"]:
        table.append([f"{m} (ml)", *(vol(g, m) for g in groups), *(pv(g, m) for g in groups)])
    table.append(["ground truth (ml)", *(f"{gts:.2f}" for _ in groups), *("30.01" for _ in groups)])
    for m in data["methods"]:
        table.append(
            [f"mean abs error, {m} (%)", *(err(g, m) for g in groups), *(pe(g, m) for g in groups)]
        )
    table.append(
        [
            "mean error improvement with the robot (%)",
            *(rp.fmt(data["improvement_percent"].get(g), 0) for g in groups),
            *(str(PAPER_TABLE_II[g]["improvement_percent"]) for g in groups),
        ]
    )
    params = [
        [r["method"], r["parameter"], r["experts"], r["non_experts"]]
        for r in data["operator_parameters"]
    ]
    sizes = data["group_sizes"]
    blocks = [
        ("h", "Conventional 2D versus robotic volumetry (Table II)", 1),
        (
            "p",
            f"Phantom {data['phantom']}, segmenter {data['segmenter']}; "
            f"{sizes['experts']} experts and {sizes['non_experts']} non-experts (simulated), "
            f"{data['repetitions']} repetitions of each method. Volume: mean +/- SD (ml).",
        ),
        ("table", header, table),
        *rp.comparison_blocks(data["tests"]),
        (
            "p",
            "The tests take an operator's repetitions as independent values, as the paper's "
            "analysis would; where operators differ (the conventional method's personal caliper "
            "bias) that overstates the evidence, which the intervals, resampling operators, do "
            "not.",
        ),
        *rp.findings_blocks(
            data["findings"],
            paper_texts(PAPER_TABLE_II),
            _our_texts(data["tests"], data["findings"]),
        ),
        ("h", "Operator models (assumptions; rsv_drake/apps/studies/operators.py)", 2),
        ("table", ["method", "parameter", "experts", "non-experts"], params),
    ]
    blocks += rp.run_blocks(
        data, lambda r: f"{r['jobs_run']} jobs run, {r['jobs_resumed']} resumed", "lobe jobs"
    )
    blocks.append(("img", "thyroid volumes per group and method", paths["volumes_png"].name))
    return blocks
