"""``rsv volumetry``: a recorded B-mode sweep to a thyroid volume, with the ellipsoid comparison.

From a PLUS sweep (and its configuration: the Image-to-Probe calibration and reconstruction
settings) to the thyroid's volume in ml:

1. masks: a mask sweep given with ``--mask`` (checked to belong to the sweep frame for frame:
   count, size, timestamps, poses), or ``rsv segment``'s code on the B-mode frames
   (:func:`rsv_drake.segmentation.sweep_segmentation.segment_sweep_file`: QuickNAT in its
   training geometry, frames outside its training domain left empty and counted);
2. the B-mode frames and the masks compounded on one grid (PLUS's automatic grid, or with
   ``--grid lattice`` the reference frame's lattice, on which a scan compounds), the masks by
   majority vote with holes filled within two voxels, the largest connected body kept
   (:func:`~rsv_drake.reconstruction.sweep.compound_label_sweep`);
3. the voxel-count volume, the three extents L, W, D and the ellipsoid method's ``c L W D``
   (:mod:`rsv_drake.reconstruction.volumetry`);
4. ``DIR/report.json`` and ``report.md``, ``DIR/bmode.nrrd`` and ``DIR/thyroid.nrrd`` (one grid,
   they overlay in 3D Slicer) and, when it segmented, ``DIR/masks.igs.mha``.

A volume is only called a measurement when the masks can be one (:func:`volume_status`): a
segmentation of which more than :data:`MAX_OUT_OF_DOMAIN_FRACTION` of the frames lie outside the
segmenter's training domain (a spine phantom, another organ, another probe) is reported as not a
thyroid measurement: ``volume_ml`` is null and ``labelled_volume_ml`` says what was marked.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from rsv_drake.arguments import add_pixel_spacing_argument
from rsv_drake.errors import RsvError

MAX_OUT_OF_DOMAIN_FRACTION = 0.05  # above this a segmentation's volume is not a measurement
TIMESTAMP_TOL_S = 1e-4  # mask and B-mode frames belong together within this (files keep 1 us)
POSE_TOL = 1e-3  # ... and their common transforms agree within this (mm, rotation entries)
OUTPUT_FILES = ("report.json", "report.md", "bmode.nrrd", "thyroid.nrrd", "masks.igs.mha")


def check_mask_sweep(bmode, mask, *, bmode_name: str = "SWEEP", mask_name: str = "MASK") -> None:
    """Refuse a mask sweep that does not belong to the B-mode sweep, frame for frame.

    Raises:
        RsvError: different frame counts or sizes, timestamps or common transforms that differ.
    """
    nb, nm = bmode.frames.shape[0], mask.frames.shape[0]
    fix = "give the mask sweep rsv segment (or the scan) wrote for this sweep"
    if nb != nm:
        raise RsvError(f"{mask_name} has {nm} frames but {bmode_name} has {nb}: {fix}")
    if bmode.frames.shape[1:] != mask.frames.shape[1:]:
        hb, wb = bmode.frames.shape[1:]
        hm, wm = mask.frames.shape[1:]
        raise RsvError(
            f"{mask_name} has frames of {wm} x {hm} pixels but {bmode_name} of {wb} x {hb}: {fix}"
        )
    tb, tm = np.asarray(bmode.timestamps, float), np.asarray(mask.timestamps, float)
    both = np.isfinite(tb) & np.isfinite(tm)
    bad = np.flatnonzero(both & (np.abs(tb - tm) > TIMESTAMP_TOL_S))
    if bad.size:
        i = int(bad[0])
        raise RsvError(
            f"frame {i} of {mask_name} is at {tm[i]:.6f} s but frame {i} of {bmode_name} at "
            f"{tb[i]:.6f} s ({bad.size} frames differ): {fix}"
        )
    for name in sorted(set(bmode.transforms) & set(mask.transforms)):
        ok = np.asarray(bmode.statuses[name], bool) & np.asarray(mask.statuses[name], bool)
        diff = np.abs(bmode.transforms[name] - mask.transforms[name]).max(axis=(1, 2))
        bad = np.flatnonzero(ok & (diff > POSE_TOL))
        if bad.size:
            i = int(bad[0])
            raise RsvError(
                f"{name} of frame {i} differs between {mask_name} and {bmode_name} by "
                f"{diff[i]:.3g} ({bad.size} frames differ): {fix}"
            )


@dataclass
class VolumetryResult:
    """A sweep's thyroid volume and how it was made."""

    labelled_volume_ml: float  # what the masks label (largest body, unless all kept)
    status: str  # "measurement", "not a measurement" or "unchecked" (see volume_status)
    extents_mm: np.ndarray  # L >= W >= D
    ellipsoid_ml: float
    ellipsoid_c: float
    dropped_ml: float  # connected bodies apart from the largest, left out
    bmode: object  # Volume (uint8 B-mode)
    thyroid: object  # Volume (0/1 labels), the same grid
    mask_source: str  # "mask sweep FILE" or "rsv segment (QuickNAT WEIGHTS)"
    segmentation: object | None = None  # SweepSegmentation when segmented here
    warnings: list[str] = field(default_factory=list)

    @property
    def volume_ml(self) -> float | None:
        """The thyroid volume, None when the masks are not a thyroid measurement."""
        return None if self.status == "not a measurement" else self.labelled_volume_ml


