"""After the scan: per-lobe PLUS sweeps, pose interpolation, compounding, union of lobes, volume.

The recording holds images on the scanner's clock and probe poses from the measured joints on the
robot's clock. For each lobe the frames recorded between its two ends are paired with the probe
pose interpolated at each image time (linear translation, slerp rotation; frames outside the
tracked range dropped and counted), expressed in the phantom frame N (the paper unites the lobes
"spatially correct" in one frame), and compounded: the B-mode images (nearest-neighbour paste,
MEAN, pixel rejection keeping dark uncoupled columns out) and the thyroid masks (label compounding
by majority vote, never blended). Both lobes' masks are united in one grid in N and counted:
V = d1 d2 d3 N.

Each lobe is compounded on its tight box of the lattice of N (voxel centres at integer multiples
of the spacing; :mod:`~rsv_drake.reconstruction.lattice`), not on a PLUS automatic grid: a pixel's
voxel then does not depend on the other frames, so the online
:class:`~rsv_drake.reconstruction.incremental.IncrementalCompounder` reaches the very same
volumes frame by frame, and the lobes unite exactly (arrays placed side by side, no resampling).

Sweeps are written as PLUS sequence files (``ProbeToReference`` per frame, mm; Reference = N) with
a PLUS XML configuration holding the Image-to-Probe calibration, so ``rsv compound`` and PLUS /
3D Slicer reconstruct them the same way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from rsv_drake.errors import RsvError
from rsv_drake.imaging.probe import ProbeConfig
from rsv_drake.reconstruction.sweep import LABEL_FILL_RADIUS_VOXELS
from rsv_drake.recording.sweep_log import SweepLog

if TYPE_CHECKING:
    from rsv_drake.reconstruction.plus_config import ReconstructionSettings

LOBE_SIDES = {0: "right", 1: "left"}


def image_to_probe_mm(config: ProbeConfig) -> np.ndarray:
    """PLUS ImageToProbe: pixel (column u, row v, 0, 1) -> probe frame P (mm).

    Pixel centres lie at P y = -width/2 + (u + 1/2) dy and P z = (v + 1/2) dz (x = 0, the image
    plane); the third column (elevation, unused by 2D images) is P x in mm, keeping the matrix
    invertible and right-handed.
    """
    dy, dz = config.dy * 1e3, config.dz * 1e3
    M = np.zeros((4, 4))
    M[1, 0] = dy
    M[2, 1] = dz
    M[0, 2] = 1.0
    M[1, 3] = -0.5 * config.width_m * 1e3 + 0.5 * dy
    M[2, 3] = 0.5 * dz
    M[3, 3] = 1.0
    return M


@dataclass
class LobeSweep:
    """One lobe's recorded sweep: frames, masks and probe poses in N at the image times."""

    lobe: int
    side: str
    times: np.ndarray  # (n,) image times (s)
    images: np.ndarray | None  # (n, H, W) uint8; None when read without images (masks only)
    masks: np.ndarray  # (n, H, W) uint8 0/1
    X_NP_mm: np.ndarray  # (n, 4, 4) probe pose in N, mm
    dropped: dict[str, int] = field(default_factory=dict)


def lobe_sweeps(
    log: SweepLog, X_WN: np.ndarray, *, offset_s: float = 0.0, sides=None, images: bool = True
) -> list[LobeSweep]:
    """Split a recording into lobe sweeps with probe poses interpolated at the image times.

    ``sides``: the side of each lobe index in scan order (default right, then left).
    ``images``: False leaves ``LobeSweep.images`` None (enough for mask-only compounding; a
    sweep's images take about 100 MB)."""
    names = dict(LOBE_SIDES) if sides is None else dict(enumerate(sides))
    from rsv_drake.reconstruction import interpolate_poses

    if log.pose_times.size < 2:
        raise RsvError("the recording holds fewer than two probe poses: nothing to compound")
    from rsv_drake.reconstruction.lattice import poses_in_frame_mm

    X_NW = np.linalg.inv(np.asarray(X_WN, float))
    order = np.argsort(log.pose_times, kind="stable")
    t_pose = log.pose_times[order]
    keep = np.concatenate([[True], np.diff(t_pose) > 0])
    t_pose = t_pose[keep]
    X_NP = poses_in_frame_mm(X_NW, log.X_WP[order][keep])  # mm, as PLUS
    out = []
    for lobe in np.unique(log.frame_lobes):
        idx = log.lobe_frames(int(lobe))
        masks_ok = np.array([log.masks[i] is not None for i in idx], bool)
        times = log.frame_times[idx]
        poses, ok = interpolate_poses(t_pose, X_NP, times, offset_s)
        use = ok & masks_ok
        dropped = {
            "outside tracked range": int((~ok).sum()),
            "no mask": int((ok & ~masks_ok).sum()),
        }
        sel = idx[use]
        sweep_images = None
        if images:
            sweep_images = (
                np.stack([log.images[i] for i in sel]) if sel.size else np.zeros((0, 1, 1))
            )
        out.append(
            LobeSweep(
                lobe=int(lobe),
                side=names.get(int(lobe), f"lobe{int(lobe)}"),
                times=times[use],
                images=sweep_images,
                masks=np.stack([log.masks[i] for i in sel]).astype(np.uint8)
                if sel.size
                else np.zeros((0, 1, 1), np.uint8),
                X_NP_mm=poses[use],
                dropped=dropped,
            )
        )
    return out


