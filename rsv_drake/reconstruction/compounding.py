"""Pixel-based freehand compounding of tracked frames into a voxel grid (PLUS-conformant).

``reconstruct`` pastes every pixel of every valid frame into the grid (nearest neighbour or
trilinear splat), compounds overlapping pixels (MEAN, MAXIMUM, LATEST), then optionally fills
holes. With ``optimization="FULL"`` it uses IGSIO's fixed-point arithmetic, so its output matches
PLUS's reconstructions to within rounding. ``reconstruct_labels`` compounds label images with the
same geometry but never blends label values (nearest pixel wins, or majority vote).

Poses: ``image_to_reference`` maps image pixel coordinates (column, row, 0, 1) to the reconstruction
frame in mm (PLUS's ImageToReference: the pixel scaling is inside the calibration).
"""

from __future__ import annotations

import numpy as np

from rsv_drake.errors import RsvError
from rsv_drake.reconstruction import kernels
from rsv_drake.reconstruction.grid import Grid, Volume, check_memory, grid_from_extent
from rsv_drake.reconstruction.plus_config import ReconstructionSettings

_MODES = {"MEAN": kernels.MODE_MEAN, "MAXIMUM": kernels.MODE_MAXIMUM, "LATEST": kernels.MODE_LATEST}
_NO_TALLY = np.zeros(0, dtype=np.int64)
_HF_KINDS = {
    "STICK": 0,
    "NEAREST_NEIGHBOR": 1,
    "GAUSSIAN": 2,
    "GAUSSIAN_ACCUMULATION": 3,
    "DISTANCE_WEIGHT_INVERSE": 4,
}


def _check_inputs(frames: np.ndarray, image_to_reference: np.ndarray, valid) -> np.ndarray:
    if frames.ndim != 3:
        raise RsvError(f"frames must be (N, H, W), got shape {frames.shape}")
    n = frames.shape[0]
    mats = np.asarray(image_to_reference, dtype=float)
    if mats.shape != (n, 4, 4):
        raise RsvError(f"need one 4x4 pose per frame: got {mats.shape} for {n} frames")
    ok = np.ones(n, dtype=bool) if valid is None else np.asarray(valid, dtype=bool).copy()
    if ok.shape != (n,):
        raise RsvError(f"valid must have one flag per frame ({n}), got shape {ok.shape}")
    ok &= np.all(np.isfinite(mats), axis=(1, 2))
    return ok


def _clip_bounds(settings: ReconstructionSettings, w: int, h: int) -> np.ndarray:
    ox, oy = settings.clip_rectangle_origin
    sx, sy = settings.clip_rectangle_size
    if sx > 0 and sy > 0:
        x0, x1, y0, y1 = int(ox), int(ox + sx), int(oy), int(oy + sy)
    else:
        x0, x1, y0, y1 = 0, w - 1, 0, h - 1
    return np.array([max(x0, 0), min(x1, w - 1), max(y0, 0), min(y1, h - 1)], dtype=np.int64)


def _fan_params(settings: ReconstructionSettings) -> tuple[np.ndarray, bool]:
    left, right = (np.tan(np.radians(a)) for a in settings.fan_angles_deg)
    if left > right:
        left, right = right, left
    on = bool(left != 0 or right != 0)
    fox, foy = settings.fan_origin_pixel
    r0 = settings.fan_radius_start_pixel
    r1 = settings.fan_radius_stop_pixel
    fan = np.array([left, right, fox, foy, r0 * r0, r1 * r1, 1.0, 1.0], dtype=np.float64)
    return fan, on


