"""Closed triangle surfaces of implicit shapes (marching tetrahedra) and their volumes.

``marching_tetrahedra`` samples a level function f (negative inside) on a regular grid, splits every
grid cube into six tetrahedra around its main diagonal (the Kuhn / Freudenthal split, which matches
across neighbouring cubes, so the surface is watertight) and places the surface where linear
interpolation along each tetrahedron edge crosses zero. ``mesh_volume`` is the divergence-theorem
volume of a closed, outward-oriented mesh: sum over triangles of v0 . (v1 x v2) / 6.
"""

from __future__ import annotations

from collections.abc import Callable
from itertools import permutations

import numpy as np

# Cube corner offsets for the six tetrahedra sharing the diagonal (0,0,0)-(1,1,1).
_TETS = []
for perm in permutations(range(3)):
    v = [np.zeros(3, dtype=int)]
    for axis in perm:
        nxt = v[-1].copy()
        nxt[axis] = 1
        v.append(nxt)
    _TETS.append(np.array(v))
_TETS = np.array(_TETS)  # (6, 4, 3)


def mesh_volume(vertices: np.ndarray, triangles: np.ndarray) -> float:
    """Signed volume enclosed by an outward-oriented closed triangle mesh (units^3)."""
    v = np.asarray(vertices, dtype=float)
    t = np.asarray(triangles)
    a, b, c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def marching_tetrahedra(
    func: Callable[[np.ndarray], np.ndarray],
    lo: np.ndarray,
    hi: np.ndarray,
    step: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Outward-oriented watertight surface of {func < 0} inside the box [lo, hi].

    Args:
        func: level function of points (..., 3) -> (...), negative inside.
        lo, hi: box corners; the box is padded by two steps so the surface closes.
        step: grid step (same unit as the points).

    Returns:
        (vertices (V, 3), triangles (T, 3)) with shared vertices (one per crossed grid edge).
    """
    lo = np.asarray(lo, dtype=float) - 2 * step
    hi = np.asarray(hi, dtype=float) + 2 * step
    n = np.ceil((hi - lo) / step).astype(int) + 1
    axes = [lo[i] + step * np.arange(n[i]) for i in range(3)]
    vals = np.empty(tuple(n))
    yy, zz = np.meshgrid(axes[1], axes[2], indexing="ij")
    for i, x in enumerate(axes[0]):
        vals[i] = func(np.stack([np.full(yy.shape, x), yy, zz], -1))
    inside = vals < 0
    # Cubes whose corners are not all on one side.
    c = [
        inside[dx : n[0] - 1 + dx, dy : n[1] - 1 + dy, dz : n[2] - 1 + dz]
        for dx in (0, 1)
        for dy in (0, 1)
        for dz in (0, 1)
    ]
    any_in = np.logical_or.reduce(c)
    all_in = np.logical_and.reduce(c)
    cubes = np.argwhere(any_in & ~all_in)  # (C, 3)
    if cubes.size == 0:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    # Tetrahedra: (C * 6, 4, 3) grid indices.
    tet_idx = (cubes[:, None, None, :] + _TETS[None, :, :, :]).reshape(-1, 4, 3)
    flat = np.ravel_multi_index(tet_idx.reshape(-1, 3).T, tuple(n)).reshape(-1, 4)
    f = vals.reshape(-1)[flat]
    ins = f < 0
    n_in = ins.sum(axis=1)
    keep = (n_in > 0) & (n_in < 4)
    flat, f, ins, n_in = flat[keep], f[keep], ins[keep], n_in[keep]

    edge_keys: list[np.ndarray] = []
    tris: list[np.ndarray] = []  # (T, 3) of edge-key indices into the concatenated key list
    checks: list[np.ndarray] = []  # (T, 2) node ids (one inside, one outside) for orientation
    offset = 0

    def edges(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        nonlocal offset
        lo_, hi_ = np.minimum(a, b), np.maximum(a, b)
        edge_keys.append(np.stack([lo_, hi_], -1))
        ids = np.arange(offset, offset + a.size)
        offset += a.size
        return ids

    order = np.argsort(~ins, axis=1, kind="stable")  # inside vertices first
    sv = np.take_along_axis(flat, order, axis=1)
    for k in (1, 2, 3):
        sel = n_in == k
        if not sel.any():
            continue
        v = sv[sel]
        if k == 1:  # one inside vertex v0, three outside
            e = [edges(v[:, 0], v[:, j]) for j in (1, 2, 3)]
            tris.append(np.stack(e, -1))
            checks.append(np.stack([v[:, 0], v[:, 1]], -1))
        elif k == 3:  # three inside, one outside v3
            e = [edges(v[:, j], v[:, 3]) for j in (0, 1, 2)]
            tris.append(np.stack(e, -1))
            checks.append(np.stack([v[:, 0], v[:, 3]], -1))
        else:  # inside v0, v1; outside v2, v3: quad (02, 03, 13, 12)
            e02, e03 = edges(v[:, 0], v[:, 2]), edges(v[:, 0], v[:, 3])
            e13, e12 = edges(v[:, 1], v[:, 3]), edges(v[:, 1], v[:, 2])
            tris.append(np.stack([e02, e03, e13], -1))
            tris.append(np.stack([e02, e13, e12], -1))
            chk = np.stack([v[:, 0], v[:, 2]], -1)
            checks.append(chk)
            checks.append(chk)
    keys = np.concatenate(edge_keys)
    tri = np.concatenate(tris)
    chk = np.concatenate(checks)

    uniq, inverse = np.unique(keys[:, 0] * vals.size + keys[:, 1], return_inverse=True)
    a_id, b_id = uniq // vals.size, uniq % vals.size
    fa, fb = vals.reshape(-1)[a_id], vals.reshape(-1)[b_id]
    t = fa / (fa - fb)
    pa = _node_pos(a_id, n, lo, step)
    pb = _node_pos(b_id, n, lo, step)
    verts = pa + t[:, None] * (pb - pa)
    tri = inverse[tri]
    # Orient each triangle so its normal points from the inside node toward the outside node.
    p0, p1, p2 = verts[tri[:, 0]], verts[tri[:, 1]], verts[tri[:, 2]]
    normal = np.cross(p1 - p0, p2 - p0)
    out_dir = _node_pos(chk[:, 1], n, lo, step) - _node_pos(chk[:, 0], n, lo, step)
    flip = np.einsum("ij,ij->i", normal, out_dir) < 0
    tri[flip] = tri[flip][:, [0, 2, 1]]
    return verts, tri.astype(np.int64)


def _node_pos(ids: np.ndarray, n: np.ndarray, lo: np.ndarray, step: float) -> np.ndarray:
    ijk = np.stack(np.unravel_index(ids, tuple(n)), -1)
    return lo + step * ijk
