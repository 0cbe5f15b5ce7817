"""Compounding benchmark: 300 frames of 512 x 256 pixels into a 0.3 mm grid (time, peak memory)."""

from __future__ import annotations

import resource
import time
import tracemalloc

import numpy as np

from rsv_drake.machine import machine_info
from rsv_drake.reconstruction.compounding import reconstruct
from rsv_drake.reconstruction.plus_config import ReconstructionSettings
from rsv_drake.reconstruction.synthetic import linear_sweep


def run_compound_benchmark(
    n_frames: int = 300,
    height_px: int = 512,
    width_px: int = 256,
    spacing_mm: float = 0.3,
    repeats: int = 3,
    methods: tuple[str, ...] = ("NEAREST_NEIGHBOR", "LINEAR"),
    seed: int = 0,
) -> dict:
    """Time ``reconstruct`` on a synthetic freehand sweep; returns figures as a dict.

    The sweep: frames 40 mm wide and 50 mm deep, 0.2 mm apart with a +-3 degree wobble, random
    uint8 speckle. Times are medians over ``repeats`` after one warm-up (JIT compile) run; peak
    memory is tracemalloc's peak of Python/numpy allocations during one run, plus the process's
    maximum resident set size.
    """
    rng = np.random.default_rng(seed)
    frames = rng.integers(0, 256, size=(n_frames, height_px, width_px), dtype=np.uint8)
    mats = linear_sweep(
        n_frames, 0.2, (40.0 / width_px, 50.0 / height_px), wobble_deg=3.0, width_px=width_px
    )
    results: dict = {
        "frames": n_frames,
        "frame_shape_hw": [height_px, width_px],
        "pixels": int(frames.size),
        "spacing_mm": spacing_mm,
        "machine": machine_info(),
        "methods": {},
    }
    for method in methods:
        settings = ReconstructionSettings(
            spacing_mm=(spacing_mm,) * 3, interpolation=method, compounding="MEAN"
        )
        t0 = time.perf_counter()
        vol = reconstruct(frames, mats, settings)
        first = time.perf_counter() - t0
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            vol = reconstruct(frames, mats, settings)
            times.append(time.perf_counter() - t0)
        tracemalloc.start()
        reconstruct(frames, mats, settings)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        results["methods"][method] = {
            "seconds": float(np.median(times)),
            "seconds_all": times,
            "first_call_seconds": first,
            "peak_traced_mb": peak / 1e6,
            "grid_shape_xyz": list(vol.grid.shape_xyz),
            "voxels_hit_fraction": vol.info["voxels_hit"] / vol.grid.n_voxels,
        }
    results["max_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    first_method = methods[0]
    results["seconds"] = results["methods"][first_method]["seconds"]
    results["seconds_method"] = first_method
    return results
