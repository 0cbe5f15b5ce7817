"""Online against offline compounding of a scan recording: equal volumes, and what each costs.

Run: ``python benchmarks/bench_incremental_compounding.py RECORDING [--runs 3] [--no-bmode]``
with ``RECORDING`` the ``recording/`` folder of a ``rsv scan`` of the default scenario (its probe
and phantom pose are read from the default scan setup). Prints the volumes of
``compound_lobes(lobe_sweeps(...))`` and of an :class:`IncrementalCompounder` fed the recording's
two streams in arrival order (frames 6 ms after their image time, as the Recorder polls them;
the running lobe volume read after every frame, as a display would), whether they are equal to
the bit, and the median wall and CPU time of each over ``--runs`` runs (the online cost per
frame is the feed's CPU time over the frames taken).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np


def _scan_geometry():
    """The default scan scenario's Image-to-Probe calibration and X_WN (4x4)."""
    from rsv_drake.scenario import load_scenario

    scenario = load_scenario(data="ultrasound: {}")
    return scenario.ultrasound.geometry().image_to_probe_mm, scenario.X_WN().GetAsMatrix4()


def _equal(a, b) -> bool:
    pairs = zip(a.masks + a.bmode + [a.union], b.masks + b.bmode + [b.union], strict=True)
    return (
        all(
            va.grid.shape_xyz == vb.grid.shape_xyz
            and va.grid.origin_mm == vb.grid.origin_mm
            and np.array_equal(va.data, vb.data)
            for va, vb in pairs
        )
        and a.lobe_ml == b.lobe_ml
        and a.volume_ml == b.volume_ml
        and a.frames == b.frames
        and a.dropped_frames == b.dropped_frames
    )


def main() -> None:
    from rsv_drake.reconstruction.incremental import IncrementalCompounder
    from rsv_drake.reconstruction.lobes import compound_lobes, lobe_sweeps
    from rsv_drake.recording.sweep_log import read_sweep_log

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("recording")
    p.add_argument("--runs", type=int, default=3)
    p.add_argument("--no-bmode", action="store_true", help="compound the masks only")
    args = p.parse_args()
    bmode = not args.no_bmode
    probe, X_WN = _scan_geometry()
    log = read_sweep_log(args.recording)
    events = sorted(
        [(t, 0, i) for i, t in enumerate(log.pose_times)]
        + [(t + 0.006, 1, i) for i, t in enumerate(log.frame_times)]
    )
    offline_s, offline_cpu, online_s, online_cpu, finish_s = [], [], [], [], []
    for _ in range(args.runs):
        w0, c0 = time.perf_counter(), time.process_time()
        offline = compound_lobes(lobe_sweeps(log, X_WN, images=bmode), probe, bmode=bmode)
        offline_s.append(time.perf_counter() - w0)
        offline_cpu.append(time.process_time() - c0)
        inc = IncrementalCompounder(image_to_probe_mm=probe, X_WN=X_WN, bmode=bmode)
        w0, c0 = time.perf_counter(), time.process_time()
        for _, kind, i in events:
            if kind == 0:
                inc.add_pose(log.pose_times[i], log.X_WP[i])
            else:
                inc.add_frame(log.frame_times[i], log.frame_lobes[i], log.images[i], log.masks[i])
                inc.lobe_volume_ml()
        online_s.append(time.perf_counter() - w0)
        online_cpu.append(time.process_time() - c0)
        w0 = time.perf_counter()
        online = inc.finish()
        finish_s.append(time.perf_counter() - w0)
    n = sum(online.frames)
    print(f"recording: {len(log.images)} frames, {len(log.pose_times)} poses; bmode {bmode}")
    print(f"offline compound_lobes: lobes {offline.lobe_ml} ml, total {offline.volume_ml} ml")
    print(f"online IncrementalCompounder: lobes {online.lobe_ml} ml, total {online.volume_ml} ml")
    print(f"equal to the bit: {_equal(online, offline)}")
    print(f"running lobe volume before the end: {inc.lobe_volume_ml():.4f} ml")
    med = statistics.median
    print(
        f"offline (lobe_sweeps + compound_lobes): median {med(offline_s):.2f} s wall, "
        f"{med(offline_cpu):.2f} s CPU, of {args.runs} runs"
    )
    print(
        f"online feed: median {med(online_s):.2f} s wall, {med(online_cpu):.2f} s CPU "
        f"({1e3 * med(online_cpu) / max(n, 1):.1f} ms CPU per frame over {n} frames); "
        f"finish(): median {med(finish_s):.2f} s"
    )


if __name__ == "__main__":
    main()
