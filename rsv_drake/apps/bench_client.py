"""``rsv bench client``: what real time needs, measured on a two-process hardware scan.

Runs ``rsv robot-sim`` and ``rsv scan --hardware`` as two processes on one LCM bus (in a
private network namespace: the command re-runs itself under ``unshare -n`` when the network has
more than loopback) and prints, with the machine:

- the client's command path: command latency from status arrival to command publish (p50,
  p99, max), command periods over 10 ms and over the driver's 50 ms expiry, statuses skipped
  (a newer one was waiting), the client's clock minus the robot's;
- safety trips of any kind, frames received and dropped by the client, frames the segmenter
  could not take (its worker was busy), the mask latency;
- CPU per second of scan, per component and for the whole client and robot-sim;
- robot-sim's stalls and, with ``--driver-rules``, every rule of drake-iiwa-driver that fired;
- with ``--in-process``, the in-process scan of the same seed and the volume difference.
"""

from __future__ import annotations

import json
import os
import shlex
import subprocess
import sys
import time
from pathlib import Path


def configure(parser) -> None:
    """the two-process hardware scan's real-time figures (command latency, CPU per component)"""
    parser.add_argument("--out", type=Path, default=Path("out/bench_client"))
    parser.add_argument("--seed", type=int, default=21)
    parser.add_argument("--lobes", nargs="+", default=["right", "left"])
    parser.add_argument("--corrections", default="both")
    parser.add_argument("--nominal-placement", action="store_true")
    parser.add_argument("--weights", default=None)
    parser.add_argument("--max-sim-time", type=float, default=240.0)
    parser.add_argument("--scenario-text", default=None, help="both scans' --scenario-text")
    parser.add_argument(
        "--driver-rules", action="store_true", help="robot-sim plays drake-iiwa-driver's rules"
    )
    parser.add_argument(
        "--status-period", type=float, default=None, help="robot-sim's status period (s)"
    )
    parser.add_argument(
        "--start-order", choices=("robot-first", "client-first"), default="robot-first"
    )
    parser.add_argument(
        "--realtime-priority",
        type=int,
        default=0,
        help="the scan's --realtime-priority (SCHED_FIFO of its status loop; default 0: none)",
    )
    parser.add_argument(
        "--robot-sim-realtime-priority",
        type=int,
        default=0,
        help="robot-sim's --realtime-priority (SCHED_FIFO of its plant's thread; default 0)",
    )
    parser.add_argument("--in-process", action="store_true", help="also the in-process scan")
    parser.add_argument("--json", type=Path, default=None, help="write the figures as JSON")
    parser.set_defaults(func=run)


def run(args) -> int:
    from rsv_drake.apps.two_process import in_namespace_command, only_loopback

    if not only_loopback():
        if os.environ.get("RSV_BENCH_IN_NAMESPACE"):
            print("rsv bench client: the namespace still has a network", file=sys.stderr)
            return 2
        argv = [sys.executable, "-m", "rsv_drake.cli", *sys.argv[1:]]
        cmd = in_namespace_command(f"RSV_BENCH_IN_NAMESPACE=1 {shlex.join(argv)}")
        try:
            return subprocess.call(cmd)
        except FileNotFoundError:
            print(
                "rsv bench client: needs unshare (util-linux) to run in a private network "
                "namespace, as root",
                file=sys.stderr,
            )
            return 2
    figures = measure(args)
    for line in describe(figures):
        print(line)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(figures, indent=1, default=str) + "\n")
    return 0


def measure(args) -> dict:
    """Run the two processes (and the in-process scan) and collect the figures."""
    from rsv_drake.apps.scan.two_process import run_two_process_scan
    from rsv_drake.machine import describe_machine

    text = ("--scenario-text", args.scenario_text) if args.scenario_text else ()
    rs_args = ["--driver-rules"] if args.driver_rules else []
    if args.status_period is not None:
        rs_args += ["--status-period", str(args.status_period)]
    rt = ("--realtime-priority", str(args.realtime_priority)) if args.realtime_priority else ()
    if args.robot_sim_realtime_priority:
        rs_args += ["--realtime-priority", str(args.robot_sim_realtime_priority)]
    r = run_two_process_scan(
        args.out / "two_process",
        seed=args.seed,
        lobes=tuple(args.lobes),
        nominal_placement=args.nominal_placement,
        corrections=args.corrections,
        weights=args.weights,
        max_sim_time_s=args.max_sim_time,
        scan_args=("--no-figures", *text, *rt),
        robot_sim_args=tuple(rs_args),
        start_order=args.start_order,
    )
    figures = {"machine": describe_machine(), "args": vars(args), "two_process": r}
    if args.in_process:
        from rsv_drake.cli import main as rsv

        argv = ["scan", "--seed", str(args.seed), "--lobes", *args.lobes, "--no-figures"]
        argv += ["--corrections", args.corrections, "--max-sim-time", str(args.max_sim_time)]
        argv += ["--out", str(args.out / "in_process")]
        argv += ["--nominal-placement"] if args.nominal_placement else []
        argv += ["--weights", args.weights] if args.weights else []
        argv += list(text)
        wall = time.perf_counter()
        code = rsv(argv)
        report = args.out / "in_process" / "report.json"
        figures["in_process"] = json.loads(report.read_text()) if code == 0 else None
        figures["in_process_wall_s"] = time.perf_counter() - wall
    return figures


