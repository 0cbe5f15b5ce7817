"""``rsv compound`` (B-mode or ``--labels``), ``rsv volume``, ``rsv dose`` and the
``rsv bench compound`` benchmark.

Heavy imports (numba kernels, SimpleITK) happen inside the commands so ``rsv --help`` stays fast.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

_METHODS = {"nn": "NEAREST_NEIGHBOR", "linear": "LINEAR"}
_COMPOUNDING = {"mean": "MEAN", "max": "MAXIMUM", "latest": "LATEST"}
_FILL = ("stick", "nn", "gaussian", "off")


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "compound",
        help="reconstruct a 3D volume from a tracked sweep (PLUS .igs.mha / .seq.nrrd)",
        description="Compound a PLUS sequence file into a volume (NRRD, NIfTI or MetaImage). "
        "With --plus-config the reconstruction settings and the Image-to-Probe calibration come "
        "from the PLUS XML and the volume is built in PLUS's frame (Image to Reference), so it "
        "matches PLUS's own reconstruction; options given here override the config.",
    )
    p.add_argument("sweep", help="sequence file (.igs.mha, .seq.mha, .seq.nrrd)")
    p.add_argument("--plus-config", help="PLUS XML configuration (calibration and settings)")
    p.add_argument("--reference-frame", help="frame to reconstruct in (default: Reference)")
    p.add_argument("--spacing", type=float, help="voxel size in mm (default 0.5 or the config's)")
    p.add_argument("--method", choices=sorted(_METHODS), help="nn (default) or linear splat")
    p.add_argument(
        "--compounding", choices=sorted(_COMPOUNDING), help="mean (default), max, latest"
    )
    p.add_argument("--fill-holes", choices=_FILL, help="hole filling (default off or the config's)")
    p.add_argument(
        "--pixel-rejection",
        type=float,
        metavar="GREY",
        help="skip pixels darker than this grey level (uncoupled columns)",
    )
    p.add_argument(
        "--time-offset",
        type=float,
        default=0.0,
        metavar="S",
        help="temporal calibration: pose at image time + S seconds (interpolated)",
    )
    p.add_argument(
        "--memory-budget-gb",
        type=float,
        default=4.0,
        help="refuse grids needing more memory than this (default 4)",
    )
    p.add_argument(
        "--labels",
        action="store_true",
        help="the sweep holds label images (thyroid masks): compound them by majority vote, "
        "keep the largest connected body and report the volume",
    )
    p.add_argument(
        "--keep-all-components",
        action="store_true",
        help="with --labels: keep every connected body, not only the largest",
    )
    p.add_argument(
        "--grid",
        choices=("plus", "lattice"),
        default="plus",
        help="plus: PLUS's automatic grid (default); lattice: the reference frame's lattice, "
        "on which a scan compounds",
    )
    p.add_argument("--out", required=True, help="output volume (.nrrd, .nii.gz, .mha)")
    p.add_argument("--json", help="write figures (frames used and skipped, grid) as JSON")
    p.set_defaults(func=_compound)

    p = subparsers.add_parser("volume", help="voxel-count volume of a label volume (ml)")
    p.add_argument("labelvolume", help="label volume (.nrrd, .nii.gz, .mha)")
    p.add_argument(
        "--label",
        type=int,
        action="append",
        help="label id to count (repeatable; default every nonzero label)",
    )
    p.add_argument(
        "--ellipsoid-c",
        type=float,
        default=0.48,
        help="ellipsoid constant for the L*W*D comparison (default 0.48)",
    )
    p.add_argument("--json", help="write {volume_ml, ...} as JSON")
    p.set_defaults(func=_volume)

    p = subparsers.add_parser("dose", help="radioiodine activity by the Marinelli formula (MBq)")
    p.add_argument("--volume-ml", type=float, required=True, help="thyroid volume (ml)")
    p.add_argument("--volume-sd-ml", type=float, default=0.0, help="its standard deviation (ml)")
    p.add_argument("--dose-gy", type=float, required=True, help="target absorbed dose (Gy)")
    p.add_argument("--uptake-percent", type=float, required=True, help="24 h uptake (%%)")
    p.add_argument("--teff-days", type=float, required=True, help="effective half-life (days)")
    p.add_argument("--constant", type=float, default=24.67, help="Marinelli constant (24.67)")
    p.add_argument("--density", type=float, default=1.05, help="tissue density g/ml (1.05)")
    p.add_argument("--json", help="write {activity_mbq, ...} as JSON")
    p.set_defaults(func=_dose)


def _write_json(path: str | None, payload: dict) -> None:
    if path:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(json.dumps(payload, indent=2) + "\n")


def _compound(args) -> int:
    from dataclasses import replace

    from rsv_drake.errors import RsvError
    from rsv_drake.reconstruction.plus_config import (
        HoleFillingElement,
        ReconstructionSettings,
        read_plus_config,
    )
    from rsv_drake.reconstruction.sequence_io import read_sequence
    from rsv_drake.reconstruction.sweep import compound_sweep
    from rsv_drake.reconstruction.volume_io import write_volume

    out = Path(args.out)
    if out.exists():
        raise RsvError(f"{out} exists; choose a new --out (files are never overwritten)")
    if Path(args.sweep).resolve() == out.resolve():
        raise RsvError("--out names the input sweep; choose another file")
    _check_label_options(args)
    print(f"rsv compound: reading {args.sweep}", file=sys.stderr)
    seq = read_sequence(args.sweep)
    config = read_plus_config(args.plus_config) if args.plus_config else None
    settings = config.settings if config else ReconstructionSettings()
    changes = {}
    if args.spacing is not None:
        changes["spacing_mm"] = (args.spacing,) * 3
    if args.method:
        changes["interpolation"] = _METHODS[args.method]
    if args.compounding:
        changes["compounding"] = _COMPOUNDING[args.compounding]
    if args.pixel_rejection is not None:
        changes["pixel_rejection_threshold"] = args.pixel_rejection
    if args.fill_holes:
        if args.fill_holes == "off":
            changes["fill_holes"] = False
        else:
            kind = {"stick": "STICK", "nn": "NEAREST_NEIGHBOR", "gaussian": "GAUSSIAN"}
            changes["fill_holes"] = True
            changes["hole_filling"] = [HoleFillingElement(type=kind[args.fill_holes])]
    if args.reference_frame:
        changes["reference_frame"] = args.reference_frame
    settings = replace(settings, **changes)
    if args.labels:
        return _compound_labels(args, seq, config, settings, out)
    print(
        f"rsv compound: {seq.n_frames} frames of {seq.frames.shape[2]} x {seq.frames.shape[1]}, "
        f"{settings.interpolation} {settings.compounding} at {settings.spacing_mm[0]:g} mm",
        file=sys.stderr,
    )
    if args.grid == "lattice":
        from rsv_drake.reconstruction.sweep import compound_bmode_sweep, sweep_geometry

        geometry = sweep_geometry(seq, config, settings, grid="lattice", offset_s=args.time_offset)
        vol = compound_bmode_sweep(seq, settings, geometry, args.memory_budget_gb * 1024**3)
    else:
        vol = compound_sweep(
            seq,
            config,
            settings,
            offset_s=args.time_offset,
            memory_budget_bytes=args.memory_budget_gb * 1024**3,
        )
    write_volume(out, vol)
    info = {k: v for k, v in vol.info.items() if k != "accumulation"}
    g = vol.grid
    payload = {
        "out": str(out),
        "frame": g.frame,
        "shape_xyz": list(g.shape_xyz),
        "spacing_mm": list(g.spacing_mm),
        "origin_mm": list(g.origin_mm),
        **info,
    }
    print(
        f"rsv compound: wrote {out} ({g.shape_xyz[0]} x {g.shape_xyz[1]} x {g.shape_xyz[2]} voxels "
        f"in frame {g.frame}); frames used {info['frames_used']}, skipped "
        f"{info['frames_skipped']}, holes filled {info['holes_filled']}"
    )
    _write_json(args.json, payload)
    return 0


def _check_label_options(args) -> None:
    from rsv_drake.errors import RsvError

    if not args.labels:
        if args.keep_all_components:
            raise RsvError("--keep-all-components applies to --labels only")
        return
    blending = {
        "--method": args.method,
        "--compounding": args.compounding,
        "--fill-holes": args.fill_holes,
        "--pixel-rejection": args.pixel_rejection,
    }
    given = [k for k, v in blending.items() if v is not None]
    if given:
        raise RsvError(
            f"{', '.join(given)} do not apply to --labels: label images are compounded by "
            "majority vote, never blended; leave them out"
        )


def _compound_labels(args, seq, config, settings, out) -> int:
    from rsv_drake.reconstruction.sweep import compound_label_sweep
    from rsv_drake.reconstruction.volume_io import write_volume

    print(
        f"rsv compound: {seq.n_frames} label frames of {seq.frames.shape[2]} x "
        f"{seq.frames.shape[1]}, majority vote at {settings.spacing_mm[0]:g} mm on the "
        f"{args.grid} grid",
        file=sys.stderr,
    )
    vol = compound_label_sweep(
        seq,
        config,
        settings,
        grid=args.grid,
        offset_s=args.time_offset,
        keep_largest_component=not args.keep_all_components,
        memory_budget_bytes=args.memory_budget_gb * 1024**3,
    )
    write_volume(out, vol)
    info = dict(vol.info)
    g = vol.grid
    payload = {
        "out": str(out),
        "frame": g.frame,
        "shape_xyz": list(g.shape_xyz),
        "spacing_mm": list(g.spacing_mm),
        "origin_mm": list(g.origin_mm),
        **info,
    }
    kept = "every body kept"
    if not args.keep_all_components:
        kept = (
            f"largest body kept, {info['dropped_components']} other bodies of "
            f"{info['dropped_ml']:.3f} ml dropped"
        )
    print(
        f"rsv compound: wrote {out} ({g.shape_xyz[0]} x {g.shape_xyz[1]} x {g.shape_xyz[2]} voxels "
        f"in frame {g.frame}); labelled volume {info['volume_ml']:.3f} ml; {kept}; frames used "
        f"{info['frames_used']}, skipped {info['frames_skipped']}"
    )
    _write_json(args.json, payload)
    return 0


def _volume(args) -> int:
    from rsv_drake.reconstruction.volume_io import read_volume
    from rsv_drake.reconstruction.volumetry import (
        ellipsoid_volume_ml,
        label_extents_mm,
        voxel_volume_ml,
    )

    vol = read_volume(args.labelvolume)
    ids = args.label
    v_ml = voxel_volume_ml(vol, ids)
    ext = label_extents_mm(vol, ids)
    ell = ellipsoid_volume_ml(*ext, c=args.ellipsoid_c)
    n = int(round(v_ml * 1000.0 / vol.grid.voxel_volume_mm3))
    print(f"volume: {v_ml:.3f} ml ({n} voxels of {vol.grid.voxel_volume_mm3:.4g} mm^3)")
    print(
        f"extents: {ext[0]:.1f} x {ext[1]:.1f} x {ext[2]:.1f} mm; "
        f"ellipsoid (c = {args.ellipsoid_c:g}): {ell:.3f} ml"
    )
    _write_json(
        args.json,
        {
            "volume_ml": v_ml,
            "voxels": n,
            "voxel_mm3": vol.grid.voxel_volume_mm3,
            "labels": ids,
            "extents_mm": [float(e) for e in ext],
            "ellipsoid_ml": ell,
            "ellipsoid_c": args.ellipsoid_c,
        },
    )
    return 0


def _dose(args) -> int:
    from rsv_drake.reconstruction.dose import marinelli_activity_mbq

    a, sd = marinelli_activity_mbq(
        args.volume_ml,
        args.dose_gy,
        args.uptake_percent,
        args.teff_days,
        volume_sd_ml=args.volume_sd_ml,
        constant=args.constant,
        density_g_per_ml=args.density,
    )
    print(
        f"activity: {a:.1f} +/- {sd:.1f} MBq I-131 (Marinelli, K = {args.constant:g}, "
        f"m = {args.density:g} g/ml * {args.volume_ml:g} ml, D = {args.dose_gy:g} Gy, "
        f"U24 = {args.uptake_percent:g} %, Teff = {args.teff_days:g} d)"
    )
    _write_json(
        args.json,
        {
            "activity_mbq": a,
            "activity_sd_mbq": sd,
            "units": "MBq",
            "volume_ml": args.volume_ml,
            "volume_sd_ml": args.volume_sd_ml,
            "mass_g": args.volume_ml * args.density,
            "dose_gy": args.dose_gy,
            "uptake_percent": args.uptake_percent,
            "teff_days": args.teff_days,
            "constant": args.constant,
        },
    )
    return 0


def configure_bench_compound(parser) -> None:
    """compounding speed: 300 frames of 512 x 256 into a 0.3 mm grid"""
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--spacing", type=float, default=0.3)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", help="write {seconds, ...} as JSON")
    parser.set_defaults(func=_bench_compound)


def _bench_compound(args) -> int:
    from rsv_drake.machine import describe_machine
    from rsv_drake.reconstruction.benchmark import run_compound_benchmark

    r = run_compound_benchmark(n_frames=args.frames, spacing_mm=args.spacing, repeats=args.repeats)
    print(
        f"compound: {r['frames']} frames of {r['frame_shape_hw'][1]} x {r['frame_shape_hw'][0]} "
        f"({r['pixels'] / 1e6:.1f} M pixels) into {r['spacing_mm']:g} mm\n"
        f"machine: {describe_machine(r['machine'])}"
    )
    for name, m in r["methods"].items():
        g = m["grid_shape_xyz"]
        runs = ", ".join(f"{t:.3f}" for t in m["seconds_all"])
        print(
            f"  {name:16s} median {m['seconds']:.3f} s (runs {runs}; "
            f"first call {m['first_call_seconds']:.2f} s incl. JIT), grid {g[0]}x{g[1]}x{g[2]}, "
            f"peak traced {m['peak_traced_mb']:.0f} MB"
        )
    print(f"  max RSS {r['max_rss_mb']:.0f} MB")
    _write_json(args.json, r)
    return 0
