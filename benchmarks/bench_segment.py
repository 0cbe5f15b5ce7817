"""Segmenter latency benchmark: prints the tables of ``rsv bench segment``.

python benchmarks/bench_segment.py [--json OUT] [--threads 2] [--no-grid]
"""

from __future__ import annotations

import argparse

from rsv_drake.segmentation.bench import run_bench_segment


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--json", default=None, help="write the figures as JSON here")
    parser.add_argument("--threads", type=int, default=2, help="torch threads (default 2)")
    parser.add_argument("--no-grid", action="store_true", help="skip the width x size grid")
    parser.add_argument(
        "--extra", action="store_true", help="also ONNX Runtime (if installed) and torch.compile"
    )
    args = parser.parse_args()
    run_bench_segment(args.json, threads=args.threads, grid=not args.no_grid, extra=args.extra)


if __name__ == "__main__":
    main()
