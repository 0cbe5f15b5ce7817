"""Command-line options for guidance parameters, shared by ``rsv scan``, ``ablation`` and ``study``.

The paper's parameters are the defaults and have no options; these are our additions to its
algorithm. All are off unless asked for except lobe tracking (``GuidanceParams.track_lobe``),
which ``--whole-mask`` turns off for the paper's rules exactly.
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
        "--whole-mask",
        action="store_true",
        help="presence, centering and lobe ends from the whole mask, as in the paper (default: "
        "from the tracked lobe's body, ours: README, The robotic scan)",
    )
    parser.add_argument(
        "--centering-largest-body",
        action="store_true",
        help="centre the lobe on the mask's largest connected body only, leaving out separate "
        "false regions (ours; off by default: the paper centres on the whole mask)",
    )


def guidance_overrides(args: argparse.Namespace) -> dict:
    """The overrides the arguments set (``centering_<field>`` for a field of
    :class:`~rsv_drake.guidance.lobe_centering.LobeCentering`), checked now (a study would
    otherwise store every scan as failed with the same parameter error)."""
    overrides = {}
    if args.centering_min_response is not None:
        overrides["centering_min_response"] = args.centering_min_response
    if args.centering_largest_body:
        overrides["centering_largest_body"] = True
    if getattr(args, "whole_mask", False):
        overrides["track_lobe"] = False
    from rsv_drake.guidance.lobe_centering import LobeCentering  # imports Drake: not at start-up
    from rsv_drake.guidance.scan_logic import GuidanceParams

    apply_guidance_overrides(GuidanceParams(), [LobeCentering()], overrides)
    return overrides


CENTERING_PREFIX = "centering_"


def apply_guidance_overrides(guidance, rules: list, overrides: dict) -> None:
    """Set overrides in place: ``centering_<field>`` on every
    :class:`~rsv_drake.guidance.lobe_centering.LobeCentering` among ``rules``, any other name
    on the :class:`~rsv_drake.guidance.scan_logic.GuidanceParams` ``guidance``; then validate.

    Raises:
        DefinitionError: an unknown name or a bad value.
    """
    import dataclasses

    from rsv_drake.errors import DefinitionError
    from rsv_drake.guidance.lobe_centering import LobeCentering

    centering = {f.name for f in dataclasses.fields(LobeCentering)}
    motion = {f.name for f in dataclasses.fields(guidance)}
    for name, value in overrides.items():
        field = name.removeprefix(CENTERING_PREFIX)
        if name.startswith(CENTERING_PREFIX) and field in centering:
            for rule in rules:
                if isinstance(rule, LobeCentering):
                    setattr(rule, field, value)
        elif name in motion:
            setattr(guidance, name, value)
        else:
            raise DefinitionError(
                f"unknown guidance parameter {name!r}: use a field of GuidanceParams or "
                "centering_<field> of LobeCentering"
            )
    guidance.validate()
    for rule in rules:
        rule.validate()
