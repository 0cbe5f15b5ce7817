"""Thyroid shapes: lobes, isthmus and nodules as continuous functions of the phantom frame N.

A lobe is a stack of x-plane cross-sections. At ``u = (x - x0) / (L / 2)`` in (-1, 1) the section
is an ellipse with semi-axes ``a(u) = a0 w(u)`` along the width axis e1 and ``b(u) = b0 w(u)``
along the depth axis e2, where the profile ``w(u) = (1 - u^2)^p exp(k u) / max`` gives round
(p = 0.5) or tapered (p > 0.5) poles and, with k > 0, a bulkier lower pole. The section centre
follows a curved centre line ``y_c = y0 + side s_y u^2``, ``z_c = z0 - s_d u^2``. The width axis
is turned by the tilt from lateral toward posterior, so the lobe wraps around the trachea, and
everything inside the "hug disc" (trachea outer radius + gap, around the trachea axis) is carved
out: the medial face of each lobe is concave around the trachea.

The isthmus is an arc band over the trachea: radius from the hug radius R to R + T(x), angle
within +-span of anterior, ``T(x) = T0 (1 - u_i^2)^p_i``; its ends lie inside the lobes.

Each shape offers ``contains`` (labels), ``implicit`` (an approximately metric level function,
negative inside, for surface meshing), per-slice exact areas and ray intervals (ground truth).
"""

from __future__ import annotations

import math

import numpy as np

from rsv_drake.phantom.definition import IsthmusDef, LobeDef, NoduleDef
from rsv_drake.phantom.geometry import ellipse_area_above, ellipse_ray_interval


def _profile_max(p: float, k: float) -> float:
    """max over u in (-1, 1) of (1 - u^2)^p exp(k u)."""
    u = 0.0 if k == 0 else (-p + math.sqrt(p * p + k * k)) / k
    return (1.0 - u * u) ** p * math.exp(k * u)