def auto_grid(
    image_to_reference: np.ndarray,
    valid: np.ndarray,
    image_shape_hw: tuple[int, int],
    settings: ReconstructionSettings,
    frame: str = "Reference",
) -> Grid:
    """PLUS's automatic extent: clipped image corners of all valid frames in the reference frame.

    Origin = the minimum corner; ``round((max - origin) / spacing) + 1`` voxels per axis.
    """
    h, w = image_shape_hw
    valid = np.asarray(valid, dtype=bool)
    if not valid.any():
        raise RsvError(
            "no frame has a valid pose (all transforms INVALID or missing): nothing to reconstruct"
        )
    min_x, max_x, min_y, max_y = 0.0, float(w - 1), 0.0, float(h - 1)
    ox, oy = settings.clip_rectangle_origin
    sx, sy = settings.clip_rectangle_size
    if sx > 0 and sy > 0:
        min_x, max_x = max(min_x, ox), min(max_x, ox + sx)
        min_y, max_y = max(min_y, oy), min(max_y, oy + sy)
    corners = np.array(
        [[min_x, min_y, 0, 1], [min_x, max_y, 0, 1], [max_x, min_y, 0, 1], [max_x, max_y, 0, 1]]
    )
    pts = np.einsum("nij,cj->nci", image_to_reference[valid], corners)[..., :3].reshape(-1, 3)
    return grid_from_extent(pts.min(axis=0), pts.max(axis=0), settings.spacing_mm, frame=frame)


def _grid_from_settings(settings, mats, ok, shape_hw, frame) -> Grid:
    if settings.extent is not None and settings.origin_mm is not None:
        e = settings.extent
        shape = (e[1] - e[0] + 1, e[3] - e[2] + 1, e[5] - e[4] + 1)
        origin = np.asarray(settings.origin_mm) + np.asarray(settings.spacing_mm) * [
            e[0],
            e[2],
            e[4],
        ]
        return Grid(shape, tuple(settings.spacing_mm), tuple(origin.tolist()), frame=frame)
    return auto_grid(mats, ok, shape_hw, settings, frame=frame)


def _pixel_to_index(grid: Grid, mats: np.ndarray) -> np.ndarray:
    return np.einsum("ij,njk->nik", grid.frame_to_index(), mats)


def _kernel_geometry(
    grid: Grid | None, mats: np.ndarray, lattice_offset
) -> tuple[np.ndarray, np.ndarray]:
    """The kernels' matrices and integer offset: PLUS's (origin subtracted, offset 0) or, with
    ``lattice_offset``, the pixel-to-lattice matrices as given and the grid's lattice offset."""
    if lattice_offset is None:
        return np.ascontiguousarray(_pixel_to_index(grid, mats)), np.zeros(3, dtype=np.int64)
    from rsv_drake.reconstruction.lattice import lattice_offset as grid_lattice_offset

    K = np.asarray(lattice_offset, dtype=np.int64)
    if grid is None or K.shape != (3,):
        raise RsvError("lattice compounding needs the lattice grid and its int64[3] offset")
    on = grid_lattice_offset(grid)
    if on is None or not np.array_equal(on, K):
        raise RsvError(
            f"grid origin {grid.origin_mm} mm is not lattice point {K.tolist()} at spacing "
            f"{grid.spacing_mm} mm: build the grid with lattice_grid"
        )
    return np.ascontiguousarray(mats), K


