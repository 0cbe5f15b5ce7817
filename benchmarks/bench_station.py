"""Real-time factor of the closed contact loop (station + estimator + controller).

Runs the settled-contact experiment of ``rsv simulate`` (probe over the right lobe, 5 N) at plant
steps of 1 ms and 2 ms and prints the median real-time factor of several runs, the run's force
RMS error (which includes the end of the settling).
Usage: ``python benchmarks/bench_station.py [--repeats N]``.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics

import numpy as np

from rsv_drake.robot.contact_experiment import run_contact_experiment
from rsv_drake.scenario import load_scenario


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--hold", type=float, default=2.0, help="settled hold time (s)")
    args = parser.parse_args()
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"load average {os.getloadavg()[0]:.2f}, python {platform.python_version()}"
    )
    for h in (0.002, 0.001):
        scenario = load_scenario()
        scenario.plant_config.time_step = h
        rtfs, cpu_rtfs, rms = [], [], []
        for _ in range(args.repeats):
            r = run_contact_experiment(scenario, settle_s=1.0, hold_s=args.hold)
            rtfs.append(r.summary["real_time_factor"])
            cpu_rtfs.append(r.summary["cpu_real_time_factor"])
            rms.append(r.summary["force_n"]["rms_error"])
        print(
            f"plant step {h * 1000:.0f} ms: closed loop real-time factor median "
            f"{statistics.median(rtfs):.2f} (min {min(rtfs):.2f}, max {max(rtfs):.2f}, "
            f"{args.repeats} runs of {1.0 + args.hold:.1f} s); per CPU second "
            f"{statistics.median(cpu_rtfs):.2f}; "
            f"force rms error {np.median(rms):.3f} N"
        )


if __name__ == "__main__":
    main()
