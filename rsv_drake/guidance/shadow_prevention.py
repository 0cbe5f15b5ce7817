"""Shadow prevention (paper, Algorithm 1, first loop): rotate the probe away from contact shadows.

A contact shadow at one image border means that edge of the face is lifted off the skin; the rule
steps the rotation about the initial probe x by ``alpha_step_deg`` toward it (clamped at
``alpha_max_deg``), and warns without rotating when both borders are in shadow. The shadow
detector is :func:`rsv_drake.guidance.detectors.detect_shadow`; the rotation step is
:func:`rsv_drake.guidance.corrections.shadow_rotation_update`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from rsv_drake.errors import DefinitionError
from rsv_drake.guidance.corrections import shadow_rotation_update
from rsv_drake.guidance.rules import NO_CORRECTION, Correction, CorrectionInputs


@dataclass
class ShadowPrevention:
    """Rotate away from contact shadows; the defaults are the paper's."""

    name: ClassVar[str] = "shadow"

    alpha_step_deg: float = 5.0  # rotation per correction iteration
    alpha_max_deg: float = 30.0  # clamp of the total rotation
    margin_fraction: float = 0.05  # width of each border strip the detector checks
    segments: int = 8  # depth segments of a strip
    dark_fraction: float = 0.9  # of a strip's segments dark: a shadow
    brightness: int = 70  # grey level below which a segment is dark

    def validate(self) -> None:
        if not (0 < self.alpha_step_deg <= self.alpha_max_deg <= 90):
            raise DefinitionError(
                "ShadowPrevention: need 0 < alpha_step_deg <= alpha_max_deg <= 90, got "
                f"{self.alpha_step_deg} and {self.alpha_max_deg}"
            )
        if not 0 < self.margin_fraction < 0.5 or self.segments < 1:
            raise DefinitionError(
                "ShadowPrevention: margin_fraction must lie in (0, 0.5) and segments be >= 1"
            )
        if not 0 < self.dark_fraction <= 1 or not 0 <= self.brightness <= 255:
            raise DefinitionError(
                "ShadowPrevention: dark_fraction must lie in (0, 1], brightness in [0, 255]"
            )

    def initial_state(self) -> None:
        return None

    def image_columns(self, n_cols: int) -> np.ndarray:
        from rsv_drake.guidance.detectors import shadow_margin_columns

        return shadow_margin_columns(n_cols, self.margin_fraction)

    def correct(self, inputs: CorrectionInputs, state: None) -> tuple[Correction, None]:
        from rsv_drake.guidance.detectors import detect_shadow

        shadow = detect_shadow(
            inputs.image,
            margin_fraction=self.margin_fraction,
            segments=self.segments,
            dark_fraction=self.dark_fraction,
            brightness=self.brightness,
        )
        u = shadow_rotation_update(
            inputs.alpha_rad,
            shadow.left,
            shadow.right,
            step_rad=math.radians(self.alpha_step_deg),
            max_rad=math.radians(self.alpha_max_deg),
        )
        if u.both_sides:
            warning = {"rule": self.name, "message": "shadow on both sides: no rotation"}
            return Correction(events=(("warning", warning),)), state
        if u.changed:
            fields = {"alpha_deg": math.degrees(u.alpha_rad)}
            return Correction(alpha_rad=u.alpha_rad, events=(("rotation", fields),)), state
        return NO_CORRECTION, state