def reconstruct(
    frames: np.ndarray,
    image_to_reference: np.ndarray,
    settings: ReconstructionSettings | None = None,
    grid: Grid | None = None,
    valid: np.ndarray | None = None,
    memory_budget_bytes: float | None = None,
    frame: str = "Reference",
    *,
    lattice_offset: np.ndarray | None = None,
) -> Volume:
    """Compound tracked frames into a volume.

    Args:
        frames: (N, H, W) uint8 B-mode frames (rows = depth, columns = lateral).
        image_to_reference: (N, 4, 4) image pixel -> reconstruction frame (mm).
        settings: reconstruction settings (spacing, interpolation, compounding, clipping, fan,
            pixel rejection, hole filling); defaults to nearest neighbour, MEAN, 0.5 mm.
        grid: output grid; None computes PLUS's automatic extent.
        valid: (N,) frames to use (False: skipped and counted); poses with NaN are skipped too.
        memory_budget_bytes: refuse grids whose buffers exceed this (default 4 GB).
        lattice_offset: None for PLUS's geometry. An int64[3] K: ``image_to_reference`` holds
            pixel -> lattice coordinate matrices (:func:`~rsv_drake.reconstruction.lattice.
            pixel_to_lattice`) and ``grid`` is the lattice grid whose voxel (0, 0, 0) is lattice
            point K (:func:`~rsv_drake.reconstruction.lattice.lattice_grid`): a pixel's voxel
            is then the same whichever lattice grid holds it.

    Returns:
        A uint8 :class:`Volume`; ``info`` has frames_used, frames_skipped, pixels_inserted,
        holes_filled, accumulation_overflows, and ``accumulation`` (uint16 array) is in
        ``info["accumulation"]``.
    """
    settings = settings or ReconstructionSettings()
    settings.validate()
    frames = np.asarray(frames)
    ok = _check_inputs(frames, image_to_reference, valid)
    if frames.dtype != np.uint8:
        raise RsvError(f"B-mode frames must be uint8, got {frames.dtype}; convert or rescale first")
    step = max(1, int(settings.skip_interval))
    if step > 1:
        keep = np.zeros_like(ok)
        keep[::step] = True
        ok &= keep
    mats = np.asarray(image_to_reference, dtype=float)
    n, h, w = frames.shape
    if grid is None and lattice_offset is None:
        grid = _grid_from_settings(settings, mats, ok, (h, w), frame)
    index_mats, offset = _kernel_geometry(grid, mats, lattice_offset)
    check_memory(grid, 3.0, memory_budget_bytes)
    nx, ny, nz = grid.shape_xyz
    out = np.zeros(grid.n_voxels, dtype=np.uint8)
    acc = np.zeros(grid.n_voxels, dtype=np.uint16)
    inserted, overflow = paste_into(frames, index_mats, offset, ok, settings, out, acc, grid)
    return finish_paste(
        out,
        acc,
        grid,
        settings,
        frames_used=int(ok.sum()),
        frames_skipped=int(n - ok.sum()),
        pixels_inserted=inserted,
        accumulation_overflows=overflow,
    )


def paste_into(
    frames: np.ndarray,
    index_mats: np.ndarray,
    offset: np.ndarray,
    use: np.ndarray,
    settings: ReconstructionSettings,
    out: np.ndarray,
    acc: np.ndarray,
    grid: Grid,
) -> tuple[int, int]:
    """Paste frames into the flat buffers ``out`` and ``acc`` of ``grid`` with the settings'
    interpolation, compounding, clipping, fan and pixel rejection (the kernel call of
    :func:`reconstruct`, shared with the online compounder); returns (pixels inserted,
    accumulation overflows)."""
    n, h, w = frames.shape
    nx, ny, nz = grid.shape_xyz
    fan, fan_on = _fan_params(settings)
    thr = settings.pixel_rejection_threshold
    inserted, overflow = kernels.paste_frames(
        np.ascontiguousarray(frames),
        np.ascontiguousarray(index_mats),
        np.asarray(offset, dtype=np.int64),
        np.asarray(use, dtype=bool),
        settings.interpolation == "LINEAR",
        _MODES[settings.compounding],
        settings.optimization == "FULL",
        _clip_bounds(settings, w, h),
        fan,
        fan_on,
        thr is not None,
        float(thr) if thr is not None else 0.0,
        out,
        acc,
        nx,
        ny,
        nz,
    )
    return int(inserted), int(overflow)


def finish_paste(
    out: np.ndarray,
    acc: np.ndarray,
    grid: Grid,
    settings: ReconstructionSettings,
    *,
    frames_used: int,
    frames_skipped: int,
    pixels_inserted: int,
    accumulation_overflows: int,
) -> Volume:
    """The volume of pasted flat buffers: the settings' hole filling, then counts in ``info``."""
    nx, ny, nz = grid.shape_xyz
    holes = 0
    if settings.fill_holes and settings.hole_filling:
        out, holes = fill_holes_plus(out, acc, grid, settings)
    info = {
        "frames_used": int(frames_used),
        "frames_skipped": int(frames_skipped),
        "pixels_inserted": int(pixels_inserted),
        "accumulation_overflows": int(accumulation_overflows),
        "holes_filled": int(holes),
        "voxels_hit": int(np.count_nonzero(acc)),
        "accumulation": acc.reshape(nz, ny, nx),
    }
    return Volume(data=out.reshape(nz, ny, nx), grid=grid, info=info)


