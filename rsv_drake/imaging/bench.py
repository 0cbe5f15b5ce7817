"""Synthesizer speed benchmark: frames per second on one core at the default probe size.

Times the whole per-frame work of :func:`rsv_drake.imaging.bmode.synthesize_frame` (label sampling
through the sampler, speckle, convolution, envelope, compression) on a sweep of poses over the
analytic neck, sampled through a 0.2 mm label volume as the station does, with partial coupling and
indentation. OpenCV and torch run single-threaded; the numba loops are single-threaded by design.

The lead wires it as ``rsv bench synth [--frames N] [--json OUT]``: register
``"synth": ("rsv_drake.imaging.bench", "configure_bench_synth")`` in the bench registry.
"""

from __future__ import annotations

import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from rsv_drake.machine import describe_machine, machine_info

SCANNER_FPS = 30.0  # the paper's scanner frame rate


def _single_thread() -> None:
    import cv2

    cv2.setNumThreads(1)
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(1)


def run_bench_synth(frames: int = 200, json_out: str | Path | None = None, seed: int = 0) -> dict:
    """Synthesize ``frames`` frames along a sweep and report the one-core frame rate.

    Args:
        frames: frames to time (after a warm-up frame that includes JIT compilation).
        json_out: optional path of a JSON file with the result.
        seed: scatterer seed.

    Returns:
        dict with ``frames_per_second`` (from the median frame time), ``ratio_to_scanner``
        (frames_per_second / 30), ``median_ms``, ``p90_ms``, ``first_frame_s``, image shape and
        machine facts.
    """
    from rsv_drake.errors import RsvError
    from rsv_drake.imaging.bmode import synthesize_frame
    from rsv_drake.imaging.probe import ProbeConfig
    from rsv_drake.imaging.sampling import VolumeLabelSampler
    from rsv_drake.imaging.testing import AnalyticNeck, probe_pose
    from rsv_drake.imaging.tissue import TissueAcoustics

    if frames < 1:
        raise RsvError(f"bench synth: frames must be at least 1, got {frames}")
    _single_thread()
    config = ProbeConfig()
    acoustics = TissueAcoustics()
    volume, origin, spacing = AnalyticNeck().voxelize(spacing_m=0.2e-3)
    sampler = VolumeLabelSampler(volume, origin, spacing)
    coupling = np.ones(config.n_elements)
    coupling[: config.n_elements // 10] = 0.0  # a contact shadow on one side
    lateral = np.linspace(-1.0, 1.0, config.n_cols)
    indentation = 0.003 * np.clip(1.0 - lateral**2, 0.0, 1.0)  # deepest under the face centre

    def pose(i: int) -> np.ndarray:
        x = -0.015 + 0.03 * (i % 100) / 100.0
        return probe_pose(x_m=x, y_m=-0.013, face_z_m=-0.003, roll_rad=0.02 * np.sin(i))

    t0 = time.perf_counter()
    synthesize_frame(pose(0), sampler, coupling, indentation, config, acoustics, seed)
    first = time.perf_counter() - t0
    times = []
    cpu_times = []
    for i in range(frames):
        X = pose(i + 1)
        t0 = time.perf_counter()
        c0 = time.thread_time()
        synthesize_frame(X, sampler, coupling, indentation, config, acoustics, seed)
        cpu_times.append(time.thread_time() - c0)
        times.append(time.perf_counter() - t0)
    median = statistics.median(times)
    fps = 1.0 / median
    cpu_median = statistics.median(cpu_times)
    result = {
        "frames": frames,
        "frames_per_second": fps,
        "ratio_to_scanner": fps / SCANNER_FPS,
        "scanner_frames_per_second": SCANNER_FPS,
        "median_ms": median * 1e3,
        "mean_ms": statistics.fmean(times) * 1e3,
        "p90_ms": float(np.percentile(times, 90)) * 1e3,
        "min_ms": min(times) * 1e3,
        # CPU time of this thread per frame: the one-core cost even when other processes compete
        # for the cores (wall-clock figures above then include waiting).
        "cpu_median_ms": cpu_median * 1e3,
        "cpu_frames_per_second": 1.0 / cpu_median,
        "first_frame_s": first,
        "image_shape_hw": list(config.shape),
        "pixel_mm": [config.dz * 1e3, config.dy * 1e3],
        "threads": 1,
        "machine": machine_info(),
    }
    if json_out is not None:
        Path(json_out).write_text(json.dumps(result, indent=2) + "\n")
    return result


def format_result(r: dict) -> str:
    """Human-readable summary of :func:`run_bench_synth`'s result."""
    h, w = r["image_shape_hw"]
    return (
        f"synth: {r['frames']} frames of {h} x {w} pixels ({r['pixel_mm'][0]:.3f} x "
        f"{r['pixel_mm'][1]:.3f} mm), one core: median {r['median_ms']:.2f} ms "
        f"(p90 {r['p90_ms']:.2f}, min {r['min_ms']:.2f}) -> {r['frames_per_second']:.1f} "
        f"frames/s, {r['ratio_to_scanner']:.2f}x the scanner's "
        f"{r['scanner_frames_per_second']:.0f} frames/s; "
        f"CPU time {r['cpu_median_ms']:.2f} ms -> {r['cpu_frames_per_second']:.1f} frames/s "
        f"(first frame {r['first_frame_s']:.2f} s incl. JIT) on {describe_machine(r['machine'])}"
    )


def configure_bench_synth(parser) -> None:
    """B-mode synthesizer speed: frames/s on one core at the default probe size"""
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument("--json", help="write {frames_per_second, ...} as JSON")
    parser.set_defaults(func=_bench_synth)


def _bench_synth(args) -> int:
    r = run_bench_synth(frames=args.frames, json_out=args.json)
    print(format_result(r))
    return 0
