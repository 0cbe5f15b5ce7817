"""``rsv scan``: the simulated (or, with ``--hardware``, the real) robotic scan of both lobes.

The run is the scenario (``--scenario``, ``--scenario-name``, ``--scenario-text``); every other
flag overrides one scenario field (its help names it) and a flag not given leaves the scenario's
value. A scenario without an image source scans with the simulated scanner.
"""

from __future__ import annotations

import json
from pathlib import Path

from rsv_drake.apps.scenario_args import (
    add_scan_flags,
    add_scenario_arguments,
    apply_scan_flags,
    load_from_args,
)
from rsv_drake.guidance.arguments import add_guidance_arguments, guidance_overrides
from rsv_drake.hardware.lcm_bus import DEFAULT_IMAGE_LCM_URL, DEFAULT_LCM_URL
from rsv_drake.progress import ProgressLine


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "scan",
        help="image-guided robotic scan of both lobes: volume, sweeps and report",
        description=__doc__,
    )
    add_scenario_arguments(p)
    add_scan_flags(p)
    p.add_argument(
        "--segmenter", choices=["quicknat", "oracle"], help="segmenter: !QuickNat or !Oracle"
    )
    p.add_argument("--weights", help="QuickNAT weights file (segmenter.weights)")
    p.add_argument(
        "--corrections",
        choices=["both", "shadow", "centering", "none"],
        help="the paper's correction setting (corrections; default: both)",
    )
    add_guidance_arguments(p)
    p.add_argument("--out", default="out/scan", help="output directory (must not hold a scan)")
    p.add_argument("--spacing-mm", type=float, help="compounding voxel size (compounder)")
    p.add_argument("--max-sim-time", type=float, help="give up after (s) (scan.max_sim_time_s)")
    p.add_argument("--dose-gy", type=float, help="target dose for the Marinelli activity (dose)")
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
        "--no-safety", action="store_true", help="leave the safety supervisor out (safety: null)"
    )
    p.add_argument(
        "--igtl-port",
        type=int,
        metavar="PORT",
        help="serve the live scan over OpenIGTLink on 127.0.0.1:PORT for 3D Slicer (igtl.port; "
        "PORT 0: any free port)",
    )
    p.add_argument(
        "--keep-all-components",
        action="store_true",
        help="keep every connected body of a lobe mask (compounder.keep_largest_component)",
    )
    hw = p.add_argument_group(
        "hardware",
        "--hardware runs the same scan on the !LcmIiwa station: a real iiwa behind "
        "drake-iiwa-driver, or `rsv robot-sim --seed N` (same --seed, --phantom, --lobes) "
        "which starts the arm at this scan's first placement. A simulated scanner becomes "
        "!LcmImages (frames on US_IMAGE) with its calibration; the segmenter must be quicknat.",
    )
    hw.add_argument("--hardware", action="store_true", help="scan on the robot over LCM")
    hw.add_argument(
        "--lcm-url", help=f"LCM URL of the robot (robot.lcm_url; default {DEFAULT_LCM_URL})"
    )
    hw.add_argument(
        "--image-lcm-url",
        help=f"LCM URL of the frames (ultrasound.lcm_url; default {DEFAULT_IMAGE_LCM_URL})",
    )
    hw.add_argument(
        "--status-timeout", type=float, help="wait for the first status (s; default 10)"
    )
    hw.add_argument(
        "--realtime-priority",
        type=int,
        help="SCHED_FIFO priority 1-99 of the loop that keeps the robot's time "
        "(robot.realtime_priority; default 0: the default scheduler)",
    )
    p.set_defaults(func=_run)


def default_image_source(scenario) -> None:
    """A scan needs images: a scenario without an image source scans with the simulated
    scanner (in place)."""
    from rsv_drake.scenario import SimUltrasound

    if scenario.ultrasound is None:
        scenario.ultrasound = SimUltrasound()


def scenario_from_args(args):
    """The scan's scenario: the file, name and text, then each flag given."""
    from rsv_drake.errors import RsvError
    from rsv_drake.guidance.arguments import apply_guidance_overrides
    from rsv_drake.guidance.rules import correction_setting
    from rsv_drake.reconstruction.dose import DoseConfig
    from rsv_drake.scenario import Oracle, QuickNat, as_hardware

    scenario = load_from_args(args)
    apply_scan_flags(scenario, args)
    default_image_source(scenario)
    if args.segmenter == "oracle" and not isinstance(scenario.segmenter, Oracle):
        scenario.segmenter = Oracle()
    elif args.segmenter == "quicknat" and not isinstance(scenario.segmenter, QuickNat):
        scenario.segmenter = QuickNat()
    if args.weights:
        if not isinstance(scenario.segmenter, QuickNat):
            raise RsvError("--weights are QuickNAT's: the segmenter is the oracle")
        scenario.segmenter.weights = args.weights
    if args.corrections:
        scenario.corrections = correction_setting(args.corrections)
    apply_guidance_overrides(scenario.guidance, scenario.corrections, guidance_overrides(args))
    if args.spacing_mm is not None:
        scenario.compounder.spacing_mm = args.spacing_mm
    if args.keep_all_components:
        scenario.compounder.keep_largest_component = False
    if args.max_sim_time is not None:
        scenario.scan.max_sim_time_s = args.max_sim_time
    if args.no_safety:
        scenario.safety = None
    if args.igtl_port is not None:
        from rsv_drake.hardware.igtl_publisher import IgtlPublisherConfig

        if scenario.igtl is None:
            scenario.igtl = IgtlPublisherConfig()
        scenario.igtl.port = args.igtl_port
    dose_args = (args.dose_gy, args.uptake_percent, args.teff_days)
    if any(a is not None for a in dose_args):
        if not all(a is not None for a in dose_args):
            raise RsvError("a dose needs all of --dose-gy, --uptake-percent and --teff-days")
        scenario.dose = DoseConfig(*dose_args)
    if scenario.recorder is not None and not scenario.recorder.directory:
        scenario.recorder.directory = str(Path(args.out) / "recording")
    if args.hardware:
        if args.status_timeout is not None and not args.status_timeout > 0:
            raise RsvError("--status-timeout must be > 0 s")
        scenario = as_hardware(
            scenario,
            lcm_url=args.lcm_url,
            image_lcm_url=args.image_lcm_url,
            status_timeout_s=args.status_timeout,
        )
        if args.realtime_priority is not None:
            scenario.robot.realtime_priority = args.realtime_priority
    elif (
        args.lcm_url
        or args.image_lcm_url
        or args.status_timeout is not None
        or args.realtime_priority is not None
    ):
        raise RsvError(
            "--lcm-url, --image-lcm-url, --status-timeout and --realtime-priority go with "
            "--hardware"
        )
    scenario.validate()
    return scenario