def write_lobe_sweep(
    sweep: LobeSweep, calibration: ProbeConfig | np.ndarray, directory: Path
) -> dict[str, Path]:
    """Write the lobe's B-mode and mask sweeps (PLUS .igs.mha) and a PLUS XML configuration
    holding the Image-to-Probe ``calibration`` (a 4x4 matrix, mm; or a simulated probe's
    configuration, whose exact geometry it takes)."""
    from rsv_drake.reconstruction import Sequence, write_sequence

    if sweep.images is None:
        raise RsvError(f"the {sweep.side} sweep was read without images: read it with images=True")
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    paths = {}
    for kind, frames in (("bmode", sweep.images), ("mask", sweep.masks)):
        seq = Sequence(
            frames=frames,
            timestamps=sweep.times,
            transforms={"ProbeToReference": sweep.X_NP_mm},
            orientation="MF",
        )
        paths[kind] = write_sequence(directory / f"{sweep.side}_{kind}.igs.mha", seq)
    paths["config"] = write_plus_config(calibration, directory / f"{sweep.side}_config.xml")
    return paths


def calibration_matrix(calibration: ProbeConfig | np.ndarray) -> np.ndarray:
    """The (4, 4) Image-to-Probe matrix (mm) of a calibration or a simulated probe."""
    if isinstance(calibration, ProbeConfig):
        return image_to_probe_mm(calibration)
    m = np.asarray(calibration, dtype=float)
    if m.shape != (4, 4):
        raise RsvError(f"an Image-to-Probe calibration is a 4x4 matrix, got shape {m.shape}")
    return m


def write_plus_config(
    calibration: ProbeConfig | np.ndarray, path: Path, spacing_mm: float = 0.3
) -> Path:
    """A minimal PLUS configuration: Image-to-Probe calibration and reconstruction settings."""
    path = Path(path)
    if path.exists():
        raise RsvError(f"{path} exists; choose a new output directory")
    m = " ".join(f"{v:.17g}" for v in calibration_matrix(calibration).ravel())
    path.write_text(
        f"""<PlusConfiguration version="2.1">
  <DataCollection StartupDelaySec="1.0" />
  <CoordinateDefinitions>
    <Transform From="Image" To="Probe" Matrix="{m}" />
  </CoordinateDefinitions>
  <VolumeReconstruction OutputSpacing="{spacing_mm} {spacing_mm} {spacing_mm}"
    ReferenceCoordinateFrame="Reference" ImageCoordinateFrame="Image"
    Interpolation="NEAREST_NEIGHBOR" Optimization="NONE" CompoundingMode="MEAN"
    PixelRejectionThreshold="4" FillHoles="OFF" />
</PlusConfiguration>
"""
    )
    return path


@dataclass
class ScanVolumes:
    """A scan's volumes: per lobe (in lobe order) the B-mode and mask on the lobe's lattice box,
    their exact union in N, and the counts (``compound_lobes`` after the scan, the same from the
    online ``IncrementalCompounder``)."""

    bmode: list  # per lobe: Volume (uint8 B-mode)
    masks: list  # per lobe: Volume (0/1 thyroid)
    union: object  # Volume: both lobes' masks in one grid in N
    lobe_ml: list[float]
    volume_ml: float
    dropped_ml: list[float] = field(default_factory=list)  # per lobe: bodies apart from the lobe
    sides: list[str] = field(default_factory=list)  # per lobe: its side (LobeSweep.side)
    frames: list[int] = field(default_factory=list)  # per lobe: frames compounded
    # per lobe: frames left out, by reason (LobeSweep.dropped: outside tracked range, no mask)
    dropped_frames: list[dict[str, int]] = field(default_factory=list)
    # the union split at N's mid-sagittal plane: {"left", "right"} (ml), the phantoms' per-lobe
    # ground truth's definition (volumetry.midline_split_ml)
    midline_ml: dict[str, float] = field(default_factory=dict)
    # the isthmus's anteroposterior thickness at the midline (volumetry.isthmus_thickness_mm)
    isthmus_mm: float | None = None
    # per lobe: the largest gap between consecutive frames out of their plane (mm;
    # lattice.largest_frame_gap_mm), and the widest its hole filling always bridges (mm;
    # label_fill_radius_voxels)
    largest_gap_mm: list[float] = field(default_factory=list)
    fill_reach_mm: list[float] = field(default_factory=list)


