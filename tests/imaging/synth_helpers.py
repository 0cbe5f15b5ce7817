"""Shared helpers of the synthesizer tests (imported by the test modules)."""

from __future__ import annotations

import numpy as np


def fwhm_samples(profile: np.ndarray, peak: int) -> float:
    """Full width at half maximum (samples) around ``peak``, linear interpolation of crossings."""
    half = profile[peak] / 2.0
    j = peak
    while profile[j] > half:
        j -= 1
    left = j + (half - profile[j]) / (profile[j + 1] - profile[j])
    j = peak
    while profile[j] > half:
        j += 1
    right = j - 1 + (profile[j - 1] - half) / (profile[j - 1] - profile[j])
    return float(right - left)
