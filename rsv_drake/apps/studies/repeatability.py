"""``rsv repeatability``: the scan over randomized operator placements, its volume statistics.

    rsv repeatability --runs 10 --out out/repeat [--segmenter oracle] [--corrections both]

Runs ``--runs`` scans with seeds ``--first-seed`` onwards (each seed draws its own operator
placement and speckle) in memory, then prints one row per scan and the summary: mean absolute
volume error, SD of the volume, force while recording, whether both ends of every lobe were
found, and the real-time factor. Each scan's report is stored (``DIR/seed_N.json``, written
atomically), so an interrupted run resumes; a scan the system ends (a safety stop, no lobe
found) is a stored result too.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from rsv_drake.apps.scenario_args import add_scenario_arguments, load_from_args
from rsv_drake.errors import RsvError


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "repeatability",
        help="the scan over randomized operator placements: volume mean, SD, error",
        description=__doc__.split("\n\n")[0],
    )
    add_scenario_arguments(p)
    p.add_argument("--segmenter", choices=["quicknat", "oracle"], help="default: the scenario's")
    p.add_argument(
        "--corrections", choices=["both", "shadow", "centering", "none"], help="default: both"
    )
    p.add_argument("--phantom", help="phantom name or YAML file")
    p.add_argument("--runs", type=int, default=10, help="scans (seeds) to run")
    p.add_argument("--first-seed", type=int, default=0)
    p.add_argument("--out", default="out/repeat", help="store directory (resumed)")
    p.add_argument("--json", help="also write the summary and the rows here")
    p.set_defaults(func=_run)


def scan_report(scenario, seed: int) -> dict:
    """One seed's scan in memory: its report, or ``{"seed", "error"}`` when the system ended it."""
    import copy

    from rsv_drake.apps.scan.run import run

    s = copy.deepcopy(scenario)
    s.random_seed = seed
    try:
        result = run(s)
    except RsvError as exc:  # no lobe found: a result of this placement, not a setup problem
        if "weights" in str(exc).lower():
            raise
        return {"seed": seed, "error": str(exc)}
    if result.stopped is not None:
        return {"seed": seed, "error": result.stopped.summary()}
    report = result.report()
    report.pop("scenario")  # the same for every seed: stored once, in the summary
    return report


def summarize(rows: list[dict], failed: list[dict]) -> dict:
    """The repeatability figures of the completed scans' reports."""
    from rsv_drake.machine import machine_info

    vol = np.array([r["volume_ml"] for r in rows])
    err = np.array([r["error_percent"] for r in rows])
    return {
        "phantom": rows[0]["phantom"],
        "segmenter": rows[0]["segmenter"],
        "corrections": rows[0]["corrections"],
        "runs": len(rows) + len(failed),
        "completed": len(rows),
        "failed": failed,
        "ground_truth_ml": rows[0]["ground_truth_ml"],
        "mean_ml": float(vol.mean()),
        "sd_ml": float(vol.std(ddof=1)) if len(vol) > 1 else 0.0,
        "mean_abs_error_percent": float(np.abs(err).mean()),
        "sd_error_percent": float(err.std(ddof=1)) if len(err) > 1 else 0.0,
        "max_force_rms_error_n": max(r["force_n"]["rms_error"] for r in rows),
        "max_force_n": max(r["force_n"]["max"] for r in rows),
        "all_ends_found": not failed and all(set(r["ends_found"]) == {2} for r in rows),
        "median_real_time_factor": float(np.median([r["real_time_factor"] for r in rows])),
        "machine": machine_info(),
    }


def _run(args) -> int:
    from rsv_drake.apps.scan.cli import default_image_source
    from rsv_drake.atomic_files import write_text_atomic
    from rsv_drake.guidance.rules import correction_setting
    from rsv_drake.scenario import Oracle, QuickNat, dump_scenario

    if args.runs < 1:
        raise RsvError(f"--runs must be at least 1, got {args.runs}")
    scenario = load_from_args(args)
    default_image_source(scenario)
    if args.phantom:
        scenario.phantom = args.phantom
    if args.segmenter:
        scenario.segmenter = Oracle() if args.segmenter == "oracle" else QuickNat()
    if args.corrections:
        scenario.corrections = correction_setting(args.corrections)
    scenario.recorder = None  # in memory: the volume is what counts
    scenario.compounder.bmode = False
    scenario.validate()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows, failed = [], []
    for seed in range(args.first_seed, args.first_seed + args.runs):
        path = out / f"seed_{seed}.json"
        if path.is_file():
            r = json.loads(path.read_text())
        else:
            r = scan_report(scenario, seed)
            write_text_atomic(path, json.dumps(r, indent=1, default=float) + "\n", fsync=True)
        if "error" in r:
            failed.append(r)
            print(f"seed {seed:3d}: FAILED ({r['error']})", flush=True)
            continue
        rows.append(r)
        f = r["force_n"]
        print(
            f"seed {seed:3d}: {r['volume_ml']:6.2f} ml  error {r['error_percent']:+6.2f} %  "
            f"ends {r['ends_found']}  force rms {f['rms_error']:.3f} N max {f['max']:.2f} N  "
            f"rtf {r['real_time_factor']:.2f}",
            flush=True,
        )
    if not rows:
        print(json.dumps({"runs": len(failed), "failed": failed}, indent=2))
        return 1
    summary = summarize(rows, failed)
    summary["scenario"] = dump_scenario(scenario)
    print(json.dumps({k: v for k, v in summary.items() if k != "scenario"}, indent=2))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"summary": summary, "scans": rows}, indent=2))
    return 0 if not failed else 1
