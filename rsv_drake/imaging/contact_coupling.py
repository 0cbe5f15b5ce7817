"""From the probe's contact with the neck to the synthesizer's coupling and indentation inputs.

Plain numpy; the station's :class:`~rsv_drake.imaging.synthesizer_system.UltrasoundImageSynthesizer`
calls these once per frame.

Coupling. An element transmits into the tissue when the skin (with gel) presses on it. From the
element's mean face pressure p (Pa; :func:`rsv_drake.robot.contact_analysis.face_pressure_profile`)
the coupling is a smoothstep

    c = 3 s^2 - 2 s^3,   s = clip((p - p0) / (p1 - p0), 0, 1),

0 up to the threshold p0 (no or grazing contact: an air gap), 1 from p1 on. With the default
cirs074 neck (hydroelastic modulus 2e5 Pa over a 5 cm half depth, about 4 kPa per mm of
penetration) p0 = 250 Pa and p1 = 2000 Pa put the transition within the outer half millimetre of
the contact patch.

Face pressure per element. :func:`face_pressure_profile` gives the same numbers as
:func:`rsv_drake.robot.contact_analysis.face_pressure_profile` (each element's strip sampled at
``n_samples_x`` points across the face thickness; a sample takes the linear pressure of the first
face-plane triangle that contains it), with a compiled loop that visits, per triangle, only the
samples inside its bounding box instead of every (sample, triangle) pair: about 0.1 ms instead of
about 4 ms per frame for a settled 5 N contact.

Indentation. ``indentation_m[col]`` is how far the face point of that column lies below the
undeformed skin along the beam: the column's beam line (face point f, direction P z) meets the
undeformed neck's elliptic section at f + s b; the entry root s_in <= 0 gives d = -s_in when f is
inside the neck, 0 when f is outside (a lifted face). This is exact for the rigid face sinking into
the compliant hydroelastic neck (Drake's contact model does not deform the neck's geometry) and
independent of the contact surface's triangulation.

Label-volume surface margin. The label volume's skin is a voxel staircase: a point just under the
continuous skin can have its nearest voxel centre outside the neck, and one such sample at the top
of a beam images a spurious air gap (a dark column: air reflects everything). With
``surface_margin_m`` = m > 0 a pressed column's beam starts m / max(cos theta, 0.5) deeper (its
indentation is reduced by that much, to no less than 0: a face closer to the skin than that starts
at the face), theta the angle between the beam and the skin normal at the entry point: every point
deeper than half a voxel diagonal below a locally flat skin has its nearest voxel centre inside. The
:class:`~rsv_drake.imaging.phantom_imager.PhantomImager` uses half the voxel diagonal (0.17 mm for
0.2 mm voxels), so the image starts that far below the skin.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from rsv_drake.errors import RsvError
from rsv_drake.imaging.probe import ProbeConfig, check_pose, column_lateral_m
from rsv_drake.phantom.neck import NeckGeometry
from rsv_drake.robot.contact_analysis import ContactPatch, face_triangle_mask

_BBOX_PAD_M = 1e-6  # bounding boxes are padded: the barycentric test below decides


@njit(cache=True, nogil=True)
def _rasterize(a, b, c, pa, pb, pc, xs, ys, x0, dx, y0, dy, values, filled):
    """First containing triangle's linear pressure at each sample (n_y, n_x) of a regular grid."""
    ny, nx = values.shape
    eps = -1e-9
    for t in range(a.shape[0]):
        v0x, v0y = b[t, 0] - a[t, 0], b[t, 1] - a[t, 1]
        v1x, v1y = c[t, 0] - a[t, 0], c[t, 1] - a[t, 1]
        det = v0x * v1y - v0y * v1x
        if not abs(det) > 1e-18:
            continue
        lo_x = min(a[t, 0], b[t, 0], c[t, 0]) - _BBOX_PAD_M
        hi_x = max(a[t, 0], b[t, 0], c[t, 0]) + _BBOX_PAD_M
        lo_y = min(a[t, 1], b[t, 1], c[t, 1]) - _BBOX_PAD_M
        hi_y = max(a[t, 1], b[t, 1], c[t, 1]) + _BBOX_PAD_M
        i0 = max(0, int(math.ceil((lo_x - x0) / dx)))
        i1 = min(nx - 1, int(math.floor((hi_x - x0) / dx)))
        j0 = max(0, int(math.ceil((lo_y - y0) / dy)))
        j1 = min(ny - 1, int(math.floor((hi_y - y0) / dy)))
        for j in range(j0, j1 + 1):
            for i in range(i0, i1 + 1):
                if filled[j, i]:
                    continue
                d0 = xs[i] - a[t, 0]
                d1 = ys[j] - a[t, 1]
                l1 = (d0 * v1y - d1 * v1x) / det
                l2 = (v0x * d1 - v0y * d0) / det
                l0 = 1 - l1 - l2
                if l0 >= eps and l1 >= eps and l2 >= eps:
                    values[j, i] = l0 * pa[t] + l1 * pb[t] + l2 * pc[t]
                    filled[j, i] = True


