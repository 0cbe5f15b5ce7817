"""Phantom timings: ground truth, 0.2 mm label volume, file write, voxel lookup, continuous labels.

    PYTHONPATH=. python benchmarks/phantom_build.py [NAME] [--voxel-mm 0.2]

Prints medians over repeats (single process; numpy may use more than one thread for some ops).
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from rsv_drake.machine import describe_machine
from rsv_drake.phantom import THYROID_IDS, build_label_volume, load_phantom
from rsv_drake.phantom.mesh_volume import marching_tetrahedra, mesh_volume


def _median(fn, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("name", nargs="?", default="cirs074")
    ap.add_argument("--voxel-mm", type=float, default=0.2)
    args = ap.parse_args()
    print(f"machine: {describe_machine()}, numpy {np.__version__}")
    t_load, ph = _median(lambda: load_phantom(args.name), 3)
    print(f"load + validate {args.name}: {t_load * 1e3:.0f} ms")
    t_gt, gt = _median(lambda: load_phantom(args.name).ground_truth(), 3)
    print(
        f"ground truth: {gt['thyroid_ml']:.4f} ml (R {gt['lobes_ml']['right']:.4f}, "
        f"L {gt['lobes_ml']['left']:.4f}) in {t_gt:.2f} s (incl. load)"
    )
    t_vol, vol = _median(lambda: build_label_volume(ph, args.voxel_mm), 1)
    grid_ml = vol.count(THYROID_IDS) * vol.voxel_volume_m3 * 1e6
    print(
        f"label volume {vol.shape} at {args.voxel_mm} mm: {t_vol:.2f} s; thyroid by voxel "
        f"count {grid_ml:.4f} ml ({(grid_ml / gt['thyroid_ml'] - 1) * 100:+.3f} %)"
    )
    with tempfile.TemporaryDirectory() as tmp:
        t_w, path = _median(lambda: vol.write(Path(tmp) / "labels.nrrd"), 1)
        print(f"write compressed NRRD: {t_w:.2f} s, {path.stat().st_size / 1e6:.1f} MB")
    lo, hi = ph.thyroid_bounds()
    for step in (0.5e-3, 0.3e-3):
        t_m, (v, t) = _median(lambda s=step: marching_tetrahedra(ph.thyroid_implicit, lo, hi, s), 1)
        ml = mesh_volume(v, t) * 1e6
        print(
            f"surface mesh at {step * 1e3:.1f} mm: {len(t)} triangles, {ml:.4f} ml "
            f"({(ml / gt['thyroid_ml'] - 1) * 100:+.3f} %) in {t_m:.2f} s"
        )
    rng = np.random.default_rng(0)
    n = 500_000
    pts = np.stack(
        [rng.uniform(-0.02, 0.02, n), rng.uniform(-0.04, 0.04, n), rng.uniform(0.0, 0.05, n)], -1
    )
    t_s, _ = _median(lambda: vol.sample(pts), 7)
    print(f"LabelVolume.sample, {n} random points in the gland's box: {t_s * 1e3:.1f} ms median")
    # An image plane as the synthesizer samples it: 256 columns x 2000 rows, 38 x 45 mm.
    cu, cv = np.meshgrid(np.linspace(-0.019, 0.019, 256), np.linspace(0.0, 0.045, 2000))
    plane = np.stack([np.zeros_like(cu), 0.022 + cu, 0.046 - cv], -1)
    t_p, _ = _median(lambda: vol.sample(plane), 7)
    print(f"LabelVolume.sample, one 256 x 2000 image plane: {t_p * 1e3:.1f} ms median")
    t_l, _ = _median(lambda: ph.labels_at(pts), 3)
    print(f"Phantom.labels_at, {n} points: {t_l * 1e3:.0f} ms median")


if __name__ == "__main__":
    main()
