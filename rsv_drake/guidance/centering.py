"""Lobe centering from the live thyroid mask (paper, "Lobe Positioning in the US Image").

The left and right border bands of the mask (4 % of the image width each) are checked for thyroid:

- thyroid in one band only: the lobe continues past that border (usually into the isthmus), so the
  probe shifts sideways until the lobe's *outer* contour (the edge on the side whose band is free)
  lies 6 % of the width from that border. This keeps the whole lobe in view and takes in as much
  isthmus as fits.
- thyroid in both bands: the probe shifts so that the mask's centre of mass moves to the image
  centre (the lobe is wider than the field of view, or the probe sits on the isthmus).
- neither band, or no thyroid: no shift.

The 6 % target lies outside the 4 % band, so a corrected lobe does not re-trigger the rule on the
next frame (the margin the paper keeps against excessive corrections).

Sign convention: image column 0 is at the most negative probe y. Moving the probe by +dy along its
y axis moves the imaged anatomy by -dy in the image, so a feature at column u moves to the target
column u* when the probe moves by (u - u*) * lateral_spacing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import numpy as np

from rsv_drake.errors import RsvError
from rsv_drake.imaging.components import connected_components


class CenteringCase(Enum):
    NO_THYROID = "no_thyroid"
    CENTERED = "centered"  # thyroid in neither border band
    LEFT_ONLY = "left_only"  # thyroid touches the left band only: align the right (outer) edge
    RIGHT_ONLY = "right_only"  # thyroid touches the right band only: align the left (outer) edge
    BOTH = "both"  # thyroid in both bands: centre of mass to the image centre


@dataclass(frozen=True)
class CenteringResult:
    case: CenteringCase
    shift_m: float  # probe translation along its y axis that achieves the target (m)
    # The image column the rule aligns (the outer edge for one band, the centre of mass for
    # both; NaN when no shift is asked): what centering_response follows from one correction to
    # the next.
    feature_px: float = math.nan


def centering_shift(
    mask: np.ndarray,
    lateral_spacing_m: float,
    *,
    band_fraction: float = 0.04,
    target_fraction: float = 0.06,
) -> CenteringResult:
    """Sideways probe shift that centres the lobe, from a binary thyroid mask (rows = depth).

    Args:
        mask: (H, W) array, nonzero = thyroid.
        lateral_spacing_m: pixel width along probe y (m).
        band_fraction: width of each border band, as a fraction of the image width.
        target_fraction: where the outer contour should end up, as a fraction of the width.

    Returns:
        The case that applied and the shift along probe y (m); 0 when no shift is needed.
    """
    mask = np.asarray(mask)
    if mask.ndim != 2:
        raise RsvError(f"centering needs a 2D mask, got shape {mask.shape}")
    if not (0 < band_fraction < 0.5 and 0 < target_fraction < 0.5):
        raise RsvError("band_fraction and target_fraction must lie in (0, 0.5)")
    width = mask.shape[1]
    columns = np.flatnonzero(np.any(mask != 0, axis=0))
    if columns.size == 0:
        return CenteringResult(CenteringCase.NO_THYROID, 0.0)
    band = max(1, int(round(band_fraction * width)))
    in_left = bool(columns[0] < band)
    in_right = bool(columns[-1] >= width - band)
    if in_left and in_right:
        _, cols = np.nonzero(mask)
        com = cols.mean() + 0.5  # pixel centres at u + 0.5
        shift = float((com - width / 2) * lateral_spacing_m)
        return CenteringResult(CenteringCase.BOTH, shift, float(com))
    if in_right:
        # Outer contour = the left edge of the thyroid; bring it to target_fraction from the left.
        edge = columns[0]
        target = target_fraction * width
        shift = float((edge - target) * lateral_spacing_m)
        return CenteringResult(CenteringCase.RIGHT_ONLY, shift, float(edge))
    if in_left:
        edge = columns[-1] + 1  # right boundary of the last thyroid column
        target = width - target_fraction * width
        shift = float((edge - target) * lateral_spacing_m)
        return CenteringResult(CenteringCase.LEFT_ONLY, shift, float(edge))
    return CenteringResult(CenteringCase.CENTERED, 0.0)


def largest_body(mask: np.ndarray) -> np.ndarray:
    """``mask`` (nonzero = thyroid) reduced to its largest 8-connected body, as uint8 0/1.

    A lobe is one organ, so in a transverse view it is one body; QuickNAT adds separate false
    regions in the soft tissue at an image border (measured on a QuickNAT scan of cirs074's left
    lobe: in 146 of 420 recorded frames the mask reached more than 20 columns past the true lobe,
    in 139 of them as a body of its own). Centering on all of them flips between the one-band
    cases and walks the probe after the false region.
    """
    import cv2

    m = (np.asarray(mask) != 0).astype(np.uint8)
    n, labels, stats, _ = connected_components(m)
    if n <= 2:
        return m
    return (labels == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))).astype(np.uint8)


def centering_response(
    feature_before_px: float,
    feature_now_px: float,
    probe_moved_m: float,
    lateral_spacing_m: float,
) -> float:
    """How well the aligned feature followed the probe's sideways motion (ours, not the paper's).

    Moving the probe by ``dy`` along its y axis moves imaged anatomy by ``-dy`` (module
    docstring), so after a correction the feature should have moved by ``-dy / spacing`` columns.

    Returns:
        The fraction of that expected motion seen: about 1 for anatomy; about 0 (or negative)
        for a region that keeps its place in the image as the probe moves, which no part of the
        neck does: a segmenter false positive tied to the probe's view (measured with QuickNAT
        in strongly tilted lateral views, where eight corrections in a row each asked for 2-5 mm
        more and walked the probe 28 mm sideways, off the lobe).

    Raises:
        RsvError: no probe motion to judge by, or a non-positive spacing.
    """
    if not lateral_spacing_m > 0:
        raise RsvError(f"lateral_spacing_m must be positive, got {lateral_spacing_m}")
    if probe_moved_m == 0 or not math.isfinite(probe_moved_m):
        raise RsvError(f"the probe must have moved to judge the response, got {probe_moved_m} m")
    expected_px = -probe_moved_m / lateral_spacing_m
    return float((feature_now_px - feature_before_px) / expected_px)