def volume_status(segmentation) -> tuple[str, list[str]]:
    """Whether masks give a thyroid measurement: ``"measurement"`` for a given mask sweep or a
    segmentation whose out-of-domain fraction is at most :data:`MAX_OUT_OF_DOMAIN_FRACTION`,
    ``"not a measurement"`` above it, ``"unchecked"`` for weights without domain statistics;
    with the reasons."""
    if segmentation is None:
        return "measurement", []
    frac = segmentation.out_of_domain_fraction
    if frac is None:
        return "unchecked", [
            "the segmenter's training domain was not checked: the volume is reported but "
            "nothing says the frames are like the ones it learned from"
        ]
    if frac > MAX_OUT_OF_DOMAIN_FRACTION:
        return "not a measurement", [
            f"{100 * frac:.0f} % of the frames lie outside the segmenter's training domain "
            f"(more than {100 * MAX_OUT_OF_DOMAIN_FRACTION:.0f} %): what it marks on this sweep "
            "is not a thyroid, and the labelled volume is not a thyroid volume"
        ]
    return "measurement", []


def run_volumetry(
    seq,
    *,
    config=None,
    mask_seq=None,
    segmentation=None,
    grid: str = "plus",
    spacing_mm: float | None = None,
    keep_largest_component: bool = True,
    ellipsoid_c: float = 0.48,
    memory_budget_bytes: float | None = None,
    mask_source: str = "",
) -> VolumetryResult:
    """Compound a B-mode sweep and its masks (a mask sweep ``mask_seq`` already checked with
    :func:`check_mask_sweep`, or a ``segmentation`` of ``seq``) and measure the thyroid.

    Args:
        seq: the B-mode sweep (frames MF, as read).
        config: its PLUS configuration (calibration and settings) or None.
        grid: ``"plus"`` or ``"lattice"`` (:func:`~rsv_drake.reconstruction.sweep.sweep_geometry`).
        spacing_mm: voxel size overriding the configuration's.
    """
    from rsv_drake.reconstruction.plus_config import ReconstructionSettings
    from rsv_drake.reconstruction.sequence_io import Sequence
    from rsv_drake.reconstruction.sweep import (
        compound_bmode_sweep,
        compound_label_sweep,
        sweep_geometry,
    )
    from rsv_drake.reconstruction.volumetry import ellipsoid_volume_ml, label_extents_mm

    if (mask_seq is None) == (segmentation is None):
        raise RsvError("volumetry needs either a mask sweep or a segmentation of the sweep")
    settings = config.settings if config is not None else ReconstructionSettings()
    if spacing_mm is not None:
        if not (np.isfinite(spacing_mm) and spacing_mm > 0):
            raise RsvError(f"--spacing {spacing_mm}: give a positive voxel size in mm")
        settings = replace(settings, spacing_mm=(float(spacing_mm),) * 3)
    if mask_seq is not None:
        masks = (np.asarray(mask_seq.frames) != 0).astype(np.uint8)
        mask_ok = np.asarray(mask_seq.image_status, bool)
    else:
        masks = segmentation.masks
        mask_ok = None
    geometry = sweep_geometry(seq, config, settings, grid=grid, valid=mask_ok)
    bmode = compound_bmode_sweep(seq, settings, geometry, memory_budget_bytes)
    labels = Sequence(
        frames=masks,
        timestamps=seq.timestamps,
        transforms=seq.transforms,
        statuses=seq.statuses,
        image_status=seq.image_status,
        repairs=dict(seq.repairs),
    )
    thyroid = compound_label_sweep(
        labels,
        config,
        settings,
        geometry=geometry,
        keep_largest_component=keep_largest_component,
        memory_budget_bytes=memory_budget_bytes,
    )
    ext = label_extents_mm(thyroid)
    status, reasons = volume_status(segmentation)
    warnings = list(segmentation.warnings) if segmentation is not None else []
    warnings += reasons
    labelled = float(thyroid.info["volume_ml"])
    if labelled == 0.0:
        warnings.append("no voxel is labelled thyroid: the masks hold no thyroid")
    if thyroid.info["dropped_ml"] >= 0.5:
        warnings.append(
            f"{thyroid.info['dropped_ml']:.2f} ml in {thyroid.info['dropped_components']} bodies "
            "apart from the largest were left out (a gap in the sweep, or structures segmented "
            "as thyroid)"
        )
    return VolumetryResult(
        labelled_volume_ml=labelled,
        status=status,
        extents_mm=ext,
        ellipsoid_ml=ellipsoid_volume_ml(*ext, c=ellipsoid_c),
        ellipsoid_c=float(ellipsoid_c),
        dropped_ml=float(thyroid.info["dropped_ml"]),
        bmode=bmode,
        thyroid=thyroid,
        mask_source=mask_source,
        segmentation=segmentation,
        warnings=warnings,
    )


