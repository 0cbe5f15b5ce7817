"""Two processes over LCM in a private network namespace: ``rsv robot-sim`` and the
hardware-mode contact client, against the in-process simulation of the same contact.

Run (as root, which ``unshare -n`` needs):
``unshare -n sh -c 'ip link set lo up && ip route add 224.0.0.0/4 dev lo && python
benchmarks/hardware_two_process.py OUT_DIR [--kill-at 2.0]'``

Prints the measured force statistics of both runs, the real-time behaviour, the safety events
and, with ``--kill-at``, the stale-status trip latencies and what the recording holds.
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("out", type=Path)
    ap.add_argument("--settle", type=float, default=1.5)
    ap.add_argument("--hold", type=float, default=1.5)
    ap.add_argument("--kill-at", type=float, default=None)
    ap.add_argument("--image-rate", type=float, default=30.0)
    ap.add_argument("--no-in-process", action="store_true")
    args = ap.parse_args()

    from rsv_drake.apps.hardware_contact import force_statistics
    from rsv_drake.apps.two_process import run_two_process
    from rsv_drake.recording.sweep_log import read_sweep_log

    r = run_two_process(
        args.out,
        settle_s=args.settle,
        hold_s=args.hold,
        kill_at_s=args.kill_at,
        image_rate_hz=args.image_rate,
    )
    c = r["client"]
    f = c["force_measured_n"]
    print(
        f"hardware mode: force measured mean {f['mean']} rms error {f['rms_error']} "
        f"max {f['max']:.3f} N; torque <= {c['torque_max_fraction_of_limit']:.3f} of limits; "
        f"joint margin >= {c['joint_min_margin_rad']:.3f} rad; client stalls {c['stalls']} "
        f"({c['slipped_s'] * 1e3:.0f} ms)"
    )
    if r["robot_sim"]:
        rs = r["robot_sim"]
        print(
            f"robot-sim: {rs['sim_time_s']:.2f} s simulated, stalls {rs['stalls']} "
            f"({rs['slipped_s'] * 1e3:.0f} ms slipped), images {rs['image_source']}"
        )
    holds = [e for e in c["safety_events"] if e["kind"] != "safety_clear"]
    print(f"safety events: {len(holds)} trips; kinds {sorted({e['kind'] for e in holds})}")
    if "stale_status" in c:
        s = c["stale_status"]
        print(
            f"killed at client t = {r['killed']['at_client_s']} s; last status seen at "
            f"{s['last_status_arrival_s']:.3f} s; hold trip {s['hold_trip_latency_s']} s and "
            f"stop trip {s['stop_trip_latency_s']} s after their limits"
        )
    rec = args.out / "recording"
    if rec.exists():
        log = read_sweep_log(rec)
        dt = np.diff(log.frame_times)
        print(
            f"recording: {len(log.images)} frames (monotonic: {bool(np.all(dt > 0))}), "
            f"{len(log.pose_times)} poses up to t = {log.pose_times.max():.3f} s, "
            f"{len(log.events)} events, ignored bytes {log.ignored_bytes}"
        )
        r["recording"] = {
            "frames": len(log.images),
            "poses": len(log.pose_times),
            "events": len(log.events),
            "last_pose_s": float(log.pose_times.max()),
            "frames_monotonic": bool(np.all(dt > 0)),
            "ignored_bytes": log.ignored_bytes,
        }
    if not args.no_in_process:
        from rsv_drake.apps.contact_experiment import run_contact_experiment
        from rsv_drake.scenario import load_scenario

        run = run_contact_experiment(load_scenario(), settle_s=args.settle, hold_s=args.hold)
        fi = force_statistics(
            run.t_force, run.force_measured, after_s=args.settle, setpoint=f["setpoint"]
        )
        print(
            f"in-process: force measured mean {fi['mean']:.4f} rms error "
            f"{fi['rms_error']:.4f} max {fi['max']:.3f} N"
        )
        r["in_process_force_measured_n"] = fi
    (args.out / "summary.json").write_text(json.dumps(r, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
