"""From a sweep file to a volume: each frame's pose in the reconstruction frame, then compounding.

With a PLUS configuration the settings and static transforms (Image-to-Probe calibration) come from
it and the volume is built in the frame PLUS uses (``Image`` to ``Reference``, through
``ReferenceToTracker`` when the sweep has it), so the result is directly comparable with PLUS's.

Label sweeps (thyroid masks, :func:`compound_label_sweep`) are compounded with the same geometry by
majority vote (never blended), holes filled from the nearest voted voxel within two voxels, and the
largest connected body kept, as a scan compounds its lobes
(:func:`~rsv_drake.reconstruction.lobes.compound_lobes`).

Grids (:func:`sweep_geometry`): ``"plus"`` is PLUS's automatic grid (origin at the minimum corner
of the valid frames' clipped images, or the configuration's extent); ``"lattice"`` the tight box of
the reference frame's lattice (voxel centres at integer multiples of the spacing,
:mod:`~rsv_drake.reconstruction.lattice`), on which a scan compounds: a sweep a scan wrote, whose
Reference is the phantom frame N, then gives the scan's own volumes.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from rsv_drake.errors import RsvError
from rsv_drake.reconstruction.compounding import (
    _grid_from_settings,
    reconstruct,
    reconstruct_labels,
)
from rsv_drake.reconstruction.grid import Grid, Volume
from rsv_drake.reconstruction.interpolation import interpolate_poses
from rsv_drake.reconstruction.plus_config import PlusConfig, ReconstructionSettings
from rsv_drake.reconstruction.sequence_io import Sequence
from rsv_drake.reconstruction.transforms import resolve_chain


def sweep_poses(
    seq: Sequence,
    static: dict[str, np.ndarray] | None = None,
    image_frame: str = "Image",
    reference_frame: str = "Reference",
    offset_s: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, dict[str, int]]:
    """Image-to-reference poses for every frame of a sweep.

    Args:
        seq: the sweep (per-frame transforms and statuses).
        static: transforms valid for all frames (e.g. ``ImageToProbe`` from a PLUS config).
        offset_s: temporal calibration; nonzero re-samples every tracked transform at
            ``timestamp + offset_s`` (linear translation, slerp rotation). Frames whose shifted
            time falls outside the tracked range are dropped and counted.

    Returns:
        (N, 4, 4) poses, (N,) valid flags, and counts of skipped frames by reason.
    """
    transforms = dict(seq.transforms)
    statuses = {k: v.copy() for k, v in seq.statuses.items()}
    counts: dict[str, int] = {}
    if offset_s != 0.0:
        if not np.all(np.isfinite(seq.timestamps)):
            raise RsvError("a temporal offset needs a timestamp on every frame")
        for name in list(transforms):
            if static and name in static:
                continue
            poses, ok = interpolate_poses(
                seq.timestamps, transforms[name], seq.timestamps, offset_s, valid=statuses[name]
            )
            transforms[name] = poses
            statuses[name] = ok
    mats, ok = resolve_chain(image_frame, reference_frame, transforms, statuses, static)
    img_ok = np.asarray(seq.image_status, dtype=bool)
    counts["invalid transform"] = int((~ok & img_ok).sum())
    counts["invalid image"] = int((~img_ok).sum())
    return mats, ok & img_ok, counts


def compound_sweep(
    seq: Sequence,
    config: PlusConfig | None = None,
    settings: ReconstructionSettings | None = None,
    reference_frame: str | None = None,
    offset_s: float = 0.0,
    grid: Grid | None = None,
    memory_budget_bytes: float | None = None,
) -> Volume:
    """Reconstruct a sweep as PLUS would (settings from ``config`` unless ``settings`` is given)."""
    if settings is None:
        settings = config.settings if config is not None else ReconstructionSettings()
    if reference_frame:
        settings = replace(settings, reference_frame=reference_frame)
    static = config.transforms if config is not None else None
    mats, ok, counts = sweep_poses(
        seq, static, settings.image_frame, settings.reference_frame, offset_s
    )
    vol = reconstruct(
        seq.frames,
        mats,
        settings,
        grid=grid,
        valid=ok,
        memory_budget_bytes=memory_budget_bytes,
        frame=settings.reference_frame,
    )
    vol.info["skipped_by_reason"] = {
        **counts,
        **{f"reader: {k}": v for k, v in seq.repairs.items()},
    }
    return vol


GRID_KINDS = ("plus", "lattice")
# label compounding: voxels no pixel hit take the nearest voted voxel's label within this (a scan's)
LABEL_FILL_RADIUS_VOXELS = 2.0


@dataclass
class SweepGeometry:
    """Where a sweep's pixels go: the kernels' matrices, the frames used and the grid.

    ``mats`` are image pixel -> reference frame (mm) on a PLUS grid, or pixel -> lattice
    coordinate on a lattice grid (then ``lattice_offset`` is the grid's lattice point K)."""

    mats: np.ndarray  # (N, 4, 4)
    valid: np.ndarray  # (N,) bool: transform and image OK
    grid: Grid
    kind: str  # "plus" or "lattice"
    lattice_offset: np.ndarray | None = None
    skipped: dict[str, int] = field(default_factory=dict)  # frames left out, by reason


def sweep_geometry(
    seq: Sequence,
    config: PlusConfig | None = None,
    settings: ReconstructionSettings | None = None,
    *,
    grid: str = "plus",
    offset_s: float = 0.0,
    valid: np.ndarray | None = None,
) -> SweepGeometry:
    """The pixel-to-grid matrices, valid frames and grid of a sweep (see the module docstring).

    ``valid``: further frames to leave out (e.g. a mask sweep's INVALID images).
    """
    from rsv_drake.reconstruction.lattice import lattice_box, lattice_grid

    if grid not in GRID_KINDS:
        raise RsvError(f"grid {grid!r}: use plus (PLUS's automatic grid) or lattice")
    if settings is None:
        settings = config.settings if config is not None else ReconstructionSettings()
    static = config.transforms if config is not None else None
    mats, ok, counts = sweep_poses(
        seq, static, settings.image_frame, settings.reference_frame, offset_s
    )
    if valid is not None:
        extra = ~np.asarray(valid, dtype=bool) & ok
        if extra.any():
            counts["invalid mask image"] = int(extra.sum())
        ok = ok & np.asarray(valid, dtype=bool)
    if not ok.any():
        raise RsvError(
            "no frame has both a valid image and a valid pose (all INVALID or missing): "
            "nothing to compound"
        )
    shape_hw = tuple(np.asarray(seq.frames).shape[1:])
    frame = settings.reference_frame
    if grid == "plus":
        g = _grid_from_settings(settings, mats, ok, shape_hw, frame)
        return SweepGeometry(mats, ok, g, "plus", None, counts)
    lat = _lattice_matrices(seq, static, settings, mats, ok, offset_s)
    lo, hi = lattice_box(lat, shape_hw, valid=ok)
    g = lattice_grid(lo, hi, settings.spacing_mm, frame=frame)
    return SweepGeometry(lat, ok, g, "lattice", lo, counts)


def _lattice_matrices(seq, static, settings, mats, ok, offset_s) -> np.ndarray:
    """Pixel -> lattice matrices. A sweep holding the probe's poses and one Image-to-Probe
    calibration (what a scan writes) composes them as the scan does, so its pixels land in the
    scan's very voxels; others go through their Image-to-Reference matrices."""
    from rsv_drake.reconstruction.lattice import pixel_to_lattice
    from rsv_drake.reconstruction.transforms import resolve_chain

    if offset_s == 0.0:
        try:
            calib, calib_ok = resolve_chain(
                settings.image_frame, "Probe", seq.transforms, seq.statuses, static
            )
            probe, _ = resolve_chain(
                "Probe", settings.reference_frame, seq.transforms, seq.statuses, static
            )
        except RsvError:
            calib = None
        if calib is not None and calib_ok[ok].all() and np.allclose(calib[ok], calib[ok][0]):
            return pixel_to_lattice(probe, calib[ok][0], settings.spacing_mm)
    safe = np.where(ok[:, None, None], mats, np.eye(4))  # invalid frames' poses may be NaN
    return pixel_to_lattice(safe, np.eye(4), settings.spacing_mm)


def compound_label_sweep(
    seq: Sequence,
    config: PlusConfig | None = None,
    settings: ReconstructionSettings | None = None,
    *,
    geometry: SweepGeometry | None = None,
    grid: str = "plus",
    offset_s: float = 0.0,
    fill_radius_voxels: float = LABEL_FILL_RADIUS_VOXELS,
    keep_largest_component: bool = True,
    memory_budget_bytes: float | None = None,
) -> Volume:
    """Compound a label sweep (masks: 0 background, nonzero labels) by majority vote.

    Args:
        seq: the label sweep (its frames are the label images).
        config, settings: as :func:`compound_sweep` (spacing, clipping, fan, frames).
        geometry: from :func:`sweep_geometry` (e.g. of the B-mode sweep the masks belong to);
            None computes it from ``seq`` with ``grid`` and ``offset_s``.
        fill_radius_voxels: voxels no pixel hit take the nearest voted label within this.
        keep_largest_component: keep the largest 26-connected labelled body
            (:func:`~rsv_drake.reconstruction.volumetry.largest_component`).

    Returns:
        The label Volume; ``info`` has frames_used, frames_skipped, skipped_by_reason,
        voxels_hit, holes_filled, dropped_ml (the bodies left out), dropped_components,
        volume_ml (of what is kept) and grid (``plus`` or ``lattice``).
    """
    from rsv_drake.reconstruction.volumetry import largest_component, voxel_volume_ml

    labels = np.asarray(seq.frames)
    if not np.issubdtype(labels.dtype, np.integer):
        raise RsvError(f"a label sweep holds integer labels, got {labels.dtype} frames")
    if settings is None:
        settings = config.settings if config is not None else ReconstructionSettings()
    if geometry is None:
        geometry = sweep_geometry(seq, config, settings, grid=grid, offset_s=offset_s)
    vol = reconstruct_labels(
        labels,
        geometry.mats,
        geometry.grid,
        settings,
        method="majority",
        valid=geometry.valid,
        fill_radius_voxels=fill_radius_voxels,
        memory_budget_bytes=memory_budget_bytes,
        lattice_offset=geometry.lattice_offset,
    )
    dropped_ml = 0.0
    if keep_largest_component:
        vol, dropped_ml = largest_component(vol)
    vol.info.update(
        skipped_by_reason={
            **geometry.skipped,
            **{f"reader: {k}": v for k, v in seq.repairs.items()},
        },
        dropped_ml=float(dropped_ml),
        dropped_components=int(vol.info.get("dropped_components", 0)),
        volume_ml=voxel_volume_ml(vol),
        grid=geometry.kind,
        kept_largest_component=bool(keep_largest_component),
    )
    return vol


def compound_bmode_sweep(
    seq: Sequence,
    settings: ReconstructionSettings,
    geometry: SweepGeometry,
    memory_budget_bytes: float | None = None,
) -> Volume:
    """Compound a B-mode sweep on a :func:`sweep_geometry` (PLUS or lattice grid)."""
    vol = reconstruct(
        seq.frames,
        geometry.mats,
        settings,
        grid=geometry.grid,
        valid=geometry.valid,
        memory_budget_bytes=memory_budget_bytes,
        frame=settings.reference_frame,
        lattice_offset=geometry.lattice_offset,
    )
    vol.info["skipped_by_reason"] = {
        **geometry.skipped,
        **{f"reader: {k}": v for k, v in seq.repairs.items()},
    }
    vol.info["grid"] = geometry.kind
    return vol
