"""Benchmark: B-mode synthesizer frames per second on one core at the default probe size.

Usage: python benchmarks/bench_synth.py [--frames N] [--json OUT]
Prints the median frame time, frames/s and the ratio to the scanner's 30 frames/s.
"""

from __future__ import annotations

import argparse
import os

# One core for every library that could spawn threads (set before they are imported).
for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from rsv_drake.imaging.bench import format_result, run_bench_synth  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    r = run_bench_synth(frames=args.frames, json_out=args.json)
    print(format_result(r))


if __name__ == "__main__":
    main()
