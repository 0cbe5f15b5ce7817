"""Grids on a fixed lattice of the reconstruction frame, so that compounding can grow as it goes.

A PLUS automatic grid puts its origin at the minimum corner of all frames: a pixel's voxel then
depends on every other frame of the sweep, and nothing can be compounded before the sweep ends.
A lattice grid instead has its voxel centres at integer multiples of the spacing in the frame
(origin ``K * spacing``, K an integer 3-vector). A pixel's continuous *lattice coordinate* is
``L = p / spacing`` (p its position in the frame, mm; :func:`pixel_to_lattice` gives the matrices)
and its voxel is ``floor(L + 1/2) - K`` (the kernels' ``offset``): the same lattice voxel whichever
grid it is pasted into. Compounding frame by frame into a grid that grows (reallocated, the old
votes copied at their integer offset) therefore gives exactly the volume that compounding all
frames into the final grid gives, and lobes on one lattice unite by placing their arrays side by
side, with no resampling.

The matrices are composed by explicit loops (numba) whose arithmetic per frame does not depend on
how many frames are processed at once (numpy's matmul and einsum over stacks may sum in another
order for another stack size), so the online and the offline paths get the same bits.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from rsv_drake.errors import RsvError
from rsv_drake.reconstruction.grid import Grid

# origins closer than this (in voxels) to a common lattice are on it (NRRD keeps ~17 digits)
LATTICE_TOL_VOXELS = 1e-6


def spacing3(spacing_mm) -> np.ndarray:
    """A spacing (scalar or 3 values, mm) as a float64[3], refusing non-positive values."""
    sp = np.array(spacing_mm, dtype=float)  # a copy; np.broadcast_to costs ~80 us per frame
    if sp.ndim == 0:
        sp = np.full(3, float(sp))
    if sp.shape != (3,):
        raise RsvError(f"spacing must be one value or three (mm), got {sp.tolist()}")
    if not all(math.isfinite(v) and v > 0 for v in sp.tolist()):
        raise RsvError(f"spacing {sp.tolist()} mm must be positive")
    return sp


def poses_in_frame_mm(X_NW: np.ndarray, X_WP: np.ndarray) -> np.ndarray:
    """Probe poses in the reconstruction frame N with the translation in mm (PLUS's unit).

    Args:
        X_NW: 4x4 world in N (metres), e.g. ``inv(X_WN)``.
        X_WP: (n, 4, 4) or 4x4 probe poses in the world (metres).

    Returns:
        (n, 4, 4) (or 4x4) X_NP with the translation in mm; each pose's bits do not depend on n.
    """
    from rsv_drake.reconstruction import kernels

    X_WP = np.asarray(X_WP, dtype=float)
    single = X_WP.ndim == 2
    stack = np.ascontiguousarray(X_WP.reshape(-1, 4, 4))
    out = np.empty_like(stack)
    kernels.compose_poses_mm(np.ascontiguousarray(X_NW, dtype=float), stack, out)
    return out[0] if single else out


def pixel_to_lattice(X_NP_mm: np.ndarray, image_to_probe_mm: np.ndarray, spacing_mm) -> np.ndarray:
    """Pixel (column, row, 0, 1) -> continuous lattice coordinate, per frame.

    Args:
        X_NP_mm: (n, 4, 4) probe poses in N (translation in mm).
        image_to_probe_mm: 4x4 Image-to-Probe calibration (pixel -> probe frame, mm).
        spacing_mm: the lattice spacing (scalar or 3 values, mm).

    Returns:
        (n, 4, 4) ``diag(1 / spacing, 1) @ X_NP_mm[i] @ image_to_probe_mm``, with no grid origin
        subtracted (the kernels subtract the grid's lattice offset after rounding).
    """
    from rsv_drake.reconstruction import kernels

    poses = np.ascontiguousarray(np.asarray(X_NP_mm, dtype=float).reshape(-1, 4, 4))
    calib = np.ascontiguousarray(image_to_probe_mm, dtype=float)
    if calib.shape != (4, 4):
        raise RsvError(f"the Image-to-Probe calibration must be 4x4, got {calib.shape}")
    out = np.empty_like(poses)
    kernels.lattice_matrices(poses, calib, spacing3(spacing_mm), out)
    return out


def _corners(image_shape_hw: tuple[int, int]) -> np.ndarray:
    h, w = image_shape_hw
    return np.array([[0.0, 0.0], [0.0, h - 1.0], [w - 1.0, 0.0], [w - 1.0, h - 1.0]])


def largest_frame_gap_mm(
    X_NP_mm: np.ndarray, image_to_probe_mm: np.ndarray, image_shape_hw: tuple[int, int]
) -> float:
    """The largest distance between consecutive frames of a sweep, out of the earlier frame's
    plane (mm): for each pair, the farthest of the later frame's four image corners from the
    earlier frame's plane. A sideways move in the image plane (a centering step, the shift to
    an extra sweep) opens no gap; a translation along the sweep or a tilt does. 0 for fewer
    than two frames.

    The hole filling bridges a gap of up to ``2 * fill radius + 1`` voxels
    (:func:`~rsv_drake.reconstruction.lobes.fill_reach_mm`); a wider one (frames the segmenter
    did not keep up with) leaves the lobe's mask in slabs, and the largest-body rule then keeps
    one of them.
    """
    poses = np.asarray(X_NP_mm, dtype=float).reshape(-1, 4, 4)
    if poses.shape[0] < 2:
        return 0.0
    M = poses @ np.asarray(image_to_probe_mm, dtype=float)  # pixel (u, v, 0, 1) -> N (mm)
    c = _corners(image_shape_hw)
    corners = np.einsum("nij,kj->nki", M[:, :3, :2], c) + M[:, None, :3, 3]  # (n, 4, 3)
    normal = np.cross(M[:, :3, 0], M[:, :3, 1])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    offset = corners[1:] - M[:-1, None, :3, 3]
    gaps = np.abs(np.einsum("nki,ni->nk", offset, normal[:-1])).max(axis=1)
    return float(gaps.max())


def frame_lattice_boxes(
    lattice_mats: np.ndarray, image_shape_hw: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray]:
    """Each frame's lattice box: (n, 3) inclusive low and high voxel indices on the lattice.

    From the four image corners (as PLUS's automatic extent), rounded as the kernels round, grown
    by one voxel on every side so that no pixel's rounding can land outside it (a pixel inside
    the image rectangle is an affine combination of the corners, but its lattice coordinate is
    computed by another sum and may differ in the last bit).
    """
    from rsv_drake.reconstruction import kernels

    mats = np.ascontiguousarray(np.asarray(lattice_mats, dtype=float).reshape(-1, 4, 4))
    if not np.all(np.isfinite(mats)):
        raise RsvError("a frame's pose is not finite (NaN?): its lattice box is undefined")
    lo = np.empty((mats.shape[0], 3), dtype=np.int64)
    hi = np.empty((mats.shape[0], 3), dtype=np.int64)
    kernels.frame_boxes(mats, _corners(image_shape_hw), lo, hi)
    return lo, hi


def lattice_box(
    lattice_mats: np.ndarray,
    image_shape_hw: tuple[int, int],
    valid: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The tight lattice box of a set of frames: int64[3] low and high voxel indices (inclusive).

    The union of :func:`frame_lattice_boxes` over the valid frames; the online compounder unites
    its frames' boxes one by one and gets the same box (rounding is monotone; min and max are
    exact).
    """
    mats = np.asarray(lattice_mats, dtype=float).reshape(-1, 4, 4)
    if valid is not None:
        mats = mats[np.asarray(valid, dtype=bool)]
    if mats.shape[0] == 0:
        raise RsvError("no frame has a valid pose: nothing to compound")
    lo, hi = frame_lattice_boxes(mats, image_shape_hw)
    return lo.min(axis=0), hi.max(axis=0)


def lattice_grid(lo: np.ndarray, hi: np.ndarray, spacing_mm, frame: str = "N") -> Grid:
    """The grid of the lattice box ``[lo, hi]`` (voxel indices): origin ``lo * spacing``."""
    lo = np.asarray(lo, dtype=np.int64)
    hi = np.asarray(hi, dtype=np.int64)
    if lo.shape != (3,) or hi.shape != (3,) or np.any(hi < lo):
        raise RsvError(f"lattice box {lo.tolist()}..{hi.tolist()} is empty or not 3D")
    sp = spacing3(spacing_mm)
    shape = tuple(int(v) for v in hi - lo + 1)
    origin = tuple((lo.astype(float) * sp).tolist())
    return Grid(shape_xyz=shape, spacing_mm=tuple(sp.tolist()), origin_mm=origin, frame=frame)


def lattice_offset(grid: Grid) -> np.ndarray | None:
    """K such that ``grid.origin_mm`` is ``K * spacing`` on an axis-aligned lattice, or None."""
    if not np.allclose(np.asarray(grid.direction, float), np.eye(3), rtol=0.0, atol=1e-9):
        return None
    k = np.asarray(grid.origin_mm, dtype=float) / np.asarray(grid.spacing_mm, dtype=float)
    K = np.floor(k + 0.5)
    if np.any(np.abs(k - K) > LATTICE_TOL_VOXELS):
        return None
    return K.astype(np.int64)


def common_lattice_offsets(grids: Sequence[Grid]) -> list[np.ndarray] | None:
    """Integer voxel offsets of each grid's origin from the first grid's, when all lie on one
    lattice (same spacing and direction, origin differences whole voxels to within
    :data:`LATTICE_TOL_VOXELS`); None otherwise."""
    if not grids:
        return None
    g0 = grids[0]
    sp = np.asarray(g0.spacing_mm, dtype=float)
    d0 = np.asarray(g0.direction, dtype=float)
    o0 = np.asarray(g0.origin_mm, dtype=float)
    out = []
    for g in grids:
        if g.frame != g0.frame:
            return None
        if not np.allclose(np.asarray(g.spacing_mm, float), sp, rtol=1e-9, atol=0.0):
            return None
        if not np.allclose(np.asarray(g.direction, float), d0, rtol=0.0, atol=1e-9):
            return None
        # the origin difference in grid axes, in voxels
        k = np.linalg.solve(d0, np.asarray(g.origin_mm, float) - o0) / sp
        K = np.floor(k + 0.5)
        if np.any(np.abs(k - K) > LATTICE_TOL_VOXELS):
            return None
        out.append(K.astype(np.int64))
    return out
