"""``rsv demo``: the main job that ``make demo`` runs.

Until the full image-guided scan exists it runs the contact simulation of the station
(``rsv simulate`` with its defaults) and prints its figures.
"""

from __future__ import annotations


def register(subparsers) -> None:
    parser = subparsers.add_parser("demo", help="run the main job (what `make demo` runs)")
    parser.set_defaults(func=_run)


def _run(args) -> int:
    from rsv_drake.cli import main

    return main(["simulate", "--json", "out/demo/simulate.json"])