class LobeShape:
    """One thyroid lobe (see the module docstring); metres, frame N."""

    def __init__(
        self,
        lobe: LobeDef,
        *,
        thyroid_scale: float,
        skin_apex_z: float,
        trachea_z: float,
        hug_radius: float,
        field: str,
    ):
        s = thyroid_scale * lobe.scale
        self.definition = lobe
        self.field = field
        self.side = lobe.side
        self.sign = 1.0 if lobe.side == "left" else -1.0
        self.x0 = lobe.x_m
        self.y0 = lobe.y_m
        self.z0 = skin_apex_z - lobe.centre_depth_m
        self.half_length = 0.5 * lobe.length_m * s
        self.a0 = 0.5 * lobe.width_m * s
        self.b0 = 0.5 * lobe.depth_m * s
        self.p = lobe.taper
        self.k = lobe.caudal_bulk
        self.wmax = _profile_max(self.p, self.k)
        self.shift_y = lobe.pole_shift_y_m * s
        self.shift_d = lobe.pole_shift_depth_m * s
        t = lobe.tilt_rad
        self.e1 = np.array([self.sign * math.cos(t), -math.sin(t)])  # width axis (y, z)
        self.e2 = np.array([self.sign * math.sin(t), math.cos(t)])  # depth axis (y, z)
        self.trachea_z = trachea_z
        self.hug_radius = hug_radius
        self.scale = s

    @property
    def x_range(self) -> tuple[float, float]:
        return self.x0 - self.half_length, self.x0 + self.half_length

    @property
    def centre(self) -> np.ndarray:
        """Reference centre (mid-length, on the centre line) in N, metres."""
        return np.array([self.x0, self.y0, self.z0])

    def section(self, x: np.ndarray):
        """Cross-section at x: (valid, y_c, z_c, a, b) arrays shaped like x."""
        x = np.asarray(x, dtype=float)
        u = (x - self.x0) / self.half_length
        valid = np.abs(u) < 1.0
        uc = np.where(valid, u, 0.0)
        w = np.where(valid, (1.0 - uc * uc) ** self.p * np.exp(self.k * uc) / self.wmax, 0.0)
        yc = self.y0 + self.sign * self.shift_y * u * u
        zc = self.z0 - self.shift_d * u * u
        return valid, yc, zc, self.a0 * w, self.b0 * w

    def _local(self, points: np.ndarray):
        p = np.asarray(points, dtype=float)
        valid, yc, zc, a, b = self.section(p[..., 0])
        dy, dz = p[..., 1] - yc, p[..., 2] - zc
        al = dy * self.e1[0] + dz * self.e1[1]
        be = dy * self.e2[0] + dz * self.e2[1]
        return p, valid, al, be, a, b

    def _outside_hug(self, p: np.ndarray) -> np.ndarray:
        return p[..., 1] ** 2 + (p[..., 2] - self.trachea_z) ** 2 >= self.hug_radius**2

    def contains(self, points: np.ndarray) -> np.ndarray:
        p, valid, al, be, a, b = self._local(points)
        with np.errstate(divide="ignore", invalid="ignore"):
            q = (al / np.where(valid, a, 1.0)) ** 2 + (be / np.where(valid, b, 1.0)) ** 2
        return valid & (q <= 1.0) & self._outside_hug(p)

    def contains_ellipse(self, points: np.ndarray) -> np.ndarray:
        """Inside the lobe's ellipse stack, ignoring the trachea carve-out."""
        p, valid, al, be, a, b = self._local(points)
        with np.errstate(divide="ignore", invalid="ignore"):
            q = (al / np.where(valid, a, 1.0)) ** 2 + (be / np.where(valid, b, 1.0)) ** 2
        return valid & (q <= 1.0)

    def implicit(self, points: np.ndarray) -> np.ndarray:
        """Level function (m), < 0 inside; about the distance to the surface near it."""
        p, valid, al, be, a, b = self._local(points)
        with np.errstate(divide="ignore", invalid="ignore"):
            rho = np.sqrt((al / np.where(valid, a, 1.0)) ** 2 + (be / np.where(valid, b, 1.0)) ** 2)
            inside_g = (rho - 1.0) * np.minimum(a, b)
        u = (p[..., 0] - self.x0) / self.half_length
        # Beyond a pole: distance to the pole tip on the centre line.
        tip_x = self.x0 + np.sign(u) * self.half_length
        tip_y = self.y0 + self.sign * self.shift_y
        tip_z = self.z0 - self.shift_d
        beyond = np.sqrt(
            (p[..., 0] - tip_x) ** 2 + (p[..., 1] - tip_y) ** 2 + (p[..., 2] - tip_z) ** 2
        )
        g = np.where(valid & (a > 0), inside_g, beyond)
        r = np.sqrt(p[..., 1] ** 2 + (p[..., 2] - self.trachea_z) ** 2)
        return np.maximum(g, self.hug_radius - r)

    def yz_box(self, x: float) -> tuple[float, float, float, float] | None:
        """Bounding box (y_min, y_max, z_min, z_max) of the section at x, or None if empty."""
        valid, yc, zc, a, b = self.section(np.array(x))
        if not valid:
            return None
        hy = math.hypot(float(a) * self.e1[0], float(b) * self.e2[0])
        hz = math.hypot(float(a) * self.e1[1], float(b) * self.e2[1])
        return float(yc) - hy, float(yc) + hy, float(zc) - hz, float(zc) + hz

    # -- ground truth helpers -------------------------------------------------------------

    def exact_area(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Exact ellipse section areas (left part y > 0, right part y < 0) at x, m^2."""
        valid, yc, zc, a, b = self.section(x)
        total = np.pi * a * b
        left = ellipse_area_above(a, b, yc, self.e1[0], self.e2[0])
        left = np.where(valid, np.minimum(left, total), 0.0)
        return left, np.where(valid, total, 0.0) - left

    def ray_interval(self, x: np.ndarray, sin_phi: np.ndarray, cos_phi: np.ndarray, *, carve: bool):
        """Ray intervals from the trachea axis (0, trachea_z) in the section at x.

        x has shape (S, 1), the ray directions (y, z) = (sin phi, cos phi) shape (R,); returns
        (lo, hi) shaped (S, R). With ``carve`` the hug disc is removed.
        """
        valid, yc, zc, a, b = self.section(x)
        oy, oz = 0.0 - yc, self.trachea_z - zc
        al0 = oy * self.e1[0] + oz * self.e1[1]
        be0 = oy * self.e2[0] + oz * self.e2[1]
        ald = sin_phi * self.e1[0] + cos_phi * self.e1[1]
        bed = sin_phi * self.e2[0] + cos_phi * self.e2[1]
        lo, hi = ellipse_ray_interval(al0, be0, ald, bed, np.where(valid, a, 0.0), b)
        if carve:
            lo = np.maximum(lo, self.hug_radius)
            hi = np.maximum(hi, lo)
        return lo, hi

    def outline(self, xs: np.ndarray, n: int) -> np.ndarray:
        """Points (len(xs) * n, 3) on the ellipse boundaries of the sections at xs."""
        valid, yc, zc, a, b = self.section(xs)
        t = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
        ca, sa = np.cos(t), np.sin(t)
        al = a[:, None] * ca[None, :]
        be = b[:, None] * sa[None, :]
        y = yc[:, None] + al * self.e1[0] + be * self.e2[0]
        z = zc[:, None] + al * self.e1[1] + be * self.e2[1]
        x = np.broadcast_to(np.asarray(xs, dtype=float)[:, None], y.shape)
        pts = np.stack([x, y, z], axis=-1)[valid].reshape(-1, 3)
        return pts


class IsthmusShape:
    """Arc band over the trachea joining the lobes (see the module docstring)."""

    def __init__(
        self,
        isthmus: IsthmusDef,
        *,
        thyroid_scale: float,
        trachea_z: float,
        hug_radius: float,
        lobes: dict[str, LobeShape] | None = None,
    ):
        self.definition = isthmus
        self.x0 = isthmus.x_m
        self.half_height = 0.5 * isthmus.height_m * thyroid_scale
        self.t0 = isthmus.thickness_m * thyroid_scale
        self.span = isthmus.span_rad if isthmus.span_rad is not None else math.pi / 2
        self.p = isthmus.taper
        self.trachea_z = trachea_z
        self.hug_radius = hug_radius
        self.auto_span = isthmus.span_rad is None
        if self.auto_span and lobes is not None:
            self.span = self._choose_span(lobes)

    def _choose_span(self, lobes: dict[str, LobeShape]) -> float:
        """Smallest half angle whose end caps lie inside both lobes at every height, plus 5 deg.

        A quick scan (16 heights, 7 points across the band) finds the first run of angles whose
        caps lie inside, and the span is set 5 deg (at most half the run) past its start, so the
        band reaches well into the lobes. The validation's own, finer check
        (:meth:`cap_outside_lobes`) must accept it; where it does not (the quick scan missed a
        cap point), every angle is tried with that check and the span taken the same way, on an
        angle it accepted. Raises DefinitionError if no angle works, naming the fields a file
        with ``span_deg: auto`` sets (the isthmus' height and thickness, the lobes' position).
        """
        from rsv_drake.errors import DefinitionError

        step = 0.5
        spans = np.radians(np.arange(20.0, 170.0, step))
        x0, x1 = self.x_range
        quick_xs = np.linspace(x0, x1, 18)[1:-1]

        def inside(angles: np.ndarray, xs: np.ndarray, n: int) -> np.ndarray:
            # (angles,) bool: every cap point at each angle inside its lobe's ellipse stack.
            ok = np.ones(angles.shape, dtype=bool)
            for side, pts in self._caps_at(angles, xs, n).items():
                flat = pts.reshape(-1, 3)
                ok &= lobes[side].contains_ellipse(flat).reshape(pts.shape[:-1]).all(axis=-1)
            return ok

        def fine(a: float) -> bool:
            self.span = float(a)
            return self.cap_outside_lobes(lobes) is None

        for xs, n, on_grid in ((quick_xs, 7, False), (self._cap_heights(), 9, True)):
            ok = inside(spans, xs, n)
            if not ok.any():
                continue
            first = int(np.argmax(ok))
            run = first
            while run + 1 < ok.size and ok[run + 1]:
                run += 1
            if on_grid:
                span = float(spans[first + min(int(round(5.0 / step)), (run - first) // 2)])
            else:
                span = float(spans[first] + min(np.radians(5.0), 0.5 * (spans[run] - spans[first])))
            if fine(span):
                return span
        self.span = math.pi / 2
        raise DefinitionError(
            "thyroid.isthmus: no span_deg lets the band end inside both lobes at every "
            "height; lower thyroid.isthmus.height_mm or thickness_mm, or bring the lobes toward "
            "the trachea (their y_mm, centre_depth_mm)"
        )

    def _cap_heights(self) -> np.ndarray:
        """The heights (x) at which :meth:`cap_outside_lobes` checks the end caps."""
        x0, x1 = self.x_range
        return np.linspace(x0, x1, 34)[1:-1]

    def _caps_at(self, angles: np.ndarray, xs: np.ndarray, n: int) -> dict[str, np.ndarray]:
        """End-cap points for several half angles at once: side -> (angles, points, 3), the
        points of each angle in :meth:`end_caps` order (heights with a band, n radii each)."""
        xs = np.asarray(xs, dtype=float)
        t = self.thickness(xs)
        xs, t = xs[t > 0], t[t > 0]
        rr = self.hug_radius + t[:, None] * np.linspace(0.0, 1.0, n)[None, :]  # (heights, n)
        xx = np.broadcast_to(xs[:, None], rr.shape).ravel()
        rr = rr.ravel()
        a = np.asarray(angles, dtype=float)[:, None]
        out = {}
        for side, sign in (("left", 1.0), ("right", -1.0)):
            y = rr[None, :] * np.sin(sign * a)
            z = self.trachea_z + rr[None, :] * np.cos(a)
            out[side] = np.stack(np.broadcast_arrays(xx[None, :], y, z), axis=-1)
        return out

    def cap_outside_lobes(self, lobes: dict[str, LobeShape]) -> tuple[str, np.ndarray] | None:
        """The first end-cap point outside its lobe, as ``(side, point)``, or None when both
        caps lie inside their lobes over the band's height (32 heights, 9 points across)."""
        for side, cap in self.end_caps(self._cap_heights(), 9).items():
            inside = lobes[side].contains_ellipse(cap)
            if not inside.all():
                return side, cap[~inside][0]
        return None

    @property
    def x_range(self) -> tuple[float, float]:
        return self.x0 - self.half_height, self.x0 + self.half_height

    def thickness(self, x: np.ndarray) -> np.ndarray:
        u = (np.asarray(x, dtype=float) - self.x0) / self.half_height
        valid = np.abs(u) < 1.0
        uc = np.where(valid, u, 0.0)
        return np.where(valid, self.t0 * (1.0 - uc * uc) ** self.p, 0.0)

    def _polar(self, points: np.ndarray):
        p = np.asarray(points, dtype=float)
        dy, dz = p[..., 1], p[..., 2] - self.trachea_z
        return p, np.hypot(dy, dz), np.abs(np.arctan2(dy, dz))

    def contains(self, points: np.ndarray) -> np.ndarray:
        p, r, phi = self._polar(points)
        t = self.thickness(p[..., 0])
        return (t > 0) & (phi <= self.span) & (r >= self.hug_radius) & (r <= self.hug_radius + t)

    def implicit(self, points: np.ndarray) -> np.ndarray:
        p, r, phi = self._polar(points)
        t = self.thickness(p[..., 0])
        u = (p[..., 0] - self.x0) / self.half_height
        radial = np.abs(r - (self.hug_radius + 0.5 * t)) - 0.5 * t
        ang = (phi - self.span) * r
        g_in = np.maximum(radial, ang)
        beyond = np.hypot((np.abs(u) - 1.0) * self.half_height, np.maximum(radial, ang))
        return np.where(np.abs(u) < 1.0, g_in, np.maximum(beyond, 1e-12))

    def yz_box(self, x: float) -> tuple[float, float, float, float] | None:
        t = float(self.thickness(np.array(x)))
        if t <= 0:
            return None
        r = self.hug_radius + t
        return -r, r, self.trachea_z - r, self.trachea_z + r

    def exact_area(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = self.thickness(x)
        area = self.span * (2.0 * self.hug_radius * t + t * t)
        return 0.5 * area, 0.5 * area

    def ray_interval(self, x: np.ndarray, phi: np.ndarray):
        """(lo, hi) shaped (S, R) for slices x (S, 1) and ray angles phi (R,) in [0, 2 pi)."""
        t = self.thickness(x)
        ang = np.minimum(phi, 2.0 * np.pi - phi)
        on = (ang <= self.span)[None, :] & (t > 0)
        lo = np.where(on, self.hug_radius, 0.0)
        hi = np.where(on, self.hug_radius + t, 0.0)
        return lo, hi

    def outline(self, xs: np.ndarray, n: int) -> np.ndarray:
        """Points on the band's boundary (inner and outer arcs and the two end caps)."""
        pts = []
        for x in np.asarray(xs, dtype=float):
            t = float(self.thickness(np.array(x)))
            if t <= 0:
                continue
            ang = np.linspace(-self.span, self.span, n)
            for r in (self.hug_radius, self.hug_radius + t):
                pts.append(
                    np.stack([np.full(n, x), r * np.sin(ang), self.trachea_z + r * np.cos(ang)], -1)
                )
            rr = np.linspace(self.hug_radius, self.hug_radius + t, max(3, n // 8))
            for a in (-self.span, self.span):
                pts.append(
                    np.stack(
                        [np.full(rr.size, x), rr * np.sin(a), self.trachea_z + rr * np.cos(a)], -1
                    )
                )
        return np.concatenate(pts) if pts else np.zeros((0, 3))

    def end_caps(self, xs: np.ndarray, n: int) -> dict[str, np.ndarray]:
        """Points on the two end caps: 'left' (+y, angle +span) and 'right' (-y); at each
        height x with a band, n points from the inner to the outer radius."""
        return {side: pts[0] for side, pts in self._caps_at(np.array([self.span]), xs, n).items()}


class NoduleShape:
    """Axis-aligned ellipsoid inside a lobe (cyst or isoechoic lesion)."""

    def __init__(self, nodule: NoduleDef, lobe: LobeShape, field: str):
        s = lobe.scale
        self.definition = nodule
        self.field = field
        self.tissue = nodule.tissue
        self.centre = lobe.centre + s * np.asarray(nodule.offset_m)
        self.radii = s * np.asarray(nodule.radii_m)

    @property
    def x_range(self) -> tuple[float, float]:
        return self.centre[0] - self.radii[0], self.centre[0] + self.radii[0]

    def contains(self, points: np.ndarray) -> np.ndarray:
        d = (np.asarray(points, dtype=float) - self.centre) / self.radii
        return np.einsum("...i,...i->...", d, d) <= 1.0

    def yz_box(self, x: float) -> tuple[float, float, float, float] | None:
        u = (x - self.centre[0]) / self.radii[0]
        if abs(u) >= 1:
            return None
        c, r = self.centre, self.radii
        return c[1] - r[1], c[1] + r[1], c[2] - r[2], c[2] + r[2]

    def surface(self, dirs: np.ndarray) -> np.ndarray:
        return self.centre + dirs * self.radii
