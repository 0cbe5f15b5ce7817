"""``rsv bench NAME``: benchmarks registered by the modules that own them.

Each entry of ``BENCHMARKS`` maps a benchmark name to ``(module, function)``; the function takes
the benchmark's own argparse sub-parser, adds its options and sets ``func``. Add a line here to
register a new benchmark (``synth``, ``segment``, ...).
"""

from __future__ import annotations

import importlib

BENCHMARKS: dict[str, tuple[str, str]] = {
    "client": ("rsv_drake.apps.bench_client", "configure"),
    "compound": ("rsv_drake.reconstruction.cli", "configure_bench_compound"),
    "synth": ("rsv_drake.imaging.bench", "configure_bench_synth"),
    "segment": ("rsv_drake.segmentation.cli", "configure_bench_segment"),
}


def register(subparsers) -> None:
    parser = subparsers.add_parser("bench", help="run a benchmark and print its figures")
    sub = parser.add_subparsers(dest="benchmark", metavar="NAME")
    sub.required = True
    for name, (module, function) in BENCHMARKS.items():
        configure = getattr(importlib.import_module(module), function)
        configure(sub.add_parser(name, help=(configure.__doc__ or "").strip().splitlines()[0]))
