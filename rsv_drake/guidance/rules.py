"""Correction rules: the paper's Algorithm 1 as rules that steer the probe while it sweeps.

A rule is a dataclass of its own parameters (loaded from the scenario's ``corrections`` list with
Drake's typed YAML loader, e.g. ``corrections: [!ShadowPrevention {}, !LobeCentering {}]``) with
these methods:

- ``validate()``: raise :class:`~rsv_drake.errors.DefinitionError` naming a bad parameter;
- ``initial_state()``: the rule's own state at the start of each lobe (an immutable value);
- ``correct(inputs, state) -> (Correction, new_state)``: one correction iteration;
- ``image_columns(n_cols) -> (n_cols,) bool``: the B-mode image columns the rule reads (so a
  simulated scan may synthesize only those when nothing else reads the image);
- the class attribute ``name``: how reports and events name it.

The guidance (:class:`~rsv_drake.guidance.scan_logic.ScanLogic`) runs the rules in list order
every ``guidance.correction_period_s`` while seeking and recording; the first rule that changes
the probe's correction targets ends that iteration (the paper: rotate away from shadows first,
centre only when no rotation is needed). Every rule acts through the same two targets of the
paper's pose formula, the rotation ``alpha`` about the initial probe x and the lateral offset
``y_corr``, which the guidance ramps toward.

Adding a rule takes two files: its module (the dataclass and its logic) and its type in the
``corrections`` union of :class:`rsv_drake.scenario.Scenario`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rsv_drake.errors import RsvError


@dataclass(frozen=True)
class CorrectionInputs:
    """What a rule sees at one correction iteration (only what a real system has)."""

    time: float  # s
    image: np.ndarray  # latest B-mode frame (uint8, rows = depth)
    mask: np.ndarray | None  # the segmenter's thyroid mask for it (uint8 0/1), None: none yet
    lateral_spacing_m: float  # image column width (m)
    alpha_rad: float  # rotation target about the initial probe x (rad)
    y_corr_m: float  # lateral offset target along the initial probe y (m)
    alpha_cmd_rad: float  # the rotation commanded now (ramping toward alpha_rad)
    y_cmd_m: float  # the lateral offset commanded now (ramping toward y_corr_m)


@dataclass(frozen=True)
class Correction:
    """A rule's answer: new targets (None: unchanged) and the events to report.

    ``events`` are ``(kind, fields)`` pairs (:class:`rsv_drake.events.Event` without time and
    lobe, which the guidance adds)."""

    alpha_rad: float | None = None
    y_corr_m: float | None = None
    events: tuple[tuple[str, dict], ...] = field(default_factory=tuple)


NO_CORRECTION = Correction()

# The paper's ablation settings (Table I) as rule lists.
SETTINGS = ("none", "shadow", "centering", "both")


def correction_setting(name: str) -> list:
    """The paper's named correction setting as a list of rules with their default parameters:
    ``none``, ``shadow`` (shadow prevention only), ``centering`` (lobe centering only) or
    ``both`` (shadow prevention, then lobe centering)."""
    from rsv_drake.guidance.lobe_centering import LobeCentering
    from rsv_drake.guidance.shadow_prevention import ShadowPrevention

    rules = {
        "none": [],
        "shadow": [ShadowPrevention()],
        "centering": [LobeCentering()],
        "both": [ShadowPrevention(), LobeCentering()],
    }
    if name not in rules:
        raise RsvError(f"corrections must be one of {', '.join(SETTINGS)}, got '{name}'")
    return rules[name]


def setting_name(rules: list) -> str:
    """The paper's setting name for a list of rules (``both``, ...), or the rules' names joined
    by ``+`` for any other list."""
    names = [type(r).name for r in rules]
    for setting in SETTINGS:
        if names == [type(r).name for r in correction_setting(setting)]:
            return setting
    return "+".join(names)


def consumed_image_columns(rules: list, n_cols: int) -> np.ndarray:
    """(n_cols,) bool: the image columns the rules read (none without rules)."""
    wanted = np.zeros(n_cols, dtype=bool)
    for rule in rules:
        wanted |= np.asarray(rule.image_columns(n_cols), dtype=bool)
    return wanted
