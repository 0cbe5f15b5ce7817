"""Label-map import (issue 23): ground truth against the parametric truth, time and memory.

    PYTHONPATH=. python benchmarks/phantom_import.py roundtrip [--voxel-mm 0.2]
    PYTHONPATH=. python benchmarks/phantom_import.py folder    [--voxel-mm 0.2]
    PYTHONPATH=. python benchmarks/phantom_import.py large     [--voxel-mm 0.2]

roundtrip: cirs074's label volume exported (``rsv phantom export``) and imported back.
folder:    a TotalSegmentator-style mask folder of cirs074 with two 4 mm dents in the skin, on
           an oblique 0.8 x 0.8 x 2.5 mm grid rotated 10 degrees (``synthetic_maps``).
large:     a 512 x 512 x 300 multi-label map (0.8 x 0.8 x 1.0 mm, a CT's 41 cm field of view,
           rotated 10 degrees) of cirs074, imported; the time and the peak memory of the import.

One case per process, so the peak resident memory printed is that case's (it includes making
the source).
"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
from pathlib import Path

from rsv_drake.machine import describe_machine
from rsv_drake.phantom import build_phantom
from rsv_drake.phantom.importer import export_label_volume, import_phantom
from rsv_drake.phantom.synthetic_maps import dented, rotation, write_mask_folder

DENTS = ((0.0547, 0.0313, 0.010), (-0.0547, 0.0313, 0.010))


def _peak_gb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6  # kB on Linux


def _report(truth: dict, phantom, elapsed: float) -> None:
    gt = phantom.ground_truth()
    print(f"import: {elapsed:.1f} s, label volume {phantom.label_volume.shape}")
    for key, label in (("thyroid_ml", "thyroid"),):
        d = 100 * (gt[key] / truth[key] - 1)
        print(f"  {label:8s} {gt[key]:8.3f} ml  native {truth[key]:8.3f} ml  ({d:+.3f} %)")
    for side in ("right", "left"):
        a, b = gt["lobes_ml"][side], truth["lobes_ml"][side]
        m = gt["mesh_lobes_ml"][side]
        print(
            f"  {side:8s} {a:8.3f} ml  native {b:8.3f} ml  ({100 * (a / b - 1):+.3f} %); "
            f"surface mesh {m:.3f} ml ({100 * (m / b - 1):+.3f} %)"
        )
    g = gt["grid_thyroid_ml"]
    print(f"  imaging grid {g:.3f} ml ({100 * (g / truth['thyroid_ml'] - 1):+.3f} %)")
    print(f"  steps (s): {', '.join(f'{k} {v:.1f}' for k, v in phantom.raw['timings_s'].items())}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("case", choices=("roundtrip", "folder", "large"))
    ap.add_argument("--voxel-mm", type=float, default=0.2)
    args = ap.parse_args()
    print(f"machine: {describe_machine()}")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if args.case == "roundtrip":
            native = build_phantom("cirs074", 0.2)
            image, labels = export_label_volume(
                native.label_volume,
                tmp / "cirs074.nii.gz",
                acoustics=native.phantom.definition.acoustics,
            )
            t0 = time.perf_counter()
            ph = import_phantom(image, tmp / "rt", labels=labels, voxel_mm=args.voxel_mm)
        elif args.case == "folder":
            native = build_phantom("cirs074", 0.2)
            made = write_mask_folder(
                dented(native.label_volume, DENTS),
                tmp / "seg",
                spacing_mm=(0.8, 0.8, 2.5),
                R=rotation([1.0, 1.0, 0.3], 10.0),
            )
            print(f"source: mask folder, grid {made['grid'].GetSize()}")
            t0 = time.perf_counter()
            ph = import_phantom(tmp / "seg", tmp / "ts", voxel_mm=args.voxel_mm)
        else:
            import SimpleITK as sitk

            from rsv_drake.phantom.label_maps import write_label_map
            from rsv_drake.phantom.labels import TISSUE_NAMES
            from rsv_drake.phantom.synthetic_maps import covering_grid, lps_image

            native = build_phantom("cirs074", 0.5)
            src = lps_image(native.label_volume)
            ref = covering_grid(
                src, (0.8, 0.8, 1.0), rotation([1.0, 1.0, 0.3], 10.0), size=(512, 512, 300)
            )
            img = sitk.Resample(
                src, ref, sitk.Transform(), sitk.sitkNearestNeighbor, 0, sitk.sitkUInt8
            )
            img = sitk.Cast(img, sitk.sitkInt16)  # as a CT segmentation tool writes it
            sitk.WriteImage(img, str(tmp / "map.nii.gz"), useCompression=True)
            labels = write_label_map(
                tmp / "map.labels.yaml", {i: n for i, n in TISSUE_NAMES.items() if i}
            )
            del img, src
            print(f"source: multi-label map {ref.GetSize()} at {ref.GetSpacing()} mm")
            t0 = time.perf_counter()
            ph = import_phantom(
                tmp / "map.nii.gz", tmp / "big", labels=labels, voxel_mm=args.voxel_mm
            )
        elapsed = time.perf_counter() - t0
        _report(native.phantom.ground_truth(), ph, elapsed)
    print(f"peak resident memory of this process: {_peak_gb():.2f} GB")


if __name__ == "__main__":
    main()
