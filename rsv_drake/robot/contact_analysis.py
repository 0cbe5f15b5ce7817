"""Where the probe face touches the skin: area, coupling fraction, centroid, force, profile.

Plain numpy on a fan-triangulated copy of a hydroelastic contact surface (:class:`ContactPatch`),
so the same functions serve ``rsv simulate`` and the ultrasound synthesizer. The surface between
a rigid probe and the compliant neck lies on the probe's surface; it also covers the probe's side
walls where they sink into the tissue, so only triangles on the face plane (z_P = 0, normal along
P's z) count as face contact. Pressure is linear over each triangle (Drake's field is linear over
each polygon; the fan centre carries the vertex-mean value, exact for a linear field).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rsv_drake.errors import RsvError


@dataclass(frozen=True)
class ContactPatch:
    """Triangulated contact surface with linear pressure, in the world frame W."""

    vertices_W: np.ndarray  # (V, 3) m
    pressures: np.ndarray  # (V,) Pa, at the vertices
    triangles: np.ndarray  # (T, 3) vertex indices

    def __post_init__(self) -> None:
        v, p, t = self.vertices_W, self.pressures, self.triangles
        if v.ndim != 2 or v.shape[1] != 3 or p.shape != (v.shape[0],):
            raise RsvError(
                f"ContactPatch needs (V,3) vertices and (V,) pressures, got {v.shape}, {p.shape}"
            )
        if t.size and (t.ndim != 2 or t.shape[1] != 3 or t.min() < 0 or t.max() >= len(v)):
            raise RsvError("ContactPatch triangles must be (T,3) indices into the vertices")
        if not (np.isfinite(v).all() and np.isfinite(p).all()):
            raise RsvError("ContactPatch vertices and pressures must be finite")

    @staticmethod
    def empty() -> ContactPatch:
        return ContactPatch(np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3), dtype=np.int64))

    @property
    def num_triangles(self) -> int:
        return int(self.triangles.shape[0])


@dataclass(frozen=True)
class FaceContact:
    """Contact summary of the probe face (SI units; centroid in P)."""

    area_m2: float  # face area in contact
    face_fraction: float  # area_m2 over the face area, in [0, 1]
    normal_force_n: float  # integral of pressure over the face contact
    centroid_P: np.ndarray  # (3,) pressure-weighted centroid in P (m); NaN without contact


def patch_from_contact_surface(surface) -> ContactPatch:
    """Fan-triangulate a Drake ``ContactSurface`` (polygon or triangle representation)."""
    if surface.is_triangle():
        mesh, field = surface.tri_mesh_W(), surface.tri_e_MN()
    else:
        mesh, field = surface.poly_mesh_W(), surface.poly_e_MN()
    nv = mesh.num_vertices()
    verts = np.array([mesh.vertex(i) for i in range(nv)], dtype=float).reshape(nv, 3)
    press = np.array([field.EvaluateAtVertex(i) for i in range(nv)], dtype=float)
    if surface.is_triangle():
        tris = np.array(
            [mesh.element(f).vertex(k) for f in range(mesh.num_elements()) for k in range(3)],
            dtype=np.int64,
        ).reshape(-1, 3)
        return ContactPatch(verts, press, tris)
    data = np.asarray(mesh.face_data(), dtype=np.int64)
    return _fan_triangulate(verts, press, data)


def _fan_triangulate(verts: np.ndarray, press: np.ndarray, face_data: np.ndarray) -> ContactPatch:
    """Triangulate polygons given as Drake face data [n0, i..., n1, j..., ...]."""
    starts, counts = [], []
    k = 0
    while k < len(face_data):
        n = int(face_data[k])
        starts.append(k + 1)
        counts.append(n)
        k += n + 1
    if not counts:
        return ContactPatch.empty()
    counts = np.asarray(counts)
    starts = np.asarray(starts)
    # Per polygon: its vertex indices, ragged; build the fan with flat index arithmetic.
    poly_id = np.repeat(np.arange(len(counts)), counts)
    offs = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    idx = face_data[np.repeat(starts, counts) + offs]
    nxt_offs = (offs + 1) % np.repeat(counts, counts)
    idx_next = face_data[np.repeat(starts, counts) + nxt_offs]
    centre = np.zeros((len(counts), 3))
    np.add.at(centre, poly_id, verts[idx])
    centre /= counts[:, None]
    pc = np.bincount(poly_id, weights=press[idx], minlength=len(counts)) / counts
    nv = len(verts)
    all_v = np.vstack([verts, centre])
    all_p = np.concatenate([press, pc])
    tris = np.stack([nv + poly_id, idx, idx_next], axis=1)
    return ContactPatch(all_v, all_p, tris)


def patch_from_contact_results(contact_results, geometry_id=None) -> ContactPatch:
    """Concatenate the hydroelastic contact surfaces in ``ContactResults`` into one patch.

    Args:
        contact_results: a Drake ``ContactResults``.
        geometry_id: keep only surfaces that involve this GeometryId (e.g. the probe face).
    """
    patches = []
    for i in range(contact_results.num_hydroelastic_contacts()):
        surface = contact_results.hydroelastic_contact_info(i).contact_surface()
        if geometry_id is not None and geometry_id not in (surface.id_M(), surface.id_N()):
            continue
        patches.append(patch_from_contact_surface(surface))
    return merge_patches(patches)


def merge_patches(patches: list[ContactPatch]) -> ContactPatch:
    """One patch holding all triangles of ``patches``."""
    if not patches:
        return ContactPatch.empty()
    offsets = np.cumsum([0] + [len(p.vertices_W) for p in patches[:-1]])
    return ContactPatch(
        np.vstack([p.vertices_W for p in patches]),
        np.concatenate([p.pressures for p in patches]),
        np.vstack([p.triangles + o for p, o in zip(patches, offsets, strict=True)]),
    )


def _to_P(patch: ContactPatch, X_WP) -> np.ndarray:
    """Vertices in P; X_WP is a RigidTransform or a 4x4 matrix."""
    T = X_WP.GetAsMatrix4() if hasattr(X_WP, "GetAsMatrix4") else np.asarray(X_WP, dtype=float)
    if T.shape != (4, 4):
        raise RsvError(f"X_WP must be a RigidTransform or a 4x4 matrix, got shape {T.shape}")
    R, p = T[:3, :3], T[:3, 3]
    return (patch.vertices_W - p) @ R


def face_triangle_mask(
    patch: ContactPatch,
    X_WP,
    *,
    plane_tol_m: float = 3e-4,
    max_normal_angle_deg: float = 30.0,
) -> np.ndarray:
    """Boolean (T,) mask of triangles on the face plane z_P = 0 whose normal is along P's z."""
    if patch.num_triangles == 0:
        return np.zeros(0, dtype=bool)
    v = _to_P(patch, X_WP)[patch.triangles]  # (T, 3, 3)
    on_plane = np.all(np.abs(v[..., 2]) <= plane_tol_m, axis=1)
    n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    norm = np.linalg.norm(n, axis=1)
    cos = np.divide(np.abs(n[:, 2]), norm, out=np.zeros_like(norm), where=norm > 0)
    return on_plane & (cos >= np.cos(np.radians(max_normal_angle_deg)))