def face_pressure_profile(
    patch: ContactPatch,
    X_WP,
    *,
    face_width_m: float,
    face_thickness_m: float,
    n_elements: int,
    n_samples_x: int = 5,
) -> np.ndarray:
    """Mean face pressure (Pa) over each of ``n_elements`` equal elements along P's y.

    Same contract and numbers as :func:`rsv_drake.robot.contact_analysis.face_pressure_profile`
    (module docstring). Returns (n_elements,), element 0 at the most negative y.
    """
    if n_elements < 1 or n_samples_x < 1:
        raise RsvError("n_elements and n_samples_x must be at least 1")
    if not (face_width_m > 0 and face_thickness_m > 0):
        raise RsvError("face_width_m and face_thickness_m must be positive")
    mask = face_triangle_mask(patch, X_WP)
    if not mask.any():
        return np.zeros(n_elements)
    T = X_WP.GetAsMatrix4() if hasattr(X_WP, "GetAsMatrix4") else np.asarray(X_WP, dtype=float)
    vP = (patch.vertices_W - T[:3, 3]) @ T[:3, :3]
    tri = patch.triangles[mask]
    a, b, c = (np.ascontiguousarray(vP[tri[:, k], :2]) for k in range(3))
    pa, pb, pc = (np.ascontiguousarray(patch.pressures[tri[:, k]]) for k in range(3))
    ys = (np.arange(n_elements) + 0.5) / n_elements * face_width_m - face_width_m / 2
    xs = (np.arange(n_samples_x) + 0.5) / n_samples_x * face_thickness_m - face_thickness_m / 2
    values = np.zeros((n_elements, n_samples_x))
    filled = np.zeros((n_elements, n_samples_x), dtype=np.bool_)
    dx, dy = face_thickness_m / n_samples_x, face_width_m / n_elements
    _rasterize(a, b, c, pa, pb, pc, xs, ys, xs[0], dx, ys[0], dy, values, filled)
    return np.clip(values.mean(axis=1), 0.0, None)


def coupling_from_pressure(
    pressure_pa: np.ndarray, threshold_pa: float = 250.0, full_pa: float = 2000.0
) -> np.ndarray:
    """Coupling in [0, 1] per element from its face pressure (module docstring).

    Args:
        pressure_pa: (n,) mean face pressure per element (Pa); NaN counts as no contact.
        threshold_pa: p0, pressure at and below which the element is uncoupled (Pa).
        full_pa: p1 > p0, pressure from which the element is fully coupled (Pa).
    """
    if not (np.isfinite(threshold_pa) and np.isfinite(full_pa) and 0 <= threshold_pa < full_pa):
        raise RsvError(f"coupling needs 0 <= threshold ({threshold_pa}) < full ({full_pa}) Pa")
    p = np.nan_to_num(np.asarray(pressure_pa, dtype=float), nan=0.0)
    s = np.clip((p - threshold_pa) / (full_pa - threshold_pa), 0.0, 1.0)
    return s * s * (3.0 - 2.0 * s)


