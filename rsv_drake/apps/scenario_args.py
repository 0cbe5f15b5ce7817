"""The command line's way to a scenario: ``--scenario FILE``, ``--scenario-name NAME``,
``--scenario-text YAML``, then each command's own flags, every one an override of a scenario
field (a flag not given leaves the scenario's value).

:func:`scan_flags` and :func:`apply_scan_flags` are the flags of a scan (``rsv scan``, and
``rsv robot-sim``, which must start where that scan starts); the field each one sets is in its
help.
"""

from __future__ import annotations

import argparse

from rsv_drake.arguments import seed_argument
from rsv_drake.errors import RsvError


def add_scenario_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--scenario",
        metavar="FILE",
        help="scenario YAML: one scenario, or named ones with a Defaults entry (default: the "
        "shipped rsv_drake/scenarios.yaml)",
    )
    parser.add_argument(
        "--scenario-name",
        metavar="NAME",
        help="a named scenario of the file (default: Default)",
    )
    parser.add_argument(
        "--scenario-text",
        metavar="YAML",
        help='YAML applied on top, e.g. "segmenter: !Oracle {}" or "ultrasound: {rate_hz: 10}"',
    )


def load_from_args(args: argparse.Namespace):
    """The scenario of ``--scenario``, ``--scenario-name`` and ``--scenario-text``, validated."""
    from rsv_drake.scenario import SCENARIOS_YAML, load_scenario

    filename = args.scenario if args.scenario else SCENARIOS_YAML
    return load_scenario(
        filename=filename, scenario_name=args.scenario_name, data=args.scenario_text
    )


def add_scan_flags(parser: argparse.ArgumentParser) -> None:
    """The flags that say which scan runs: phantom, seed, lobes, placement."""
    parser.add_argument("--phantom", help="phantom name or YAML file (phantom)")
    parser.add_argument(
        "--seed", type=seed_argument, help="seeds the operator placement and speckle (random_seed)"
    )
    parser.add_argument(
        "--lobes",
        nargs="+",
        choices=["right", "left"],
        help="the lobes to scan, in order (scan.lobes; default: right left)",
    )
    parser.add_argument(
        "--nominal-placement",
        action="store_true",
        help="place the probe exactly over each lobe centre instead of as an operator would "
        "(scan.operator: null)",
    )


def apply_scan_flags(scenario, args: argparse.Namespace) -> None:
    """Apply :func:`add_scan_flags`' flags that were given to ``scenario`` (in place)."""
    if args.phantom:
        scenario.phantom = args.phantom
    if args.seed is not None:
        scenario.random_seed = args.seed
    if args.lobes:
        if len(set(args.lobes)) != len(args.lobes):
            raise RsvError(f"--lobes must be distinct, got {args.lobes}")
        scenario.scan.lobes = list(args.lobes)
    if args.nominal_placement:
        scenario.scan.operator = None