def lobe_settings(spacing_mm: float, pixel_rejection: float | None) -> ReconstructionSettings:
    """The reconstruction settings of a lobe: nearest neighbour, MEAN, double precision, in N."""
    from rsv_drake.reconstruction import ReconstructionSettings

    return ReconstructionSettings(
        spacing_mm=(float(spacing_mm),) * 3,
        interpolation="NEAREST_NEIGHBOR",
        compounding="MEAN",
        optimization="NONE",
        pixel_rejection_threshold=pixel_rejection,
        reference_frame="N",
    )


def require_lobe_frames(side: str, n_frames: int) -> None:
    """Refuse a lobe with fewer than two frames: its sweep found no lobe."""
    if n_frames < 2:
        raise RsvError(
            f"the {side} lobe has {n_frames} recorded frames: the sweep found "
            "no lobe; check the placement and the segmenter"
        )


def finish_scan(
    bmodes: list,
    masks: list,
    *,
    keep_largest_component: bool,
    memory_budget_bytes: float | None,
    sides: list[str],
    frames: list[int],
    dropped_frames: list[dict[str, int]],
    largest_gap_mm: list[float] | None = None,
    fill_reach_mm: list[float] | None = None,
) -> ScanVolumes:
    """From compounded lobe masks (holes filled) to the scan's volumes: each lobe's largest body
    (if asked), the exact union of the lobes, the counts (shared by the offline and the online
    compounding)."""
    from rsv_drake.reconstruction import (
        isthmus_thickness_mm,
        largest_component,
        midline_split_ml,
        union_volumes,
        voxel_volume_ml,
    )

    kept, lobe_ml, dropped_ml = [], [], []
    for vol in masks:
        dropped = 0.0
        if keep_largest_component:
            vol, dropped = largest_component(vol)
        kept.append(vol)
        lobe_ml.append(voxel_volume_ml(vol))
        dropped_ml.append(dropped)
    union = union_volumes(kept, memory_budget_bytes=memory_budget_bytes)
    return ScanVolumes(
        bmodes,
        kept,
        union,
        lobe_ml,
        voxel_volume_ml(union),
        dropped_ml,
        sides=list(sides),
        frames=[int(n) for n in frames],
        dropped_frames=[dict(d) for d in dropped_frames],
        midline_ml=midline_split_ml(union),
        isthmus_mm=isthmus_thickness_mm(union),
        largest_gap_mm=[float(g) for g in (largest_gap_mm or [])],
        fill_reach_mm=[float(r) for r in (fill_reach_mm or [])],
    )


# A sweep's gaps between frames are bridged up to this wide: a wider one is a missing part of
# the lobe, not frames a little too far apart, and nothing is invented over it.
MAX_BRIDGED_GAP_MM = 5.0


def label_fill_radius_voxels(largest_gap_mm: float, spacing_mm: float) -> float:
    """The label hole filling's radius for a sweep (voxels): ``LABEL_FILL_RADIUS_VOXELS``, or
    the least that bridges the sweep's largest gap between frames (frames the segmenter did
    not keep up with, on a loaded machine) when that gap is at most ``MAX_BRIDGED_GAP_MM``.

    A sweep whose frames lie closer than :func:`fill_reach_mm` at the default radius (every
    simulated scan measured: at most 0.7 mm at 30 frames/s) is compounded as before; a larger
    radius also lets the mask grow by up to the radius where it meets the edge of what the
    sweep saw (a lobe cut by the image border), as the filling does there at any radius.
    """
    gap = float(largest_gap_mm)
    if not gap <= MAX_BRIDGED_GAP_MM:
        return LABEL_FILL_RADIUS_VOXELS
    need = math.ceil((gap / float(spacing_mm) - 1.0) / 2.0 - 1e-9)
    return max(LABEL_FILL_RADIUS_VOXELS, float(need))


