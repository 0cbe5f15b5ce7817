"""The paper's motion-correction ablation (Table I): the same placements under four settings.

Paper, Sec. IV-B: "74 initial probe positions (37 scans with two lobes each) were recorded. We then
performed US sweeps on the phantom in four different configurations: no motion correction, only
shadow prevention, only centering and both corrections. This amounted in a total of 296 scans and
148 complete thyroid volume estimations. All scans and segmentation masks were compounded and the
volume was calculated per thyroid."

Here: placement i draws both lobes' operator placements (``OperatorModel`` defaults) from a seed
derived from ``seed`` and i; every correction setting scans from those same placements (and the
same speckle). Each lobe scan is a job (:mod:`~.jobs`); each placement and setting
gives one thyroid volume, the union of its two lobe masks. Output in ``DIR``: ``scans/`` (one
result per lobe scan and per union: a rerun resumes), ``ablation.json`` (``summary`` per setting:
mean_ml, sd_ml, mean_abs_error_percent, n; the measurements; the tests), ``ablation.csv``,
``ablation.md`` (or ``.html``) with Table I next to ours, and box plots.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

from rsv_drake.apps.studies import report as rp
from rsv_drake.apps.studies.ablation_analysis import (
    analyse,
    our_texts,
    paper_texts,
    plan,
    power_blocks,
)
from rsv_drake.apps.studies.jobs import (
    ResultStore,
    derive_seed,
    job_id,
    scan_job,
    stored_digest,
    union_job,
)
from rsv_drake.apps.studies.statistics import summarize
from rsv_drake.errors import RsvError

SETTINGS = ("none", "shadow", "centering", "both")
SETTING_NAMES = {
    "none": "none",
    "shadow": "only shadow prevention",
    "centering": "only centering",
    "both": "shadow prevention & centering",
}
# Table I of the paper: mean and SD of the thyroid volume (ml); ground truth 30.01 ml (CT)
PAPER_TABLE_I = {
    "none": (29.30, 3.63),
    "shadow": (30.97, 1.69),
    "centering": (29.05, 4.60),
    "both": (31.90, 1.00),
}
PAPER_GROUND_TRUTH_ML = 30.01


@dataclass
class AblationOptions:
    """What ``rsv ablation`` takes (see its --help)."""

    out_dir: Path
    placements: int = 37  # paper: 37 scans with two lobes each
    segmenter: str = "quicknat"
    phantom: str | None = None  # default: the scenario's (cirs074)
    seed: int = 0
    settings: tuple[str, ...] = SETTINGS
    lobes: tuple[str, ...] = ("right", "left")
    max_sim_time_s: float = 240.0
    guidance: dict = field(default_factory=dict)  # GuidanceParams overrides (tests: faster sweeps)
    weights: str | None = None
    executor: str = "local"
    workers: int | None = None  # local: processes (default all cores); ray: local CPUs
    address: str | None = None  # ray cluster
    report_format: str = "md"
    progress: bool = True


def check_weights(segmenter: str, weights: str | None) -> None:
    """Fail before any scan when the QuickNAT weights are missing or bad (one-line RsvError)."""
    if segmenter == "quicknat":
        from rsv_drake.segmentation.weights import DEFAULT_WEIGHTS, read_weights

        read_weights(weights or DEFAULT_WEIGHTS)
    elif segmenter != "oracle":
        raise RsvError(f"unknown segmenter {segmenter!r}: use quicknat or oracle")


def prepare_out_dir(directory: str | Path) -> Path:
    """The study's store directory, made if missing; a one-line error when ``--out`` names a
    file or a place that cannot be written (before any job runs)."""
    out = Path(directory)
    if out.exists() and not out.is_dir():
        raise RsvError(
            f"--out {out} is a file, not a directory: give a new directory, or a study's "
            "directory to resume"
        )
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RsvError(
            f"cannot create the output directory {out} ({exc.strerror or exc}): "
            "choose another --out"
        ) from None
    return out


def _check(options: AblationOptions) -> None:
    if options.placements < 1:
        raise RsvError(f"--placements must be at least 1, got {options.placements}")
    bad = [s for s in options.settings if s not in SETTINGS]
    if bad or not options.settings or len(set(options.settings)) != len(options.settings):
        raise RsvError(f"corrections must be distinct among {', '.join(SETTINGS)}, got {bad}")
    from rsv_drake.guidance.placement import ScanPlan

    ScanPlan(lobes=list(options.lobes)).validate()
    if options.report_format not in ("md", "html"):
        raise RsvError(f"--format must be md or html, got {options.report_format!r}")


def placement_seed(seed: int, index: int) -> int:
    """The seed of placement ``index``: shared by all settings and both lobes."""
    return derive_seed(seed, "ablation-placement", index)


def ablation_jobs(options: AblationOptions) -> tuple[list[dict], list[dict]]:
    """(lobe-scan jobs, union jobs) of the ablation."""
    scans, unions = [], []
    for i in range(options.placements):
        seed = placement_seed(options.seed, i)
        for setting in options.settings:
            ids = []
            for side in options.lobes:
                job = scan_job(
                    name=f"p{i:03d}-{side}-{setting}",
                    side=side,
                    corrections=setting,
                    seed=seed,
                    segmenter=options.segmenter,
                    phantom=options.phantom,
                    guidance=options.guidance,
                    max_sim_time_s=options.max_sim_time_s,
                    weights=options.weights,
                    tags={"placement": i},
                )
                scans.append(job)
                ids.append(job_id(job))
            if len(options.lobes) > 1:
                unions.append(
                    union_job(
                        name=f"p{i:03d}-{setting}",
                        scans=ids,
                        directory=str(Path(options.out_dir).resolve()),
                        tags={"placement": i, "corrections": setting},
                    )
                )
    return scans, unions


def execute(options, scans, unions, *, label: str, noun: str) -> dict:
    """Run the jobs (scans on the options' executor, unions on a local pool); returns the JSON's
    ``run`` entry: executor, for Ray its ``cluster`` (address, nodes, cpus, authentication),
    machine (:func:`rsv_drake.machine.machine_info`), wall time, the first stage's jobs run and
    resumed (``<noun>_run``, ``<noun>_resumed``), both stages' job errors."""
    from datetime import UTC, datetime

    from rsv_drake.apps.studies.executors import LocalPoolExecutor, make_executor
    from rsv_drake.apps.studies.runner import run_jobs
    from rsv_drake.machine import code_version, cpu_tag, machine_info

    t0 = time.monotonic()
    store = ResultStore(options.out_dir)
    done_before = store.count_done(scans)
    finished = False
    ex = make_executor(options.executor, workers=options.workers, address=options.address)
    cluster = ex.describe()  # a Ray cluster's address, nodes, CPUs and authentication
    try:
        try:
            s1 = run_jobs(scans, store, ex, label=label, progress=options.progress)
        finally:
            ex.close()
        n_union = min(options.workers or 2, 2) if options.executor == "local" else None
        # a union whose lobe scans raised (a bug, not stored) waits for a rerun
        unions = [u for u in unions if all(store.done(s) for s in u["scans"])]
        s2 = run_jobs(
            unions,
            store,
            LocalPoolExecutor(n_union),
            label="thyroid unions",
            progress=options.progress,
        )
        finished = True
    finally:
        # logged however the run ends (Ctrl-C and SIGTERM too), so resumed runs add up
        store.log_run(
            {
                "ended_utc": datetime.now(UTC).isoformat(timespec="seconds"),
                "wall_time_s": time.monotonic() - t0,
                f"{noun}_run": store.count_done(scans) - done_before,
                "finished": finished,
                "executor": options.executor,
                "workers": options.workers,
                **({"cluster": cluster} if cluster else {}),
                "machine": cpu_tag(),
                "code": code_version(),
            }
        )
    return {
        "executor": options.executor,
        "workers": options.workers,
        **({"cluster": cluster} if cluster else {}),
        "machine": machine_info(),
        "wall_time_s": time.monotonic() - t0,
        f"{noun}_run": s1.ran,
        f"{noun}_resumed": s1.skipped,
        "job_errors": s1.errors + s2.errors,
    }


def truth_ml(phantom_name: str | None, lobes) -> tuple[float, str]:
    """Ground truth of the scanned lobes (the thyroid for both) and the phantom's name."""
    from rsv_drake.phantom import load_phantom
    from rsv_drake.scenario import load_scenario

    name = phantom_name or load_scenario().phantom
    gt = load_phantom(name).ground_truth()
    if set(lobes) == {"right", "left"}:
        return float(gt["thyroid_ml"]), name
    return float(sum(gt["lobes_ml"][s] for s in lobes)), name


def run_ablation(options: AblationOptions) -> dict:
    """Run (or resume) the ablation and write its report; returns the ``ablation.json`` data."""
    _check(options)
    check_weights(options.segmenter, options.weights)
    # an unknown phantom fails here, not as a failed result stored for every scan
    truth_ml(options.phantom, options.lobes)
    out = prepare_out_dir(options.out_dir)
    scans, unions = ablation_jobs(options)
    run = execute(options, scans, unions, label="ablation lobe scans", noun="scans")
    data = collect(options, scans, unions)
    data["run"] = run
    write_outputs(data, out, options.report_format)
    return data


def report_ablation(options: AblationOptions) -> dict:
    """Rebuild the report from the results stored in ``options.out_dir``, scanning nothing
    (``rsv ablation --report-only``): the same outputs as :func:`run_ablation` over the
    placements stored so far. The options must be those of the run that filled the store (they
    name its jobs); a store with none of their results is a one-line error."""
    _check(options)
    truth_ml(options.phantom, options.lobes)
    scans, unions = ablation_jobs(options)
    require_stored(options.out_dir, scans)
    data = collect(options, scans, unions)
    write_outputs(data, Path(options.out_dir), options.report_format)
    return data


def plan_ablation(options: AblationOptions) -> dict:
    """The power plan (``rsv ablation --plan``) from the pilot stored in ``options.out_dir``
    (none yet: the paper's effects only); scans nothing, writes nothing. Returns the collected
    data (its ``power`` entry is the plan)."""
    _check(options)
    truth_ml(options.phantom, options.lobes)
    scans, unions = ablation_jobs(options)
    return collect(options, scans, unions)


def require_stored(directory, jobs: list[dict]) -> None:
    if not ResultStore(directory).count_done(jobs):
        raise RsvError(
            f"no results of this study in {directory}: give the options of the run that filled "
            "it (the same counts, --segmenter, --seed, --phantom, guidance and time options), "
            "or run it without --report-only"
        )


def collect(options: AblationOptions, scans: list[dict], unions: list[dict]) -> dict:
    """Measurements, summary and tests from the stored results."""
    store = ResultStore(options.out_dir)
    truth, phantom = truth_ml(options.phantom, options.lobes)
    by_key = {}
    for job in scans:
        by_key[(job["tags"]["placement"], job["corrections"], job["side"])] = store.result(
            job_id(job)
        )
    unions_by = {(u["tags"]["placement"], u["tags"]["corrections"]): u for u in unions}
    rows = []
    for i in range(options.placements):
        for setting in options.settings:
            lobes = {s: by_key.get((i, setting, s)) for s in options.lobes}
            if len(options.lobes) > 1:
                u = store.result(job_id(unions_by[(i, setting)]))
                vol = u["volume_ml"] if u and u["status"] == "ok" else None
                stored = u is not None
            else:
                r = lobes[options.lobes[0]]
                vol = r["volume_ml"] if r and r["status"] == "ok" else None
                stored = r is not None
            row = {
                "placement": i,
                "corrections": setting,
                "volume_ml": vol,
                "ground_truth_ml": truth,
                # False: not run yet (a partial store), not a failed scan
                "stored": stored,
            }
            row["error_percent"] = None if vol is None else 100.0 * (vol / truth - 1.0)
            for side, r in lobes.items():
                row[f"{side}_ml"] = r["volume_ml"] if r else None
                row[f"{side}_status"] = r["status"] if r else "missing"
                row[f"{side}_completed"] = r.get("completed") if r else None
            rows.append(row)
    vols = {s: [r["volume_ml"] for r in rows if r["corrections"] == s] for s in options.settings}
    abs_err = {
        s: [
            None if r["error_percent"] is None else abs(r["error_percent"])
            for r in rows
            if r["corrections"] == s
        ]
        for s in options.settings
    }
    summary = {s: summarize(vols[s], truth) for s in options.settings}
    for s in options.settings:
        mine = [r for r in rows if r["corrections"] == s]
        summary[s]["n_failed"] = sum(r["volume_ml"] is None and r["stored"] for r in mine)
        summary[s]["n_missing"] = sum(not r["stored"] for r in mine)
    analysis = analyse(vols, abs_err, seed=options.seed)
    pilot_vols, pilot_errs = pilot(rows, options.settings)
    return {
        "study": "ablation",
        "phantom": phantom,
        "segmenter": options.segmenter,
        "seed": options.seed,
        "placements": options.placements,
        "lobes": list(options.lobes),
        "settings": list(options.settings),
        "ground_truth_ml": truth,
        "summary": summary,
        "findings": analysis.pop("findings"),
        "tests": analysis,
        "power": power_plan(pilot_vols, pilot_errs),
        "paper": {
            "table_i": {s: {"mean_ml": m, "sd_ml": sd} for s, (m, sd) in PAPER_TABLE_I.items()},
            "ground_truth_ml": PAPER_GROUND_TRUTH_ML,
        },
        "measurements": rows,
        **stored_digest(store, scans),
        "scan_wall_time_s": _scan_times(store, scans),
    }


def _scan_times(store: ResultStore, scans: list[dict]) -> dict:
    import numpy as np

    t = [
        r["timing"]["wall_time_s"]
        for r in (store.result(job_id(j)) for j in scans)
        if r and "timing" in r
    ]
    if not t:
        return {"n": 0}
    return {
        "n": len(t),
        "median": float(np.median(t)),
        "mean": float(np.mean(t)),
        "max": float(np.max(t)),
    }


def power_plan(vols: dict[str, list], abs_err: dict[str, list]) -> dict:
    """:func:`~.ablation_analysis.plan` with Table I as the paper's effects."""
    return plan(vols, abs_err, paper_table=PAPER_TABLE_I, paper_truth_ml=PAPER_GROUND_TRUTH_ML)


def pilot(rows: list[dict], settings) -> tuple[dict[str, list], dict[str, list]]:
    """The pilot among collected measurements: (volumes, |errors|) per setting over the
    placements whose every setting is stored (a run's first placements, or all of a finished
    run), in placement order."""
    done = sorted(
        i
        for i in {r["placement"] for r in rows}
        if all(r["stored"] for r in rows if r["placement"] == i)
    )
    by = {(r["placement"], r["corrections"]): r for r in rows}
    vols = {s: [by[(i, s)]["volume_ml"] for i in done] for s in settings}
    errs = {
        s: [None if (e := by[(i, s)]["error_percent"]) is None else abs(e) for i in done]
        for s in settings
    }
    return vols, errs


def write_outputs(data: dict, out: Path, report_format: str = "md") -> dict[str, Path]:
    """ablation.json, ablation.csv, the box plots and ablation.md/.html."""
    out = Path(out)
    paths = {
        "json": rp.write_json(data, out / "ablation.json"),
        "csv": rp.write_csv(data["measurements"], out / "ablation.csv"),
    }
    settings = data["settings"]
    rows = data["measurements"]
    paths["volumes_png"] = rp.box_plot(
        {s: [r["volume_ml"] for r in rows if r["corrections"] == s] for s in settings},
        out / "ablation_volumes.png",
        ylabel="volume (ml)",
        title=f"Motion-correction ablation: {data['phantom']}, {data['segmenter']}",
        truth=data["ground_truth_ml"],
    )
    paths["errors_png"] = rp.box_plot(
        {
            s: [
                None if r["error_percent"] is None else abs(r["error_percent"])
                for r in rows
                if r["corrections"] == s
            ]
            for s in settings
        },
        out / "ablation_errors.png",
        ylabel="absolute volume error (%)",
        title="Absolute error against the ground truth",
    )
    paths["report"] = rp.write_report(
        report_blocks(data, paths), out / f"ablation.{report_format}", "Ablation"
    )
    return paths


def report_blocks(data: dict, paths: dict) -> list:
    """Table I next to ours, the tests, the findings and the plots."""
    s, gt = data["summary"], data["ground_truth_ml"]
    rows = []
    for k in data["settings"]:
        pm, psd = PAPER_TABLE_I[k]
        rows.append(
            [
                SETTING_NAMES[k],
                s[k]["mean_ml"],
                s[k]["sd_ml"],
                s[k]["mean_abs_error_percent"],
                s[k]["n"],
                s[k]["n_failed"],
                pm,
                psd,
                100 * abs(pm / PAPER_GROUND_TRUTH_ML - 1),
            ]
        )
    what = "thyroid" if len(data["lobes"]) == 2 else f"{' + '.join(data['lobes'])} lobe"
    blocks = [
        ("h", "Motion-correction ablation (Table I)", 1),
        (
            "p",
            f"Phantom {data['phantom']}, segmenter {data['segmenter']}, {data['placements']} "
            f"placements x {len(data['lobes'])} lobes x {len(data['settings'])} settings; "
            f"{what} volume per placement and setting; ground truth {gt:.2f} ml "
            f"(paper: CT, {PAPER_GROUND_TRUTH_ML} ml).",
        ),
        (
            "table",
            [
                "motion correction",
                "mean (ml)",
                "SD (ml)",
                "mean abs error (%)",
                "n",
                "failed",
                "paper mean (ml)",
                "paper SD (ml)",
                "paper |mean - truth| (%)",
            ],
            rows,
        ),
    ]
    if any(s[k].get("n_missing") for k in data["settings"]):
        blocks.append(
            (
                "p",
                "Not every result is in the store yet (missing: "
                + ", ".join(f"{k} {s[k]['n_missing']}" for k in data["settings"])
                + "): this report covers the placements stored so far.",
            )
        )
    blocks += rp.comparison_blocks(data["tests"])
    if data["tests"]["comparisons"]:
        blocks.append(
            (
                "p",
                "The settings are scanned from the same placements: the intervals resample "
                "placements, all settings of one together. Brown-Forsythe treats the settings "
                "as independent samples, which is conservative where a placement's settings "
                "are positively correlated.",
            )
        )
    blocks += rp.findings_blocks(
        data["findings"],
        paper_texts(PAPER_TABLE_I, PAPER_GROUND_TRUTH_ML, data["settings"]),
        our_texts(data["tests"], data["findings"]),
    )
    if "power" in data:
        blocks += power_blocks(data["power"])
    if data["segmenter"] == "oracle":
        blocks.append(
            (
                "p",
                "Note: the oracle segments the synthesizer's ground-truth labels "
                "(us.label_truth), which show the gland also where the image is shadowed or "
                "uncoupled; with it, a correction can change the volume only through how much of "
                "the lobe the sweep's field of view covers. Shadow effects on the volume need an "
                "image-based segmenter (QuickNAT).",
            )
        )
    blocks += rp.run_blocks(
        data,
        lambda r: (
            f"{r['scans_run']} scans run, {r['scans_resumed']} resumed; median lobe-scan "
            f"wall time {rp.fmt(data['scan_wall_time_s'].get('median'), 1)} s"
        ),
        "lobe scans",
    )
    blocks += [
        ("img", "thyroid volumes per setting", paths["volumes_png"].name),
        ("img", "absolute errors per setting", paths["errors_png"].name),
    ]
    return blocks
