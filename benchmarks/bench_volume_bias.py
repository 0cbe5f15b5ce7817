"""Voxel-count volume bias against grid spacing (0.2 to 1.0 mm) on an analytic ellipsoid.

Slices an ellipsoid (semi-axes 18 x 7 x 6 mm, 3.17 ml, lobe-like) with a freehand-like sweep
(0.12 mm pixels, frames 0.2 mm apart, +-2 degree wobble), compounds the labels by majority vote,
counts voxels and compares with 4/3 pi a b c. Writes out/bench/volume_bias.{json,png}.

Run: ``python benchmarks/bench_volume_bias.py``
"""

import json
from pathlib import Path

import numpy as np

from rsv_drake.reconstruction import grid_from_extent, reconstruct_labels, voxel_volume_ml
from rsv_drake.reconstruction.synthetic import ellipsoid_fn, linear_sweep, slice_labels


def main() -> None:
    a, b, c = 18.0, 7.0, 6.0
    center = np.array([20.0, 10.0, 8.0])
    true_ml = 4 / 3 * np.pi * a * b * c / 1000
    w, h, du = 170, 140, 0.12
    mats = linear_sweep(200, 0.2, (du, du), wobble_deg=2.0, width_px=w)
    labels = slice_labels(ellipsoid_fn(center, (a, b, c)), mats, h, w)
    rows = []
    for sp in np.round(np.arange(0.2, 1.01, 0.1), 2):
        errs = []
        for shift in np.linspace(0, 1, 4, endpoint=False):  # grid phase: bias, not luck
            lo = center - [a + 1, b + 1, c + 1] - shift * sp
            hi = center + [a + 1, b + 1, c + 1]
            vol = reconstruct_labels(labels, mats, grid_from_extent(lo, hi, sp))
            errs.append(100 * (voxel_volume_ml(vol) / true_ml - 1))
        rows.append(
            {
                "spacing_mm": float(sp),
                "bias_percent": float(np.mean(errs)),
                "sd_percent": float(np.std(errs)),
                "errors_percent": errs,
            }
        )
        print(
            f"spacing {sp:.1f} mm: bias {np.mean(errs):+.3f} % (sd {np.std(errs):.3f} % over "
            "4 grid phases)"
        )
    out = Path("out/bench")
    out.mkdir(parents=True, exist_ok=True)
    (out / "volume_bias.json").write_text(json.dumps({"true_ml": true_ml, "rows": rows}, indent=2))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sp = [r["spacing_mm"] for r in rows]
    fig, ax = plt.subplots(figsize=(5, 3.5))
    ax.errorbar(
        sp,
        [r["bias_percent"] for r in rows],
        yerr=[r["sd_percent"] for r in rows],
        marker="o",
        capsize=3,
    )
    ax.axhline(0, color="k", lw=0.5)
    ax.axhspan(-1, 1, color="g", alpha=0.1, label="within 1 %")
    ax.set_xlabel("voxel spacing (mm)")
    ax.set_ylabel("voxel-count volume error (%)")
    ax.set_title(f"ellipsoid {true_ml:.2f} ml, majority-vote label compounding")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "volume_bias.png", dpi=120)
    print(f"wrote {out / 'volume_bias.png'} and {out / 'volume_bias.json'}")


if __name__ == "__main__":
    main()
