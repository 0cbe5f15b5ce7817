"""Point spread function of the convolution model, sampled on the pixel grid.

The PSF is separable: along depth the envelope of a Gaussian pulse (std ``axial_sigma_m`` from
frequency and bandwidth), laterally a Gaussian with FWHM wavelength * F-number, and elevationally a
slice profile of FWHM ``elevation_fwhm_m`` integrated along the elevational line through each
pixel. The synthesizer
works at baseband (complex IQ), so the in-plane kernels are the real envelopes; the carrier phase is
carried by the complex circular scatterers.

Kernels are scaled so that the sum of their squares is 1: a unit-variance white complex scatterer
field then gives a unit-rms speckle field, whatever the configuration.
"""

from __future__ import annotations

import math

import numpy as np

from rsv_drake.imaging.probe import ProbeConfig


def gaussian_kernel(sigma_px: float, truncate: float = 3.0) -> np.ndarray:
    """Samples of exp(-x^2 / (2 sigma^2)) at integer x, |x| <= max(1, ceil(truncate sigma)),
    scaled to unit sum of squares. float32, odd length."""
    half = max(1, math.ceil(truncate * sigma_px))
    x = np.arange(-half, half + 1, dtype=float)
    k = np.exp(-0.5 * (x / sigma_px) ** 2)
    return (k / math.sqrt(float(np.sum(k * k)))).astype(np.float32)


def axial_kernel(config: ProbeConfig) -> np.ndarray:
    """Axial (depth) envelope kernel sampled at the axial pixel size."""
    return gaussian_kernel(config.axial_sigma_m / config.dz)


def lateral_kernel(config: ProbeConfig) -> np.ndarray:
    """Lateral beam kernel sampled at the lateral pixel size."""
    return gaussian_kernel(config.lateral_sigma_m / config.dy)


BIWEIGHT_FWHM_PER_HALF_LENGTH = 2.0 * math.sqrt(1.0 - 1.0 / math.sqrt(2.0))  # 1.0824


def elevation_half_length(config: ProbeConfig) -> float:
    """Half length (m) of the elevational slice profile (1 - (x / L)^2)^2, |x| <= L.

    The biweight is a compact Gaussian look-alike whose integral over any interval is a
    polynomial, so the synthesizer integrates it exactly over each scatterer cell; L is set so
    that its FWHM equals ``elevation_fwhm_m``.
    """
    return config.elevation_fwhm_m / BIWEIGHT_FWHM_PER_HALF_LENGTH
