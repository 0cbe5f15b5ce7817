"""Point spread function of the convolution model, sampled on the pixel grid.

The PSF is separable: along depth the envelope of a Gaussian pulse (std ``axial_sigma_m`` from
frequency and bandwidth), laterally a Gaussian with FWHM wavelength * F-number, and elevationally a
Gaussian slice profile (FWHM ``elevation_fwhm_m``) integrated over a few planes. The synthesizer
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


def elevation_planes(
    config: ProbeConfig, min_weight: float = 0.15
) -> tuple[np.ndarray, np.ndarray]:
    """Elevational integration planes: offsets along P x (m) and amplitude weights.

    Planes are spaced ``elevation_plane_spacing_m`` symmetric about the image plane, kept while
    the Gaussian slice profile is at least ``min_weight``; weights have unit sum of squares.
    """
    sigma = config.elevation_sigma_m
    step = config.elevation_plane_spacing_m
    half = int(math.floor(sigma * math.sqrt(-2.0 * math.log(min_weight)) / step + 1e-9))
    offsets = np.arange(-half, half + 1, dtype=float) * step
    w = np.exp(-0.5 * (offsets / sigma) ** 2)
    return offsets, w / math.sqrt(float(np.sum(w * w)))
