"""The robotic scan in two processes over LCM (``rsv robot-sim --seed N`` and ``rsv scan
--hardware --seed N``) against the in-process simulated scan of the same seed.

Run (as root, which ``unshare -n`` needs):
``unshare -n sh -c 'ip link set lo up && ip route add 224.0.0.0/4 dev lo && python
benchmarks/scan_two_process.py OUT_DIR [--seed 3] [--lobes right left] [--kill-at 2.5]'``

Prints both volumes and their difference (%), the lobes' frames, the safety events and pacing
stalls of the hardware run, and, with ``--kill-at`` (scan time, s; with ``--kill-in-mode MODE``
counted from the scan entering that guidance mode), the scan's exit line and the stale-status trip
latencies. Writes ``OUT_DIR/summary.json``.
"""

import argparse
import json
import sys
import time
from pathlib import Path

from rsv_drake.machine import describe_machine


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("out", type=Path)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--lobes", nargs="+", default=["right", "left"])
    ap.add_argument("--nominal-placement", action="store_true")
    ap.add_argument("--corrections", default="both")
    ap.add_argument("--kill-at", type=float, default=None)
    ap.add_argument("--weights", default=None)
    ap.add_argument("--realtime-rate", type=float, default=1.0)
    ap.add_argument("--max-sim-time", type=float, default=240.0)
    ap.add_argument("--no-in-process", action="store_true")
    args = ap.parse_args()

    from rsv_drake.apps.scan.run import ScanOptions, run_scan
    from rsv_drake.apps.scan.two_process import run_two_process_scan

    lobes = tuple(args.lobes)
    print(f"machine: {describe_machine()}")
    r = run_two_process_scan(
        args.out / "two_process",
        seed=args.seed,
        lobes=lobes,
        nominal_placement=args.nominal_placement,
        corrections=args.corrections,
        kill_at_s=args.kill_at,
        weights=args.weights,
        realtime_rate=args.realtime_rate,
        max_sim_time_s=args.max_sim_time,
    )
    summary = {"two_process": r, "seed": args.seed, "lobes": lobes, "args": vars(args)}
    print(f"two processes: rsv scan --hardware exit {r['returncode']} after {r['wall_s']:.0f} s")
    if r["report"] is not None:
        rep = r["report"]
        link = rep.get("link", {})
        print(
            f"  volume {rep['volume_ml']:.3f} ml (ground truth {rep['ground_truth_ml']:.3f} ml, "
            f"{rep['error_percent']:+.2f} %), ends {rep['ends_found']}, frames "
            f"{[lobe['frames'] for lobe in rep['lobes']]}, sim {rep['sim_time_s']:.1f} s"
        )
        print(
            f"  force ({rep['force_source']}): mean {rep['force_n']['mean']:.2f} N, "
            f"RMS error {rep['force_n']['rms_error']:.3f} N, max {rep['force_n']['max']:.2f} N"
        )
        print(
            f"  pacing stalls {link.get('stalls')} ({1e3 * link.get('slipped_s', 0):.0f} ms), "
            f"frames received {link.get('frames_received')}, dropped "
            f"{link.get('dropped_frames')}"
        )
        trips = [e for e in rep["safety"]["events"] if e["kind"] != "safety_clear"]
        print(f"  safety trips: {len(trips)} {sorted({e['kind'] for e in trips})}")
    if r["stopped"] is not None:
        st = r["stopped"]
        print(f"  killed at scan t = {r['killed']['at_scan_s']} s; exit line: {r['last_line']}")
        stale = st["safety"].get("stale_status")
        if stale:
            print(
                f"  last status at {stale['last_status_arrival_s']:.3f} s; hold trip "
                f"{1e3 * stale['hold_trip_latency_s']:.1f} ms and stop trip "
                f"{1e3 * stale['stop_trip_latency_s']:.1f} ms after their limits; "
                f"{st['frames_recorded']} frames recorded"
            )
    if r["robot_sim"]:
        rs = r["robot_sim"]
        print(
            f"  robot-sim: {rs['sim_time_s']:.1f} s simulated, stalls {rs['stalls']} "
            f"({rs['slipped_s'] * 1e3:.0f} ms slipped)"
        )
    if not args.no_in_process and r["report"] is not None:
        wall = time.perf_counter()
        ref = run_scan(
            ScanOptions(
                out_dir=args.out / "in_process",
                seed=args.seed,
                lobes=lobes,
                randomize_placement=not args.nominal_placement,
                corrections=args.corrections,
                weights=args.weights,
                max_sim_time_s=args.max_sim_time,
                write_figures=False,
                progress=False,
            )
        )
        diff = 100.0 * (r["report"]["volume_ml"] / ref["volume_ml"] - 1.0)
        print(
            f"in process: volume {ref['volume_ml']:.3f} ml, ends {ref['ends_found']}, frames "
            f"{[lobe['frames'] for lobe in ref['lobes']]}, sim {ref['sim_time_s']:.1f} s in "
            f"{time.perf_counter() - wall:.0f} s"
        )
        print(f"two processes vs in process: {diff:+.2f} % volume")
        summary["in_process"] = ref
        summary["volume_difference_percent"] = diff
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2, default=str) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
