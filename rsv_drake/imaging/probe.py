"""Linear-array probe configuration and image geometry.

Probe frame P: origin at the centre of the probe face, x = elevation (normal to the image plane),
y = lateral (across the face width), z = axial depth into the tissue. The image is an array of shape
(rows, cols) = (depth, lateral): pixel (u=col, v=row), column 0 at the most negative P y, row 0 at
the face. Pixel centres lie at y = -width/2 + (col + 1/2) * dy and z = (row + 1/2) * dz.

Compression model (what the image shows under an indenting probe). ``indentation_m[col]`` = d is how
far the face at that column is pressed below the undeformed skin along the beam. Soft tissue is
nearly incompressible, so the model conserves area in the image plane (plane strain: the probe's
footprint is long laterally and the sweep keeps elevational strain small). Tissue at undeformed
depth t below the skin is squeezed axially by the local factor r(t) and widened laterally by 1/r(t)
about the probe's centre line:

    r(t) = lam                                        t < D_c
    r(t) = lam + (1 - lam) (t - D_c) / T              D_c <= t < D_c + T
    r(t) = 1                                          deeper,

with lam = 1 - d / (D_c + T / 2), so that the squeeze integrates to the indentation d. Image depth
z(t) is the integral of r from the skin, and an undeformed point (y0, t) is imaged at lateral
y0 / r(t): the map's Jacobian is r * (1 / r) = 1, so a gland just under the skin keeps its imaged
cross-section area (and a sweep its volume) while it flattens and widens. D_c is the compliant
layer (skin, fat, strap muscles), T the depth over which the strain fades (no kink, no tear in the
image). For image depth z the undeformed point is

    face centre + r (face - face centre) + (t(z) - d') * beam,

where d' is the indentation at the lateral position the tissue came from (d' = d on a level
face; on a tilted one the squeezed column starts at the skin where it lies), so the image starts
at the skin, nothing is skipped, and tissue labels and speckle are looked up at
undeformed (tissue-fixed) coordinates; deeper than D_c + T the tissue is moved up by d, undeformed.
d is clipped to [0, 0.9 D_c]. ``compression_widening = False`` drops the lateral term (the
axial-only squeeze, which loses the area the squeeze takes: a gland in the compressed layer reads
small); with ``compression_transition_m = 0`` as well it is the axial squeeze of the top D_c alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from rsv_drake.errors import RsvError
from rsv_drake.imaging import _kernels

FWHM_PER_SIGMA = 2.0 * math.sqrt(2.0 * math.log(2.0))  # 2.3548


@dataclass(frozen=True)
class ProbeConfig:
    """A linear array and the B-mode processing chain of its scanner (SI units)."""

    frequency_hz: float = 12.0e6  # centre frequency (the paper images at 12 MHz)
    bandwidth_fraction: float = 0.75  # -6 dB pulse-echo bandwidth / centre frequency
    f_number: float = 2.0  # focal depth / aperture; lateral FWHM ~ wavelength * F#
    elevation_fwhm_m: float = 2.0e-3  # slice thickness (elevational two-way amplitude FWHM)
    width_m: float = 0.038  # face width = image width
    depth_m: float = 0.045  # imaging depth
    n_elements: int = 192  # transducer elements across the width
    axial_spacing_m: float = 0.05e-3  # pixel size along depth (finer than the axial PSF)
    lateral_spacing_m: float = 0.15e-3  # pixel size along width (upper bound; cols = ceil)
    speed_of_sound_m_s: float = 1540.0  # the scanner's beamforming assumption c0
    dynamic_range_db: float = 60.0  # log-compression window: [gain - DR, gain] maps to [0, 255]
    gain_db: float = -25.0  # overall receive gain applied before log compression
    tgc_db_cm_mhz: float = 0.5  # time-gain compensation (two-way, per cm depth and MHz)
    noise_floor_db: float = -40.0  # electronic noise rms re the speckle of 0 dB backscatter
    specular_db: float = 40.0  # echo of a perfect flat reflector re 0 dB diffuse backscatter
    specular_width_deg: float = 15.0  # angular width of specular echoes (~ receive aperture)
    # D_c of the compression model (module docstring): the superficial layers (skin, fat, strap
    # muscles, about 10 mm over the gland) are several times more compliant than the thyroid
    # (fat ~1-4 kPa vs gland ~10-30 kPa), so they take most of the indentation. A gland inside
    # them flattens and widens with them and keeps its area; without the widening, the squeeze
    # alone shrank cirs074's scanned volume by ~12 % at D_c = 25 mm (oracle segmenter).
    compression_depth_m: float = 0.010
    # T of the compression model: the strain fades linearly to zero over this depth below D_c.
    compression_transition_m: float = 0.005
    # Conserve area: tissue the probe squeezes along the beam widens laterally by as much.
    compression_widening: bool = True
    coupling_transition_m: float = 1.0e-3  # lateral FWHM of the coupled/uncoupled transition
    # Scatterer lattice cell (elevational, lateral, axial), fixed in the phantom frame N. Each
    # size goes to the N axis most aligned with that probe axis (the elevational one first), so
    # for transverse views the coarse axis is the neck axis. Coarse elevationally: the slice is
    # integrated over a few cells; fine in-plane, finer than the pixels: PSF-limited speckle.
    scatterer_cell_m: tuple[float, float, float] = field(default=(0.75e-3, 0.1e-3, 0.04e-3))
    model_speed_of_sound: bool = True  # tissue speed of sound shifts echoes in depth
    lens_impedance_mrayl: float = 1.6  # acoustic impedance of the face (matched to skin)

    def __post_init__(self) -> None:
        positive = (
            "frequency_hz",
            "bandwidth_fraction",
            "f_number",
            "elevation_fwhm_m",
            "width_m",
            "depth_m",
            "axial_spacing_m",
            "lateral_spacing_m",
            "speed_of_sound_m_s",
            "dynamic_range_db",
            "compression_depth_m",
            "coupling_transition_m",
            "lens_impedance_mrayl",
            "specular_width_deg",
        )
        for name in positive:
            value = float(getattr(self, name))
            if not math.isfinite(value) or value <= 0.0:
                raise RsvError(f"probe.{name} must be positive and finite, got {value}")
        transition = float(self.compression_transition_m)
        if not math.isfinite(transition) or transition < 0.0:
            raise RsvError(
                f"probe.compression_transition_m must be 0 or positive and finite, got {transition}"
            )
        for name in ("gain_db", "tgc_db_cm_mhz", "noise_floor_db", "specular_db"):
            value = float(getattr(self, name))
            if not math.isfinite(value):
                raise RsvError(f"probe.{name} must be finite, got {value}")
        if self.bandwidth_fraction > 2.0:
            raise RsvError(
                f"probe.bandwidth_fraction must be at most 2 (a fraction of the centre frequency), "
                f"got {self.bandwidth_fraction}"
            )
        if len(self.scatterer_cell_m) != 3 or not all(
            math.isfinite(h) and h > 0 for h in self.scatterer_cell_m
        ):
            raise RsvError(
                "probe.scatterer_cell_m must be three positive lengths, "
                f"got {self.scatterer_cell_m}"
            )
        if int(self.n_elements) != self.n_elements or self.n_elements < 1:
            raise RsvError(f"probe.n_elements must be a positive integer, got {self.n_elements}")
        if self.n_elements > self.n_cols:
            raise RsvError(
                f"probe.n_elements ({self.n_elements}) exceeds the {self.n_cols} image columns: "
                f"use fewer elements or a finer lateral_spacing_m"
            )
        if self.n_rows < 2 or self.n_cols < 2:
            raise RsvError(
                f"probe image of {self.n_rows} x {self.n_cols} pixels is too small: "
                f"check depth_m, width_m and the pixel spacings"
            )
        if self.n_rows * self.n_cols > 16_000_000:
            raise RsvError(
                f"probe image of {self.n_rows} x {self.n_cols} pixels is too large: "
                f"use coarser axial_spacing_m / lateral_spacing_m"
            )

    # Image grid ---------------------------------------------------------------------------
    @property
    def n_rows(self) -> int:
        """Image rows (depth)."""
        return max(1, math.ceil(self.depth_m / self.axial_spacing_m - 1e-9))

    @property
    def n_cols(self) -> int:
        """Image columns (lateral)."""
        return max(1, math.ceil(self.width_m / self.lateral_spacing_m - 1e-9))

    @property
    def dz(self) -> float:
        """Actual axial pixel size (m): depth_m / n_rows (at most axial_spacing_m)."""
        return self.depth_m / self.n_rows

    @property
    def dy(self) -> float:
        """Actual lateral pixel size (m): width_m / n_cols (at most lateral_spacing_m)."""
        return self.width_m / self.n_cols

    @property
    def shape(self) -> tuple[int, int]:
        """Image shape (rows, cols)."""
        return (self.n_rows, self.n_cols)

    @property
    def element_pitch_m(self) -> float:
        return self.width_m / self.n_elements

    # Point spread function ------------------------------------------------------------------
    @property
    def wavelength_m(self) -> float:
        return self.speed_of_sound_m_s / self.frequency_hz

    @property
    def axial_fwhm_theory_m(self) -> float:
        """Axial resolution c / (2 B) with B the absolute bandwidth (the textbook figure)."""
        return self.speed_of_sound_m_s / (2.0 * self.bandwidth_fraction * self.frequency_hz)

    @property
    def lateral_fwhm_theory_m(self) -> float:
        """Lateral resolution wavelength * F-number (the textbook figure)."""
        return self.wavelength_m * self.f_number

    @property
    def axial_sigma_m(self) -> float:
        """Std of the Gaussian pulse-echo envelope along depth (m).

        A Gaussian pulse whose spectrum has -6 dB full width B has spectral std
        sigma_f = B / 2.355, time-envelope std 1 / (2 pi sigma_f) and, round trip, depth std
        c sigma_t / 2. Its envelope FWHM is 0.88 c / (2 B).
        """
        sigma_f = self.bandwidth_fraction * self.frequency_hz / FWHM_PER_SIGMA
        return self.speed_of_sound_m_s / (2.0 * 2.0 * math.pi * sigma_f)

    @property
    def lateral_sigma_m(self) -> float:
        """Std of the Gaussian approximation of the focused pulse-echo beam (FWHM = lambda F#)."""
        return self.lateral_fwhm_theory_m / FWHM_PER_SIGMA

    @property
    def elevation_sigma_m(self) -> float:
        return self.elevation_fwhm_m / FWHM_PER_SIGMA


def pixel_points_P(config: ProbeConfig) -> np.ndarray:
    """Pixel centres in the probe frame P for the undeformed image (no compression).

    Returns:
        (rows, cols, 3) float64 array of [x=0, y, z] in metres.
    """
    rows, cols = config.shape
    y = -0.5 * config.width_m + (np.arange(cols) + 0.5) * config.dy
    z = (np.arange(rows) + 0.5) * config.dz
    points = np.zeros((rows, cols, 3))
    points[..., 1] = y[None, :]
    points[..., 2] = z[:, None]
    return points


def column_lateral_m(config: ProbeConfig) -> np.ndarray:
    """Lateral P y (m) of each column centre, shape (cols,)."""
    return -0.5 * config.width_m + (np.arange(config.n_cols) + 0.5) * config.dy


def column_elements(config: ProbeConfig) -> np.ndarray:
    """Index of the element that covers each column centre, shape (cols,) int."""
    y = column_lateral_m(config)
    e = np.floor((y + 0.5 * config.width_m) / config.element_pitch_m).astype(int)
    return np.clip(e, 0, config.n_elements - 1)


def compression_parameters(config: ProbeConfig) -> np.ndarray:
    """The compression model's (D_c, T, widening 0 or 1) as the kernels take them, float64 (3,)."""
    return np.array(
        [
            config.compression_depth_m,
            config.compression_transition_m,
            1.0 if config.compression_widening else 0.0,
        ]
    )


def undeformed_coordinates(
    z_m: np.ndarray, indentation_m: np.ndarray, config: ProbeConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Compression model (module docstring): where the tissue imaged at depth z came from.

    Args:
        z_m: image depth below the face (m), any shape broadcastable with ``indentation_m``.
        indentation_m: face depth below the undeformed skin along the beam (m), clipped to
            [0, 0.9 compression_depth_m].
        config: the probe (its compression_* fields).

    Returns:
        (offset, r): ``offset`` = t(z) - d, the signed depth along the beam from the face of the
        undeformed point (m); ``r``, its lateral position over the imaged one (1 below the
        compressed layers or without widening). The undeformed point is
        ``face centre + r * (y * lateral) + offset * beam`` for a pixel at lateral y.
    """
    z = np.asarray(z_m, dtype=float)
    dc = config.compression_depth_m
    dt = config.compression_transition_m
    d = np.clip(np.asarray(indentation_m, dtype=float), 0.0, 0.9 * dc)
    z, d = np.broadcast_arrays(z, d)
    lam = 1.0 - d / (dc + 0.5 * dt)
    z1 = lam * dc
    w = np.maximum(z - z1, 0.0)
    a = (1.0 - lam) / (2.0 * dt) if dt > 0.0 else np.zeros_like(lam)
    u = 2.0 * w / (lam + np.sqrt(lam * lam + 4.0 * a * w))  # a u^2 + lam u = w, stable root
    top = z < z1
    ramp = ~top & (z < dc + dt - d)
    t = np.where(top, z / lam, np.where(ramp, dc + u, z + d))
    r = np.where(top, lam, np.where(ramp, lam + (1.0 - lam) * u / max(dt, 1e-300), 1.0))
    if not config.compression_widening:
        r = np.ones_like(r)
    return t - d, r


def check_pose(X_NP: np.ndarray) -> np.ndarray:
    """Validate a 4x4 homogeneous pose; return it as float64. Raise RsvError for bad input."""
    X = np.asarray(X_NP, dtype=float)
    if X.shape != (4, 4):
        raise RsvError(f"probe pose X_NP must be a 4x4 matrix, got shape {X.shape}")
    if not np.all(np.isfinite(X)):
        raise RsvError("probe pose X_NP contains NaN or infinite values: pass a finite pose")
    R = X[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise RsvError("probe pose X_NP rotation is not a proper rotation matrix")
    return X


def check_indentation(indentation_m: np.ndarray | None, config: ProbeConfig) -> np.ndarray:
    """Validate per-column indentation (m); None means zero. Negative values are clipped to 0."""
    if indentation_m is None:
        return np.zeros(config.n_cols)
    d = np.asarray(indentation_m, dtype=float)
    if d.shape != (config.n_cols,):
        raise RsvError(
            f"indentation_m must have one value per image column ({config.n_cols}), "
            f"got shape {d.shape}"
        )
    if not np.all(np.isfinite(d)):
        raise RsvError("indentation_m contains NaN or infinite values")
    return np.clip(d, 0.0, 0.9 * config.compression_depth_m)


def pixels_to_N(
    X_NP: np.ndarray,
    rows: np.ndarray,
    cols: np.ndarray,
    config: ProbeConfig,
    indentation_m: np.ndarray | None = None,
    elevation_m: np.ndarray | float = 0.0,
) -> np.ndarray:
    """Map (fractional) pixel coordinates, plus elevational offsets, to undeformed points in N.

    Uses the compression model of this module (no speed-of-sound correction).

    Args:
        X_NP: (4, 4) pose of the probe frame P in the phantom frame N (m).
        rows, cols: pixel coordinates (v, u), broadcastable; integer values are pixel centres.
        config: the probe.
        indentation_m: (cols,) indentation per column, or None for none.
        elevation_m: offset along P x (m), broadcastable with rows and cols.

    Returns:
        (..., 3) float64 points in N (m).
    """
    X = check_pose(X_NP)
    d_col = check_indentation(indentation_m, config)
    rows, cols, elev = np.broadcast_arrays(
        np.asarray(rows, dtype=float), np.asarray(cols, dtype=float), np.asarray(elevation_m)
    )
    src = np.empty((rows.size, 2))
    _kernels.pixel_sources(
        d_col,
        compression_parameters(config),
        config.dz,
        np.ascontiguousarray(rows, dtype=float).ravel(),
        np.ascontiguousarray(cols, dtype=float).ravel(),
        src,
    )
    y = -0.5 * config.width_m + (src[:, 0].reshape(rows.shape) + 0.5) * config.dy
    offset = src[:, 1].reshape(rows.shape)
    p_P = np.stack([elev.astype(float), y, offset], axis=-1)
    return p_P @ X[:3, :3].T + X[:3, 3]


def pixel_points_N(
    X_NP: np.ndarray,
    config: ProbeConfig,
    indentation_m: np.ndarray | None = None,
    elevation_m: float = 0.0,
) -> np.ndarray:
    """Undeformed points in N of all pixel centres, shape (rows, cols, 3) (m)."""
    rows, cols = config.shape
    return pixels_to_N(
        X_NP,
        np.arange(rows)[:, None],
        np.arange(cols)[None, :],
        config,
        indentation_m,
        elevation_m,
    )


def probe_config_from_overrides(overrides: dict | None = None) -> ProbeConfig:
    """A ProbeConfig with some fields overridden by name (as a scenario's ``ultrasound.probe``).

    Raises:
        RsvError: an unknown field name, or a value that ProbeConfig rejects.
    """
    from dataclasses import fields

    overrides = dict(overrides or {})
    known = {f.name: f for f in fields(ProbeConfig)}
    kwargs = {}
    for name, value in overrides.items():
        f = known.get(name)
        if f is None or name == "scatterer_cell_m":
            raise RsvError(
                f"ultrasound.probe.{name} is not a scalar ProbeConfig field; use one of "
                f"{sorted(n for n in known if n != 'scatterer_cell_m')}"
            )
        if f.type in ("int", int):
            if float(value) != int(value):
                raise RsvError(f"ultrasound.probe.{name} must be an integer, got {value}")
            value = int(value)
        elif f.type in ("bool", bool):
            value = bool(value)
        else:
            value = float(value)
        kwargs[name] = value
    return ProbeConfig(**kwargs)
