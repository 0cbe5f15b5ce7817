"""Repeatability of the robotic scan over randomized operator placements (issue 6's must-show).

    python benchmarks/scan_repeatability.py --segmenter quicknat --runs 10 --out out/repeat

Runs ``--runs`` scans with seeds 0..runs-1 (each seed draws its own operator placement and
speckle), then prints one row per scan and the summary: mean absolute volume error, SD of the
volume, force while recording, whether both ends of both lobes were found, and the real-time
factor. Results are stored per scan (``DIR/seed_N/report.json``), so an interrupted run resumes.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from rsv_drake.apps.scan.run import ScanOptions, run_scan
from rsv_drake.errors import RsvError
from rsv_drake.machine import machine_info


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--segmenter", default="quicknat", choices=["quicknat", "oracle"])
    ap.add_argument("--corrections", default="both")
    ap.add_argument("--phantom", default=None)
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--out", default="out/repeat")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    out = Path(args.out)
    rows, failed = [], []
    for seed in range(args.first_seed, args.first_seed + args.runs):
        d = out / f"seed_{seed}"
        if (d / "report.json").exists():
            r = json.loads((d / "report.json").read_text())
        elif (d / "stopped.json").exists() or (d / "failed.txt").exists():
            why = (
                (d / "failed.txt").read_text().strip()
                if (d / "failed.txt").exists()
                else (json.loads((d / "stopped.json").read_text())["cause"])
            )
            failed.append({"seed": seed, "error": why})
            print(f"seed {seed:3d}: FAILED ({why})", flush=True)
            continue
        else:
            try:
                r = run_scan(
                    ScanOptions(
                        out_dir=d,
                        segmenter=args.segmenter,
                        corrections=args.corrections,
                        phantom=args.phantom,
                        seed=seed,
                        progress=False,
                        write_figures=False,
                    )
                )
            except RsvError as exc:  # a safety stop or a lobe never found: a result too
                d.mkdir(parents=True, exist_ok=True)
                (d / "failed.txt").write_text(str(exc) + "\n")
                failed.append({"seed": seed, "error": str(exc)})
                print(f"seed {seed:3d}: FAILED ({exc})", flush=True)
                continue
        rows.append(r)
        f = r["force_n"]
        print(
            f"seed {seed:3d}: {r['volume_ml']:6.2f} ml  error {r['error_percent']:+6.2f} %  "
            f"ends {r['ends_found']}  force rms {f['rms_error']:.3f} N max {f['max']:.2f} N  "
            f"rtf {r['sim_time_s'] / r['wall_time_s']:.2f}",
            flush=True,
        )
    if not rows:
        print(json.dumps({"runs": 0, "failed": failed}, indent=2))
        return
    vol = np.array([r["volume_ml"] for r in rows])
    err = np.array([r["error_percent"] for r in rows])
    summary = {
        "phantom": rows[0]["phantom"],
        "segmenter": args.segmenter,
        "corrections": args.corrections,
        "runs": len(rows) + len(failed),
        "completed": len(rows),
        "failed": failed,
        "ground_truth_ml": rows[0]["ground_truth_ml"],
        "mean_ml": float(vol.mean()),
        "sd_ml": float(vol.std(ddof=1)) if len(vol) > 1 else 0.0,
        "mean_abs_error_percent": float(np.abs(err).mean()),
        "sd_error_percent": float(err.std(ddof=1)) if len(err) > 1 else 0.0,
        "max_force_rms_error_n": max(r["force_n"]["rms_error"] for r in rows),
        "max_force_n": max(r["force_n"]["max"] for r in rows),
        "all_ends_found": not failed and all(r["ends_found"] == [2, 2] for r in rows),
        "median_real_time_factor": float(
            np.median([r["sim_time_s"] / r["wall_time_s"] for r in rows])
        ),
        "machine": machine_info(),
    }
    print(json.dumps(summary, indent=2))
    if args.json:
        Path(args.json).write_text(json.dumps({"summary": summary, "scans": rows}, indent=2))


if __name__ == "__main__":
    main()
