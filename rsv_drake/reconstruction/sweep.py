"""From a sweep file to a volume: each frame's pose in the reconstruction frame, then compounding.

With a PLUS configuration the settings and static transforms (Image-to-Probe calibration) come from
it and the volume is built in the frame PLUS uses (``Image`` to ``Reference``, through
``ReferenceToTracker`` when the sweep has it), so the result is directly comparable with PLUS's.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from rsv_drake.errors import RsvError
from rsv_drake.reconstruction.compounding import reconstruct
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