def face_patch_in_probe_frame(patch: ContactPatch, X_WP) -> ContactPatch:
    """The face part of a contact patch (triangles on the face plane) with vertices in P (m).

    Side-wall triangles inside the gel are dropped; vertices and pressures are kept whole (the
    triangles index them).
    """
    mask = face_triangle_mask(patch, X_WP)
    if not mask.any():
        return ContactPatch.empty()
    return ContactPatch(_to_P(patch, X_WP), patch.pressures, patch.triangles[mask])


def face_contact(
    patch: ContactPatch,
    X_WP,
    *,
    face_width_m: float,
    face_thickness_m: float,
    min_pressure_pa: float = 0.0,
) -> FaceContact:
    """Area, face fraction, normal force and pressure centroid of the face contact.

    Args:
        patch: the contact patch (world frame).
        X_WP: probe face pose in the world.
        face_width_m, face_thickness_m: face size along P's y and x (m).
        min_pressure_pa: triangles whose mean pressure is at most this do not count as coupled.
    """
    if face_width_m <= 0 or face_thickness_m <= 0:
        raise RsvError("face_width_m and face_thickness_m must be positive")
    mask = face_triangle_mask(patch, X_WP)
    if not mask.any():
        return FaceContact(0.0, 0.0, 0.0, np.full(3, np.nan))
    vP = _to_P(patch, X_WP)
    tri = patch.triangles[mask]
    x = vP[tri]  # (T, 3, 3)
    p = patch.pressures[tri]  # (T, 3)
    area = 0.5 * np.linalg.norm(np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0]), axis=1)
    keep = p.mean(axis=1) > min_pressure_pa
    area, x, p = area[keep], x[keep], p[keep]
    total_area = float(area.sum())
    force = float((area * p.mean(axis=1)).sum())
    if force > 0:
        # Exact for linear p over a triangle: int p x dA = A/12 (sum p)(sum x) + A/12 sum p_i x_i.
        m1 = (area[:, None] / 12) * (
            p.sum(axis=1)[:, None] * x.sum(axis=1) + np.einsum("ti,tij->tj", p, x)
        )
        centroid = m1.sum(axis=0) / force
    else:
        centroid = np.full(3, np.nan)
    frac = min(1.0, total_area / (face_width_m * face_thickness_m))
    return FaceContact(total_area, frac, force, centroid)


