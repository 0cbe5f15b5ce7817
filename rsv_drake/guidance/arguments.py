"""Command-line options for guidance parameters, shared by ``rsv scan``, ``ablation`` and ``study``.

The paper's parameters are the defaults and have no options; these are our additions to its
algorithm, off unless asked for.
"""

from __future__ import annotations

import argparse


def add_guidance_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--centering-min-response",
        type=float,
        metavar="F",
        help="stop centering a lobe when what it centres does not follow the probe: after a "
        "sideways correction the aligned edge must move at least F (e.g. 0.5) of the expected "
        "distance in the image (ours; off by default, as in the paper)",
    )
    parser.add_argument(
        "--centering-largest-body",
        action="store_true",
        help="centre the lobe on the mask's largest connected body only, leaving out separate "
        "false regions (ours; off by default: the paper centres on the whole mask)",
    )


def guidance_overrides(args: argparse.Namespace) -> dict:
    """The GuidanceParams fields the arguments set, checked now (a study would otherwise store
    every scan as failed with the same parameter error)."""
    from rsv_drake.guidance.scan_logic import GuidanceParams  # imports Drake: not at start-up

    overrides = {}
    if args.centering_min_response is not None:
        overrides["centering_min_response"] = args.centering_min_response
    if args.centering_largest_body:
        overrides["centering_largest_body"] = True
    GuidanceParams(**overrides).validate()
    return overrides
