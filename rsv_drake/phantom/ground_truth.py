"""Ground-truth thyroid volume from the continuous definition, independent of any label grid.

Cavalieri's principle: the gland's volume is the integral over x of its cross-sectional area.
Each section is the union of the two lobe ellipses (minus the hug disc around the trachea) and the
isthmus band. The area of that union is computed as

    A(x) = sum_k E_k(x) + [U(x) - sum_k R_k(x)]

where E_k are exact areas of the full shapes (pi a b for an ellipse, split exactly at y = 0 by a
circular-segment formula; the band's annular sector), U is the union's area and R_k the shapes'
areas, both measured on the same fan of rays from the trachea axis: along each ray every shape is
one interval (ellipses are convex, the disc and the band are radial), so the union per ray is
exact and only the angular quadrature is discrete. The bracket (the overlaps and the carve-out) is
small, so its quadrature error is a small fraction of a small term. The exact terms are integrated
in x with adaptive quadrature, the bracket with the midpoint rule. The y = 0 split is exact for the
fan because every ray starts on the mid-plane.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import quad

from rsv_drake.phantom.geometry import polar_measure, union_polar_measure

M3_PER_ML = 1e-6


def _angles(span: float | None, n_rays: int) -> tuple[np.ndarray, np.ndarray]:
    """Midpoint angles (from anterior, toward +y) with breakpoints at 0, pi and +-span."""
    breaks = {0.0, np.pi, 2 * np.pi}
    if span is not None:
        breaks |= {span, 2 * np.pi - span}
    b = np.array(sorted(breaks))
    phis, weights = [], []
    for lo, hi in zip(b[:-1], b[1:], strict=True):
        n = max(8, int(round(n_rays * (hi - lo) / (2 * np.pi))))
        h = (hi - lo) / n
        phis.append(lo + h * (np.arange(n) + 0.5))
        weights.append(np.full(n, h))
    return np.concatenate(phis), np.concatenate(weights)


def thyroid_ground_truth(phantom, *, n_rays: int = 2048, n_slices: int = 600) -> dict:
    """Thyroid volume (ml) of a :class:`~rsv_drake.phantom.anatomy.Phantom`.

    Returns ``{"thyroid_ml", "lobes_ml": {"left", "right"}, "isthmus_ml", "method"}``: lobes_ml
    splits the whole gland at the y = 0 mid-plane (each lobe with its half of the isthmus);
    isthmus_ml is the part of the isthmus outside both lobes.
    """
    lobes = [phantom.lobes["left"], phantom.lobes["right"]]
    ist = phantom.isthmus

    # Exact terms: integral of exact section areas, split by side.
    exact = {"left": 0.0, "right": 0.0}
    for lobe in lobes:
        x0, x1 = lobe.x_range
        for i, side in enumerate(("left", "right")):
            val, _ = quad(
                lambda x, i=i, lobe=lobe: float(lobe.exact_area(np.array(x))[i]),
                x0,
                x1,
                limit=400,
                epsabs=1e-15,
                epsrel=1e-11,
            )
            exact[side] += val
    if ist is not None:
        x0, x1 = ist.x_range
        val, _ = quad(
            lambda x: float(ist.exact_area(np.array(x))[0]),
            x0,
            x1,
            limit=400,
            epsabs=1e-15,
            epsrel=1e-11,
        )
        exact["left"] += val
        exact["right"] += val

    # Ray-fan bracket: union minus sum of shapes, per side; plus the isthmus-only part.
    ranges = [lobe.x_range for lobe in lobes] + ([ist.x_range] if ist is not None else [])
    xa, xb = min(r[0] for r in ranges), max(r[1] for r in ranges)
    h = (xb - xa) / n_slices
    xs = xa + h * (np.arange(n_slices) + 0.5)
    b_left, b_right, only = _bracket(phantom, xs, n_rays)
    bracket = {"left": float(b_left.sum()) * h, "right": float(b_right.sum()) * h}
    isthmus_only = float(only.sum()) * h

    lobes_ml = {s: (exact[s] + bracket[s]) / M3_PER_ML for s in ("left", "right")}
    return {
        "thyroid_ml": lobes_ml["left"] + lobes_ml["right"],
        "lobes_ml": lobes_ml,
        "isthmus_ml": isthmus_only / M3_PER_ML,
        "method": "cavalieri: exact ellipse/sector areas + ray-fan union correction",
    }


def _bracket(phantom, xs: np.ndarray, n_rays: int):
    """Per slice: (left, right) of U - sum R_k, and the isthmus area outside the lobes (m^2)."""
    lobes = [phantom.lobes["left"], phantom.lobes["right"]]
    ist = phantom.isthmus
    phi, w = _angles(ist.span if ist is not None else None, n_rays)
    sphi, cphi = np.sin(phi), np.cos(phi)
    left_ray = phi < np.pi
    out_l, out_r, out_i = [], [], []
    for start in range(0, xs.size, 64):
        x = xs[start : start + 64, None]
        lo_c, hi_c, lo_f, hi_f = [], [], [], []
        for lobe in lobes:
            lo, hi = lobe.ray_interval(x, sphi, cphi, carve=False)
            lo_f.append(lo)
            hi_f.append(hi)
            lo2 = np.maximum(lo, lobe.hug_radius)
            lo_c.append(lo2)
            hi_c.append(np.maximum(hi, lo2))
        lobes_union = union_polar_measure(np.stack(lo_c, -1), np.stack(hi_c, -1))
        if ist is not None:
            lo, hi = ist.ray_interval(x, phi)
            lo_c.append(lo)
            hi_c.append(hi)
            lo_f.append(lo)
            hi_f.append(hi)
        union = union_polar_measure(np.stack(lo_c, -1), np.stack(hi_c, -1))
        shapes = sum(polar_measure(lf, hf) for lf, hf in zip(lo_f, hi_f, strict=True))
        diff = (union - shapes) * w
        out_l.append(diff[:, left_ray].sum(axis=1))
        out_r.append(diff[:, ~left_ray].sum(axis=1))
        out_i.append(((union - lobes_union) * w).sum(axis=1))
    return np.concatenate(out_l), np.concatenate(out_r), np.concatenate(out_i)


def section_areas(phantom, xs: np.ndarray, *, n_rays: int = 4096) -> tuple[np.ndarray, np.ndarray]:
    """Gland section areas (left of y = 0, right of y = 0) at x positions xs, in m^2."""
    xs = np.atleast_1d(np.asarray(xs, dtype=float))
    left = np.zeros(xs.shape)
    right = np.zeros(xs.shape)
    shapes = [phantom.lobes["left"], phantom.lobes["right"]]
    if phantom.isthmus is not None:
        shapes.append(phantom.isthmus)
    for shape in shapes:
        el, er = shape.exact_area(xs)
        left += el
        right += er
    bl, br, _ = _bracket(phantom, xs, n_rays)
    return left + bl, right + br


def slice_area_raster(phantom, x: float, *, step: float = 2e-5) -> float:
    """Section area (m^2) of the gland at x by brute-force 2D point counting (a test oracle)."""
    lo, hi = phantom.thyroid_bounds()
    ys = np.arange(lo[1] - step, hi[1] + step, step)
    zs = np.arange(lo[2] - step, hi[2] + step, step)
    total = 0
    for chunk in np.array_split(ys, max(1, ys.size // 256)):
        yy, zz = np.meshgrid(chunk, zs, indexing="ij")
        pts = np.stack([np.full(yy.shape, x), yy, zz], -1)
        total += int(phantom.thyroid_contains(pts).sum())
    return total * step * step
