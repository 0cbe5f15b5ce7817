"""Compounding speed: 300 frames of 512 x 256 pixels into a 0.3 mm grid (time and peak memory).

Run: ``python benchmarks/bench_compound.py [--json OUT]`` (same as ``rsv bench compound``).
"""

import sys

from rsv_drake.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "compound", *sys.argv[1:]]))