def report_payload(result: VolumetryResult, inputs: dict) -> dict:
    """The JSON report (keys: volume_ml, status, labelled_volume_ml, ellipsoid_ml, ...)."""
    g = result.thyroid.grid
    info = result.thyroid.info
    vol = result.labelled_volume_ml
    out = {
        "volume_ml": result.volume_ml,
        "status": result.status,
        "labelled_volume_ml": vol,
        "extents_mm": [float(e) for e in result.extents_mm],
        "ellipsoid_ml": result.ellipsoid_ml,
        "ellipsoid_c": result.ellipsoid_c,
        "ellipsoid_vs_voxels_percent": 100.0 * (result.ellipsoid_ml - vol) / vol if vol else None,
        "dropped_ml": result.dropped_ml,
        "dropped_components": int(info.get("dropped_components", 0)),
        "masks": result.mask_source,
        "grid": {
            "kind": info.get("grid"),
            "frame": g.frame,
            "shape_xyz": list(g.shape_xyz),
            "spacing_mm": list(g.spacing_mm),
            "origin_mm": list(g.origin_mm),
        },
        "frames": {
            "total": int(
                result.thyroid.info["frames_used"] + result.thyroid.info["frames_skipped"]
            ),
            "used": int(info["frames_used"]),
            "skipped": int(info["frames_skipped"]),
            "skipped_by_reason": info.get("skipped_by_reason", {}),
        },
        "segmentation": result.segmentation.summary() if result.segmentation else None,
        "warnings": list(result.warnings),
        "inputs": inputs,
    }
    return out


