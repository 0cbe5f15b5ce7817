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
    "rsv_drake.apps.demo",
    "rsv_drake.apps.simulate_cli",
    "rsv_drake.reconstruction.cli",
    "rsv_drake.bench_cli",
    "rsv_drake.phantom.cli",
    "rsv_drake.apps.image_cli",
    "rsv_drake.apps.scan.cli",
    "rsv_drake.segmentation.cli",
    "rsv_drake.apps.volumetry",
    "rsv_drake.apps.hardware_cli",
    "rsv_drake.apps.studies.cli",
    "rsv_drake.apps.studies.repeatability",
    "rsv_drake.apps.studies.population",
    "rsv_drake.apps.studies.centering_options",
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


# what to do about a path the file system refused, by the kind of refusal
_PATH_FIXES = {
    FileExistsError: "a file is where a directory must go: give a directory path",
    IsADirectoryError: "a directory is where a file must go: give a file name",
    NotADirectoryError: "a part of the path is a file: give a path through directories",
    PermissionError: "no permission: choose a path you may write",
    FileNotFoundError: "no such file or directory: check the path",
}


def path_error_line(exc: OSError) -> str | None:
    """One line for a file-system refusal of a path (``--out`` naming a file, ``--json`` naming
    a directory, an unwritable folder), naming the path and the fix; None for other errors."""
    if exc.filename is None:
        return None
    fix = next((f for kind, f in _PATH_FIXES.items() if isinstance(exc, kind)), None)
    if fix is None:
        return None
    return f"{exc.filename}: {exc.strerror or exc} ({fix})"


def check_json_path(path: str | None) -> None:
    """Refuse a ``--json`` that cannot become a file before the command runs (a long scan or
    study would otherwise end in the refusal): an existing directory, or a path below a file."""
    from pathlib import Path

    from rsv_drake.errors import RsvError

    if not path:
        return
    target = Path(path)
    if target.is_dir():
        raise RsvError(
            f"--json {path} is a directory: give a file name, e.g. {target / 'out.json'}"
        )
    parent = next((p for p in target.parents if p.exists()), None)
    if parent is not None and not parent.is_dir():
        raise RsvError(
            f"--json {path} lies below the file {parent}: give a path through directories"
        )


def main(argv: list[str] | None = None) -> int:
    from rsv_drake.errors import RsvError, Terminated

    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        check_json_path(getattr(args, "json", None))
        status = args.func(args)
    except RsvError as exc:
        print(f"rsv {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        line = path_error_line(exc)
        if line is None:
            raise  # not about a path the user gave: a bug, keep its traceback
        print(f"rsv {args.command}: error: {line}", file=sys.stderr)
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
