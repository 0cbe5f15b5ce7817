"""Where a scan's segmentation departs from the truth, frame by frame: its recorded masks against
the phantom's labels sampled on the same image planes.

    python benchmarks/mask_false_regions.py out/scan [--side left] [--margin-px 20]

Reads the lobe's PLUS mask sweep and configuration (``DIR/sweeps/SIDE_mask.igs.mha``,
``SIDE_config.xml``: frame poses in N and the ImageToProbe calibration) and the phantom of
``DIR/report.json``, and prints the median Dice, how many frames reach past the true lobe's
lateral extent and how many hold separate false bodies, and which true tissues the false pixels
lie in (:func:`rsv_drake.segmentation.evaluate.false_regions`); ``--figure PNG`` draws the
frame with the largest separate false body, truth and mask over the B-mode image.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from rsv_drake.errors import RsvError


def _figure(scan_dir, side, masks, i, truth, t, path) -> None:
    """The frame with the most false pixels in a separate body: B-mode, truth and mask."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rsv_drake.reconstruction import read_sequence

    bmode = read_sequence(scan_dir / "sweeps" / f"{side}_bmode.igs.mha").frames[i]
    pred = masks.frames[i] > 0
    fig, ax = plt.subplots(figsize=(5, 7))
    ax.imshow(bmode, cmap="gray", aspect="auto")
    ax.contour(truth, levels=[0.5], colors="lime", linewidths=1.2)
    ax.contour(pred, levels=[0.5], colors="red", linewidths=1.0, linestyles="--")
    ax.set_title(f"{side} lobe, t = {t:.2f} s: truth (green), QuickNAT mask (red)", fontsize=9)
    ax.set_xlabel("image column (lateral)")
    ax.set_ylabel("image row (depth)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def analyse(scan_dir: Path, side: str, margin_px: int, figure: Path | None = None) -> dict:
    from rsv_drake.phantom import THYROID_IDS, TISSUE_NAMES
    from rsv_drake.phantom.build import build_phantom
    from rsv_drake.reconstruction import read_sequence
    from rsv_drake.reconstruction.plus_config import read_plus_config
    from rsv_drake.segmentation.evaluate import false_regions

    sweep = scan_dir / "sweeps" / f"{side}_mask.igs.mha"
    if not sweep.exists():
        raise RsvError(f"{sweep} not found: run rsv scan without --segmenter oracle, with sweeps")
    seq = read_sequence(sweep)
    image_to_probe = read_plus_config(scan_dir / "sweeps" / f"{side}_config.xml").image_to_probe
    phantom = json.loads((scan_dir / "report.json").read_text())["phantom"]
    labels = build_phantom(phantom).label_volume
    n, h, w = seq.frames.shape
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    pixels = np.stack([u.ravel(), v.ravel(), np.zeros(u.size), np.ones(u.size)])
    in_probe = image_to_probe @ pixels  # mm
    rows, tissue_px, worst = [], {}, (-1, None, None)
    for i in range(n):
        tissue = labels.sample(((seq.transforms["ProbeToReference"][i] @ in_probe)[:3].T) / 1e3)
        tissue = tissue.reshape(h, w)
        truth = np.isin(tissue, THYROID_IDS)
        pred = seq.frames[i] > 0
        rows.append(false_regions(pred, truth, margin_px=margin_px) | {"has_truth": truth.any()})
        if rows[-1]["false_bodies"] and rows[-1]["false_px"] > worst[0]:
            worst = (rows[-1]["false_px"], i, truth)
        ids, counts = np.unique(tissue[pred & ~truth], return_counts=True)
        for k, c in zip(ids, counts, strict=True):
            tissue_px[TISSUE_NAMES[int(k)]] = tissue_px.get(TISSUE_NAMES[int(k)], 0) + int(c)
    with_truth = [r for r in rows if r["has_truth"]]
    if figure is not None and worst[1] is not None:
        _figure(scan_dir, side, seq, worst[1], worst[2], seq.timestamps[worst[1]], figure)
    return {
        "scan": str(scan_dir),
        "side": side,
        "phantom": phantom,
        "frames": n,
        "median_dice": float(np.median([r["dice"] for r in with_truth])) if with_truth else None,
        "frames_beyond_lobe": sum(r["beyond"] for r in rows),
        "frames_with_false_bodies": sum(r["false_bodies"] > 0 for r in rows),
        "frames_beyond_with_false_bodies": sum(r["beyond"] and r["false_bodies"] > 0 for r in rows),
        "false_px_by_tissue": dict(sorted(tissue_px.items(), key=lambda kv: -kv[1])),
        "margin_px": margin_px,
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("scan_dir", type=Path, help="an rsv scan output directory")
    p.add_argument("--side", default="left", choices=["right", "left"])
    p.add_argument("--margin-px", type=int, default=20)
    p.add_argument("--json", help="also write the figures here")
    p.add_argument("--figure", type=Path, help="PNG of the frame with the largest false body")
    args = p.parse_args(argv)
    try:
        r = analyse(args.scan_dir, args.side, args.margin_px, args.figure)
    except (RsvError, OSError) as exc:
        print(f"mask_false_regions: {exc}", file=sys.stderr)
        return 2
    print(
        f"{r['side']} lobe of {r['scan']} ({r['phantom']}): {r['frames']} frames, median Dice "
        f"{r['median_dice']:.3f}; {r['frames_beyond_lobe']} reach more than {r['margin_px']} "
        f"columns past the true lobe, {r['frames_beyond_with_false_bodies']} of them with a "
        f"separate false body; {r['frames_with_false_bodies']} frames hold one"
    )
    print("false-positive pixels by true tissue:", r["false_px_by_tissue"])
    if args.json:
        Path(args.json).write_text(json.dumps(r, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
