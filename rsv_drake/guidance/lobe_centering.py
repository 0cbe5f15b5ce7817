"""Lobe centering (paper, Algorithm 1, second loop): shift the probe sideways to keep the lobe in
view, from the live thyroid mask (:func:`rsv_drake.guidance.centering.centering_shift`).

Guards of ours on the paper's rule. Near a lobe pole the mask is a sliver whose position says
little, and "thyroid in one band only" then asks for a shift of nearly the whole image width:
with QuickNAT one such correction (31 mm) put the probe between the lobes and the sweep went on to
the other lobe. Centering therefore waits for a cross-section of at least ``min_area_fraction``
of the image and moves at most ``max_step_m`` per correction iteration (the next iterations
continue while the lobe is still off-centre). Two options, off by default (the paper's rule;
README): centre on the mask's largest connected body only (``largest_body``), and stop centering
a lobe whose aligned feature does not follow the probe (``min_response``): once a correction has
moved the probe sideways by at least ``response_min_move_m``, with no rotation since, the aligned
feature must have moved at least this fraction of the expected distance in the image
(:func:`~rsv_drake.guidance.centering.centering_response`); a feature that stays put is no
anatomy, and centering stops for the rest of the lobe with a warning event. It rescues the
QuickNAT scans that chase a false region off the lobe but also fires in ordinary QuickNAT scans,
some of which it makes worse.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from rsv_drake.errors import DefinitionError
from rsv_drake.guidance.centering import (
    CenteringCase,
    centering_response,
    centering_shift,
    largest_body,
)
from rsv_drake.guidance.corrections import clamp
from rsv_drake.guidance.rules import NO_CORRECTION, Correction, CorrectionInputs


@dataclass(frozen=True)
class CenteringState:
    """Per lobe: the last shift asked (case, feature column, y_cmd_m, alpha_cmd_rad), for the
    response check, and whether that check stopped centering for this lobe."""

    reference: tuple | None = None
    off: bool = False


@dataclass
class LobeCentering:
    """Keep the lobe centred sideways; the defaults are the paper's (guards: module docstring)."""

    name: ClassVar[str] = "centering"

    y_corr_max_m: float = 0.08  # clamp of the total lateral offset (paper: +-8 cm)
    band_fraction: float = 0.04  # border bands checked for thyroid (paper: 4 % of the width)
    target_fraction: float = 0.06  # where the outer edge is placed (paper: 6 %)
    min_area_fraction: float = 0.05  # ours: centre only on a cross-section at least this big
    max_step_m: float = 0.005  # ours: at most this far per correction iteration
    min_response: float | None = None  # ours, off: see the module docstring
    response_min_move_m: float = 0.001
    largest_body: bool = False  # ours, off: the paper centres on the whole mask

    def validate(self) -> None:
        r = self.min_response
        if r is not None and not (math.isfinite(r) and 0 < r <= 1):
            raise DefinitionError(
                f"LobeCentering.min_response must lie in (0, 1] or be null (off), got {r}"
            )
        if not self.response_min_move_m > 0:
            raise DefinitionError(
                "LobeCentering.response_min_move_m must be positive, "
                f"got {self.response_min_move_m}"
            )
        if not (0 < self.band_fraction < self.target_fraction < 0.5):
            raise DefinitionError(
                "LobeCentering: need 0 < band_fraction < target_fraction < 0.5, got "
                f"{self.band_fraction} and {self.target_fraction}"
            )
        if not (self.y_corr_max_m > 0 and self.max_step_m > 0 and 0 <= self.min_area_fraction < 1):
            raise DefinitionError(
                "LobeCentering: y_corr_max_m and max_step_m must be positive and "
                "min_area_fraction in [0, 1)"
            )

    def initial_state(self) -> CenteringState:
        return CenteringState()

    def image_columns(self, n_cols: int) -> np.ndarray:
        return np.zeros(n_cols, dtype=bool)  # reads the mask, not the image

    def correct(
        self, inputs: CorrectionInputs, state: CenteringState
    ) -> tuple[Correction, CenteringState]:
        if inputs.mask is None or state.off:
            return NO_CORRECTION, state
        mask = largest_body(inputs.mask) if self.largest_body else inputs.mask
        r = centering_shift(
            mask,
            inputs.lateral_spacing_m,
            band_fraction=self.band_fraction,
            target_fraction=self.target_fraction,
        )
        big_enough = np.count_nonzero(mask) >= self.min_area_fraction * mask.size
        if not big_enough or r.case in (CenteringCase.NO_THYROID, CenteringCase.CENTERED):
            return NO_CORRECTION, state
        stuck = self._unresponsive(inputs, state, r)
        if stuck:
            message = f"centering off for this lobe: {stuck}"
            warning = {"rule": self.name, "message": message}
            return Correction(events=(("warning", warning),)), CenteringState(state.reference, True)
        step = clamp(r.shift_m, self.max_step_m)
        new = clamp(inputs.y_corr_m + step, self.y_corr_max_m)
        if new == inputs.y_corr_m:
            return NO_CORRECTION, state
        if self.min_response is not None:
            ref = (r.case, r.feature_px, inputs.y_cmd_m, inputs.alpha_cmd_rad)
            state = CenteringState(ref, state.off)
        fields = {"case": r.case.value, "y_corr_mm": new * 1e3}
        return Correction(y_corr_m=new, events=(("centering", fields),)), state

    def _unresponsive(self, inputs: CorrectionInputs, state: CenteringState, r) -> str | None:
        """Why the feature centering aligns now is no anatomy, or None (``min_response``).

        Judged only against the last centering shift's feature of the same case, with no
        rotation commanded since and enough sideways motion commanded to see.
        """
        if self.min_response is None or state.reference is None:
            return None
        case, feature_px, y_cmd, alpha_cmd = state.reference
        moved = inputs.y_cmd_m - y_cmd
        if (
            case is not r.case
            or alpha_cmd != inputs.alpha_cmd_rad
            or abs(moved) < self.response_min_move_m
        ):
            return None
        response = centering_response(feature_px, r.feature_px, moved, inputs.lateral_spacing_m)
        if response >= self.min_response:
            return None
        return (
            f"the {case.value} feature moved {response:.0%} of the expected distance after a "
            f"{moved * 1e3:.1f} mm shift (it keeps its place in the image: not anatomy)"
        )