def fill_holes_plus(
    flat_volume: np.ndarray, flat_acc: np.ndarray, grid: Grid, settings: ReconstructionSettings
) -> tuple[np.ndarray, int]:
    """Apply the settings' hole-filling elements (PLUS semantics) to a flat volume."""
    els = settings.hole_filling
    kinds = np.array([_HF_KINDS[e.type] for e in els], dtype=np.int64)
    size = max([e.size for e in els] + [1])
    kern = np.zeros((len(els), size, size, size))
    for n_el, e in enumerate(els):
        if e.type in ("GAUSSIAN", "GAUSSIAN_ACCUMULATION", "DISTANCE_WEIGHT_INVERSE"):
            kern[n_el, : e.size, : e.size, : e.size] = _hf_kernel(e)
    nx, ny, nz = grid.shape_xyz
    out, filled = kernels.fill_holes(
        flat_volume,
        flat_acc,
        nx,
        ny,
        nz,
        kinds,
        np.array([e.size for e in els], dtype=np.int64),
        np.array([e.min_ratio for e in els], dtype=np.float64),
        np.array([e.stick_length_limit for e in els], dtype=np.int64),
        np.array([e.number_of_sticks_to_use for e in els], dtype=np.int64),
        kern,
    )
    return out, int(filled)


def _hf_kernel(e) -> np.ndarray:
    rng = (e.size - 1) / 2.0
    z, y, x = np.meshgrid(*(np.arange(e.size) - rng,) * 3, indexing="ij")
    d2 = x * x + y * y + z * z
    if e.type == "DISTANCE_WEIGHT_INVERSE":
        with np.errstate(divide="ignore"):
            k = np.where(d2 > 0, 1.0 / np.sqrt(d2), 0.0)
        return k.astype(np.float32).astype(float)
    div = e.stdev * e.stdev * 2.0
    term = (2 * np.pi) ** 1.5 * e.stdev**3
    return (np.exp(-d2 / div) / term).astype(np.float32).astype(float)


def fill_label_holes(out: np.ndarray, hit: np.ndarray, radius_voxels: float) -> int:
    """Give each voxel no pixel hit the label of its nearest hit voxel within ``radius_voxels``
    (in place); return how many voxels got a label this way.

    Only labels other than 0 need filling (an unfilled voxel is 0), so the distance transform
    runs on the box around the nonzero labels grown by twice the radius, not on the whole grid
    (most of a sweep's grid is background): every hit voxel within the radius of a voxel that can
    take a nonzero label lies inside that box, so the result equals the whole-grid transform's.
    The count is of the voxels filled inside the box.
    """
    if radius_voxels <= 0 or hit.all():
        return 0
    labelled = hit & (out != 0)
    if not labelled.any():
        return 0
    from scipy import ndimage

    margin = 2 * int(np.ceil(radius_voxels)) + 1
    box = []
    for axis in range(3):
        other = tuple(a for a in range(3) if a != axis)
        present = np.flatnonzero(labelled.any(axis=other))
        box.append(slice(max(0, present[0] - margin), present[-1] + 1 + margin))
    box = tuple(box)
    sub_hit, sub_out = hit[box], out[box]
    if sub_hit.all():
        return 0
    dist, (ki, ji, ii) = ndimage.distance_transform_edt(~sub_hit, return_indices=True)
    holes = (~sub_hit) & (dist <= radius_voxels)
    sub_out[holes] = sub_out[ki[holes], ji[holes], ii[holes]]
    return int(holes.sum())