def _progress_text(p) -> str:
    volume = "" if p.lobe_volume_ml is None else f"  lobe {p.lobe_volume_ml:6.2f} ml"
    safety = f"  safety {p.safety}" if p.safety else ""
    return (
        f"scan: t = {p.t:6.1f} s  lobe {p.lobe:5s}  {p.mode.value:15s} "
        f"frames {p.frames_recorded}{volume}{safety}"
    )


def _run(args) -> int:
    from rsv_drake.apps.scan.outputs import write_scan
    from rsv_drake.apps.scan.run import run
    from rsv_drake.errors import RsvError

    out = Path(args.out)
    if (out / "report.json").exists():
        raise RsvError(f"{out} already holds a scan report: choose a new --out directory")
    scenario = scenario_from_args(args)
    if scenario.hardware and args.meshcat_html:
        raise RsvError(
            "--meshcat-html replays the simulated station; the hardware station draws nothing"
        )
    meshcat, replay = _meshcat(args)
    line = ProgressLine()
    try:
        result = run(
            scenario,
            meshcat=meshcat,
            progress=lambda p: line.show(_progress_text(p)),
            on_built=(lambda scan, ctx: replay.start(meshcat)) if replay else None,
        )
    except BaseException:
        line.close()
        _remove_empty_recording(scenario)
        raise
    line.close()
    extra = {}
    if replay is not None:
        extra["meshcat_html"] = str(replay.finish(meshcat, result))
    report = write_scan(result, out, figures=not args.no_figures, extra=extra)
    _print_summary(report, args.out)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(report, indent=2, default=float) + "\n")
    if not report["completed"]:
        print("warning: the scan did not complete its lobes", flush=True)
        return 1
    return 0


def _remove_empty_recording(scenario) -> None:
    """A scan that never started (no robot answering, bad weights) leaves no half-made
    recording."""
    import shutil

    if scenario.recorder is None:
        return
    directory = Path(scenario.recorder.directory)
    frames = directory / "frames.rec"
    if frames.is_file() and frames.stat().st_size == 0:
        shutil.rmtree(directory, ignore_errors=True)


def _meshcat(args):
    """The Meshcat to draw in and the replay to write (``--meshcat``, ``--meshcat-html``)."""
    if not (args.meshcat or args.meshcat_html):
        return None, None
    from pydrake.geometry import Meshcat, StartMeshcat

    from rsv_drake.apps.scan.replay import Replay

    meshcat = StartMeshcat() if args.meshcat else Meshcat()  # localhost only
    replay = Replay(Path(args.meshcat_html), live=args.meshcat) if args.meshcat_html else None
    return meshcat, replay


def _print_summary(report: dict, out: str) -> None:
    from rsv_drake.report.scan_report import gap_not_bridged

    what = report["ground_truth_of"]
    print(f"{what} volume: {report['volume_ml']:.2f} ml ({report['backend']})")
    if report.get("isthmus_thickness_mm") is not None and what == "thyroid":
        truth = report.get("ground_truth_isthmus_thickness_mm")
        truth = "" if truth is None else f" (definition {truth:.1f} mm)"
        print(f"  isthmus: {report['isthmus_thickness_mm']:.1f} mm thick at the midline{truth}")
    for lobe in report["lobes"]:
        split = lobe.get("midline_ml")
        split = "" if split is None else f" ({split:.2f} ml on its side of the midline)"
        print(
            f"  {lobe['side']:5s} lobe: {lobe['volume_ml']:.2f} ml from {lobe['frames']} frames"
            f"{split}"
        )
        if lobe.get("sweeps", 1) > 1:
            print(
                f"  the {lobe['side']} lobe is wider than the image: "
                f"{lobe['sweeps'] - 1} extra overlapping sweeps, one to each side, compounded in"
            )
        if gap_not_bridged(lobe):
            print(
                f"  warning: the {lobe['side']} lobe's frames lie up to "
                f"{lobe['largest_frame_gap_mm']:.1f} mm apart, wider than the "
                f"{lobe['gap_bridged_mm']:.1f} mm the compounding bridges (frames not segmented "
                "in time): its volume may read low; a slower sweep (guidance.speed_m_per_s) "
                "closes them"
            )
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
        f"(real-time factor {report['real_time_factor']:.2f}); report: {out}/report.md"
    )