def column_indentation(
    X_NP: np.ndarray, neck: NeckGeometry, config: ProbeConfig, surface_margin_m: float = 0.0
) -> np.ndarray:
    """Face depth below the undeformed skin along the beam, per image column (m).

    Args:
        X_NP: (4, 4) probe pose in the phantom frame N.
        neck: the undeformed neck.
        config: the probe (column positions along P's y).
        surface_margin_m: subtracted (over the cosine of the beam's incidence, at most doubled)
            from columns whose face point is inside the neck (module docstring); 0: the geometry.

    Returns:
        (cols,) float64, >= 0 (0 where the face point lies outside the neck).
    """
    X = check_pose(X_NP)
    R, t = X[:3, :3], X[:3, 3]
    face = t[None, :] + column_lateral_m(config)[:, None] * R[:, 1][None, :]  # (cols, 3)
    b = R[:, 2]
    if getattr(neck, "outline_yz", None) is not None:  # an imported neck's polygonal section
        return _outline_indentation(face, b, neck, surface_margin_m)
    iy, iz = 1.0 / neck.semi_axis_y_m**2, 1.0 / neck.semi_axis_z_m**2
    fy, fz = face[:, 1], face[:, 2]
    a = b[1] * b[1] * iy + b[2] * b[2] * iz
    half_b = fy * b[1] * iy + fz * b[2] * iz
    c = fy * fy * iy + fz * fz * iz - 1.0
    inside = (c < 0.0) & (np.abs(face[:, 0]) <= 0.5 * neck.length_m)
    out = np.zeros(len(face))
    if a <= 1e-12:  # beam along the neck axis: it never crosses the skin of the section
        return out
    disc = np.maximum(half_b * half_b - a * c, 0.0)
    s_in = (-half_b - np.sqrt(disc)) / a
    out[inside] = -s_in[inside]
    if surface_margin_m > 0 and inside.any():
        entry = face[inside] + s_in[inside, None] * b[None, :]
        normal = np.stack([entry[:, 1] * iy, entry[:, 2] * iz], axis=1)
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        cos = np.abs(normal @ b[1:]) / max(float(np.linalg.norm(b[1:])), 1e-12)
        out[inside] -= surface_margin_m / np.maximum(cos, 0.5)
    return np.maximum(out, 0.0)


def _outline_indentation(
    face: np.ndarray, b: np.ndarray, neck, surface_margin_m: float
) -> np.ndarray:
    """:func:`column_indentation` for a polygonal section (``OutlineNeck``): per column, the
    distance back along the beam to the nearest skin crossing behind an inside face point."""
    poly = np.asarray(neck.outline_yz)
    a_ = poly
    d = np.roll(poly, -1, axis=0) - poly  # edges a + u d, u in [0, 1]
    inside = neck.contains(face)
    out = np.zeros(len(face))
    by, bz = float(b[1]), float(b[2])
    if by * by + bz * bz <= 1e-12 or not inside.any():
        return out
    f = face[:, 1:3][:, None, :]  # (cols, 1, 2)
    # f + s b = a + u d: solve the 2x2 system per (column, edge).
    den = by * (-d[:, 1]) - bz * (-d[:, 0])  # det [b, -d]
    rel = a_[None, :, :] - f  # (cols, edges, 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (rel[..., 0] * (-d[:, 1]) - rel[..., 1] * (-d[:, 0])) / den
        u = (by * rel[..., 1] - bz * rel[..., 0]) / den
    ok = np.isfinite(s) & (u >= 0) & (u <= 1) & (s <= 0)
    s_in = np.where(ok, s, -np.inf).max(axis=1)  # the crossing nearest behind the face
    k = np.where(ok, s, -np.inf).argmax(axis=1)
    hit = inside & np.isfinite(s_in)
    out[hit] = -s_in[hit]
    if surface_margin_m > 0 and hit.any():
        e = d[k[hit]]
        n = np.stack([e[:, 1], -e[:, 0]], axis=1)
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        cos = np.abs(n @ np.array([by, bz])) / float(np.hypot(by, bz))
        out[hit] -= surface_margin_m / np.maximum(cos, 0.5)
    return np.maximum(out, 0.0)
