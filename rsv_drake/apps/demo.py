"""``rsv demo``: the main job that ``make demo`` runs.

A simulated image-guided robotic scan of both lobes of the cirs074 phantom: an operator's
randomized placement, the guidance with both corrections, compounding, union of lobes, volume,
a radioiodine activity for a typical Graves dose, and the report in ``out/demo/``. It uses the
shipped QuickNAT weights when they are present and the ground-truth (oracle) segmenter otherwise,
and says which.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from rsv_drake.arguments import seed_argument


def register(subparsers) -> None:
    parser = subparsers.add_parser("demo", help="run the main job (what `make demo` runs)")
    parser.add_argument("--out", default="out/demo", help="output directory (replaced)")
    parser.add_argument("--seed", type=seed_argument, default=0)
    parser.set_defaults(func=_run)


def _weights_available() -> bool:
    try:
        from rsv_drake.segmentation.weights import DEFAULT_WEIGHTS

        return Path(DEFAULT_WEIGHTS).is_file()
    except ImportError:
        return False


def _run(args) -> int:
    from rsv_drake.cli import main

    out = Path(args.out)
    if out.exists() and (out / "report.json").exists():
        shutil.rmtree(out)  # the demo's own output: rerunning replaces it
    segmenter = "quicknat" if _weights_available() else "oracle"
    if segmenter == "oracle":
        print("demo: no shipped QuickNAT weights found; segmenting with the ground-truth oracle")
    return main(
        [
            "scan",
            "--segmenter",
            segmenter,
            "--seed",
            str(args.seed),
            "--out",
            str(out),
            "--dose-gy",
            "150",
            "--uptake-percent",
            "50",
            "--teff-days",
            "5.5",
        ]
    )
