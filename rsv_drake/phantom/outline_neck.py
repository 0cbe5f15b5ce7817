"""A neck of any star-shaped cross-section, extruded along N's x: geometry and contact meshes.

An imported neck (:mod:`rsv_drake.phantom.imported`) is not an ellipse. Its skin is one closed
outline in N's y-z plane, star-shaped about a centre point (every ray from the centre leaves the
neck once: the concavities of a real neck between the sternocleidomastoids and the trachea are
star-shaped about the neck's middle), extruded over x in [-length/2, +length/2].

Drake's compliant hydroelastic ``Convex`` would fill in the concavities (it is the convex hull),
so the contact geometry is a tetrahedral volume mesh (legacy VTK, ``Mesh("neck.vtk")``): Drake
gives it the pressure field E d / d_max, d a vertex's distance to the mesh's boundary, which is
what the elliptic ``Convex`` neck gets from its centroid fan. The section is a polar grid (rings
at fractions of the outline radius, finest near the skin, where the probe indents it) and each
extruded triangle is a prism split into three tetrahedra with the diagonal rule that keeps shared
faces conforming.

:class:`OutlineNeck` is a :class:`~rsv_drake.phantom.neck.NeckGeometry` (placement, guidance,
safety, imaging read its ``skin_z``, ``skin_normal``, ``contains`` and the bounding semi-axes), so
every user of the elliptic neck takes it unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rsv_drake.atomic_files import write_text_atomic
from rsv_drake.errors import DefinitionError
from rsv_drake.phantom.neck import NeckGeometry

# Ring radii as fractions of the outline radius: the outer band (~4-5 mm) holds the probe's
# indentation (~4 mm at 5 N), so the pressure field under the face is one linear piece, as on
# the elliptic Convex neck. The mesh is as coarse as that allows: every tetrahedron the probe
# cuts is contact polygons in SAP, and a mesh of 5 mm layers, 128 rays and six rings (122 k
# tetrahedra) ran a contact experiment at a real-time factor 0.16 against 2.2 on cirs074, with
# the same force (RMS error 0.057 N); 64 rays, four rings and 10 mm layers (20 k tetrahedra):
# 0.6-1.1 beside 1.25-2.2 on the same (shared, noisy) machine, same force.
RING_FRACTIONS = (0.5, 0.8, 0.92, 1.0)
X_STEP_M = 0.010  # layer spacing of the tetrahedral mesh along the neck axis
OUTLINE_POINTS = 64  # rays of the outline (5-6 mm facets on a 12 cm neck, as the Convex neck)


@dataclass(frozen=True, eq=False)
class OutlineNeck(NeckGeometry):
    """A neck with a polygonal star-shaped section (metres, frame N).

    ``semi_axis_y_m`` and ``semi_axis_z_m`` are the largest |y| and z of the outline (the extent
    the workspace box and the lateral placement checks use); the section itself is ``outline_yz``.
    """

    outline_yz: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # (M, 2), CCW
    centre_yz: np.ndarray = field(default_factory=lambda: np.zeros(2))  # star centre (2,)

    def __post_init__(self) -> None:
        super().__post_init__()
        poly = np.asarray(self.outline_yz, dtype=float)
        if poly.ndim != 2 or poly.shape[1] != 2 or poly.shape[0] < 8:
            raise DefinitionError("neck outline needs at least 8 (y, z) points")
        if _signed_area(poly) < 0:
            poly = poly[::-1]
        object.__setattr__(self, "outline_yz", poly)
        object.__setattr__(self, "centre_yz", np.asarray(self.centre_yz, dtype=float).reshape(2))

    def _edges(self):
        a = self.outline_yz
        b = np.roll(a, -1, axis=0)
        return a, b

    def _crossings(self, y: np.ndarray | float):
        """The edges (a, b), and per lateral position y (m) and edge the z at which the edge
        crosses y (-inf where it does not), and the edges' parameter t there."""
        y = np.asarray(y, dtype=float)
        a, b = self._edges()
        yy = y[..., None]
        lo, hi = np.minimum(a[:, 0], b[:, 0]), np.maximum(a[:, 0], b[:, 0])
        cross = (yy >= lo) & (yy <= hi) & (hi > lo)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (yy - a[:, 0]) / (b[:, 0] - a[:, 0])
            z = a[:, 1] + t * (b[:, 1] - a[:, 1])
        return a, b, np.where(cross, z, -np.inf), t

    def skin_z(self, y: np.ndarray | float) -> np.ndarray:
        """Highest z of the outline above lateral position y (m); NaN off the neck."""
        _, _, z, _ = self._crossings(y)
        top = z.max(axis=-1)
        return np.where(np.isfinite(top), top, np.nan)

    def skin_normal(self, y: np.ndarray | float) -> np.ndarray:
        """Outward unit normal (ny, nz) of the anterior skin at lateral position y (m)."""
        a, b, z, t = self._crossings(y)
        k = np.argmax(z, axis=-1)
        # Vertex normals (the mean of the two edges' outward normals) interpolated along the
        # edge: a smooth normal, not one that jumps by the facet angle from edge to edge.
        d = b - a  # CCW outline: an edge's outward normal is its direction turned clockwise
        e = np.stack([d[:, 1], -d[:, 0]], axis=-1)
        e /= np.linalg.norm(e, axis=-1, keepdims=True)
        vn = e + np.roll(e, 1, axis=0)  # vertex i: edges i - 1 and i
        vn /= np.linalg.norm(vn, axis=-1, keepdims=True)
        tk = np.take_along_axis(np.where(np.isfinite(z), t, 0.0), k[..., None], axis=-1)
        n = (1 - tk) * vn[k] + tk * np.roll(vn, -1, axis=0)[k]
        return n / np.linalg.norm(n, axis=-1, keepdims=True)

    def contains(self, points_N: np.ndarray) -> np.ndarray:
        """Boolean mask of points (..., 3) in N inside the undeformed neck."""
        from matplotlib.path import Path as MplPath

        p = np.asarray(points_N, dtype=float)
        flat = p.reshape(-1, 3)
        inside = MplPath(self.outline_yz).contains_points(flat[:, 1:3])
        inside &= np.abs(flat[:, 0]) <= self.length_m / 2
        return inside.reshape(p.shape[:-1])


