"""Wall time of the motion-correction ablation with the oracle segmenter on W cores.

Runs ``rsv ablation --segmenter oracle`` with P placements (default 37: the full 296 lobe scans)
on a local pool of W workers (default 2) into a fresh directory, and prints the wall time, the
median lobe-scan wall time, the scans per hour and, for fewer placements, the full ablation's
wall time extrapolated from the measured throughput. Target: the full ablation in at most
30 minutes on 2 cores.

Run: ``python benchmarks/ablation_walltime.py [--placements P] [--workers W] [--out DIR]
[--json OUT]``
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--placements", type=int, default=37)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--phantom", default=None)
    p.add_argument("--out", help="output directory (default: a temporary one, removed)")
    p.add_argument("--json", help="write the figures here")
    args = p.parse_args(argv)
    from rsv_drake.apps.studies.ablation import AblationOptions, run_ablation
    from rsv_drake.machine import describe_machine, machine_info

    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="rsv-ablation-bench-"))
    if (out / "scans").exists() and any((out / "scans").iterdir()):
        print(f"{out} already holds scans: a benchmark needs a fresh directory", file=sys.stderr)
        return 2
    t0 = time.monotonic()
    data = run_ablation(
        AblationOptions(
            out_dir=out,
            placements=args.placements,
            segmenter="oracle",
            phantom=args.phantom,
            workers=args.workers,
        )
    )
    wall = time.monotonic() - t0
    n_scans = data["run"]["scans_run"]
    full = 296
    figures = {
        "machine": machine_info(),
        "placements": args.placements,
        "workers": args.workers,
        "lobe_scans": n_scans,
        "wall_time_s": wall,
        "median_lobe_scan_wall_s": data["scan_wall_time_s"].get("median"),
        "scans_per_hour": 3600.0 * n_scans / wall if wall > 0 else None,
        "full_ablation_wall_s_estimate": wall * full / n_scans if n_scans else None,
        "target_s": 1800.0,
        "summary": data["summary"],
    }
    print(f"machine: {describe_machine(figures['machine'])}")
    print(
        f"{n_scans} lobe scans on {args.workers} workers: wall {wall:.0f} s, median lobe scan "
        f"{figures['median_lobe_scan_wall_s']:.1f} s, {figures['scans_per_hour']:.0f} scans/h"
    )
    est = figures["full_ablation_wall_s_estimate"]
    print(
        f"full ablation (296 lobe scans): {est / 60:.1f} min "
        f"({'measured' if n_scans == full else 'extrapolated'}; target 30 min)"
    )
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=2) + "\n")
    if not args.out:
        shutil.rmtree(out, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