def _label_ids(labels: np.ndarray) -> np.ndarray:
    """The sorted distinct values of non-negative integer label images (``np.unique``'s answer,
    from one counting pass instead of a sort or hash of every pixel)."""
    if labels.size == 0:
        return np.zeros(0, dtype=labels.dtype)
    top = int(labels.max())
    if top <= 1:  # masks: the distinct values are the minimum and the maximum
        return np.unique(np.array([int(labels.min()), top], dtype=labels.dtype))
    counts = np.zeros(top + 1, dtype=np.int64)
    kernels.count_values(np.ascontiguousarray(labels).reshape(-1), counts)
    return np.flatnonzero(counts).astype(labels.dtype)


def reconstruct_labels(
    labels: np.ndarray,
    image_to_reference: np.ndarray,
    grid: Grid,
    settings: ReconstructionSettings | None = None,
    method: str = "majority",
    valid: np.ndarray | None = None,
    fill_radius_voxels: float = 2.0,
    memory_budget_bytes: float | None = None,
    *,
    lattice_offset: np.ndarray | None = None,
) -> Volume:
    """Compound label images (tissue ids) with the geometry of :func:`reconstruct`.

    Label values are never blended. ``method="nearest"`` keeps the label of the latest pixel
    nearest each voxel; ``"majority"`` keeps the label with most pixel votes per voxel (a tie
    takes the latest nearest pixel's label, which does not bias volumes either way). Voxels no
    pixel hit take the label of the nearest hit voxel within ``fill_radius_voxels`` (0: no
    filling); farther ones stay 0. ``lattice_offset``: as in :func:`reconstruct` (pixel-to-lattice
    matrices on a lattice grid).

    Returns:
        A uint8 (or the labels' dtype) :class:`Volume` with ``info["voxels_hit"]``.
    """
    settings = settings or ReconstructionSettings()
    labels = np.asarray(labels)
    ok = _check_inputs(labels, image_to_reference, valid)
    if not np.issubdtype(labels.dtype, np.integer):
        raise RsvError(f"label images must be integers, got {labels.dtype}")
    if labels.size and (labels.min() < 0 or labels.max() > 65535):
        raise RsvError("label values must lie in 0..65535")
    n, h, w = labels.shape
    mats = np.asarray(image_to_reference, dtype=float)
    mats, offset = _kernel_geometry(grid, mats, lattice_offset)
    fan, fan_on = _fan_params(settings)
    clip = _clip_bounds(settings, w, h)
    nx, ny, nz = grid.shape_xyz
    ids = _label_ids(labels)
    out_dtype = np.uint8 if ids.max(initial=0) < 256 else np.uint16
    if method == "nearest":
        check_memory(grid, 3.0, memory_budget_bytes)
        out = np.zeros(grid.n_voxels, dtype=np.uint16)
        acc = np.zeros(grid.n_voxels, dtype=np.uint16)
        kernels.paste_frames(
            np.ascontiguousarray(labels.astype(np.uint16)),
            mats,
            offset,
            ok,
            False,
            kernels.MODE_LATEST,
            False,
            clip,
            fan,
            fan_on,
            False,
            0.0,
            out,
            acc,
            nx,
            ny,
            nz,
        )
        hit = acc > 0
    elif method == "majority":
        check_memory(grid, 2.0 * len(ids) + 5.0, memory_budget_bytes)
        lut = np.full(int(ids.max(initial=0)) + 1, -1, dtype=np.int64)
        lut[ids] = np.arange(len(ids))
        counts = np.zeros((len(ids), grid.n_voxels), dtype=np.uint16)
        latest = np.zeros(grid.n_voxels, dtype=np.uint16)
        vote_into(labels, lut, mats, offset, ok, settings, counts, latest, grid)
        return finish_votes(
            counts,
            latest,
            ids,
            grid,
            fill_radius_voxels,
            frames_used=int(ok.sum()),
            frames_skipped=int(n - ok.sum()),
        )
    else:
        raise RsvError(f"label compounding method {method!r}: use majority or nearest")
    out = out.reshape(nz, ny, nx)
    hit = hit.reshape(nz, ny, nx)
    filled = fill_label_holes(out, hit, fill_radius_voxels)
    info = {
        "frames_used": int(ok.sum()),
        "frames_skipped": int(n - ok.sum()),
        "voxels_hit": int(hit.sum()),
        "holes_filled": filled,
        "method": method,
    }
    return Volume(data=out.astype(out_dtype), grid=grid, info=info)


