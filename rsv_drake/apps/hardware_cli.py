"""``rsv robot-sim`` (the robot and scanner as a separate process on LCM) and
``rsv hardware-contact`` (the supervised contact loop on the hardware station)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from rsv_drake.apps.scenario_args import (
    add_scan_flags,
    add_scenario_arguments,
    apply_scan_flags,
    load_from_args,
)
from rsv_drake.errors import RsvError
from rsv_drake.hardware.driver_rules import DriverRules, describe_driver_event, stop_event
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
    _add_driver_rule_flags(p)
    p.add_argument(
        "--realtime-priority",
        type=int,
        default=0,
        help="SCHED_FIFO priority 1-99 of the thread that steps the plant (the robot's clock); "
        "its frame worker stays on the default scheduler (default 0: the default scheduler)",
    )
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


def _add_driver_rule_flags(p: argparse.ArgumentParser) -> None:
    d = DriverRules()
    g = p.add_argument_group(
        "the real driver's rules",
        "With --driver-rules robot-sim keeps the rules of drake-iiwa-driver's `kuka_driver "
        "--torque_only --time_step=0.001` (DrakeFRITorqueOnlyDriver): status every 1 ms, a "
        "command within the start guard aborts, no command for the expiry time engages the "
        "driver's holding controller, an external joint torque over its limit or a joint "
        "within 1 deg of its limit stops the driver. Each rule that fires is reported; an abort "
        "or a stop ends robot-sim with exit status 1. The flags below (the driver's, in "
        "dashes) change one rule and go with --driver-rules.",
    )
    g.add_argument("--driver-rules", action="store_true", help="play the real driver's rules")
    g.add_argument(
        "--status-period",
        type=float,
        metavar="S",
        help=f"the driver's --time_step (s; default {d.status_period_s}, as --torque_only "
        "wants; the driver's own default is 0.005)",
    )
    g.add_argument(
        "--start-command-guard",
        type=float,
        metavar="S",
        help=f"no command this long after the first status (s; default "
        f"{d.start_command_guard_s}; 0: off)",
    )
    g.add_argument(
        "--command-expire",
        type=float,
        metavar="S",
        help=f"hold after this long without a command (s; default {d.command_expire_s})",
    )
    g.add_argument(
        "--no-command-expire", action="store_true", help="commands never expire (no holding)"
    )
    g.add_argument(
        "--torque-only-kp-scale", type=float, metavar="X", help="scale of the holding Kp"
    )
    g.add_argument(
        "--torque-only-kd-scale", type=float, metavar="X", help="scale of the holding Kd"
    )
    g.add_argument(
        "--ext-trq-limit",
        type=float,
        metavar="NM",
        help=f"external torque limit (N m; default {d.ext_trq_limit_nm}), times "
        "1,1,1,0.5,0.2,0.2,0.1 per joint",
    )
    g.add_argument(
        "--joint-ext-trq-limit",
        metavar="NM,...",
        help="7 comma-separated external torque limits (N m), overriding --ext-trq-limit",
    )
    g.add_argument("--no-torque-limits", action="store_true", help="no external torque limit")
    g.add_argument(
        "--joint-limit-margin",
        type=float,
        metavar="DEG",
        help=f"stop this far inside the joint limits (deg; default {d.joint_limit_margin_deg})",
    )
    g.add_argument("--no-joint-limits", action="store_true", help="no joint limit stop")


_DRIVER_RULE_FLAGS = {
    "status_period": "--status-period",
    "start_command_guard": "--start-command-guard",
    "command_expire": "--command-expire",
    "no_command_expire": "--no-command-expire",
    "torque_only_kp_scale": "--torque-only-kp-scale",
    "torque_only_kd_scale": "--torque-only-kd-scale",
    "ext_trq_limit": "--ext-trq-limit",
    "joint_ext_trq_limit": "--joint-ext-trq-limit",
    "no_torque_limits": "--no-torque-limits",
    "joint_limit_margin": "--joint-limit-margin",
    "no_joint_limits": "--no-joint-limits",
}


def driver_rules_from_args(args: argparse.Namespace) -> DriverRules | None:
    """The DriverRules of robot-sim's flags (None without --driver-rules), validated.

    Raises:
        RsvError: a rule's flag without --driver-rules, contradicting flags, a bad value.
    """
    given = [
        flag
        for name, flag in _DRIVER_RULE_FLAGS.items()
        if getattr(args, name, None) is not None and getattr(args, name) is not False
    ]
    if not args.driver_rules:
        if given:
            raise RsvError(f"{given[0]} changes a driver rule: it goes with --driver-rules")
        return None
    kw: dict = {}
    if args.status_period is not None:
        kw["status_period_s"] = args.status_period
    if args.start_command_guard is not None:
        kw["start_command_guard_s"] = args.start_command_guard
    if args.command_expire is not None and args.no_command_expire:
        raise RsvError("--command-expire and --no-command-expire contradict each other")
    if args.command_expire is not None:
        kw["command_expire_s"] = args.command_expire
    if args.no_command_expire:
        kw["command_expire_s"] = None
    if args.torque_only_kp_scale is not None:
        kw["torque_only_kp_scale"] = args.torque_only_kp_scale
    if args.torque_only_kd_scale is not None:
        kw["torque_only_kd_scale"] = args.torque_only_kd_scale
    if args.no_torque_limits and (
        args.ext_trq_limit is not None or args.joint_ext_trq_limit is not None
    ):
        raise RsvError("--no-torque-limits contradicts --ext-trq-limit / --joint-ext-trq-limit")
    if args.ext_trq_limit is not None:
        kw["ext_trq_limit_nm"] = args.ext_trq_limit
    if args.joint_ext_trq_limit is not None:
        try:
            values = tuple(float(x) for x in args.joint_ext_trq_limit.split(","))
        except ValueError:
            raise RsvError(
                f"--joint-ext-trq-limit takes 7 comma-separated numbers (N m), got "
                f"{args.joint_ext_trq_limit!r}"
            ) from None
        if len(values) != 7:
            raise RsvError(
                f"--joint-ext-trq-limit takes 7 comma-separated numbers (N m), got {len(values)}"
            )
        kw["joint_ext_trq_limit_nm"] = values
    if args.no_torque_limits:
        kw["ext_trq_limit_nm"] = None
    if args.joint_limit_margin is not None and args.no_joint_limits:
        raise RsvError("--joint-limit-margin and --no-joint-limits contradict each other")
    if args.joint_limit_margin is not None:
        kw["joint_limit_margin_deg"] = args.joint_limit_margin
    if args.no_joint_limits:
        kw["joint_limit_margin_deg"] = None
    rules = DriverRules(**kw)
    rules.validate()
    return rules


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
    driver_rules = driver_rules_from_args(args)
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
        driver_rules=driver_rules,
        realtime_priority=args.realtime_priority,
    )
    print(
        f"robot-sim: simulated {summary['sim_time_s']:.2f} s in {summary['wall_time_s']:.2f} s "
        f"(images: {summary['image_source']})"
    )
    driver = summary["driver"]
    if driver is not None:
        holds = driver["expiry_holds"]
        print(
            f"robot-sim: driver rules: {driver['statuses']} statuses every "
            f"{driver['rules']['status_period_s'] * 1e3:g} ms, {driver['commands']} commands, "
            f"{holds['count']} expiry holds ({holds['total_s'] * 1e3:.0f} ms, longest "
            f"{holds['longest_s'] * 1e3:.0f} ms)"
        )
    _write_json(args.json, summary)
    if driver is not None and driver["stop"] is not None:
        stop = driver["stop"]
        print(
            f"rsv robot-sim: the driver stopped at t = {stop['t_s']:.3f} s: "
            f"{describe_driver_event(stop_event(driver))}",
            file=sys.stderr,
        )
        return 1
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
