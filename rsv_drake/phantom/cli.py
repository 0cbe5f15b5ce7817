"""``rsv phantom``: build phantom files, show slices, list the shipped definitions.

rsv phantom build NAME|FILE [--voxel-mm 0.2] [--cache-dir DIR] [--force] [--json OUT]
rsv phantom show NAME|FILE [--out DIR] [--pixel-mm 0.2]
rsv phantom list
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def register(subparsers) -> None:
    parser = subparsers.add_parser("phantom", help="parametric neck phantoms (build, show, list)")
    sub = parser.add_subparsers(dest="phantom_command", metavar="ACTION")
    sub.required = True

    b = sub.add_parser("build", help="write the label volume, meshes and summary (cached)")
    b.add_argument("definition", help="phantom name (phantom/NAME.yaml) or a YAML file")
    b.add_argument("--voxel-mm", type=float, default=0.2, help="voxel size in mm (default 0.2)")
    b.add_argument("--cache-dir", type=Path, default=None, help="default .cache/phantoms/")
    b.add_argument("--force", action="store_true", help="rebuild even if cached")
    b.add_argument("--json", type=Path, default=None, metavar="OUT", help="write a JSON summary")
    b.set_defaults(func=_build)

    s = sub.add_parser("show", help="write orthogonal slice PNGs through the lobes")
    s.add_argument("definition", help="phantom name or YAML file")
    s.add_argument("--out", type=Path, default=None, help="folder (default out/phantom/NAME/)")
    s.add_argument("--pixel-mm", type=float, default=0.2, help="pixel size in mm (default 0.2)")
    s.add_argument("--json", type=Path, default=None, metavar="OUT", help="list the PNGs as JSON")
    s.set_defaults(func=_show)

    ls = sub.add_parser("list", help="list the shipped phantom definitions")
    ls.set_defaults(func=_list)


def _build(args) -> int:
    from rsv_drake.phantom.build import build_phantom

    result = build_phantom(
        args.definition, args.voxel_mm, args.cache_dir, force=args.force, progress=True
    )
    s = result.summary
    state = "cached" if result.cached else "built"
    print(f"{s['name']}: {state} in {result.folder}")
    print(f"  label volume  {s['label_volume']}  ({s['voxel_mm']:g} mm voxels)")
    print(f"  neck mesh     {s['neck_mesh']}")
    print("  ground-truth thyroid volume (continuous definition):")
    print(f"    right lobe  {s['lobes_ml']['right']:8.3f} ml")
    print(f"    left lobe   {s['lobes_ml']['left']:8.3f} ml")
    print(
        f"    total       {s['thyroid_ml']:8.3f} ml  (isthmus outside the lobes "
        f"{s['isthmus_ml']:.3f} ml)"
    )
    print(
        f"  cross-checks: label grid {s['label_grid_thyroid_ml']:.3f} ml, surface mesh "
        f"{s['mesh_thyroid_ml']:.3f} ml"
    )
    if args.json is not None:
        out = {**s, "cached": result.cached}
        _write_json(args.json, out)
    return 0


def _write_json(path: Path, data: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2) + "\n")


def _show(args) -> int:
    from rsv_drake.errors import RsvError
    from rsv_drake.phantom.anatomy import load_phantom
    from rsv_drake.phantom.show import write_slice_pngs

    if not (args.pixel_mm > 0):
        raise RsvError(f"--pixel-mm must be positive, got {args.pixel_mm}")
    phantom = load_phantom(args.definition)
    out = args.out if args.out is not None else Path("out") / "phantom" / phantom.name
    paths = write_slice_pngs(phantom, out, pixel_mm=args.pixel_mm)
    for p in paths:
        print(p)
    if args.json is not None:
        _write_json(args.json, {"name": phantom.name, "pngs": [str(p) for p in paths]})
    return 0


def _list(args) -> int:
    from rsv_drake.errors import RsvError
    from rsv_drake.phantom.anatomy import load_phantom
    from rsv_drake.phantom.definition import available_phantoms

    for name in available_phantoms():
        try:
            gt = load_phantom(name).ground_truth()
            print(
                f"{name:16s} {gt['thyroid_ml']:7.2f} ml  (R {gt['lobes_ml']['right']:.2f}, "
                f"L {gt['lobes_ml']['left']:.2f})"
            )
        except RsvError as exc:  # a broken file must not hide the others
            print(f"{name:16s} invalid: {exc}", file=sys.stderr)
    return 0