def sweep_fill(
    X_NP_mm: np.ndarray,
    image_to_probe_mm: np.ndarray,
    image_shape_hw: tuple[int, int],
    spacing_mm: float,
) -> tuple[float, float, float]:
    """A lobe sweep's largest gap between frames (mm), the fill radius that bridges it
    (voxels) and the widest gap that radius bridges (mm): the one rule the offline and the
    online compounding share."""
    from rsv_drake.reconstruction.lattice import largest_frame_gap_mm

    gap = largest_frame_gap_mm(X_NP_mm, image_to_probe_mm, image_shape_hw)
    radius = label_fill_radius_voxels(gap, spacing_mm)
    return gap, radius, fill_reach_mm(spacing_mm, radius)


def fill_reach_mm(spacing_mm: float, fill_radius_voxels: float = LABEL_FILL_RADIUS_VOXELS) -> float:
    """The widest gap between two frames that the label hole filling always closes (mm).

    Each frame votes into the voxel layer nearest its plane, and a voxel no frame hit takes the
    label of a voted voxel within the fill radius r: two layers at most 2 r + 1 voxels apart
    leave no unfilled layer between them, and a gap of (2 r + 1) voxels or less puts the layers
    that far apart whatever the lattice's phase. From (2 r + 2) voxels on the mask splits."""
    return (2.0 * float(fill_radius_voxels) + 1.0) * float(spacing_mm)


def compound_lobes(
    sweeps: list[LobeSweep],
    config: ProbeConfig | np.ndarray | None,
    *,
    spacing_mm: float = 0.3,
    pixel_rejection: float = 4.0,
    bmode: bool = True,
    keep_largest_component: bool = True,
    memory_budget_bytes: float | None = None,
    image_to_probe: np.ndarray | None = None,
) -> ScanVolumes:
    """Compound each lobe (B-mode and mask) on its lattice box and unite the lobes' masks in N.

    ``keep_largest_component``: keep only each lobe mask's largest connected body
    (:func:`~rsv_drake.reconstruction.largest_component`); the volume dropped is in
    ``dropped_ml``. ``config``: the 4x4 Image-to-Probe calibration (pixel -> probe frame, mm)
    of the image source, or a simulated probe's configuration, whose exact geometry it takes
    (:func:`image_to_probe_mm`); ``image_to_probe`` given instead overrides it.
    """
    from rsv_drake.reconstruction import reconstruct, reconstruct_labels
    from rsv_drake.reconstruction.lattice import lattice_box, lattice_grid, pixel_to_lattice

    if image_to_probe is None:
        if config is None:
            raise RsvError("compound_lobes needs the probe's ProbeConfig or its image_to_probe")
        calib = calibration_matrix(config)
    else:
        calib = np.asarray(image_to_probe, dtype=float)
    settings = lobe_settings(spacing_mm, pixel_rejection)
    bmodes, masks, gaps, reaches = [], [], [], []
    for sw in sweeps:
        require_lobe_frames(sw.side, sw.masks.shape[0])
        gap, radius, reach = sweep_fill(sw.X_NP_mm, calib, sw.masks.shape[1:], spacing_mm)
        gaps.append(gap)
        reaches.append(reach)
        if bmode and sw.images is None:
            raise RsvError(
                f"the {sw.side} sweep was read without images: compound it with bmode=False, or "
                "read it with images=True"
            )
        mats = pixel_to_lattice(sw.X_NP_mm, calib, settings.spacing_mm)
        lo, hi = lattice_box(mats, sw.masks.shape[1:])
        grid = lattice_grid(lo, hi, settings.spacing_mm, frame="N")
        if bmode:
            bmodes.append(
                reconstruct(
                    sw.images,
                    mats,
                    settings,
                    grid=grid,
                    memory_budget_bytes=memory_budget_bytes,
                    frame="N",
                    lattice_offset=lo,
                )
            )
        masks.append(
            reconstruct_labels(
                sw.masks,
                mats,
                grid,
                settings,
                method="majority",
                fill_radius_voxels=radius,
                memory_budget_bytes=memory_budget_bytes,
                lattice_offset=lo,
            )
        )
    return finish_scan(
        bmodes,
        masks,
        keep_largest_component=keep_largest_component,
        memory_budget_bytes=memory_budget_bytes,
        sides=[sw.side for sw in sweeps],
        frames=[sw.masks.shape[0] for sw in sweeps],
        dropped_frames=[sw.dropped for sw in sweeps],
        largest_gap_mm=gaps,
        fill_reach_mm=reaches,
    )
