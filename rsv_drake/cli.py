"""The ``rsv`` command line: one entry point with subcommands.

Each concern registers its own subcommands: a module listed in ``_COMMAND_MODULES`` exposes
``register(subparsers)``, which adds parsers whose ``func`` attribute runs the command and
returns an exit status. Errors caused by the user's input (:class:`rsv_drake.errors.RsvError`)
print as one line and exit with status 2; anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# Modules that provide ``register(subparsers)``; imported lazily so ``rsv --help`` stays fast.
_COMMAND_MODULES = [
    "rsv_drake.demo_cli",
    "rsv_drake.robot.simulate_cli",
    "rsv_drake.reconstruction.cli",
    "rsv_drake.bench_cli",
    "rsv_drake.phantom.cli",
    "rsv_drake.imaging.cli",
    "rsv_drake.scan.cli",
    "rsv_drake.segmentation.cli",
    "rsv_drake.hardware.cli",
    "rsv_drake.studies.cli",
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rsv",
        description="Robotic thyroid sonography and volumetry (rsv_drake).",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    subparsers.required = True
    for name in _COMMAND_MODULES:
        importlib.import_module(name).register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    from rsv_drake.errors import RsvError, Terminated

    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        status = args.func(args)
    except RsvError as exc:
        print(f"rsv {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except Terminated:
        print(f"rsv {args.command}: terminated (SIGTERM)", file=sys.stderr)
        return 143
    except KeyboardInterrupt:
        print(f"rsv {args.command}: interrupted", file=sys.stderr)
        return 130
    return int(status or 0)


if __name__ == "__main__":
    sys.exit(main())