def face_pressure_profile(
    patch: ContactPatch,
    X_WP,
    *,
    face_width_m: float,
    face_thickness_m: float,
    n_elements: int = 128,
    n_samples_x: int = 5,
) -> np.ndarray:
    """Mean face pressure (Pa) over each of ``n_elements`` equal elements along P's y.

    Each element is sampled at ``n_samples_x`` points across the face thickness; a sample takes
    the linear pressure of the face triangle that contains it (in P's x-y plane) or 0.

    Returns:
        (n_elements,) array, element 0 at the most negative y.
    """
    if n_elements < 1 or n_samples_x < 1:
        raise RsvError("n_elements and n_samples_x must be at least 1")
    out = np.zeros(n_elements)
    mask = face_triangle_mask(patch, X_WP)
    if not mask.any():
        return out
    vP = _to_P(patch, X_WP)
    tri = patch.triangles[mask]
    a, b, c = (vP[tri[:, k], :2] for k in range(3))  # (T, 2) each
    pa, pb, pc = (patch.pressures[tri[:, k]] for k in range(3))
    ys = (np.arange(n_elements) + 0.5) / n_elements * face_width_m - face_width_m / 2
    xs = (np.arange(n_samples_x) + 0.5) / n_samples_x * face_thickness_m - face_thickness_m / 2
    q = np.stack(np.meshgrid(xs, ys, indexing="xy"), axis=-1).reshape(-1, 2)  # (S, 2): y-major
    # Barycentric coordinates of every sample in every triangle, (S, T).
    v0, v1 = b - a, c - a
    det = v0[:, 0] * v1[:, 1] - v0[:, 1] * v1[:, 0]
    ok = np.abs(det) > 1e-18
    d = q[:, None, :] - a[None]
    with np.errstate(divide="ignore", invalid="ignore"):
        l1 = (d[..., 0] * v1[None, :, 1] - d[..., 1] * v1[None, :, 0]) / det
        l2 = (v0[None, :, 0] * d[..., 1] - v0[None, :, 1] * d[..., 0]) / det
    l0 = 1 - l1 - l2
    eps = -1e-9
    inside = ok[None] & (l0 >= eps) & (l1 >= eps) & (l2 >= eps)
    val = l0 * pa + l1 * pb + l2 * pc
    has = inside.any(axis=1)
    first = np.argmax(inside, axis=1)
    samples = np.where(has, val[np.arange(len(q)), first], 0.0)
    return np.clip(samples.reshape(n_elements, n_samples_x).mean(axis=1), 0.0, None)