def report_markdown(payload: dict) -> str:
    """The Markdown report of :func:`report_payload`'s figures."""
    lines = ["# Thyroid volumetry of a recorded sweep", ""]
    vol = payload["labelled_volume_ml"]
    if payload["status"] == "not a measurement":
        lines.append(
            f"- Thyroid volume: **not a measurement** (the masks label {vol:.2f} ml, which is not "
            "a thyroid: see the warnings)"
        )
    else:
        extra = " (training domain not checked)" if payload["status"] == "unchecked" else ""
        lines.append(f"- Thyroid volume: **{vol:.2f} ml**{extra}")
    L, W, D = payload["extents_mm"]
    ell = payload["ellipsoid_ml"]
    pct = payload["ellipsoid_vs_voxels_percent"]
    vs = f" ({pct:+.1f} % against the voxel count)" if pct is not None else ""
    lines.append(
        f"- Ellipsoid method: {payload['ellipsoid_c']:g} x {L:.1f} x {W:.1f} x {D:.1f} mm = "
        f"{ell:.2f} ml{vs}"
    )
    lines.append(
        f"- Bodies apart from the largest, left out: {payload['dropped_ml']:.3f} ml "
        f"({payload['dropped_components']} bodies)"
    )
    fr = payload["frames"]
    skipped = ", ".join(f"{k} {v}" for k, v in fr["skipped_by_reason"].items() if v) or "none"
    lines.append(f"- Frames: {fr['used']} of {fr['total']} compounded (skipped: {skipped})")
    g = payload["grid"]
    lines.append(
        f"- Grid: {g['kind']}, {' x '.join(map(str, g['shape_xyz']))} voxels of "
        f"{g['spacing_mm'][0]:g} mm in frame {g['frame']}"
    )
    lines.append(f"- Masks: {payload['masks']}")
    seg = payload["segmentation"]
    if seg:
        ood = seg["out_of_domain_fraction"]
        ood_text = "not checked" if ood is None else f"{100 * ood:.1f} % of the frames"
        plan = seg["plan"]
        lines.append(
            f"- Segmentation: {seg['frames']} frames of {plan['frame_mm'][0]:.1f} x "
            f"{plan['frame_mm'][1]:.1f} mm ({plan['windows']} window(s) per frame), "
            f"{seg['frames_with_thyroid']} with thyroid; outside the training domain: {ood_text}"
        )
    inputs = payload["inputs"]
    lines += ["", "## Inputs", ""]
    lines += [f"- {k}: `{v}`" for k, v in inputs.items() if v is not None]
    if payload["warnings"]:
        lines += ["", "## Warnings", ""]
        lines += [f"- {w}" for w in payload["warnings"]]
    return "\n".join(lines) + "\n"


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "volumetry",
        help="thyroid volume (ml) of a recorded B-mode sweep, with the ellipsoid comparison",
        description="From a PLUS B-mode sweep to the thyroid volume: segmented by rsv segment's "
        "code unless --mask gives the mask sweep, compounded (majority vote, largest body), "
        "counted, compared with the ellipsoid method; writes report.json, report.md and the "
        "NRRD volumes to --out.",
    )
    p.add_argument("sweep", help="B-mode sequence file (.igs.mha, .seq.mha, .seq.nrrd)")
    p.add_argument("--plus-config", help="PLUS XML configuration (calibration and settings)")
    p.add_argument("--mask", help="mask sweep of this sweep (rsv segment's or a scan's)")
    p.add_argument("--out", help="output directory (default out/volumetry/<sweep name>)")
    p.add_argument("--weights", type=Path, default=None, help="segmenter weights (default shipped)")
    add_pixel_spacing_argument(p, "pixel size for segmenting when the sweep has no calibration")
    p.add_argument("--spacing", type=float, help="voxel size in mm (default the config's or 0.5)")
    p.add_argument(
        "--grid",
        choices=("plus", "lattice"),
        default="plus",
        help="plus: PLUS's automatic grid (default); lattice: the reference frame's lattice, on "
        "which a scan compounds (a scan's sweeps then give its very volume)",
    )
    p.add_argument("--keep-all-components", action="store_true", help="keep every body")
    p.add_argument(
        "--keep-out-of-domain",
        action="store_true",
        help="segment frames outside the training domain too (the result is no measurement)",
    )
    p.add_argument("--ellipsoid-c", type=float, default=0.48, help="ellipsoid constant (0.48)")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--memory-budget-gb", type=float, default=4.0)
    p.add_argument("--json", help="also write the report JSON here")
    p.set_defaults(func=_volumetry)


def _sweep_stem(path: Path) -> str:
    name = path.name
    for ext in (".igs.mha", ".seq.mha", ".igs.nrrd", ".seq.nrrd", ".mha", ".nrrd", ".nhdr"):
        if name.endswith(ext):
            return name[: -len(ext)]
    return path.stem


