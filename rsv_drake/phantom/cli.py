"""``rsv phantom``: build phantom files, show slices, list the shipped definitions.

rsv phantom build NAME|FILE [--voxel-mm 0.2] [--cache-dir DIR] [--force] [--json OUT]
rsv phantom show NAME|FILE [--out DIR] [--pixel-mm 0.2]
rsv phantom list
rsv phantom import SOURCE --out PHANTOM [--labels MAP.yaml] [--voxel-mm 0.2] [--margin-mm 40]
rsv phantom export NAME|FILE --out MAP.nii.gz [--voxel-mm 0.2]
rsv phantom sample --n N [--seed S] --out DIR [--force] [--json OUT]
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "phantom", help="neck phantoms (build, show, list, import, export, sample)"
    )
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

    im = sub.add_parser(
        "import",
        help="a CT/MRI label map or a folder of masks (TotalSegmentator) to a phantom folder",
    )
    im.add_argument("source", type=Path, help="a label map (.nii.gz, .nrrd, .mha) or mask folder")
    im.add_argument("--out", type=Path, required=True, help="the phantom folder to write")
    im.add_argument(
        "--labels",
        type=Path,
        default=None,
        metavar="MAP.yaml",
        help="label ids (or mask names) to tissues; a folder defaults to TotalSegmentator's names",
    )
    im.add_argument("--name", default=None, help="phantom name (default: the folder's name)")
    im.add_argument("--voxel-mm", type=float, default=0.2, help="imaging grid voxel (mm)")
    im.add_argument(
        "--margin-mm", type=float, default=40.0, help="neck kept beyond the gland's poles (mm)"
    )
    im.add_argument("--json", type=Path, default=None, metavar="OUT", help="write a JSON summary")
    im.set_defaults(func=_import)

    ex = sub.add_parser("export", help="write a phantom's label volume as a NIfTI/NRRD label map")
    ex.add_argument("definition", help="phantom name, YAML file or imported phantom folder")
    ex.add_argument("--out", type=Path, required=True, help="the image (.nii.gz, .nrrd, .mha)")
    ex.add_argument("--voxel-mm", type=float, default=0.2, help="voxel size in mm (default 0.2)")
    ex.add_argument("--cache-dir", type=Path, default=None, help="default .cache/phantoms/")
    ex.set_defaults(func=_export)

    from rsv_drake.arguments import seed_argument

    sa = sub.add_parser(
        "sample",
        help="draw N random adult necks: DIR/NAME.yaml each and DIR/population.json",
    )
    sa.add_argument("--n", type=int, required=True, help="how many necks (at least 1)")
    sa.add_argument(
        "--seed",
        type=seed_argument,
        default=0,
        help="the population's seed (default 0); neck i is the same whatever --n",
    )
    sa.add_argument("--out", type=Path, required=True, help="the folder to write")
    sa.add_argument(
        "--force", action="store_true", help="replace the files an earlier run wrote in --out"
    )
    sa.add_argument("--json", type=Path, default=None, metavar="OUT", help="write a JSON summary")
    sa.set_defaults(func=_sample)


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


def _import(args) -> int:
    import time

    from rsv_drake.phantom.importer import import_phantom

    t0 = time.perf_counter()
    phantom = import_phantom(
        args.source,
        args.out,
        labels=args.labels,
        name=args.name,
        voxel_mm=args.voxel_mm,
        margin_mm=args.margin_mm,
        progress=True,
    )
    elapsed = time.perf_counter() - t0
    gt = phantom.ground_truth()
    v = phantom.label_volume
    print(f"{phantom.name}: imported into {phantom.folder} in {elapsed:.1f} s")
    print(f"  label volume  {phantom.label_volume_path}  {v.shape} at {args.voxel_mm:g} mm")
    print(f"  contact mesh  {phantom.contact_mesh_path}")
    n = phantom.neck
    print(
        f"  neck          {n.length_m * 1e3:.1f} mm long, {2 * n.semi_axis_y_m * 1e3:.1f} mm wide,"
        f" skin apex {n.semi_axis_z_m * 1e3:.1f} mm above N"
    )
    print(f"  ground-truth thyroid volume ({gt['method']}; split: {gt['split']}):")
    print(f"    right lobe  {gt['lobes_ml']['right']:8.3f} ml")
    print(f"    left lobe   {gt['lobes_ml']['left']:8.3f} ml")
    print(f"    total       {gt['thyroid_ml']:8.3f} ml")
    print(
        f"  cross-checks: surface mesh {gt['mesh_thyroid_ml']:.3f} ml, imaging grid "
        f"{gt['grid_thyroid_ml']:.3f} ml"
    )
    if args.json is not None:
        _write_json(args.json, {"phantom": str(phantom.path), "elapsed_s": elapsed, **gt})
    return 0


def _export(args) -> int:
    from rsv_drake.phantom.build import build_phantom
    from rsv_drake.phantom.importer import export_label_volume

    result = build_phantom(args.definition, args.voxel_mm, args.cache_dir, progress=True)
    image, labels = export_label_volume(
        result.label_volume, args.out, acoustics=result.phantom.definition.acoustics
    )
    gt = result.phantom.ground_truth()
    print(f"{result.phantom.name}: label map {image} (patient LPS header), labels {labels}")
    print(f"  ground-truth thyroid volume {gt['thyroid_ml']:.3f} ml")
    return 0


def _sample(args) -> int:
    import time

    from rsv_drake.atomic_files import write_text_atomic
    from rsv_drake.cli import check_json_path
    from rsv_drake.errors import RsvError
    from rsv_drake.phantom.population import (
        definition_yaml,
        population_paths,
        population_summary,
        sample_population,
    )

    if args.n < 1:
        raise RsvError(f"--n must be at least 1, got {args.n}")
    if args.out.exists() and not args.out.is_dir():
        raise RsvError(f"--out {args.out} is a file: give a folder")
    check_json_path(str(args.json) if args.json is not None else None)
    paths = population_paths(args.out, args.n, args.seed)
    existing = [p for p in paths if p.exists()]
    if existing and not args.force:
        raise RsvError(
            f"{existing[0]} already exists: choose another --out, or pass --force to replace "
            f"the {len(existing)} file(s) of this population there"
        )

    def line(neck) -> None:
        gt, m = neck.ground_truth, neck.measured
        print(
            f"{neck.name}  {gt['thyroid_ml']:6.2f} ml  lobe top {m['lobe_top_mm_min']:4.1f} mm  "
            f"{', '.join(neck.strata) or '-'}",
            flush=True,
        )

    t0 = time.perf_counter()
    necks = sample_population(args.n, args.seed, progress=line)
    elapsed = time.perf_counter() - t0
    doc = population_summary(necks, args.seed)
    for neck, path in zip(necks, paths, strict=False):
        write_text_atomic(path, definition_yaml(neck, args.seed))
    write_text_atomic(paths[-1], json.dumps(doc, indent=2) + "\n")
    s = doc["summary"]
    v, top = s["thyroid_ml"], s["lobe_top_mm_min"]
    strata = ", ".join(f"{k} {c}" for k, c in s["strata"].items())
    print(
        f"{len(necks)} necks in {elapsed:.1f} s: thyroid {v['min']:.1f}-{v['max']:.1f} ml "
        f"(median {v['median']:.1f}), lobe tops {top['min']:.1f}-{top['max']:.1f} mm "
        f"(median {top['median']:.1f}); strata: {strata}; written to {args.out}"
    )
    if args.json is not None:
        _write_json(
            args.json,
            {
                "out": str(args.out),
                "files": [str(p) for p in paths],
                "elapsed_s": elapsed,
                **{k: v for k, v in doc.items() if k != "necks"},
            },
        )
    return 0
