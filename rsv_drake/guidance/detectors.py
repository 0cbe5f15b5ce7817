"""The paper's intensity-based shadow detector (shadow prevention, Section "Shadow prevention").

Interpretation of "A margin of the left and right side of the image are each divided into equal
parts. If a certain percentage of pixel intensities in all segments on one side are below a certain
threshold value (p_brightness) the probe is rotated": each side's margin strip (``margin_fraction``
of the image width, at least one column) is split along depth into ``segments`` equal parts; a
segment is shadow when at least ``dark_fraction`` of its pixels are below ``brightness`` (strictly);
a side is in shadow when every one of its segments is shadow. Paper values: 5 % margins, 8 segments,
90 %, brightness 70 on a 0-255 image.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rsv_drake.errors import RsvError


@dataclass(frozen=True)
class ShadowResult:
    """Shadow decision per image side; ``*_segments`` holds the per-segment decisions top-down."""

    left: bool  # column 0 side (probe -y)
    right: bool
    left_segments: tuple[bool, ...]
    right_segments: tuple[bool, ...]


def _segments(strip: np.ndarray, segments: int, dark_fraction: float, brightness: float):
    bounds = np.linspace(0, strip.shape[0], segments + 1).round().astype(int)
    out = []
    for top, bottom in zip(bounds[:-1], bounds[1:], strict=True):
        part = strip[top:bottom]
        out.append(bool(np.mean(part < brightness) >= dark_fraction))
    return tuple(out)


def shadow_margin_width(n_cols: int, margin_fraction: float = 0.05) -> int:
    """Columns in each side's margin strip of an image ``n_cols`` wide (at least one)."""
    return max(1, math.floor(margin_fraction * n_cols + 1e-9))


def shadow_margin_columns(n_cols: int, margin_fraction: float = 0.05) -> np.ndarray:
    """(n_cols,) bool: the columns :func:`detect_shadow` reads (both margin strips)."""
    width = shadow_margin_width(n_cols, margin_fraction)
    cols = np.zeros(n_cols, dtype=bool)
    cols[:width] = True
    cols[n_cols - width :] = True
    return cols


def detect_shadow(
    image: np.ndarray,
    margin_fraction: float = 0.05,
    segments: int = 8,
    dark_fraction: float = 0.9,
    brightness: float = 70,
) -> ShadowResult:
    """Detect contact shadows at the left and right image margins.

    Args:
        image: (rows, cols) grey image (0-255), row 0 at the probe face.
        margin_fraction: width of each margin strip as a fraction of the image width.
        segments: number of equal depth segments per strip (at most the number of rows).
        dark_fraction: fraction of a segment's pixels that must be dark for it to be shadow.
        brightness: grey value below which a pixel counts as dark.

    Returns:
        A :class:`ShadowResult`.
    """
    img = np.asarray(image)
    if img.ndim != 2 or img.shape[0] < 1 or img.shape[1] < 2:
        raise RsvError(f"shadow detector needs a 2-D grey image, got shape {img.shape}")
    if not (0.0 < margin_fraction <= 0.5):
        raise RsvError(f"shadow margin_fraction must be in (0, 0.5], got {margin_fraction}")
    if int(segments) != segments or not (1 <= segments <= img.shape[0]):
        raise RsvError(
            f"shadow segments must be an integer in [1, {img.shape[0]}] (image rows), "
            f"got {segments}"
        )
    if not (0.0 < dark_fraction <= 1.0):
        raise RsvError(f"shadow dark_fraction must be in (0, 1], got {dark_fraction}")
    width = shadow_margin_width(img.shape[1], margin_fraction)
    left = _segments(img[:, :width], int(segments), dark_fraction, brightness)
    right = _segments(img[:, img.shape[1] - width :], int(segments), dark_fraction, brightness)
    return ShadowResult(left=all(left), right=all(right), left_segments=left, right_segments=right)