def _signed_area(poly: np.ndarray) -> float:
    y, z = poly[:, 0], poly[:, 1]
    return 0.5 * float(np.sum(y * np.roll(z, -1) - np.roll(y, -1) * z))


def star_outline(
    mask_yz: np.ndarray,
    ys: np.ndarray,
    zs: np.ndarray,
    *,
    n_angles: int = OUTLINE_POINTS,
) -> tuple[np.ndarray, np.ndarray]:
    """Star-shaped outline of a 2-D section mask, from its centroid.

    Args:
        mask_yz: (ny, nz) bool, the section (indexed along ys, zs: pixel centres, m, uniform).
        ys, zs: pixel centre coordinates (m).
        n_angles: rays (outline vertices).

    Returns:
        (outline (n_angles, 2) CCW in (y, z), centre (2,)); each vertex is where its ray last
        leaves the mask (the outermost skin: a fold under an overhang is bridged), marched in
        quarter-pixel steps with nearest-pixel lookups, so on the edge of the last pixel (the
        voxelized body's surface) to within an eighth of a pixel.
    """
    jj, kk = np.nonzero(mask_yz)
    if jj.size == 0:
        raise DefinitionError("the body outline is empty")
    centre = np.array([ys[jj].mean(), zs[kk].mean()])
    hy, hz = float(ys[1] - ys[0]), float(zs[1] - zs[0])
    h = min(hy, hz)
    r_max = float(np.hypot(ys[[0, -1]] - centre[0], zs[[0, -1], None] - centre[1]).max())
    t = np.arange(0.0, r_max + h, 0.25 * h)
    ang = -np.pi + (np.arange(n_angles) + 0.5) * 2 * np.pi / n_angles
    py = centre[0] + np.cos(ang)[:, None] * t[None, :]
    pz = centre[1] + np.sin(ang)[:, None] * t[None, :]
    j = np.rint((py - ys[0]) / hy).astype(int)
    k = np.rint((pz - zs[0]) / hz).astype(int)
    ok = (j >= 0) & (j < mask_yz.shape[0]) & (k >= 0) & (k < mask_yz.shape[1])
    inside = np.zeros(j.shape, dtype=bool)
    inside[ok] = mask_yz[j[ok], k[ok]]
    if not inside[:, 0].all():
        raise DefinitionError("the body outline is not star-shaped about its centroid")
    last = inside.shape[1] - 1 - np.argmax(inside[:, ::-1], axis=1)
    r = t[last] + 0.125 * h
    outline = centre + r[:, None] * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    return outline, centre