def vote_into(
    labels: np.ndarray,
    lut: np.ndarray,
    index_mats: np.ndarray,
    offset: np.ndarray,
    use: np.ndarray,
    settings: ReconstructionSettings,
    counts: np.ndarray,
    latest: np.ndarray,
    grid: Grid,
    tally: np.ndarray | None = None,
) -> int:
    """Add the label votes of frames to the flat buffers ``counts`` (rows ``lut[label]``) and
    ``latest`` of ``grid``, with the settings' clipping and fan (the kernel call of
    :func:`reconstruct_labels`, shared with the online compounder); returns the pixels voted.
    ``tally``: for a two-label vote, an int64[1] that gets the change in the number of voxels
    label 1 wins (see :func:`~rsv_drake.reconstruction.kernels.vote_frames`)."""
    n, h, w = labels.shape
    nx, ny, nz = grid.shape_xyz
    fan, fan_on = _fan_params(settings)
    return int(
        kernels.vote_frames(
            np.ascontiguousarray(labels),
            np.asarray(lut, dtype=np.int64),
            np.ascontiguousarray(index_mats),
            np.asarray(offset, dtype=np.int64),
            np.asarray(use, dtype=bool),
            _clip_bounds(settings, w, h),
            fan,
            fan_on,
            counts,
            latest,
            nx,
            ny,
            nz,
            _NO_TALLY if tally is None else tally,
        )
    )


def majority_labels(
    counts: np.ndarray, latest: np.ndarray, ids: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The label with most votes per voxel and whether any pixel voted there.

    Args:
        counts: (len(ids), V) votes per label row and voxel; latest: (V,) the last pixel's label.
        ids: the label value of each row.

    Returns:
        (V,) uint16 labels (0 where no pixel voted; a tie takes the latest pixel's label: breaking
        ties by label id would bias volumes) and (V,) bool hit.
    """
    best = np.argmax(counts, axis=0)
    top = counts.max(axis=0)
    hit = top > 0
    out = ids[best].astype(np.uint16)
    out[~hit] = 0
    if len(ids) > 1:
        if len(ids) == 2:
            second = counts.min(axis=0)
        else:
            second = np.partition(counts, len(ids) - 2, axis=0)[len(ids) - 2]
        tie = hit & (second == top)
        if tie.any():
            out[tie] = latest[tie]
    return out, hit


def finish_votes(
    counts: np.ndarray,
    latest: np.ndarray,
    ids: np.ndarray,
    grid: Grid,
    fill_radius_voxels: float,
    *,
    frames_used: int,
    frames_skipped: int,
) -> Volume:
    """The label volume of majority votes on ``grid``: :func:`majority_labels`, then
    :func:`fill_label_holes` (shared by :func:`reconstruct_labels` and the online compounder)."""
    nx, ny, nz = grid.shape_xyz
    out, hit = majority_labels(counts, latest, ids)
    out = out.reshape(nz, ny, nx)
    hit = hit.reshape(nz, ny, nx)
    filled = fill_label_holes(out, hit, fill_radius_voxels)
    out_dtype = np.uint8 if ids.max(initial=0) < 256 else np.uint16
    info = {
        "frames_used": int(frames_used),
        "frames_skipped": int(frames_skipped),
        "voxels_hit": int(hit.sum()),
        "holes_filled": filled,
        "method": "majority",
    }
    return Volume(data=out.astype(out_dtype), grid=grid, info=info)
