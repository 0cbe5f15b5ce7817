"""Real-time factor of the closed contact loop (station + estimator + controller).

Runs the contact experiments of ``rsv simulate`` (probe over the right lobe, 5 N: settled hold,
a 20 degree tilt, a 50 mm slide) at plant steps of 1, 2, 4 and 5 ms and prints, per step, the
median real-time factor of the hold runs and each experiment's force RMS error (which includes
the end of the settling) and peak force, so a plant step is chosen from the forces it gives.
Usage: ``python benchmarks/bench_station.py [--repeats N] [--steps-ms 1 2 4 5]``.
"""

from __future__ import annotations

import argparse
import statistics

import numpy as np

from rsv_drake.apps.contact_experiment import run_contact_experiment
from rsv_drake.machine import describe_machine
from rsv_drake.scenario import load_scenario


def _scenario_at(step_s: float):
    """The default scenario with the plant step ``step_s``."""
    scenario = load_scenario()
    scenario.plant_config.time_step = step_s
    return scenario


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--hold", type=float, default=2.0, help="settled hold time (s)")
    parser.add_argument("--steps-ms", type=float, nargs="+", default=[1.0, 2.0, 4.0, 5.0])
    args = parser.parse_args()
    print(f"machine: {describe_machine()}")
    for h in (ms / 1000.0 for ms in args.steps_ms):
        scenario = _scenario_at(h)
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
        for label, kwargs in (
            ("tilt 20 deg", {"tilt_deg": 20.0}),
            ("slide 50 mm", {"slide_m": 0.05, "slide_speed_m_s": 0.0075}),
        ):
            f = run_contact_experiment(_scenario_at(h), settle_s=1.0, hold_s=1.0, **kwargs).summary
            print(
                f"  {label}: force rms error {f['force_n']['rms_error']:.3f} N, "
                f"max {f['force_n']['max']:.2f} N"
            )


if __name__ == "__main__":
    main()
