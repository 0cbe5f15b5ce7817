"""Orthogonal slice images of a phantom, evaluated from the continuous definition."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rsv_drake.phantom.labels import TISSUE_IDS, TISSUE_NAMES

# One fixed colour per tissue id (RGB 0-1), so every picture reads the same.
TISSUE_COLOURS: dict[str, tuple[float, float, float]] = {
    "outside": (0.05, 0.05, 0.08),
    "skin": (0.93, 0.78, 0.66),
    "fat": (0.98, 0.93, 0.55),
    "strap_muscle": (0.70, 0.25, 0.25),
    "sternocleidomastoid": (0.55, 0.15, 0.20),
    "thyroid": (0.35, 0.75, 0.40),
    "cyst": (0.10, 0.20, 0.60),
    "lesion": (0.15, 0.50, 0.25),
    "trachea_air": (0.85, 0.95, 1.00),
    "cartilage": (0.75, 0.75, 0.85),
    "carotid": (0.90, 0.10, 0.10),
    "jugular": (0.25, 0.35, 0.90),
    "soft_tissue": (0.80, 0.62, 0.58),
    "bone": (1.00, 1.00, 0.95),
}


def label_rgb(labels: np.ndarray) -> np.ndarray:
    """RGB image (..., 3) of a label image, one fixed colour per tissue id."""
    lut = np.full((256, 3), 1.0)
    lut[:, 1] = 0.0  # unknown ids show magenta
    for name, tid in TISSUE_IDS.items():
        lut[tid] = TISSUE_COLOURS.get(name, (1.0, 0.0, 1.0))
    return lut[labels]


def orthogonal_slices(phantom, pixel_mm: float = 0.2) -> dict[str, dict]:
    """Label images through the lobes: axial (y-z), coronal (x-y), sagittal per lobe (x-z).

    Returns name -> {"labels" (rows, cols) uint8, "extent" mm (left, right, bottom, top),
    "xlabel", "ylabel", "title"}; rows run along the vertical axis from bottom to top.
    """
    h = pixel_mm * 1e-3
    neck = phantom.neck
    ay, az, hl = neck.semi_axis_y_m, neck.semi_axis_z_m, neck.length_m / 2
    cl, cr = phantom.lobe_centre_N("left"), phantom.lobe_centre_N("right")
    x_c = 0.5 * (cl[0] + cr[0])
    z_c = 0.5 * (cl[2] + cr[2])
    outline = getattr(neck, "outline_yz", None)  # an imported neck: its own section's extent
    if outline is not None:
        (y0, z0), (y1, z1) = outline.min(axis=0), outline.max(axis=0)
    else:
        y0, y1, z0, z1 = -ay, ay, -az, az
    ys = np.arange(y0, y1 + h / 2, h)
    zs = np.arange(z0, z1 + h / 2, h)
    xs = np.arange(-hl, hl + h / 2, h)
    out = {}

    def grid(a, b, fixed_axis, value, order):
        aa, bb = np.meshgrid(a, b, indexing="xy")  # rows along b
        pts = np.zeros(aa.shape + (3,))
        pts[..., order[0]] = aa
        pts[..., order[1]] = bb
        pts[..., fixed_axis] = value
        return phantom.labels_at(pts)

    out["axial"] = {
        "labels": grid(ys, zs, 0, x_c, (1, 2)),
        "extent": (ys[0] * 1e3, ys[-1] * 1e3, zs[0] * 1e3, zs[-1] * 1e3),
        "xlabel": "y (mm, patient left +)",
        "ylabel": "z (mm, anterior +)",
        "title": f"axial x = {x_c * 1e3:.1f} mm (viewed from the head)",
    }
    out["coronal"] = {
        "labels": grid(xs, ys, 2, z_c, (0, 1)),
        "extent": (xs[0] * 1e3, xs[-1] * 1e3, ys[0] * 1e3, ys[-1] * 1e3),
        "xlabel": "x (mm, caudal +)",
        "ylabel": "y (mm, patient left +)",
        "title": f"coronal z = {z_c * 1e3:.1f} mm",
    }
    for side, c in (("right", cr), ("left", cl)):
        out[f"sagittal_{side}"] = {
            "labels": grid(xs, zs, 1, c[1], (0, 2)),
            "extent": (xs[0] * 1e3, xs[-1] * 1e3, zs[0] * 1e3, zs[-1] * 1e3),
            "xlabel": "x (mm, caudal +)",
            "ylabel": "z (mm, anterior +)",
            "title": f"sagittal through the {side} lobe, y = {c[1] * 1e3:.1f} mm",
        }
    return out


def write_slice_pngs(phantom, out_dir: str | Path, *, pixel_mm: float = 0.2) -> list[Path]:
    """Write one PNG per orthogonal slice (with a tissue legend); return their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, sl in orthogonal_slices(phantom, pixel_mm).items():
        labels = sl["labels"]
        present = sorted(int(v) for v in np.unique(labels))
        fig, ax = plt.subplots(figsize=(9, 6.5))
        ax.imshow(label_rgb(labels), origin="lower", extent=sl["extent"], interpolation="nearest")
        ax.set_xlabel(sl["xlabel"])
        ax.set_ylabel(sl["ylabel"])
        ax.set_title(f"{phantom.name}: {sl['title']}")
        handles = [
            Patch(color=TISSUE_COLOURS.get(TISSUE_NAMES[i], (1, 0, 1)), label=TISSUE_NAMES[i])
            for i in present
            if i in TISSUE_NAMES
        ]
        ax.legend(handles=handles, loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize=8)
        fig.tight_layout()
        path = out_dir / f"{phantom.name}_{name}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths
