"""The phantom: a validated definition turned into labelled structures in the phantom frame N.

Labels are painted in this order, later structures overriding earlier ones:

 1. soft_tissue      everything inside the neck
 2. bone             vertebra (optional)
 3. fat              skin-following band under the skin
 4. strap_muscle     anterior band under the fat, either side of a midline gap
 5. sternocleidomastoid  anterior-lateral band under the fat
 6. extras           user structures, in list order
 7. carotid, jugular vessel lumens (tubes along x)
 8. cartilage, trachea_air   the trachea wall, then its lumen
 9. bone             clavicle bar (optional)
10. thyroid          lobes and isthmus (parenchyma)
11. cyst, lesion     nodules, in list order
12. skin             the outer shell of the neck
13. outside          everything outside the neck (id 0)

Validation guarantees that the gland (10-11) overlaps none of 7-9 and stays under the skin, so
nothing painted after the gland except its own nodules touches it: the thyroid's label set is
exactly the union of lobes and isthmus, which is what :mod:`ground_truth` integrates. The gland
may press into the fat and muscle bands (3-5), which it overrides; extras (6) never hold gland
tissue.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from rsv_drake.errors import DefinitionError
from rsv_drake.phantom.definition import (
    ContactDef,
    PhantomDefinition,
    load_definition,
)
from rsv_drake.phantom.geometry import depth_below_skin, fibonacci_sphere, inside_shrunk_ellipse
from rsv_drake.phantom.labels import TISSUE_IDS
from rsv_drake.phantom.neck import NeckGeometry
from rsv_drake.phantom.thyroid import IsthmusShape, LobeShape, NoduleShape

SIDES = ("left", "right")


@dataclass(frozen=True)
class Structure:
    """One labelled region. ``x_range`` None means invariant along x (a 2D section)."""

    name: str  # the definition field it comes from, for messages
    tissue: str
    contains: Callable[[np.ndarray], np.ndarray]  # points (..., 3) in N (m) -> bool (...)
    x_range: tuple[float, float] | None = None
    yz_box: Callable[[float], tuple[float, float, float, float] | None] | None = None

    @property
    def tissue_id(self) -> int:
        return TISSUE_IDS[self.tissue]


class Phantom:
    """A phantom built from a definition; geometry in metres in frame N (see neck.py)."""

    def __init__(self, definition: PhantomDefinition, *, validate: bool = True):
        self.definition = definition
        self.name = definition.name
        self.neck: NeckGeometry = definition.neck
        self.contact: ContactDef = definition.contact
        d = definition
        self.skin_apex_z = d.neck.semi_axis_z_m
        self.trachea_z = self.skin_apex_z - d.trachea.centre_depth_m
        self.trachea_outer = d.trachea.lumen_radius_m + d.trachea.wall_m
        self.hug_radius = self.trachea_outer + d.thyroid.trachea_gap_m
        th = d.thyroid
        self.lobes: dict[str, LobeShape] = {
            side: LobeShape(
                th.lobes[side],
                thyroid_scale=th.scale,
                skin_apex_z=self.skin_apex_z,
                trachea_z=self.trachea_z,
                hug_radius=self.hug_radius,
                field=f"thyroid.lobes.{side}",
            )
            for side in SIDES
        }
        self.isthmus: IsthmusShape | None = (
            IsthmusShape(
                th.isthmus,
                thyroid_scale=th.scale,
                trachea_z=self.trachea_z,
                hug_radius=self.hug_radius,
                lobes=self.lobes,
            )
            if th.isthmus is not None
            else None
        )
        self.nodules: list[NoduleShape] = [
            NoduleShape(n, self.lobes[side], f"thyroid.lobes.{side}.nodules[{i}]")
            for side in SIDES
            for i, n in enumerate(th.lobes[side].nodules)
        ]
        self.structures: list[Structure] = self._make_structures()
        if validate:
            _validate(self)

    # -- public API -----------------------------------------------------------------------

    @property
    def definition_hash(self) -> str:
        return self.definition.definition_hash

    def labels_at(self, points_N: np.ndarray) -> np.ndarray:
        """Tissue ids (uint8, shape (...)) of points (..., 3) in N (m), continuous model."""
        p = np.asarray(points_N, dtype=float)
        if p.shape[-1] != 3:
            raise ValueError(f"points must have shape (..., 3), got {p.shape}")
        out = np.zeros(p.shape[:-1], dtype=np.uint8)
        for s in self.structures:
            if s.x_range is not None:
                sel = (p[..., 0] >= s.x_range[0]) & (p[..., 0] <= s.x_range[1])
                if not sel.any():
                    continue
                mask = np.zeros(out.shape, dtype=bool)
                mask[sel] = s.contains(p[sel])
            else:
                mask = s.contains(p)
            out[mask] = s.tissue_id
        return out

    def thyroid_contains(self, points_N: np.ndarray) -> np.ndarray:
        """Points inside the gland (lobes or isthmus; nodules lie inside the lobes)."""
        p = np.asarray(points_N, dtype=float)
        m = self.lobes["left"].contains(p) | self.lobes["right"].contains(p)
        if self.isthmus is not None:
            m |= self.isthmus.contains(p)
        return m

    def thyroid_implicit(self, points_N: np.ndarray) -> np.ndarray:
        """Level function of the gland (m), negative inside; for surface meshing."""
        p = np.asarray(points_N, dtype=float)
        g = np.minimum(self.lobes["left"].implicit(p), self.lobes["right"].implicit(p))
        if self.isthmus is not None:
            g = np.minimum(g, self.isthmus.implicit(p))
        return g

    def lobe_centre_N(self, side: str) -> np.ndarray:
        """Reference centre of a lobe ('left' = +y, 'right' = -y) in N, metres (3,)."""
        return self._lobe(side).centre.copy()

    def lobe_x_range(self, side: str) -> tuple[float, float]:
        """Cranio-caudal extent (x_min, x_max) of a lobe in N, metres (pole to pole)."""
        return self._lobe(side).x_range

    def thyroid_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounding box (lo (3,), hi (3,)) of the gland in N, metres."""
        pts = self._thyroid_outline(96, 96)
        return pts.min(axis=0), pts.max(axis=0)

    @cached_property
    def _ground_truth(self) -> dict:
        from rsv_drake.phantom.ground_truth import thyroid_ground_truth

        # A function of the definition alone: computed once per definition and process (a study
        # worker loads the same phantom for every scan).
        key = self.definition_hash
        if key not in _GROUND_TRUTH:
            _GROUND_TRUTH[key] = thyroid_ground_truth(self)
        return _GROUND_TRUTH[key]

    def ground_truth(self) -> dict:
        """Thyroid volume from the continuous definition (see :mod:`ground_truth`).

        Returns ``{"thyroid_ml", "lobes_ml": {"left", "right"}, "isthmus_ml"}``; the isthmus is
        split between the lobes at the y = 0 mid-plane.
        """
        gt = self._ground_truth
        return {**gt, "lobes_ml": dict(gt["lobes_ml"])}

    # -- construction ---------------------------------------------------------------------

    def _lobe(self, side: str) -> LobeShape:
        if side not in self.lobes:
            raise ValueError(f"side must be 'left' or 'right', got {side!r}")
        return self.lobes[side]

    def _make_structures(self) -> list[Structure]:
        d = self.definition
        ay, az = d.neck.semi_axis_y_m, d.neck.semi_axis_z_m
        skin, fat = d.layers.skin_m, d.layers.fat_m
        S: list[Structure] = []

        def section(fn):
            return lambda p: fn(np.asarray(p)[..., 1], np.asarray(p)[..., 2])

        S.append(
            Structure(
                "neck",
                "soft_tissue",
                section(lambda y, z: inside_shrunk_ellipse(y, z, ay, az, 0.0)),
            )
        )
        if d.vertebra is not None:
            S.append(
                self._circle(
                    "vertebra", "bone", 0.0, d.vertebra.centre_depth_m, d.vertebra.radius_m
                )
            )
        if fat > 0:
            S.append(
                Structure(
                    "layers.fat_mm",
                    "fat",
                    section(lambda y, z: _band(y, z, ay, az, skin, skin + fat)),
                )
            )
        for name, tissue, band in (
            ("strap_muscles", "strap_muscle", d.strap_muscles),
            ("sternocleidomastoids", "sternocleidomastoid", d.sternocleidomastoids),
        ):
            if band is None:
                continue
            lo, hi = skin + fat, skin + fat + band.thickness_m

            def fn(y, z, lo=lo, hi=hi, band=band):
                ya = np.abs(y)
                return (
                    _band(y, z, ay, az, lo, hi)
                    & (z > 0)
                    & (ya >= band.y_min_m)
                    & (ya <= band.y_max_m)
                )

            S.append(Structure(name, tissue, section(fn)))
        for e in d.extras:
            c = np.array([e.centre_x_m, e.centre_y_m, self.skin_apex_z - e.centre_depth_m])
            r = np.asarray(e.radii_m)
            if e.shape == "cylinder":
                S.append(self._circle(e.name, e.tissue, c[1], e.centre_depth_m, r[1], r[2]))
            else:
                S.append(
                    Structure(
                        e.name,
                        e.tissue,
                        lambda p, c=c, r=r: (
                            np.einsum("...i,...i->...", (p - c) / r, (p - c) / r) <= 1.0
                        ),
                        x_range=(c[0] - r[0], c[0] + r[0]),
                        yz_box=lambda x, c=c, r=r: (
                            c[1] - r[1],
                            c[1] + r[1],
                            c[2] - r[2],
                            c[2] + r[2],
                        ),
                    )
                )
        for side in SIDES:
            v = d.carotids[side]
            S.append(
                self._circle(f"carotids.{side}", "carotid", v.y_m, v.centre_depth_m, v.radius_m)
            )
        for side in SIDES:
            v = d.jugulars[side]
            S.append(
                self._circle(f"jugulars.{side}", "jugular", v.y_m, v.centre_depth_m, v.radius_m)
            )
        S.append(
            self._circle(
                "trachea.wall_mm", "cartilage", 0.0, d.trachea.centre_depth_m, self.trachea_outer
            )
        )
        S.append(
            self._circle(
                "trachea.lumen_radius_mm",
                "trachea_air",
                0.0,
                d.trachea.centre_depth_m,
                d.trachea.lumen_radius_m,
            )
        )
        if d.clavicle is not None:
            cl = d.clavicle

            def clavicle(p, cl=cl):
                p = np.asarray(p)
                out = np.zeros(p.shape[:-1], dtype=bool)
                # The skin-following depth is at least min(ay, az) (1 - rho): a cheap shell
                # test before the Newton solve.
                rho = np.sqrt((p[..., 1] / ay) ** 2 + (p[..., 2] / az) ** 2)
                d_max = cl.centre_depth_m + cl.radius_depth_m
                near = (
                    (np.abs(p[..., 0] - cl.x_m) <= cl.radius_x_m)
                    & (p[..., 2] > 0)
                    & (np.abs(p[..., 1]) <= cl.half_width_m)
                    & (rho <= 1.0)
                    & (min(ay, az) * (1.0 - rho) <= d_max)
                )
                if near.any():
                    q = p[near]
                    dep = depth_below_skin(q[:, 1], q[:, 2], ay, az)
                    with np.errstate(invalid="ignore"):
                        inside = ((q[:, 0] - cl.x_m) / cl.radius_x_m) ** 2 + (
                            (dep - cl.centre_depth_m) / cl.radius_depth_m
                        ) ** 2 <= 1.0
                    out[near] = inside & np.isfinite(dep)
                return out

            S.append(
                Structure(
                    "clavicle",
                    "bone",
                    clavicle,
                    x_range=(cl.x_m - cl.radius_x_m, cl.x_m + cl.radius_x_m),
                    yz_box=lambda x, cl=cl: (-cl.half_width_m, cl.half_width_m, 0.0, az),
                )
            )
        for side in SIDES:
            lobe = self.lobes[side]
            S.append(
                Structure(
                    lobe.field, "thyroid", lobe.contains, x_range=lobe.x_range, yz_box=lobe.yz_box
                )
            )
        if self.isthmus is not None:
            ist = self.isthmus
            S.append(
                Structure(
                    "thyroid.isthmus",
                    "thyroid",
                    ist.contains,
                    x_range=ist.x_range,
                    yz_box=ist.yz_box,
                )
            )
        for n in self.nodules:
            S.append(Structure(n.field, n.tissue, n.contains, x_range=n.x_range, yz_box=n.yz_box))
        S.append(
            Structure(
                "layers.skin_mm", "skin", section(lambda y, z: _band(y, z, ay, az, 0.0, skin))
            )
        )
        S.append(Structure("neck", "outside", lambda p: ~self.neck.contains(p)))
        return S

    def _circle(self, name, tissue, y, centre_depth, ry, rz=None) -> Structure:
        zc = self.skin_apex_z - centre_depth
        rz = ry if rz is None else rz

        def fn(p):
            p = np.asarray(p)
            return ((p[..., 1] - y) / ry) ** 2 + ((p[..., 2] - zc) / rz) ** 2 <= 1.0

        return Structure(name, tissue, fn)

    def _thyroid_outline(self, n_slices: int, n_points: int) -> np.ndarray:
        pts = []
        for lobe in self.lobes.values():
            x0, x1 = lobe.x_range
            xs = np.linspace(x0, x1, n_slices + 2)[1:-1]
            o = lobe.outline(xs, n_points)
            o = o[lobe._outside_hug(o)]
            pts.append(o)
            pts.append(np.array([[x0, *lobe.centre[1:]], [x1, *lobe.centre[1:]]]))
        if self.isthmus is not None:
            x0, x1 = self.isthmus.x_range
            pts.append(self.isthmus.outline(np.linspace(x0, x1, n_slices // 3 + 2)[1:-1], n_points))
        return np.concatenate(pts)


def _band(y, z, ay, az, d0, d1):
    """Skin-following band: depth in [d0, d1)."""
    return inside_shrunk_ellipse(y, z, ay, az, d0) & ~inside_shrunk_ellipse(y, z, ay, az, d1)


# ---------------------------------------------------------------------------------------------
# Coexistence checks


def _mm(p: np.ndarray) -> str:
    return "(" + ", ".join(f"{v * 1e3:.1f}" for v in p) + ") mm"


def _validate(ph: Phantom) -> None:
    d = ph.definition
    neck = d.neck
    ay, az = neck.semi_axis_y_m, neck.semi_axis_z_m
    skin = d.layers.skin_m

    # Trachea and vessels inside the neck, and apart from each other.
    circles = [("trachea", 0.0, d.trachea.centre_depth_m, ph.trachea_outer)]
    for kind, pair in (("carotids", d.carotids), ("jugulars", d.jugulars)):
        for side in SIDES:
            v = pair[side]
            circles.append((f"{kind}.{side}", v.y_m, v.centre_depth_m, v.radius_m))
    if d.vertebra is not None:
        circles.append(("vertebra", 0.0, d.vertebra.centre_depth_m, d.vertebra.radius_m))
    ang = np.linspace(0, 2 * np.pi, 128, endpoint=False)
    for name, y, dep, r in circles:
        zc = ph.skin_apex_z - dep
        ring_y, ring_z = y + r * np.cos(ang), zc + r * np.sin(ang)
        if not inside_shrunk_ellipse(ring_y, ring_z, ay, az, skin).all():
            raise DefinitionError(
                f"{name} reaches outside the neck (under the skin): move it or make it smaller"
            )
    for i, (n1, y1, d1, r1) in enumerate(circles):
        for n2, y2, d2, r2 in circles[i + 1 :]:
            if math.hypot(y1 - y2, d1 - d2) < r1 + r2:
                raise DefinitionError(
                    f"{n1} and {n2} overlap: they cannot coexist; move one of them"
                )

    # Gland outline: inside the neck under the skin, clear of vessels, trachea, bones.
    for side in SIDES:
        lobe = ph.lobes[side]
        x0, x1 = lobe.x_range
        if x0 < -neck.length_m / 2 or x1 > neck.length_m / 2:
            raise DefinitionError(
                f"{lobe.field} extends beyond the neck's length (x from {x0 * 1e3:.1f} to "
                f"{x1 * 1e3:.1f} mm, neck.length_mm {neck.length_m * 1e3:g}): the thyroid "
                "must lie inside the neck"
            )
        pts = lobe.outline(np.linspace(x0, x1, 98)[1:-1], 128)
        pts = pts[lobe._outside_hug(pts)]
        if pts.size == 0:
            raise DefinitionError(
                f"{lobe.field} lies entirely inside the trachea: move it laterally"
            )
        _check_gland_points(ph, lobe.field, pts)
        other = ph.lobes["right" if side == "left" else "left"]
        if other.contains(pts).any():
            raise DefinitionError(
                "thyroid.lobes.left and thyroid.lobes.right overlap: move or shrink them"
            )
    if ph.isthmus is not None:
        ist = ph.isthmus
        x0, x1 = ist.x_range
        xs = np.linspace(x0, x1, 34)[1:-1]
        _check_gland_points(ph, "thyroid.isthmus", ist.outline(xs, 64))
        outside = ist.cap_outside_lobes(ph.lobes)
        if outside is not None:
            side, bad = outside
            # span_deg: auto chooses a span this check accepts (IsthmusShape._choose_span), so
            # the first advice only fits a span the file sets; never ask to raise an auto one.
            fix = (
                "lower thyroid.isthmus.height_mm or thickness_mm, or move the lobe toward the "
                "trachea"
                if ist.auto_span
                else "raise thyroid.isthmus.span_deg, lower its height_mm, or move the lobe"
            )
            raise DefinitionError(
                f"thyroid.isthmus does not end inside {ph.lobes[side].field} (cap point "
                f"{_mm(bad)}): {fix}"
            )
    # Vessels and bones entirely inside the gland are caught by their outline.
    for name, y, dep, r in circles[1:]:
        zc = ph.skin_apex_z - dep
        for side in SIDES:
            x0, x1 = ph.lobes[side].x_range
            xs = np.linspace(x0, x1, 40)
            ring = np.stack(
                np.broadcast_arrays(
                    xs[:, None], y + r * np.cos(ang)[None, :], zc + r * np.sin(ang)[None, :]
                ),
                -1,
            ).reshape(-1, 3)
            hit = ph.thyroid_contains(ring)
            if hit.any():
                raise DefinitionError(
                    f"thyroid overlaps {name} at {_mm(ring[hit][0])}: they cannot coexist; "
                    "move one of them"
                )

    # Nodules inside their lobes.
    dirs = fibonacci_sphere(400)
    for n in ph.nodules:
        side = n.field.split(".")[2]
        surf = n.surface(dirs)
        ok = ph.lobes[side].contains(surf)
        if not ok.all():
            raise DefinitionError(
                f"{n.field} must lie inside its lobe (surface point {_mm(surf[~ok][0])} is "
                "outside): move it toward the lobe centre or make it smaller"
            )

    for i, a in enumerate(ph.nodules):
        for b in ph.nodules[i + 1 :]:
            if b.contains(a.surface(dirs)).any() or a.contains(b.surface(dirs)).any():
                raise DefinitionError(
                    f"{a.field} and {b.field} overlap: nodules cannot share tissue; move one"
                )


def _check_gland_points(ph: Phantom, field: str, pts: np.ndarray) -> None:
    d = ph.definition
    ay, az = d.neck.semi_axis_y_m, d.neck.semi_axis_z_m
    inside = inside_shrunk_ellipse(pts[:, 1], pts[:, 2], ay, az, d.layers.skin_m)
    if not inside.all():
        raise DefinitionError(
            f"{field} reaches outside the neck (point {_mm(pts[~inside][0])} is not under the "
            "skin): shrink it, move it deeper, or enlarge the neck"
        )
    for s in ph.structures:
        if s.tissue not in ("carotid", "jugular", "cartilage", "trachea_air", "bone"):
            continue
        hit = s.contains(pts)
        if hit.any():
            raise DefinitionError(
                f"{field} overlaps {s.name} ({s.tissue}) at {_mm(pts[hit][0])}: they cannot "
                "coexist; move or shrink one of them"
            )


_GROUND_TRUTH: dict[str, dict] = {}  # definition hash -> thyroid_ground_truth (never changed)


def load_phantom(name_or_path: str | Path):
    """Load and validate a phantom by name (``phantom/NAME.yaml`` at the repo root) or path.

    A folder or YAML with ``format: rsv-phantom-labels/1`` (``rsv phantom import``) loads as an
    :class:`~rsv_drake.phantom.imported.ImportedPhantom`; anything else is a parametric
    definition.
    """
    from rsv_drake.phantom.imported import ImportedPhantom, phantom_file

    imported = phantom_file(name_or_path) if not isinstance(name_or_path, Phantom) else None
    if imported is not None:
        return ImportedPhantom(imported)
    return Phantom(load_definition(name_or_path))
