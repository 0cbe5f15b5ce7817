"""IGSIO's criterion for the spine sweep re-stored in other PLUS image orientations.

The IGSIO spine sweep (MFA) is re-stored as a probe of each orientation stores it (UF: columns
reversed, MN: rows reversed, UN: both) with the orientation field set, then reconstructed with
IGSIO's four configurations two ways: the frames as the file stores them (the orientation
ignored, as the reader did before it applied the field) and as ``read_sequence`` returns them
(converted to PLUS's MF). Prints, per orientation and configuration, the fraction of voxels within
2 grey levels of IGSIO's reference and the largest difference (IGSIO's criterion: all voxels
within 2).

    python benchmarks/igsio_orientations.py [--data ../shared/conformance/igsio] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np

from rsv_drake.reconstruction import (
    Sequence,
    read_plus_config,
    read_sequence,
    read_volume,
    reconstruct,
    resolve_chain,
    write_sequence,
)

CASES = [
    ("SpinePhantom_NN_MEAN", "NNMEAN"),
    ("SonixRP_TRUS_D70mm_NN_LATE", "NNLATE"),
    ("SonixRP_TRUS_D70mm_LN_MEAN", "LNMEAN"),
    ("SpinePhantom_LN_MAXI", "LNMAXI"),
]
FLIPS = {"UF": (True, False), "MN": (False, True), "UN": (True, True)}


def restore(seq: Sequence, code: str, folder: Path) -> Path:
    flip_x, flip_y = FLIPS[code]
    frames = np.ascontiguousarray(seq.frames[:, :: -1 if flip_y else 1, :: -1 if flip_x else 1])
    stored = Sequence(
        frames=frames,
        timestamps=seq.timestamps,
        transforms=seq.transforms,
        statuses=seq.statuses,
        orientation="MF",
    )
    path = write_sequence(folder / f"spine_{code}.igs.mha", stored, compress=False)
    blob = path.read_bytes()
    field = b"UltrasoundImageOrientation = MF\n"
    path.write_bytes(blob.replace(field, f"UltrasoundImageOrientation = {code}\n".encode(), 1))
    return path


def criterion(frames, seq, cfg, ref) -> tuple[float, int]:
    mats, ok = resolve_chain("Image", "Reference", seq.transforms, seq.statuses, cfg.transforms)
    vol = reconstruct(frames, mats, cfg.settings, valid=ok)
    diff = np.abs(vol.data.astype(int) - ref.data.astype(int))
    return float((diff <= 2).mean()), int(diff.max())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    here = Path(__file__).resolve().parents[2] / "shared" / "conformance" / "igsio"
    ap.add_argument("--data", type=Path, default=here)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    original = read_sequence(args.data / "SpinePhantomFreehand.igs.mha")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for code in FLIPS:
            path = restore(original, code, Path(tmp))
            seq = read_sequence(path)
            stored = np.ascontiguousarray(
                original.frames[:, :: -1 if FLIPS[code][1] else 1, :: -1 if FLIPS[code][0] else 1]
            )
            for config, ref_name in CASES:
                cfg = read_plus_config(args.data / f"Config_VolumeReconstruction_{config}.xml")
                ref = read_volume(args.data / f"VolumeReconstructorTest{ref_name}volumeRef.mha")
                before = criterion(stored, seq, cfg, ref)
                after = criterion(seq.frames, seq, cfg, ref)
                rows.append(
                    {
                        "orientation": code,
                        "config": config,
                        "ignored_within2": before[0],
                        "ignored_max_diff": before[1],
                        "applied_within2": after[0],
                        "applied_max_diff": after[1],
                    }
                )
                print(
                    f"{code} {config:28s} orientation ignored: {100 * before[0]:6.2f} % within 2, "
                    f"max {before[1]:3d} | applied: {100 * after[0]:6.2f} % within 2, "
                    f"max {after[1]}"
                )
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2) + "\n")


if __name__ == "__main__":
    main()
