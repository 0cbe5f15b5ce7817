"""``rsv centering-options``: centering options of ours against the paper's rule on the same
ablation or study scans.

    rsv centering-options --scans p000-left-both p028-left-both
        [--segmenter quicknat] [--variants default paper largest_body min_response] [--json FILE]

Each scan is an ablation job (``rsv ablation``'s placements, seeds and operator model, named
``pNNN-SIDE-SETTING``) or a study robotic scan (``rsv study``'s operators, ``N7-r1-right``) run
once per variant with the variant's guidance overrides, one after
another on one core; prints per scan and variant the lobe volume, its error, the centering
corrections made, and whether the scan completed, then each variant's mean absolute error over
the scans that completed under every variant.
"""

from __future__ import annotations

import json
import re
import tempfile
from pathlib import Path

VARIANTS = {
    "default": {},
    "paper": {"track_lobe": False},
    "largest_body": {"centering_largest_body": True},
    "min_response": {"centering_min_response": 0.5},
}


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "centering-options",
        help="rerun ablation or study scans under each centering option of ours",
        description=__doc__.split("\n\n")[0],
    )
    p.add_argument(
        "--scans", nargs="+", required=True, help="ablation job names, pNNN-SIDE-SETTING"
    )
    p.add_argument("--segmenter", default="quicknat", choices=["quicknat", "oracle"])
    p.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    p.add_argument("--json", help="also write the rows here")
    p.set_defaults(func=_run)


def _run(args) -> int:
    from rsv_drake.apps.studies.ablation import AblationOptions, ablation_jobs, truth_ml
    from rsv_drake.apps.studies.executors import single_thread_worker
    from rsv_drake.apps.studies.jobs import run_job
    from rsv_drake.apps.studies.study import StudyOptions, study_jobs
    from rsv_drake.errors import RsvError
    from rsv_drake.machine import describe_machine

    ablation = re.compile(r"p\d{3}-(right|left)-\w+")
    study = re.compile(r"[EN]\d+-r\d+-(right|left)")
    bad = [s for s in args.scans if not (ablation.fullmatch(s) or study.fullmatch(s))]
    if bad:
        raise RsvError(
            f"not ablation or study scan names: {bad} (e.g. p028-left-both, N7-r1-right)"
        )
    single_thread_worker()
    with tempfile.TemporaryDirectory() as tmp:
        # the jobs of the named scans, built against a scratch store
        jobs = {}
        wanted = [int(s[1:4]) for s in args.scans if ablation.fullmatch(s)]
        if wanted:
            opts = AblationOptions(
                out_dir=Path(tmp), placements=1 + max(wanted), segmenter=args.segmenter
            )
            jobs |= {j["name"]: j for j in ablation_jobs(opts)[0]}
        if any(study.fullmatch(s) for s in args.scans):
            sopts = StudyOptions(out_dir=Path(tmp), segmenter=args.segmenter)
            scans = study_jobs(sopts, truth_ml(None, ("right", "left"))[1])[0]
            jobs |= {j["name"]: j for j in scans if j["kind"] == "scan"}
        missing = [s for s in args.scans if s not in jobs]
        if missing:
            raise RsvError(f"no such scans: {missing}")
        print(f"machine: {describe_machine()}; segmenter {args.segmenter}")
        rows = []
        for name in args.scans:
            for variant in args.variants:
                job = dict(jobs[name], guidance={**jobs[name]["guidance"], **VARIANTS[variant]})
                r, _ = run_job(job)
                row = {
                    "scan": name,
                    "variant": variant,
                    "status": r["status"],
                    "volume_ml": r.get("volume_ml"),
                    "error_percent": r.get("error_percent"),
                    "centerings": r.get("event_counts", {}).get("centering"),
                    "warnings": r.get("event_counts", {}).get("warning", 0),
                    "dropped_ml": r.get("dropped_ml"),
                    "error": r.get("error", ""),
                }
                rows.append(row)
                vol = "-" if row["volume_ml"] is None else f"{row['volume_ml']:.3f} ml"
                err = "" if row["error_percent"] is None else f" ({row['error_percent']:+.2f} %)"
                print(
                    f"  {name:18s} {variant:13s} {row['status']:6s} {vol}{err}, "
                    f"{row['centerings']} centerings, {row['warnings']} warnings {row['error']}",
                    flush=True,
                )
    ok = [s for s in args.scans if all(r["status"] == "ok" for r in rows if r["scan"] == s)]
    for variant in args.variants:
        errs = [
            abs(r["error_percent"]) for r in rows if r["variant"] == variant and r["scan"] in ok
        ]
        failed = sum(r["status"] != "ok" for r in rows if r["variant"] == variant)
        mean = f"{sum(errs) / len(errs):.2f} %" if errs else "-"
        print(f"{variant:13s} mean |error| {mean} over {len(errs)} scans; {failed} failed")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2) + "\n")
    return 0
