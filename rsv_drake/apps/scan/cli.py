"""``rsv scan``: the simulated (or, with ``--hardware``, the real) robotic scan of both lobes."""

from __future__ import annotations

import json
from pathlib import Path

from rsv_drake.arguments import seed_argument
from rsv_drake.guidance.arguments import add_guidance_arguments, guidance_overrides
from rsv_drake.hardware.lcm_bus import DEFAULT_IMAGE_LCM_URL, DEFAULT_LCM_URL


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "scan", help="image-guided robotic scan of both lobes: volume, sweeps and report"
    )
    p.add_argument("--scenario", help="scenario YAML file (default: the shipped scenarios)")
    p.add_argument("--scenario-name", help="named scenario in the file (default: Default)")
    p.add_argument("--phantom", help="phantom name or YAML file (default: the scenario's)")
    p.add_argument("--segmenter", choices=["quicknat", "oracle"], default="quicknat")
    p.add_argument("--corrections", choices=["both", "shadow", "centering", "none"], default="both")
    add_guidance_arguments(p)
    p.add_argument(
        "--seed", type=seed_argument, default=0, help="seeds the operator placement and speckle"
    )
    p.add_argument(
        "--nominal-placement",
        action="store_true",
        help="place the probe exactly over each lobe centre instead of as an operator would",
    )
    p.add_argument("--out", default="out/scan", help="output directory (must not hold a scan)")
    p.add_argument("--spacing-mm", type=float, default=0.3, help="compounding voxel size")
    p.add_argument("--max-sim-time", type=float, default=240.0, help="give up after (s)")
    p.add_argument("--dose-gy", type=float, help="target dose for the Marinelli activity")
    p.add_argument("--uptake-percent", type=float, help="24 h iodine uptake (%%)")
    p.add_argument("--teff-days", type=float, help="effective half-life (days)")
    p.add_argument("--meshcat", action="store_true", help="visualize live in Meshcat")
    p.add_argument(
        "--meshcat-html",
        metavar="FILE",
        help="write a self-contained Meshcat replay of the scan (opens in a browser offline)",
    )
    p.add_argument("--no-figures", action="store_true", help="skip the figures and report.md")
    p.add_argument("--json", help="also copy report.json here")
    p.add_argument(
        "--lobes",
        nargs="+",
        choices=["right", "left"],
        default=["right", "left"],
        help="the lobes to scan, in order (default: right left)",
    )
    p.add_argument("--weights", help="QuickNAT weights file (default: the shipped weights)")
    p.add_argument(
        "--no-safety", action="store_true", help="leave the safety supervisor out (ablations)"
    )
    p.add_argument(
        "--keep-all-components",
        action="store_true",
        help="keep every connected body of a lobe mask (default: the largest, the lobe, only)",
    )
    hw = p.add_argument_group(
        "hardware",
        "--hardware runs the same scan on the !LcmIiwa station: a real iiwa behind "
        "drake-iiwa-driver, or `rsv robot-sim --seed N` (same --seed, --phantom, --lobes) "
        "which starts the arm at this scan's first placement. Frames come over LCM (US_IMAGE); "
        "the segmenter must be quicknat.",
    )
    hw.add_argument("--hardware", action="store_true", help="scan on the robot over LCM")
    hw.add_argument(
        "--lcm-url",
        default=DEFAULT_LCM_URL,
        help=f"LCM URL of the robot (default {DEFAULT_LCM_URL}; ttl=0 keeps it on this host)",
    )
    hw.add_argument(
        "--image-lcm-url",
        default=DEFAULT_IMAGE_LCM_URL,
        help=f"LCM URL of the frames (default {DEFAULT_IMAGE_LCM_URL})",
    )
    hw.add_argument(
        "--status-timeout", type=float, default=10.0, help="wait for the first status (s)"
    )
    hw.add_argument(
        "--realtime-rate",
        type=float,
        default=1.0,
        help="pacing (1 on a robot; lower only against robot-sim with the same rate)",
    )
    p.set_defaults(func=_run)


def _run(args) -> int:
    from rsv_drake.apps.scan.run import DoseParams, ScanOptions, run_scan
    from rsv_drake.errors import RsvError
    from rsv_drake.guidance.scan_logic import GuidanceParams

    dose = None
    dose_args = (args.dose_gy, args.uptake_percent, args.teff_days)
    if any(a is not None for a in dose_args):
        if not all(a is not None for a in dose_args):
            raise RsvError("a dose needs all of --dose-gy, --uptake-percent and --teff-days")
        dose = DoseParams(*dose_args)
    options = ScanOptions(
        out_dir=Path(args.out),
        scenario_file=args.scenario,
        scenario_name=args.scenario_name,
        phantom=args.phantom,
        segmenter=args.segmenter,
        corrections=args.corrections,
        guidance=GuidanceParams(**guidance_overrides(args)),
        seed=args.seed,
        randomize_placement=not args.nominal_placement,
        spacing_mm=args.spacing_mm,
        max_sim_time_s=args.max_sim_time,
        dose=dose,
        meshcat=args.meshcat,
        meshcat_html=Path(args.meshcat_html) if args.meshcat_html else None,
        write_figures=not args.no_figures,
        lobes=tuple(args.lobes),
        weights=args.weights,
        safety=not args.no_safety,
        keep_largest_component=not args.keep_all_components,
        hardware=args.hardware,
        lcm_url=args.lcm_url,
        image_lcm_url=args.image_lcm_url,
        status_timeout_s=args.status_timeout,
        realtime_rate=args.realtime_rate,
    )
    report = run_scan(options)
    what = "thyroid" if report["ground_truth_of"] == "thyroid" else report["ground_truth_of"]
    print(f"{what} volume: {report['volume_ml']:.2f} ml ({report['backend']})")
    for lobe in report["lobes"]:
        print(f"  {lobe['side']:5s} lobe: {lobe['volume_ml']:.2f} ml from {lobe['frames']} frames")
        if lobe["dropped_ml"] >= 0.5:
            print(
                f"  warning: {lobe['dropped_ml']:.2f} ml apart from the {lobe['side']} lobe left "
                "out (a structure segmented as thyroid, or a lobe split by a gap in the sweep: "
                "check the volumes in 3D Slicer)"
            )
    print(
        f"ground truth {report['ground_truth_ml']:.2f} ml, error {report['error_percent']:+.2f} %"
    )
    f = report["force_n"]
    if f["mean"] is not None:
        print(
            f"force while recording: mean {f['mean']:.2f} N, RMS error {f['rms_error']:.3f} N, "
            f"max {f['max']:.2f} N ({report['force_source']})"
        )
    trips = [e for e in report["safety"]["events"] if e["kind"] != "safety_clear"]
    if trips:
        print(
            f"safety: {len(trips)} trips: "
            + "; ".join(f"{e['kind']} at {e['t']:.2f} s" for e in trips[:5])
        )
    if report["activity_mbq"] is not None:
        print(f"radioiodine activity: {report['activity_mbq']:.0f} MBq I-131 (Marinelli)")
    print(
        f"simulated {report['sim_time_s']:.1f} s in {report['wall_time_s']:.1f} s "
        f"(real-time factor {report['real_time_factor']:.2f}); report: {args.out}/report.md"
    )
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(report, indent=2) + "\n")
    if not report["completed"]:
        print("warning: the scan did not complete both lobes", flush=True)
        return 1
    return 0
