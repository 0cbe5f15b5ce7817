"""Plain numpy geometry for the phantom: ellipses, skin-following depth, ray intervals, areas.

All functions are vectorised over numpy arrays and use metres (any consistent unit works).
"""

from __future__ import annotations

import numpy as np


def inside_shrunk_ellipse(
    y: np.ndarray, z: np.ndarray, ay: float, az: float, depth: float
) -> np.ndarray:
    """Points (y, z) inside the neck ellipse shrunk by ``depth`` on both semi-axes.

    The set of points at skin-following depth >= ``depth`` (see :func:`depth_below_skin`).
    """
    sy, sz = ay - depth, az - depth
    if sy <= 0 or sz <= 0:
        return np.zeros(np.broadcast(y, z).shape, dtype=bool)
    return (y / sy) ** 2 + (z / sz) ** 2 <= 1.0


def depth_below_skin(
    y: np.ndarray, z: np.ndarray, ay: float, az: float, *, iterations: int = 30
) -> np.ndarray:
    """Skin-following depth d of points inside the neck ellipse (semi-axes ay, az).

    d solves (y / (ay - d))^2 + (z / (az - d))^2 = 1, i.e. the point lies on the neck ellipse
    shrunk by d on both semi-axes; d = 0 on the skin, d > 0 inside. The left side of that
    equation is convex and increasing in d, so Newton's method started right of the root
    (d0 = max(ay, az) (1 - rho), rho the elliptic radius) converges monotonically. Points outside
    the neck or nearer the centre than min(ay, az)^2 / max(ay, az) of depth get NaN.
    """
    y = np.asarray(y, dtype=float)
    z = np.asarray(z, dtype=float)
    m, big = min(ay, az), max(ay, az)
    rho = np.sqrt((y / ay) ** 2 + (z / az) ** 2)
    d = big * (1.0 - rho)
    ok = (rho <= 1.0) & (d < m * (1.0 - 1e-9))
    d = np.where(ok, d, 0.0)
    y2, z2 = y * y, z * z
    for _ in range(iterations):
        uy, uz = ay - d, az - d
        f = y2 / uy**2 + z2 / uz**2 - 1.0
        fp = 2.0 * y2 / uy**3 + 2.0 * z2 / uz**3
        step = np.where(fp > 0, f / np.where(fp > 0, fp, 1.0), 0.0)
        d = d - step
        if not ok.any() or np.max(np.abs(step[ok])) < 1e-13:
            break
    return np.where(ok, d, np.nan)


def ellipse_ray_interval(
    alpha0: np.ndarray,
    beta0: np.ndarray,
    alpha_d: np.ndarray,
    beta_d: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Parameters [t_lo, t_hi] (t >= 0) where the ray o + t d lies inside an ellipse.

    The ray is expressed in the ellipse's own axes: origin (alpha0, beta0) relative to the
    ellipse centre, unit direction (alpha_d, beta_d); semi-axes a, b. Arrays broadcast. Returns
    t_lo == t_hi (an empty interval) where the ray misses or the ellipse is degenerate.
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        ia2 = np.where(a > 0, 1.0 / np.where(a > 0, a, 1.0) ** 2, 0.0)
        ib2 = np.where(b > 0, 1.0 / np.where(b > 0, b, 1.0) ** 2, 0.0)
        qa = alpha_d**2 * ia2 + beta_d**2 * ib2
        qb = 2.0 * (alpha0 * alpha_d * ia2 + beta0 * beta_d * ib2)
        qc = alpha0**2 * ia2 + beta0**2 * ib2 - 1.0
        disc = qb * qb - 4.0 * qa * qc
        hit = (disc > 0) & (qa > 0) & (a > 0) & (b > 0)
        root = np.sqrt(np.where(hit, disc, 0.0))
        den = np.where(hit, 2.0 * qa, 1.0)
        t1 = (-qb - root) / den
        t2 = (-qb + root) / den
    lo = np.where(hit, np.maximum(t1, 0.0), 0.0)
    hi = np.where(hit, np.maximum(t2, 0.0), 0.0)
    return lo, np.maximum(hi, lo)


def polar_measure(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Integral of t dt over [lo, hi] (zero where the interval is empty)."""
    return np.where(hi > lo, 0.5 * (hi * hi - lo * lo), 0.0)


def union_polar_measure(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Integral of t dt over the union of intervals [lo_k, hi_k] along the last axis.

    With rays from a common origin this is the area element per unit angle; intervals with
    lo >= hi are empty. Inclusion-exclusion over the intersections (each an interval), which
    needs no sorting; meant for the few (<= 4) shapes a ray meets.
    """
    from itertools import combinations

    k = lo.shape[-1]
    total = np.zeros(lo.shape[:-1])
    for r in range(1, k + 1):
        sign = 1.0 if r % 2 else -1.0
        for idx in combinations(range(k), r):
            l_ = lo[..., idx].max(axis=-1) if r > 1 else lo[..., idx[0]]
            h_ = hi[..., idx].min(axis=-1) if r > 1 else hi[..., idx[0]]
            total += sign * polar_measure(l_, h_)
    return total


def ellipse_area_above(
    a: np.ndarray, b: np.ndarray, cy: np.ndarray, e1y: float, e2y: float
) -> np.ndarray:
    """Area of the part with y > 0 of the ellipse c + a q1 e1 + b q2 e2 (|q| <= 1), exactly.

    ``cy`` is the centre's y; e1y, e2y are the y components of the unit axes e1, e2. The affine
    map from the unit disc turns the half plane into a half plane, so the area is a * b times a
    circular segment.
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    ny, nz = a * e1y, b * e2y
    norm = np.hypot(ny, nz)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(norm > 0, -np.asarray(cy) / np.where(norm > 0, norm, 1.0), np.inf)
    s_c = np.clip(s, -1.0, 1.0)
    seg = np.arccos(s_c) - s_c * np.sqrt(1.0 - s_c * s_c)
    return a * b * seg


def fibonacci_sphere(n: int) -> np.ndarray:
    """``n`` nearly uniform unit vectors (n, 3)."""
    i = np.arange(n) + 0.5
    phi = np.arccos(1.0 - 2.0 * i / n)
    theta = np.pi * (1.0 + 5.0**0.5) * i
    return np.stack(
        [np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], axis=-1
    )
