"""Argument types the ``rsv`` commands share (argparse ``type=`` callables)."""

from __future__ import annotations

import argparse

SEED_MAX = 2**32 - 1


def seed_argument(text: str) -> int:
    """A seed: a whole number from 0 to 2**32 - 1 (numpy's and Drake's generators take no
    negative seed); anything else is a one-line usage error."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"a seed is a whole number, got {text!r}") from None
    if not 0 <= value <= SEED_MAX:
        raise argparse.ArgumentTypeError(
            f"a seed is a whole number from 0 to {SEED_MAX}, got {value}"
        )
    return value


def add_pixel_spacing_argument(parser: argparse.ArgumentParser, help: str) -> None:
    """``--pixel-spacing-mm LATERAL AXIAL``: the pixel size of frames that carry none (mm)."""
    parser.add_argument(
        "--pixel-spacing-mm",
        type=float,
        nargs=2,
        metavar=("LATERAL", "AXIAL"),
        help=help,
    )