def _volumetry(args) -> int:
    from rsv_drake.reconstruction.plus_config import read_plus_config
    from rsv_drake.reconstruction.sequence_io import read_sequence
    from rsv_drake.reconstruction.volume_io import write_volume
    from rsv_drake.segmentation.sweep_segmentation import write_mask_sweep

    sweep = Path(args.sweep)
    out = Path(args.out) if args.out else Path("out/volumetry") / _sweep_stem(sweep)
    if out.exists() and not out.is_dir():
        raise RsvError(f"--out {out} is a file: give a directory")
    taken = [f for f in OUTPUT_FILES if (out / f).exists()]
    if taken:
        raise RsvError(f"{out} already holds {', '.join(taken)}; choose a new --out")
    config = read_plus_config(args.plus_config) if args.plus_config else None
    print(f"rsv volumetry: reading {sweep}", file=sys.stderr)
    seq = read_sequence(sweep)
    mask_seq = segmentation = None
    if args.mask:
        if args.keep_out_of_domain or args.weights or args.pixel_spacing_mm:
            raise RsvError(
                "--weights, --pixel-spacing-mm and --keep-out-of-domain segment the sweep; "
                "with --mask the masks are given: leave them out"
            )
        mask_seq = read_sequence(args.mask)
        check_mask_sweep(seq, mask_seq, bmode_name=str(sweep), mask_name=str(args.mask))
        source = f"mask sweep {args.mask}"
    else:
        from rsv_drake.segmentation.sweep_segmentation import segment_sweep_file

        print("rsv volumetry: segmenting every frame (rsv segment)", file=sys.stderr)
        _, segmentation = segment_sweep_file(
            sweep,
            seq=seq,
            config=config,
            weights=args.weights,
            pixel_spacing_mm=args.pixel_spacing_mm,
            keep_out_of_domain=args.keep_out_of_domain,
            threads=args.threads,
        )
        source = f"rsv segment (QuickNAT {Path(segmentation.weights).name})"
    print("rsv volumetry: compounding", file=sys.stderr)
    result = run_volumetry(
        seq,
        config=config,
        mask_seq=mask_seq,
        segmentation=segmentation,
        grid=args.grid,
        spacing_mm=args.spacing,
        keep_largest_component=not args.keep_all_components,
        ellipsoid_c=args.ellipsoid_c,
        memory_budget_bytes=args.memory_budget_gb * 1024**3,
        mask_source=source,
    )
    out.mkdir(parents=True, exist_ok=True)
    write_volume(out / "bmode.nrrd", result.bmode)
    write_volume(out / "thyroid.nrrd", result.thyroid)
    inputs = {
        "sweep": str(sweep),
        "plus_config": args.plus_config,
        "mask": args.mask,
        "weights": segmentation.weights if segmentation is not None else None,
    }
    if segmentation is not None:
        write_mask_sweep(out / "masks.igs.mha", seq, segmentation.masks)
        inputs["masks_written"] = str(out / "masks.igs.mha")
    payload = report_payload(result, inputs)
    text = json.dumps(payload, indent=2) + "\n"
    (out / "report.json").write_text(text)
    (out / "report.md").write_text(report_markdown(payload))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(text)
    L, W, D = payload["extents_mm"]
    if result.status == "not a measurement":
        head = (
            f"thyroid volume: not a measurement (the masks label {result.labelled_volume_ml:.3f} "
            "ml, which is not a thyroid)"
        )
    else:
        head = f"thyroid volume: {result.labelled_volume_ml:.3f} ml"
        if result.status == "unchecked":
            head += " (training domain not checked)"
    print(f"rsv volumetry: {head}")
    print(
        f"rsv volumetry: ellipsoid (c = {result.ellipsoid_c:g}): {L:.1f} x {W:.1f} x {D:.1f} mm "
        f"= {result.ellipsoid_ml:.3f} ml; bodies left out {result.dropped_ml:.3f} ml; frames used "
        f"{payload['frames']['used']} of {payload['frames']['total']}; report {out / 'report.md'}"
    )
    for w in result.warnings:
        print(f"rsv volumetry: warning: {w}")
    return 0
