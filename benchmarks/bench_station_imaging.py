"""Benchmark: real-time factor of the contact loop with and without the simulated scanner.

Usage: python benchmarks/bench_station_imaging.py [--duration S] [--rate HZ] [--frames N]
    [--json OUT]

Runs the closed contact loop (probe placed over the right lobe, force ramped to 5 N, held) for
``--duration`` simulated seconds at the scenario's 2 ms plant step, once with ``ultrasound: null``
and once with the synthesizer at ``--rate`` Hz, and prints wall-clock and CPU real-time factors
(simulated time over wall / process CPU time). Then profiles the synthesizer's per-frame work at
the settled contact, ``--frames`` times each: contact patch extraction (Drake ContactSurface to
numpy), per-element face pressure, pressure-to-coupling map and indentation, and the B-mode
synthesis itself (medians, single-threaded OpenCV).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import cv2  # noqa: E402
import numpy as np  # noqa: E402
from pydrake.systems.analysis import Simulator  # noqa: E402
from pydrake.systems.framework import DiagramBuilder  # noqa: E402

from rsv_drake.apps.contact_loop import AddContactLoop  # noqa: E402
from rsv_drake.imaging.contact_coupling import (  # noqa: E402
    coupling_from_pressure,
    face_pressure_profile,
)
from rsv_drake.machine import describe_machine, machine_info  # noqa: E402
from rsv_drake.robot import contact_analysis  # noqa: E402
from rsv_drake.robot.contact_analysis import patch_from_contact_results  # noqa: E402
from rsv_drake.scenario import SimUltrasound, load_scenario  # noqa: E402


def _run(scenario, duration: float):
    builder = DiagramBuilder()
    cd = AddContactLoop(builder, scenario)
    sim = Simulator(builder.Build())
    ctx = sim.get_mutable_context()
    cd.place_arm(ctx)
    sim.Initialize()
    sim.AdvanceTo(0.05)  # JIT and first-call costs outside the timing
    w0, c0 = time.perf_counter(), time.process_time()
    sim.AdvanceTo(0.05 + duration)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    return cd, sim, duration / wall, duration / cpu


def _median_ms(fn, n: int) -> float:
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=2.0, help="simulated seconds per run")
    parser.add_argument("--rate", type=float, default=30.0, help="frame rate (Hz)")
    parser.add_argument("--frames", type=int, default=30, help="frames per profile stage")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    cv2.setNumThreads(1)

    base = load_scenario()
    _, _, rtf_off, cpu_off = _run(base, args.duration)
    imaging = load_scenario()
    imaging.ultrasound = SimUltrasound(rate_hz=args.rate)
    cd, sim, rtf_on, cpu_on = _run(imaging, args.duration)

    synth = cd.station.GetSubsystemByName("ultrasound")
    sctx = synth.GetMyContextFromRoot(sim.get_context())
    X_WP = synth.GetInputPort("probe.pose_true").Eval(sctx)
    results = synth.GetInputPort("contact_results").Eval(sctx)
    gid = synth._gid
    cfg = synth.imager.config
    patch = patch_from_contact_results(results, gid)

    def profile(fn=face_pressure_profile):
        return fn(
            patch, X_WP, face_width_m=cfg.width_m, face_thickness_m=0.01, n_elements=cfg.n_elements
        )

    reference = profile(contact_analysis.face_pressure_profile)
    max_diff = float(np.max(np.abs(profile() - reference)))

    X_NP = synth._X_NW @ X_WP.GetAsMatrix4()
    coupling = synth.coupling_from_contact(X_WP, results)
    indentation = synth.imager.indentation(X_NP)
    n = args.frames
    stages = {
        "patch_extraction_ms": _median_ms(lambda: patch_from_contact_results(results, gid), n),
        "pressure_profile_ms": _median_ms(profile, n),
        "coupling_map_ms": _median_ms(lambda: coupling_from_pressure(profile()), n)
        - _median_ms(profile, n),
        "indentation_ms": _median_ms(lambda: synth.imager.indentation(X_NP), n),
        "synthesis_ms": _median_ms(lambda: synth.imager.frame(X_NP, coupling, indentation), n),
        "whole_frame_ms": _median_ms(lambda: synth.compute_frame(X_WP, results), n),
    }
    wrapper = stages["whole_frame_ms"] - stages["synthesis_ms"]
    numpy_ms = _median_ms(lambda: profile(contact_analysis.face_pressure_profile), n)
    result = {
        "duration_s": args.duration,
        "rate_hz": args.rate,
        "time_step_s": base.plant_config.time_step,
        "rtf_without_imaging": rtf_off,
        "cpu_rtf_without_imaging": cpu_off,
        "rtf_with_imaging": rtf_on,
        "cpu_rtf_with_imaging": cpu_on,
        "contact_triangles": patch.num_triangles,
        "coupled_elements": int(np.count_nonzero(coupling > 0.5)),
        **stages,
        "wrapper_overhead_ms": wrapper,
        "pressure_profile_numpy_reference_ms": numpy_ms,
        "profile_max_abs_diff_pa": max_diff,
        "machine": machine_info(),
    }
    print(
        f"contact loop, {args.duration:.1f} s simulated at a {result['time_step_s'] * 1e3:.0f} ms "
        f"step: real-time factor {rtf_off:.2f} (CPU {cpu_off:.2f}) without imaging, "
        f"{rtf_on:.2f} (CPU {cpu_on:.2f}) with {args.rate:.0f} Hz imaging"
    )
    print(
        "per frame (median ms): "
        + ", ".join(f"{k[:-3]} {v:.2f}" for k, v in stages.items())
        + f"; wrapper overhead {wrapper:.2f} ms ({patch.num_triangles} contact triangles)"
    )
    print(
        f"face pressure profile: compiled {stages['pressure_profile_ms']:.3f} ms vs numpy "
        f"reference {numpy_ms:.2f} ms, max difference {max_diff:.3g} Pa"
    )
    print(f"machine: {describe_machine(result['machine'])}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=2)


if __name__ == "__main__":
    main()
