"""``rsv simulate``: the probe over the right lobe, settled at the force setpoint, with an
optional tilt or slide; prints force statistics, contact area, face fraction and speed."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from rsv_drake.apps.scenario_args import add_scenario_arguments, load_from_args
from rsv_drake.errors import RsvError


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "simulate",
        help="simulate the probe in contact with the neck (settle, tilt, slide)",
        description=__doc__,
    )
    add_scenario_arguments(p)
    p.add_argument("--duration", type=float, default=2.0, help="hold time after the motion (s)")
    p.add_argument("--settle", type=float, default=1.5, help="settling time before motion (s)")
    p.add_argument("--tilt-deg", type=float, default=0.0, help="tilt about probe x (deg)")
    p.add_argument("--tilt-rate", type=float, default=10.0, help="tilt rate (deg/s)")
    p.add_argument("--slide-mm", type=float, default=0.0, help="slide along the neck (mm)")
    p.add_argument("--slide-speed", type=float, default=7.5, help="slide speed (mm/s)")
    p.add_argument("--time-step", type=float, help="override the plant time step (s)")
    p.add_argument("--json", type=Path, help="write the report as JSON here")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from rsv_drake.apps.contact_experiment import run_contact_experiment

    scenario = load_from_args(args)
    if args.time_step is not None:
        if args.time_step <= 0:
            raise RsvError("--time-step must be > 0 s")
        scenario.plant_config.time_step = args.time_step
    if args.duration < 0 or args.settle <= 0:
        raise RsvError("--duration must be >= 0 s and --settle > 0 s")
    result = run_contact_experiment(
        scenario,
        settle_s=args.settle,
        hold_s=args.duration,
        tilt_deg=args.tilt_deg,
        tilt_rate_deg_s=args.tilt_rate,
        slide_m=args.slide_mm / 1000.0,
        slide_speed_m_s=args.slide_speed / 1000.0,
        progress=True,
    )
    s = result.summary
    f, c = s["force_n"], s["contact"]
    print(
        f"force (N): setpoint {f['setpoint']:.2f}  mean {f['mean']:.3f}  "
        f"rms error {f['rms_error']:.3f}  max |error| {f['max_abs_error']:.3f}  max {f['max']:.3f}"
    )
    centroid = "n/a" if c["centroid_y_mm"] is None else f"{c['centroid_y_mm']:+.2f} mm"
    print(
        f"contact: area {c['area_mm2']:.1f} mm^2  face fraction {c['face_fraction']:.3f}  "
        f"pressure centroid y {centroid}  coupled elements {c['coupled_elements']}/128"
    )
    step = s["scenario"]["time_step_s"]
    print(f"real-time factor: {s['real_time_factor']:.2f} (plant step {step} s)")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(s, indent=2) + "\n")
    return 0
