"""``rsv robot-sim`` (the robot and scanner as a separate process on LCM) and
``rsv hardware-contact`` (the supervised contact loop on the hardware station)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from rsv_drake.apps.scenario_args import (
    add_scan_flags,
    add_scenario_arguments,
    apply_scan_flags,
    load_from_args,
)
from rsv_drake.errors import RsvError
from rsv_drake.hardware.igtl_images import PLUS_SERVER_PORT
from rsv_drake.hardware.lcm_bus import DEFAULT_IMAGE_LCM_URL, DEFAULT_LCM_URL


def _add_scenario_args(p: argparse.ArgumentParser) -> None:
    add_scenario_arguments(p)
    p.add_argument(
        "--lcm-url",
        default=DEFAULT_LCM_URL,
        help=f"LCM URL of the robot (default {DEFAULT_LCM_URL}; ttl=0 keeps traffic on this host)",
    )
    p.add_argument(
        "--image-lcm-url",
        default=DEFAULT_IMAGE_LCM_URL,
        help=f"LCM URL of the frames (default {DEFAULT_IMAGE_LCM_URL})",
    )
    p.add_argument("--json", type=Path, help="write the summary as JSON here")


def _write_json(path: Path | None, data: dict) -> None:
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(data, indent=2) + "\n")


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "robot-sim",
        help="play the iiwa and the scanner on LCM for a hardware-mode run",
        description="Our plant and neck behind Drake's simulated iiwa driver, on LCM "
        "(IIWA_STATUS / IIWA_COMMAND, frames on US_IMAGE), paced at real time.",
    )
    _add_scenario_args(p)
    p.add_argument("--duration", type=float, default=float("inf"), help="simulated time (s)")
    p.add_argument(
        "--image-rate", type=float, default=30.0, help="fallback frame rate (Hz; 0: no frames)"
    )
    p.add_argument("--realtime-rate", type=float, default=1.0, help="pacing (1 = real time)")
    igtl = p.add_argument_group(
        "OpenIGTLink",
        "With --igtl the frames go out as a PlusServer sends them (IMAGE Image_Reference with "
        "its image-to-reference matrix, TRANSFORM ProbeToReference), instead of on US_IMAGE: "
        "scan with `ultrasound: !IgtlImages {}` in the scenario.",
    )
    igtl.add_argument("--igtl", action="store_true", help="serve the frames over OpenIGTLink")
    igtl.add_argument(
        "--igtl-port",
        type=int,
        default=PLUS_SERVER_PORT,
        help=f"port to serve on (default {PLUS_SERVER_PORT}, PlusServer's)",
    )
    igtl.add_argument(
        "--igtl-host",
        default="127.0.0.1",
        help="interface to listen on (default 127.0.0.1: this computer only)",
    )
    g = p.add_argument_group(
        "start where rsv scan starts",
        "With --seed the arm starts at the operator placement that `rsv scan --seed N` (with the "
        "same --phantom, --lobes and --nominal-placement) starts from, and the scanner's speckle "
        "uses that seed; without it, at the scenario's placement.",
    )
    add_scan_flags(g)
    p.set_defaults(func=run_robot_sim_cmd)

    p = subparsers.add_parser(
        "hardware-contact",
        help="supervised place-and-settle on the hardware station (robot or rsv robot-sim)",
        description="The contact application on the !LcmIiwa station with the safety "
        "supervisor; prints the measured force statistics and safety events.",
    )
    _add_scenario_args(p)
    p.add_argument("--settle", type=float, default=1.5, help="settling time (s)")
    p.add_argument("--duration", type=float, default=1.0, help="time after settling (s)")
    p.add_argument("--record", type=Path, help="record frames, poses and events into this new dir")
    p.add_argument(
        "--status-timeout", type=float, default=10.0, help="wait for the first status (s)"
    )
    p.set_defaults(func=run_hardware_contact_cmd)


def run_robot_sim_cmd(args: argparse.Namespace) -> int:
    from rsv_drake.apps.robot_sim import run_robot_sim

    if args.image_rate < 0:
        raise RsvError("--image-rate must be >= 0 Hz")
    igtl = None
    if args.igtl:
        from rsv_drake.hardware.igtl_publisher import IgtlPublisherConfig

        igtl = IgtlPublisherConfig(host=args.igtl_host, port=args.igtl_port)
        igtl.validate()
        if args.image_rate == 0:
            raise RsvError("--igtl serves frames: give an --image-rate > 0")
    elif args.igtl_port != PLUS_SERVER_PORT or args.igtl_host != "127.0.0.1":
        raise RsvError("--igtl-port and --igtl-host go with --igtl")
    scenario = load_from_args(args)
    apply_scan_flags(scenario, args)
    X_WP_init = None
    if args.seed is not None:
        scenario.validate()
        X_WP_init = scenario.initial_placements()[0]
    elif args.lobes or args.nominal_placement:
        raise RsvError("--lobes and --nominal-placement describe a scan's start: give its --seed")
    summary = run_robot_sim(
        scenario,
        lcm_url=args.lcm_url,
        image_lcm_url=args.image_lcm_url,
        duration_s=args.duration,
        image_rate_hz=args.image_rate,
        realtime_rate=args.realtime_rate,
        X_WP_init=X_WP_init,
        igtl=igtl,
    )
    print(
        f"robot-sim: simulated {summary['sim_time_s']:.2f} s in {summary['wall_time_s']:.2f} s "
        f"(images: {summary['image_source']})"
    )
    _write_json(args.json, summary)
    return 0


def run_hardware_contact_cmd(args: argparse.Namespace) -> int:
    from rsv_drake.apps.hardware_contact import run_hardware_contact
    from rsv_drake.scenario import as_hardware

    if args.status_timeout <= 0:
        raise RsvError("--status-timeout must be > 0 s")
    base = load_from_args(args)
    scenario = as_hardware(
        base,
        lcm_url=args.lcm_url,
        image_lcm_url=args.image_lcm_url,
        status_timeout_s=args.status_timeout,
    )
    scenario.validate()
    if args.record is not None and args.record.exists() and any(args.record.iterdir()):
        raise RsvError(f"{args.record} is not empty: choose a new directory for --record")
    s = run_hardware_contact(
        scenario,
        settle_s=args.settle,
        hold_s=args.duration,
        record_dir=args.record,
        progress=True,
    )
    f = s["force_measured_n"]
    if f["mean"] is not None:
        print(
            f"force measured (N): setpoint {f['setpoint']:.2f}  mean {f['mean']:.3f}  "
            f"rms error {f['rms_error']:.3f}  max |error| {f['max_abs_error']:.3f}  "
            f"max {f['max']:.3f}"
        )
    print(
        f"torque max {s['torque_max_fraction_of_limit']:.3f} of the limits; joint margin "
        f">= {s['joint_min_margin_rad']:.3f} rad; real-time rate {s['realtime_rate']:.2f}"
    )
    for e in s["safety_events"]:
        print(f"safety: t = {e['t']:.3f} s  {e['kind']}: {'; '.join(e['causes'])}")
    if "stale_status" in s:
        st = s["stale_status"]
        print(
            f"stale status: last status at {st['last_status_arrival_s']:.3f} s, hold trip "
            f"{_ms(st['hold_trip_latency_s'])} and stop trip {_ms(st['stop_trip_latency_s'])} "
            "after their limits"
        )
    _write_json(args.json, s)
    return 0


def _ms(x) -> str:
    return "n/a" if x is None else f"{x * 1e3:.1f} ms"
