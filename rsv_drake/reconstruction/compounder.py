"""The scan's compounding settings (the Compounder LeafSystem joins them here)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from rsv_drake.errors import DefinitionError


@dataclass
class CompounderConfig:
    """The scenario's ``compounder``: how each lobe's frames and masks become volumes."""

    spacing_mm: float = 0.3  # voxel size of the compounded volumes
    bmode: bool = True  # also compound the B-mode images (the studies need the masks only)
    pixel_rejection: float = 4.0  # B-mode pixels darker than this (uncoupled columns) stay out
    # keep each lobe mask's largest connected body (a lobe is one organ; bodies apart from it
    # are structures mistaken for thyroid); the volume dropped is reported per lobe
    keep_largest_component: bool = True

    def validate(self) -> None:
        if not (math.isfinite(self.spacing_mm) and 0.05 <= self.spacing_mm <= 5.0):
            raise DefinitionError(
                f"compounder.spacing_mm must lie in [0.05, 5] mm, got {self.spacing_mm}"
            )
        if not 0 <= self.pixel_rejection <= 255:
            raise DefinitionError("compounder.pixel_rejection must lie in [0, 255]")


def has_online_compounder() -> bool:
    """Whether the scan diagram compounds as frames arrive (else after the run, from the
    recording)."""
    return "AddCompounder" in globals()
