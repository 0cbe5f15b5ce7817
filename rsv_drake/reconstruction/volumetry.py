"""Volumetry: voxel-count volume, largest connected body, union of lobes, ellipsoid method,
label extents.

The paper compounds each lobe's masks, unites both lobes in one grid in the phantom frame, and
counts voxels: ``V = d1 d2 d3 N``. The ellipsoid method (``V = c L W D``, c = 0.48 as in the paper;
0.479 in Brunn 1981 / WHO; pi/6 = 0.524 geometrically) is the clinical 2D comparison.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from rsv_drake.errors import RsvError
from rsv_drake.reconstruction.grid import Grid, Volume, check_memory


def voxel_volume_ml(volume: Volume, ids: Iterable[int] | int | None = None) -> float:
    """Volume of the voxels whose label is in ``ids`` (default: every nonzero label), in ml."""
    data = volume.data
    if ids is None:
        n = int(np.count_nonzero(data))
    else:
        ids = [ids] if np.isscalar(ids) else list(ids)
        n = int(np.isin(data, ids).sum())
    return n * volume.grid.voxel_volume_mm3 / 1000.0


def resample_labels(volume: Volume, grid: Grid, memory_budget_bytes: float | None = None) -> Volume:
    """Nearest-neighbour resampling of a label volume onto ``grid`` (both in the same frame).

    Voxels of ``grid`` outside ``volume`` get 0. Label values are never blended.
    """
    from rsv_drake.reconstruction import kernels

    check_memory(grid, 8.0 + volume.data.itemsize, memory_budget_bytes)
    nx, ny, nz = grid.shape_xyz
    src = volume.grid.frame_to_index() @ grid.index_to_frame()
    out = np.zeros((nz, ny, nx), dtype=volume.data.dtype)
    kernels.resample_nearest(np.ascontiguousarray(volume.data), np.ascontiguousarray(src), out)
    return Volume(data=out, grid=grid, info={"resampled_from": volume.grid.shape_xyz})


def union_grid(volumes: list[Volume], spacing_mm=None) -> Grid:
    """Axis-aligned grid (in the volumes' common frame) covering all volumes' voxel centres."""
    if not volumes:
        raise RsvError("union of lobes needs at least one volume")
    corners = []
    for v in volumes:
        nx, ny, nz = v.grid.shape_xyz
        c = np.array([[i, j, k, 1] for i in (0, nx - 1) for j in (0, ny - 1) for k in (0, nz - 1)])
        corners.append((c @ v.grid.index_to_frame().T)[:, :3])
    pts = np.vstack(corners)
    sp = np.asarray(spacing_mm if spacing_mm is not None else volumes[0].grid.spacing_mm, float)
    sp = np.broadcast_to(sp, (3,))
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    shape = tuple(int(np.ceil((hi[a] - lo[a]) / sp[a] - 1e-9)) + 1 for a in range(3))
    return Grid(shape, tuple(sp.tolist()), tuple(lo.tolist()), frame=volumes[0].grid.frame)


def midline_split_ml(volume: Volume) -> dict[str, float]:
    """The labelled volume on each side of the mid-sagittal plane y = 0 of the volume's frame
    (the phantom frame N: patient left is +y), in ml: ``{"left", "right"}``, summing to
    :func:`voxel_volume_ml`.

    This is the phantoms' per-lobe ground truth's definition (the gland split at y = 0, each
    lobe with its half of the isthmus), which a lobe's compounded mask is not: it holds the
    isthmus and whatever of the other lobe its sweep saw. A voxel that straddles the plane is
    shared by the fraction of its extent along y on each side (exact on an axis-aligned grid).
    """
    g = volume.grid
    k, j, i = np.nonzero(volume.data)
    if k.size == 0:
        return {"left": 0.0, "right": 0.0}
    m = g.index_to_frame()
    y = m[1, 0] * i + m[1, 1] * j + m[1, 2] * k + m[1, 3]
    extent = float(np.abs(m[1, :3]).sum())  # the voxel's extent along y (mm)
    left = np.clip(0.5 + y / extent, 0.0, 1.0).sum()
    ml = g.voxel_volume_mm3 / 1000.0
    return {"left": float(left * ml), "right": float((k.size - left) * ml)}


def isthmus_thickness_mm(volume: Volume, half_width_mm: float = 1.0) -> float:
    """The isthmus's anteroposterior thickness at the midline, in mm (0 when no thyroid there).

    The thyroid within ``half_width_mm`` of the mid-sagittal plane y = 0 of the volume's frame
    (N), counted along z in every (x, y) column of that slab: the thickness of a column is its
    labelled voxels times the z spacing; the isthmus's is the largest, over x, of the mean over
    the slab's columns at that x. Clinicians report the isthmus by this thickness; the grid must
    be axis-aligned in the frame (a union of lobes is).
    """
    g = volume.grid
    m = g.index_to_frame()
    if not np.allclose(m[:3, :3], np.diag(np.diag(m[:3, :3]))):
        raise RsvError("isthmus thickness needs a grid axis-aligned in its frame (a union's)")
    nx, ny, nz = g.shape_xyz
    y = m[1, 1] * np.arange(ny) + m[1, 3]
    rows = np.flatnonzero(np.abs(y) <= half_width_mm)
    if rows.size == 0:
        return 0.0
    slab = np.asarray(volume.data)[:, rows, :] != 0  # (z, y, x)
    per_column = slab.sum(axis=0) * abs(m[2, 2])  # (y, x): thickness along z, mm
    return float(per_column.mean(axis=0).max()) if per_column.size else 0.0


def largest_component(volume: Volume) -> tuple[Volume, float]:
    """Keep the largest 26-connected body of labelled voxels; return it and the ml dropped.

    A thyroid lobe is one connected organ, so a compounded lobe mask that falls apart holds the
    lobe plus structures the segmenter mistook for it. Two robotic study scans, after many shadow
    rotations, compounded a 3.8-3.9 ml body at the carotid and the deep soft tissue, apart from the
    lobe (+25 % on that lobe); dropping every body but the largest removes it. The dropped volume
    is reported so that a scan whose lobe broke into two real halves (a long gap in the sweep)
    shows up instead of passing silently.
    """
    from scipy import ndimage

    labelled = volume.data != 0
    parts, n = ndimage.label(labelled, structure=np.ones((3, 3, 3), dtype=bool))
    if n <= 1:
        return volume, 0.0
    sizes = np.bincount(parts.ravel())
    sizes[0] = 0
    keep = parts == int(np.argmax(sizes))
    dropped = int(labelled.sum() - keep.sum())
    data = np.where(keep, volume.data, 0).astype(volume.data.dtype)
    info = {**volume.info, "dropped_components": n - 1, "dropped_voxels": dropped}
    kept = Volume(data=data, grid=volume.grid, info=info)
    return kept, dropped * volume.grid.voxel_volume_mm3 / 1000.0


def union_volumes(
    volumes: list[Volume], grid: Grid | None = None, memory_budget_bytes: float | None = None
) -> Volume:
    """Unite label volumes (both lobes) in one grid: a voxel is labelled if any volume labels it.

    Where volumes disagree the larger label value wins; with binary thyroid masks this is the
    logical OR. All volumes must be in the same frame (the phantom frame in the paper).

    Volumes on one lattice (same spacing and direction, origins whole voxels apart: the lobes of
    :func:`~rsv_drake.reconstruction.lobes.compound_lobes`, also after a NRRD round trip) are
    united exactly when ``grid`` is None: each array is placed into the bounding box of all at
    its integer offset, every voxel kept. Other volumes are resampled (nearest neighbour) onto
    ``grid`` or :func:`union_grid`, which can move a voxel by up to half a voxel.
    """
    if not volumes:
        raise RsvError("union of lobes needs at least one volume")
    frames = {v.grid.frame for v in volumes}
    if len(frames) > 1:
        raise RsvError(f"volumes are in different frames {sorted(frames)}; resample them first")
    if grid is None:
        from rsv_drake.reconstruction.lattice import common_lattice_offsets

        offsets = common_lattice_offsets([v.grid for v in volumes])
        if offsets is not None:
            return _lattice_union(volumes, offsets, memory_budget_bytes)
    grid = grid or union_grid(volumes)
    out = None
    for v in volumes:
        r = resample_labels(v, grid, memory_budget_bytes).data
        out = r if out is None else np.maximum(out, r)
    return Volume(data=out, grid=grid, info={"n_volumes": len(volumes)})


def _lattice_union(
    volumes: list[Volume], offsets: list[np.ndarray], memory_budget_bytes: float | None
) -> Volume:
    """Unite volumes whose voxels lie on one lattice: ``offsets`` are their origins in voxels
    from the first volume's (see :func:`~rsv_drake.reconstruction.lattice.
    common_lattice_offsets`)."""
    from rsv_drake.reconstruction.lattice import lattice_grid, lattice_offset

    starts = np.array(offsets, dtype=np.int64)
    shapes = np.array([v.grid.shape_xyz for v in volumes], dtype=np.int64)
    ends = starts + shapes - 1
    lo, hi = starts.min(axis=0), ends.max(axis=0)
    g0 = volumes[0].grid
    K0 = lattice_offset(g0)
    if K0 is not None:  # on the frame's own lattice (origin K * spacing): say so exactly
        grid = lattice_grid(K0 + lo, K0 + hi, g0.spacing_mm, frame=g0.frame)
    else:
        sp = np.asarray(g0.spacing_mm, dtype=float)
        origin = np.asarray(g0.origin_mm, float) + np.asarray(g0.direction, float) @ (sp * lo)
        grid = Grid(
            tuple(int(n) for n in hi - lo + 1),
            g0.spacing_mm,
            tuple(origin.tolist()),
            direction=np.asarray(g0.direction, float).copy(),
            frame=g0.frame,
        )
    dtype = np.result_type(*[v.data.dtype for v in volumes])
    check_memory(grid, np.dtype(dtype).itemsize, memory_budget_bytes)
    nx, ny, nz = grid.shape_xyz
    out = np.zeros((nz, ny, nx), dtype=dtype)
    for k, v in zip(starts - lo, volumes, strict=True):
        vz, vy, vx = v.data.shape
        box = out[k[2] : k[2] + vz, k[1] : k[1] + vy, k[0] : k[0] + vx]
        np.maximum(box, v.data, out=box)
    return Volume(data=out, grid=grid, info={"n_volumes": len(volumes), "exact": True})


def ellipsoid_volume_ml(
    length_mm: float, width_mm: float, depth_mm: float, c: float = 0.48
) -> float:
    """Ellipsoid method: V = c * L * W * D (lengths in mm, result in ml)."""
    dims = np.array([length_mm, width_mm, depth_mm], dtype=float)
    if not np.all(np.isfinite(dims)) or np.any(dims < 0):
        raise RsvError(f"ellipsoid lengths {dims.tolist()} mm must be finite and non-negative")
    return float(c * np.prod(dims) / 1000.0)


def label_extents_mm(volume: Volume, ids: Iterable[int] | int | None = None) -> np.ndarray:
    """Three maximal extents (mm) of a label, as a sonographer measures L, W, D.

    The extents are the lengths of the label's voxel cloud along its principal axes (covariance
    eigenvectors), measured from the outer faces of the voxels (voxel centre span plus one voxel's
    size along that direction), sorted in decreasing order.
    """
    data = volume.data
    mask = data != 0 if ids is None else np.isin(data, [ids] if np.isscalar(ids) else list(ids))
    kji = np.argwhere(mask)
    if kji.shape[0] == 0:
        return np.zeros(3)
    idx = np.column_stack([kji[:, 2], kji[:, 1], kji[:, 0], np.ones(len(kji))])
    pts = (idx @ volume.grid.index_to_frame().T)[:, :3]
    if len(pts) < 4:
        span = pts.max(axis=0) - pts.min(axis=0) + np.asarray(volume.grid.spacing_mm)
        return np.sort(span)[::-1]
    centred = pts - pts.mean(axis=0)
    _, vecs = np.linalg.eigh(centred.T @ centred)
    proj = centred @ vecs
    sp = np.asarray(volume.grid.spacing_mm)
    axes_in_grid = np.linalg.inv(np.asarray(volume.grid.direction)) @ vecs
    voxel_size = np.abs(axes_in_grid * sp[:, None]).sum(axis=0)  # voxel width along each axis
    ext = proj.max(axis=0) - proj.min(axis=0) + voxel_size
    return np.sort(ext)[::-1]