def _section_grid(neck: OutlineNeck) -> tuple[np.ndarray, np.ndarray]:
    """Polar grid of the section: points (P, 2) and CCW triangles (T, 3); point 0 the centre."""
    c = neck.centre_yz
    rel = neck.outline_yz - c
    m = rel.shape[0]
    pts = [c[None, :]]
    for s in RING_FRACTIONS:
        pts.append(c + s * rel)
    pts = np.vstack(pts)
    tris = []
    for j in range(m):
        jn = (j + 1) % m
        tris.append((0, 1 + j, 1 + jn))
        for ring in range(len(RING_FRACTIONS) - 1):
            a0, a1 = 1 + ring * m + j, 1 + ring * m + jn
            b0, b1 = a0 + m, a1 + m
            tris.append((a0, b0, b1))
            tris.append((a0, b1, a1))
    return pts, np.asarray(tris, dtype=np.int64)


def tetrahedral_neck_mesh(neck: OutlineNeck) -> tuple[np.ndarray, np.ndarray]:
    """Tetrahedral volume mesh of the extruded neck in N (metres).

    Returns:
        (vertices (V, 3), tetrahedra (K, 4)), each tetrahedron with positive orientation.
    """
    sec, tris = _section_grid(neck)
    n_layers = max(2, int(np.ceil(neck.length_m / X_STEP_M)))
    xs = np.linspace(-neck.length_m / 2, neck.length_m / 2, n_layers + 1)
    p = sec.shape[0]
    verts = np.concatenate([np.column_stack([np.full(p, x), sec[:, 0], sec[:, 1]]) for x in xs])
    tri_sorted = np.sort(tris, axis=1)
    tets = []
    for i in range(n_layers):
        lo, hi = i * p, (i + 1) * p
        v0, v1, v2 = (tri_sorted[:, k] for k in range(3))
        # Prism split by the global order of the section vertices: conforming across prisms.
        tets.append(np.stack([v0 + lo, v1 + lo, v2 + lo, v0 + hi], axis=1))
        tets.append(np.stack([v1 + lo, v2 + lo, v0 + hi, v1 + hi], axis=1))
        tets.append(np.stack([v2 + lo, v0 + hi, v1 + hi, v2 + hi], axis=1))
    tets = np.concatenate(tets)
    a, b, c, d = (verts[tets[:, k]] for k in range(4))
    vol = np.einsum("ij,ij->i", np.cross(b - a, c - a), d - a)
    flip = vol < 0
    tets[flip] = tets[flip][:, [1, 0, 2, 3]]
    return verts, tets


def surface_neck_mesh(neck: OutlineNeck) -> tuple[np.ndarray, np.ndarray]:
    """Outward triangle surface of the extruded neck (sides and caps) in N, for the visual."""
    rel = neck.outline_yz
    m = rel.shape[0]
    half = neck.length_m / 2
    c = neck.centre_yz
    front = np.column_stack([np.full(m, -half), rel])
    back = np.column_stack([np.full(m, half), rel])
    verts = np.vstack([front, back, [[-half, *c], [half, *c]]])
    cf, cb = 2 * m, 2 * m + 1
    tris = []
    for i in range(m):
        j = (i + 1) % m
        tris.append((i, m + j, m + i))
        tris.append((i, j, m + j))
        tris.append((cf, j, i))
        tris.append((cb, m + i, m + j))
    tris = np.asarray(tris, dtype=np.int64)
    # Orient outward: the outline is CCW in (y, z) and x = y cross z, so check one side face.
    a, b, cc = verts[tris[0, 0]], verts[tris[0, 1]], verts[tris[0, 2]]
    n = np.cross(b - a, cc - a)
    mid = (a + b + cc) / 3
    if np.dot(n[1:], mid[1:] - c) < 0:
        tris = tris[:, [0, 2, 1]]
    return verts, tris


def write_vtk_tetrahedra(path: Path, vertices: np.ndarray, tets: np.ndarray) -> Path:
    """Write a legacy-ASCII VTK unstructured grid of tetrahedra (Drake's ``Mesh`` .vtk)."""
    lines = [
        "# vtk DataFile Version 3.0",
        "rsv_drake neck",
        "ASCII",
        "DATASET UNSTRUCTURED_GRID",
        f"POINTS {len(vertices)} double",
    ]
    lines += [f"{x:.9g} {y:.9g} {z:.9g}" for x, y, z in vertices]
    lines.append(f"CELLS {len(tets)} {5 * len(tets)}")
    lines += [f"4 {a} {b} {c} {d}" for a, b, c, d in tets]
    lines.append(f"CELL_TYPES {len(tets)}")
    lines += ["10"] * len(tets)
    return write_text_atomic(Path(path), "\n".join(lines) + "\n")