def _ms(d: dict | None) -> str:
    if not d or d.get("p50") is None:
        return "n/a"
    return f"p50 {d['p50']:.2f} / p99 {d['p99']:.2f} / max {d['max']:.2f} ms"


def _cpu_lines(prefix: str, cpu: dict | None) -> list[str]:
    if not cpu:
        return []
    parts = ", ".join(f"{name} {v['cpu_s_per_s']:.3f}" for name, v in cpu["components"].items())
    return [
        f"{prefix} CPU {cpu['process_cpu_s_per_s']:.2f} core-s per s of scan "
        f"(rest: plant, Drake's systems, loop, torch's own threads "
        f"{cpu['rest_cpu_s_per_s']:.3f}); per component: {parts}"
    ]


def describe(figures: dict) -> list[str]:
    """The figures as lines of text."""
    r = figures["two_process"]
    out = [f"machine: {figures['machine']}"]
    out.append(
        f"two processes: rsv scan --hardware exit {r['returncode']} after {r['wall_s']:.0f} s"
    )
    rep = r["report"] or r["stopped"]
    if rep is None:
        out.append(f"  no report: {r['last_line']}")
        return out
    if r["report"] is not None:
        out.append(
            f"  volume {rep['volume_ml']:.3f} ml (ground truth {rep['ground_truth_ml']:.3f} ml, "
            f"{rep['error_percent']:+.2f} %), ends {rep['ends_found']}, frames "
            f"{[lobe['frames'] for lobe in rep['lobes']]}, {rep['sim_time_s']:.1f} s of scan"
        )
    else:
        out.append(f"  stopped: {r['last_line']}")
    link = rep.get("link") or {}
    loop = link.get("status_loop") or {}
    if loop:
        out.append(
            f"  command latency (status arrival to publish) {_ms(loop['command_latency_ms'])}; "
            f"periods {_ms(loop['command_period_ms'])}, {loop['command_periods_over_10ms']} over "
            f"10 ms, {loop['command_periods_over_expiry']} over 50 ms"
        )
        out.append(
            f"  statuses {loop['statuses']} ({loop['statuses_skipped']} skipped, a newer one "
            f"waiting; period {loop['status_period_ms']} ms), wall-clock advances "
            f"{loop['free_runs']}, client clock minus robot clock {_ms(loop['clock_lead_ms'])}, "
            f"first command {loop['first_command_after_first_status_s']} s after the first status; "
            f"loop thread {loop.get('scheduler', 'default')}"
        )
    trips = [e for e in rep["safety"]["events"] if e["kind"] != "safety_clear"]
    out.append(f"  safety trips: {len(trips)} {sorted({e['kind'] for e in trips})}")
    seg = link.get("segmenter") or {}
    out.append(
        f"  frames received {link.get('frames_received')}, dropped by the link "
        f"{link.get('dropped_frames')}; segmented {seg.get('frames_segmented')} of "
        f"{seg.get('frames_seen')} (mask latency {_ms(seg.get('mask_latency_ms'))})"
    )
    out += _cpu_lines("  client", rep.get("cpu"))
    rs = r.get("robot_sim")
    if rs:
        out.append(
            f"  robot-sim: {rs['sim_time_s']:.1f} s simulated in {rs['wall_time_s']:.1f} s, "
            f"stalls {rs['stalls']} ({rs['slipped_s'] * 1e3:.0f} ms slipped)"
        )
        drv = rs.get("driver")
        if drv:
            holds = drv["expiry_holds"]["holds"]
            # the scan's end on the robot's clock: a hold after it is the driver holding the arm
            # once the client has stopped, as it should
            t0 = loop.get("robot_time_at_start_s")
            t_end = None if t0 is None else t0 + rep["sim_time_s"]
            during = [h for h in holds if t_end is None or h["t_s"] < t_end]
            out.append(
                f"  driver rules: {drv['statuses']} statuses, {drv['commands']} commands, first "
                f"{drv['first_command_after_first_status_s']} s after the first status; expiry "
                f"holds during the scan {len(during)} "
                f"({sum(h['duration_s'] for h in during):.3f} s), after it "
                f"{len(holds) - len(during)}; stop: {drv['stop']}"
            )
        out += _cpu_lines("  robot-sim", rs.get("cpu"))
    ref = figures.get("in_process")
    if ref and r["report"] is not None:
        diff = 100.0 * (r["report"]["volume_ml"] / ref["volume_ml"] - 1.0)
        out.append(
            f"in process: volume {ref['volume_ml']:.3f} ml, frames "
            f"{[lobe['frames'] for lobe in ref['lobes']]}, {ref['sim_time_s']:.1f} s in "
            f"{figures['in_process_wall_s']:.0f} s; two-process minus in-process {diff:+.2f} %"
        )
    return out
