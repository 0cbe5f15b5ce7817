"""``rsv image``: B-mode frames of a phantom at a pose, one frame or a sweep as a contact sheet.

The pose is given simply: the skin point above a lobe centre (``--lobe``), shifted by ``--x-mm``
along the neck axis and ``--y-offset-mm`` across it, the probe z along the inward skin normal and x
along the neck axis, then turned by ``--yaw-deg`` about the probe z and tilted by ``--tilt-deg``
about the probe x (as an operator places it), optionally pressed ``--press-mm`` into the neck
along the probe z.

Without ``--contact`` the frame is computed on the undeformed skin with every element coupled: the
parts of the face that lie outside the neck image air (dark), the parts inside it image the
compressed tissue (indentation against the undeformed neck). With ``--contact`` the simulation
station places the probe, settles it at the scenario's force setpoint (5 N), applies the tilt, and
images through the real contact surface (coupling per element from the contact pressure).

``--sweep-mm A B --frames N`` images N poses with x from A to B mm (on the undeformed skin) and
writes a contact sheet: the frames in a grid, each labelled with its x.

Images are written resampled to square pixels of the lateral pixel size (the scanner grid is
finer in depth); ``--raw`` writes the scanner-grid array instead.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from rsv_drake.arguments import seed_argument
from rsv_drake.errors import RsvError
from rsv_drake.imaging.views import contact_sheet, display_image, skin_pose_N
from rsv_drake.progress import ProgressLine


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "image",
        help="synthesize a B-mode frame (or a sweep contact sheet) of a phantom",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--phantom", default="cirs074", help="phantom name or YAML path")
    p.add_argument("--lobe", choices=("right", "left"), default="right")
    p.add_argument("--x-mm", type=float, default=0.0, help="shift along the neck axis (mm)")
    p.add_argument("--y-offset-mm", type=float, default=0.0, help="shift across the neck (mm)")
    p.add_argument("--tilt-deg", type=float, default=0.0, help="tilt about the probe x (deg)")
    p.add_argument("--yaw-deg", type=float, default=0.0, help="turn about the probe z (deg)")
    p.add_argument(
        "--press-mm", type=float, default=0.0, help="sink the face along the probe z (mm)"
    )
    p.add_argument("--seed", type=seed_argument, default=0, help="speckle seed")
    p.add_argument(
        "--contact",
        action="store_true",
        help="settle the probe in the simulation station at 5 N and image through the contact",
    )
    p.add_argument("--scenario", type=Path, help="scenario YAML for --contact (default: packaged)")
    p.add_argument("--settle", type=float, default=1.5, help="--contact settling time (s)")
    p.add_argument("--tilt-rate", type=float, default=10.0, help="--contact tilt rate (deg/s)")
    p.add_argument(
        "--sweep-mm", type=float, nargs=2, metavar=("A", "B"), help="sweep x from A to B mm"
    )
    p.add_argument("--frames", type=int, default=12, help="frames of the sweep")
    p.add_argument("--columns", type=int, default=0, help="contact sheet columns (0: auto)")
    p.add_argument("--raw", action="store_true", help="write the scanner-grid image as is")
    p.add_argument("--labels-out", type=Path, help="also write the label truth (ids) as PNG")
    p.add_argument("--out", type=Path, required=True, help="output PNG")
    p.add_argument("--json", type=Path, help="write pose, coupling and image figures as JSON")
    p.set_defaults(func=run)


def _write_png(path: Path, image: np.ndarray) -> None:
    import cv2

    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), image):
        raise RsvError(f"cannot write {path}: check the folder and the .png suffix")


def _frame_figures(image: np.ndarray, coupling: np.ndarray) -> dict:
    from rsv_drake.guidance.detectors import detect_shadow

    shadow = detect_shadow(image)
    w = max(1, math.floor(0.05 * image.shape[1]))
    return {
        "mean_intensity": float(image.mean()),
        "margin_mean_left": float(image[:, :w].mean()),
        "margin_mean_right": float(image[:, -w:].mean()),
        "coupled_elements": int(np.count_nonzero(np.asarray(coupling) > 0.5)),
        "n_elements": int(len(coupling)),
        "shadow_left": shadow.left,
        "shadow_right": shadow.right,
    }


def run(args: argparse.Namespace) -> int:
    if args.out.suffix.lower() != ".png":
        raise RsvError(f"--out must be a .png file, got {args.out}")
    for name in ("x_mm", "y_offset_mm", "tilt_deg", "yaw_deg", "press_mm"):
        if not math.isfinite(getattr(args, name)):
            raise RsvError(f"--{name.replace('_', '-')} must be a finite number")
    if args.sweep_mm is not None:
        if args.contact:
            raise RsvError("--sweep-mm images the undeformed skin; drop --contact")
        if not 1 <= args.frames <= 400:
            raise RsvError(f"--frames must be in [1, 400], got {args.frames}")
        if not all(math.isfinite(v) for v in args.sweep_mm):
            raise RsvError("--sweep-mm needs two finite numbers (mm)")
    report = _run_contact(args) if args.contact else _run_skin(args)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2) + "\n")
    return 0


def _run_skin(args: argparse.Namespace) -> dict:
    from rsv_drake.imaging.phantom_imager import PhantomImager
    from rsv_drake.scenario import load_scenario_phantom

    phantom = load_scenario_phantom(args.phantom)
    print(f"image: loading the label volume of {phantom.name}", file=sys.stderr)
    imager = PhantomImager.make(phantom, seed=args.seed)
    cfg = imager.config
    pose_kw = dict(
        lobe=args.lobe,
        y_offset_m=args.y_offset_mm * 1e-3,
        tilt_deg=args.tilt_deg,
        yaw_deg=args.yaw_deg,
        press_m=args.press_mm * 1e-3,
    )
    if args.sweep_mm is None:
        X_NP = skin_pose_N(phantom, x_m=args.x_mm * 1e-3, **pose_kw)
        frame = imager.frame_on_skin(X_NP)
        _write_png(args.out, display_image(frame.image, cfg, args.raw))
        if args.labels_out is not None:
            _write_png(args.labels_out, frame.labels)
        coupling = np.ones(cfg.n_elements)
        print(f"image: wrote {args.out} ({frame.image.shape[0]} x {frame.image.shape[1]} grid)")
        return {
            "phantom": phantom.name,
            "mode": "undeformed skin, full coupling",
            "X_NP": X_NP.tolist(),
            "image": str(args.out),
            **_frame_figures(frame.image, coupling),
        }
    a, b = args.sweep_mm
    xs_mm = np.linspace(a, b, args.frames)
    tiles, captions, frames = [], [], []
    line = ProgressLine()
    for k, x_mm in enumerate(xs_mm):
        X_NP = skin_pose_N(phantom, x_m=float(x_mm) * 1e-3, **pose_kw)
        frame = imager.frame_on_skin(X_NP)
        tiles.append(display_image(frame.image, cfg, args.raw))
        captions.append(f"x {x_mm:+.1f} mm")
        frames.append({"x_mm": float(x_mm), "mean_intensity": float(frame.image.mean())})
        line.show(f"image: frame {k + 1}/{len(xs_mm)}")
    line.close()
    sheet = contact_sheet(tiles, captions, args.columns)
    _write_png(args.out, sheet)
    h, w = sheet.shape
    print(f"image: wrote {args.out} ({len(tiles)} frames, sheet {w} x {h} pixels)")
    return {
        "phantom": phantom.name,
        "mode": "sweep on the undeformed skin, full coupling",
        "sweep_mm": [a, b],
        "frames": frames,
        "image": str(args.out),
        "sheet_shape_hw": list(sheet.shape),
    }


def _run_contact(args: argparse.Namespace) -> dict:
    from rsv_drake.apps.contact_imaging import run_contact_imaging
    from rsv_drake.scenario import SimUltrasound, load_scenario

    if args.yaw_deg != 0.0 or args.press_mm != 0.0:
        raise RsvError("--yaw-deg and --press-mm apply without --contact only")
    scenario = load_scenario(filename=args.scenario) if args.scenario else load_scenario()
    scenario.phantom = args.phantom
    scenario.placement.lobe = args.lobe
    scenario.placement.x_m = args.x_mm * 1e-3
    scenario.placement.y_offset_m = args.y_offset_mm * 1e-3
    if scenario.ultrasound is None:
        scenario.ultrasound = SimUltrasound()
    scenario.ultrasound.seed = args.seed
    scenario.validate()
    print("image: settling the probe in the simulation station", file=sys.stderr)
    if not (args.settle > scenario.controller.force_ramp_s and args.tilt_rate > 0):
        raise RsvError(
            f"--settle must exceed the force ramp ({scenario.controller.force_ramp_s} s) and "
            "--tilt-rate be > 0 deg/s"
        )
    run = run_contact_imaging(
        scenario, settle_s=args.settle, tilt_deg=args.tilt_deg, tilt_rate_deg_s=args.tilt_rate
    )
    cfg = run.synthesizer.imager.config
    _write_png(args.out, display_image(run.image, cfg, args.raw))
    if args.labels_out is not None:
        _write_png(args.labels_out, run.label_truth)
    figures = _frame_figures(run.image, run.coupling)
    print(
        f"image: wrote {args.out}; contact force {run.force_n:.2f} N, coupled elements "
        f"{figures['coupled_elements']}/{figures['n_elements']}, shadow left "
        f"{figures['shadow_left']} right {figures['shadow_right']} "
        f"(real-time factor {run.sim_time_s / run.wall_s:.2f})"
    )
    return {
        "phantom": scenario.load_phantom().name,
        "mode": "through the station's contact",
        "X_NP": run.X_NP.tolist(),
        "force_n": run.force_n,
        "image_time_s": run.image_time_s,
        "real_time_factor": run.sim_time_s / run.wall_s,
        "image": str(args.out),
        **figures,
    }
