"""Contact-aware B-mode image formation (convolution model) on plain arrays.

One frame, :func:`synthesize_frame`:

1. Geometry. Each column is a beam from its face point along P z. Tissue under an indenting face is
   compressed (model in :mod:`rsv_drake.imaging.probe`), so labels and speckle are looked up at
   undeformed, tissue-fixed points in N; the image starts at the skin and skips nothing.
2. Labels. The caller's ``label_sampler`` gives the tissue id at those points. With
   ``model_speed_of_sound`` the physical depth of image row r advances by dz * c / c0 of the
   tissue there (c / c0 clipped to [0.9, 1.1]; faster media are shadowed anyway), so slow fat
   looks thicker, as on a scanner that assumes c0.
3. Scatterers. A zero-mean complex scatterer field (independent parts, unit variance, value from
   a hash of the cell and seed) lives on a lattice fixed in N (``scatterer_cell_m``), so speckle
   is identical for the same seed and pose and moves with the tissue. The lattice is coarse along
   the N axis nearest the elevation direction; each pixel integrates the slice profile exactly
   over the coarse cells its elevational line crosses (the weights change continuously with the
   pose, so frame correlation falls smoothly with elevational shift). Summed over cells and the
   PSF the field is circular Gaussian, so the envelope is Rayleigh. A tissue's scatterer density
   sets the fraction of occupied cells (few scatterers per resolution cell give sub-Rayleigh
   speckle); backscatter scales the amplitude.
4. Specular echoes at impedance changes along the beam (amplitude R = (Z2 - Z1) / (Z2 + Z1)
   relative to ``specular_db``, times exp(-tilt^2 / (2 w^2)) with the interface tilt from the
   beam's normal estimated from the labels of neighbouring columns and w = ``specular_width_deg``,
   so vessel and trachea side walls stay dark as on a scanner) and transmission loss 1 - R^2 per
   interface, so air (trachea) gives a bright line and then total shadow; two-way attenuation
   (dB/cm/MHz of each tissue along the path) compensated by TGC.
5. Coupling. Each element's coupling in [0, 1] (from the contact pressure) is mapped to columns,
   smoothed over ``coupling_transition_m`` and squared (transmit and receive): uncoupled columns
   carry only the noise floor.
6. In-plane PSF (separable, :mod:`rsv_drake.imaging.psf`) applied to the complex field with
   OpenCV, receiver noise, envelope, log compression with gain and dynamic range.

Scope and limits: no refraction, no reverberation, no depth-dependent slice thickness. Each
crossed coarse cell is looked up in the fine axes at one point, so for a probe turned far (up to
45 degrees) from the lattice axes, speckle decorrelates faster than physical under elevational
motion (still smoothly); crossing 45 degrees re-assigns the lattice axes (new speckle).
"""

from __future__ import annotations

import math
import threading
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from rsv_drake.errors import RsvError
from rsv_drake.imaging import _kernels
from rsv_drake.imaging.probe import (
    ProbeConfig,
    check_indentation,
    check_pose,
    column_elements,
    compression_parameters,
)
from rsv_drake.imaging.psf import axial_kernel, elevation_half_length, lateral_kernel
from rsv_drake.imaging.tissue import TissueAcoustics

LabelSampler = Callable[[np.ndarray], np.ndarray]

_NOISE_PAD = 64
_C_RATIO_RANGE = (0.9, 1.1)


@dataclass(frozen=True)
class Frame:
    """One synthesized B-mode frame; arrays have shape (rows, cols) = (depth, lateral)."""

    image: np.ndarray  # uint8 B-mode image
    labels: np.ndarray  # uint8 tissue id imaged at each pixel centre (after compression)
    envelope: np.ndarray | None  # float32 envelope before log compression (0 dB = speckle rms)
    column_gain: np.ndarray  # float64 (cols,) two-way coupling amplitude of each column


@lru_cache(maxsize=8)
def _noise_bank(seed: int, n_cols: int, n_rows: int) -> np.ndarray:
    """Unit-variance complex noise, beam-major with padding for per-pose offsets."""
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 0x0015E])
    shape = (n_cols + _NOISE_PAD, n_rows + _NOISE_PAD, 2)
    return rng.normal(0.0, math.sqrt(0.5), size=shape).astype(np.float32)


def _seed_hash(seed: int) -> np.uint64:
    h = (int(seed) * 0x9E3779B97F4A7C15 + 0x632BE59BD9B4E019) & 0xFFFFFFFFFFFFFFFF
    h ^= h >> 29
    return np.uint64(h)


@dataclass(frozen=True)
class _Lattice:
    """The scatterer lattice seen from one probe orientation (see :func:`_lattice`)."""

    perm: np.ndarray  # N axes ordered (coarse, lateral-fine, axial-fine)
    inv_cell: np.ndarray  # 1 / cell size along those axes (1/m)
    rates: np.ndarray  # cells per metre along the elevation direction, per lattice axis
    n_cells: int  # coarse cells an elevational line can cross
    norm: float  # makes the elevation-integrated field unit variance
    seed_mix: np.uint64  # distinct speckle for each lattice orientation


_AXIS_SEED = (np.uint64(0), np.uint64(0xA24BAED4963EE407), np.uint64(0x9FB21C651E98DF25))


def _lattice(config: ProbeConfig, elev: np.ndarray, beam: np.ndarray, half_len: float) -> _Lattice:
    """Assign the cell sizes to N's axes for this orientation and set up the elevational line.

    The coarse (elevational) size goes to the N axis most aligned with the elevation direction,
    the axial size to the remaining axis most aligned with the beam, the lateral size to the
    last: the lattice is fixed in N (speckle moves with the tissue, rolls about the elevation
    axis keep it), and only an orientation change across 45 degrees re-assigns the axes.
    """
    e = np.abs(elev)
    coarse = int(np.argmax(e))
    rest = [a for a in range(3) if a != coarse]
    axial = rest[int(np.argmax(np.abs(beam[rest])))]
    lateral = rest[0] if rest[1] == axial else rest[1]
    perm = np.array([coarse, lateral, axial], dtype=np.int64)
    h_elev, h_lat, h_ax = config.scatterer_cell_m
    inv_cell = 1.0 / np.array([h_elev, h_lat, h_ax])
    rates = elev[perm] * inv_cell
    span = half_len * abs(rates[0])
    n_cells = int(math.ceil(2.0 * span)) + 1
    # Sum of squared cell weights ~ (line length per cell) * integral of the profile squared.
    norm = 1.0 / math.sqrt(256.0 / 315.0 * half_len / abs(rates[0]))
    return _Lattice(perm, inv_cell, rates, n_cells, norm, _AXIS_SEED[coarse])


_THREAD = threading.local()


def _workspace(rows: int, cols: int, rows1: int) -> dict[str, np.ndarray]:
    """Per-thread scratch arrays, reused across frames (fresh large arrays cost page faults)."""
    key = (rows, cols, rows1)
    work = getattr(_THREAD, "work", None)
    if work is None or work["key"] != key:
        work = {
            "key": key,
            "points": np.empty((cols, rows1, 3)),
            "labels1": np.empty((cols, rows1), dtype=np.uint8),
            "src": np.empty((cols, rows1, 3)),
            "iq": np.empty((cols, rows, 2), dtype=np.float32),
            "iq_psf": np.empty((cols, rows, 2), dtype=np.float32),
            "labels": np.empty((cols, rows), dtype=np.uint8),
            "env": np.empty((cols, rows), dtype=np.float32),
            "intensity": np.empty((cols, rows), dtype=np.float32),
            "image": np.empty((cols, rows), dtype=np.uint8),
        }
        _THREAD.work = work
    return work


@dataclass(frozen=True)
class _Prepared:
    """Per-(config, acoustics) constants of the frame loop."""

    c_ratio: np.ndarray
    amp: np.ndarray
    q16: np.ndarray
    att_step: np.ndarray
    impedance: np.ndarray
    tgc_step: float
    specular_amp: float
    half_len: float
    kernel_axial: np.ndarray
    kernel_lateral: np.ndarray
    rows1: int
    elements: np.ndarray
    transition_sigma_px: float
    noise_amp: float
    slope_cols: int
    inv_spec_width2: float


_PREPARED: dict[tuple[int, int], tuple[ProbeConfig, TissueAcoustics, _Prepared]] = {}


def _prepare(config: ProbeConfig, acoustics: TissueAcoustics) -> _Prepared:
    key = (id(config), id(acoustics))
    hit = _PREPARED.get(key)
    if hit is not None and hit[0] is config and hit[1] is acoustics:
        return hit[2]
    f_mhz = config.frequency_hz * 1e-6
    dz_cm = config.dz * 100.0
    if config.model_speed_of_sound:
        c_ratio = np.clip(acoustics.speed_of_sound_m_s / config.speed_of_sound_m_s, *_C_RATIO_RANGE)
    else:
        c_ratio = np.ones(acoustics.n_ids)
    cell_mm3 = float(np.prod(config.scatterer_cell_m)) * 1e9
    occupancy = np.clip(acoustics.scatterer_density_per_mm3 * cell_mm3, 0.0, 1.0)
    amp = np.where(
        occupancy > 0, acoustics.backscatter_amplitude / np.sqrt(np.maximum(occupancy, 1e-12)), 0.0
    )
    q16 = np.round(occupancy * (1 << 16)).astype(np.uint64)
    loss_db = 2.0 * acoustics.attenuation_db_cm_mhz * f_mhz * dz_cm * c_ratio
    rows1 = int(math.ceil(config.n_rows * _C_RATIO_RANGE[1])) + 2
    prepared = _Prepared(
        c_ratio=c_ratio.astype(float),
        amp=amp.astype(float),
        q16=q16,
        att_step=10.0 ** (-loss_db / 20.0),
        impedance=acoustics.impedance_mrayl.astype(float),
        tgc_step=10.0 ** (2.0 * config.tgc_db_cm_mhz * f_mhz * dz_cm / 20.0),
        specular_amp=10.0 ** (config.specular_db / 20.0),
        half_len=elevation_half_length(config),
        kernel_axial=axial_kernel(config),
        kernel_lateral=lateral_kernel(config),
        rows1=rows1,
        elements=column_elements(config),
        transition_sigma_px=config.coupling_transition_m / 2.3548 / config.dy,
        noise_amp=10.0 ** (config.noise_floor_db / 20.0),
        slope_cols=max(1, round(0.5e-3 / config.dy)),
        inv_spec_width2=1.0 / math.radians(config.specular_width_deg) ** 2,
    )
    if len(_PREPARED) > 16:
        _PREPARED.clear()
    _PREPARED[key] = (config, acoustics, prepared)
    return prepared


def column_gain(coupling: np.ndarray, config: ProbeConfig) -> np.ndarray:
    """Two-way coupling amplitude per column from per-element coupling in [0, 1].

    Each column takes the coupling of the element under it; the profile is smoothed with a
    Gaussian of FWHM ``coupling_transition_m`` (a short transition) and squared.
    """
    cpl = np.asarray(coupling, dtype=float)
    if cpl.shape != (config.n_elements,):
        raise RsvError(
            f"coupling must have one value per element ({config.n_elements}), got shape {cpl.shape}"
        )
    if not np.all(np.isfinite(cpl)):
        raise RsvError("coupling contains NaN or infinite values")
    cols = np.clip(cpl, 0.0, 1.0)[column_elements(config)]
    sigma = config.coupling_transition_m / 2.3548 / config.dy
    if sigma > 0.3:
        half = max(1, math.ceil(3 * sigma))
        x = np.arange(-half, half + 1)
        k = np.exp(-0.5 * (x / sigma) ** 2)
        k /= k.sum()
        padded = np.pad(cols, half, mode="edge")
        cols = np.convolve(padded, k, mode="valid")
    return cols * cols


def check_columns(columns, cols: int) -> np.ndarray:
    """``columns`` as a (cols,) bool array of wanted image columns, or RsvError."""
    wanted = np.asarray(columns)
    if wanted.shape != (cols,) or wanted.dtype != bool:
        raise RsvError(
            f"columns must be a bool array with one value per image column ({cols}), got "
            f"{wanted.dtype} {wanted.shape}"
        )
    return wanted


def _dilate_columns(wanted: np.ndarray, halo: int) -> np.ndarray:
    """``wanted`` grown by ``halo`` columns on each side (bool, same shape)."""
    if wanted.all() or halo <= 0:
        return wanted.copy()
    idx = np.flatnonzero(wanted)
    out = np.zeros_like(wanted)
    for k in range(-halo, halo + 1):
        j = idx + k
        out[j[(j >= 0) & (j < len(wanted))]] = True
    return out


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Half-open index ranges [a, b) of the True runs of a 1-D bool array."""
    edges = np.diff(np.concatenate([[0], mask.view(np.int8), [0]]))
    starts, ends = np.flatnonzero(edges == 1).tolist(), np.flatnonzero(edges == -1).tolist()
    return list(zip(starts, ends, strict=True))


def synthesize_frame(
    X_NP: np.ndarray,
    label_sampler: LabelSampler,
    coupling: np.ndarray,
    indentation_m: np.ndarray | None,
    config: ProbeConfig,
    acoustics: TissueAcoustics,
    seed: int,
    columns: np.ndarray | None = None,
    envelope: bool = True,
) -> Frame:
    """Synthesize one B-mode frame.

    Args:
        X_NP: (4, 4) pose of the probe frame P in the phantom frame N (m).
        label_sampler: maps (..., 3) float64 points in N (m) to uint8 tissue ids of the same
            leading shape (0 = outside). A sampler with a ``sample_beams`` method (as
            :class:`rsv_drake.imaging.sampling.VolumeLabelSampler`) is used through that fast
            path instead, with identical labels.
        coupling: (n_elements,) acoustic coupling of each element in [0, 1].
        indentation_m: (cols,) face depth below the undeformed skin per column (m), or None.
        config: the probe and scanner settings.
        acoustics: tissue properties per label.
        seed: scatterer-field seed; the same seed and pose give the identical frame.
        columns: optional (cols,) bool, the image columns wanted (None: all). Only these columns
            of ``image`` and ``envelope`` are computed, with the values a full frame has there
            (bit for bit: the scatterer field, PSF and noise of a pixel do not depend on the
            others beyond the lateral PSF half-width, which is computed too); the other columns
            are 0. ``labels`` and ``column_gain`` are always whole. For consumers that read part
            of the image (the shadow detector's margin strips): the diffuse echo, most of a
            frame's cost, is computed only where it is needed.
        envelope: False leaves ``Frame.envelope`` None (a consumer of the image and the labels
            only, as the live synthesizer, skips its copy); the image is the same.

    Returns:
        A :class:`Frame`.
    """
    X = check_pose(X_NP)
    d_col = check_indentation(indentation_m, config)
    gain_col = column_gain(coupling, config)
    prep = _prepare(config, acoustics)
    rows, cols = config.shape
    wanted = np.ones(cols, dtype=bool) if columns is None else check_columns(columns, cols)
    halo = len(prep.kernel_lateral) // 2
    field = _dilate_columns(wanted, halo)
    R = X[:3, :3]
    beam = np.ascontiguousarray(R[:, 2])
    lattice = _lattice(config, R[:, 0], R[:, 2], prep.half_len)
    y = -0.5 * config.width_m + (np.arange(cols) + 0.5) * config.dy
    face = X[:3, 3][None, :] + y[:, None] * R[:, 1][None, :]

    work = _workspace(rows, cols, prep.rows1)
    comp = compression_parameters(config)
    src = work["src"]
    _kernels.source_columns(d_col, config.dz, prep.rows1, comp, src)
    fast = getattr(label_sampler, "sample_beams", None)
    if fast is not None:
        labels1 = work["labels1"]
        fast(face, beam, d_col, config.dz, prep.rows1, comp, labels1, src)
    else:
        points = work["points"]
        _kernels.label_points(face, beam, d_col, config.dz, prep.rows1, comp, points)
        labels1 = np.asarray(label_sampler(points))
        if labels1.shape != (cols, prep.rows1):
            raise RsvError(
                f"label_sampler returned shape {labels1.shape} for points of shape "
                f"{points.shape}: it must return one label per point"
            )
        labels1 = np.ascontiguousarray(labels1, dtype=np.uint8)
    if int(labels1.max()) >= acoustics.n_ids:
        raise RsvError(
            f"label_sampler returned tissue id {int(labels1.max())}, unknown to "
            f"rsv_drake.phantom.labels (ids 0..{acoustics.n_ids - 1})"
        )

    iq = work["iq"]
    labels_beam = work["labels"]
    _kernels.reflectivity(
        labels1,
        face,
        beam,
        d_col,
        config.dz,
        rows,
        comp,
        src,
        prep.c_ratio,
        prep.amp,
        prep.q16,
        prep.att_step,
        prep.impedance,
        config.lens_impedance_mrayl,
        prep.tgc_step,
        prep.specular_amp,
        gain_col,
        lattice.perm,
        lattice.inv_cell,
        prep.half_len,
        lattice.rates,
        lattice.n_cells,
        lattice.norm,
        _seed_hash(seed) ^ lattice.seed_mix,
        config.dy,
        prep.slope_cols,
        prep.inv_spec_width2,
        field.view(np.uint8),
        iq,
        labels_beam,
    )
    # Beam-major array: OpenCV's x axis is depth, its y axis is lateral. Each run of computed
    # columns is filtered alone: its wanted columns lie a PSF half-width inside it (or at the
    # image edge), so the border rule at a run's inner edge never reaches them.
    iq_psf = work["iq_psf"]
    for a, b in _runs(field):
        cv2.sepFilter2D(
            iq[a:b],
            -1,
            prep.kernel_axial,
            prep.kernel_lateral,
            dst=iq_psf[a:b],
            borderType=cv2.BORDER_REFLECT_101,
        )
    noise = _noise_bank(seed, cols, rows)
    pose_hash = zlib.crc32(X.tobytes()) ^ (int(seed) & 0xFFFFFFFF)
    off_c = int(pose_hash % _NOISE_PAD)
    off_r = int((pose_hash // _NOISE_PAD) % _NOISE_PAD)
    env_beam = work["env"]
    inten = work["intensity"]
    image_beam = work["image"]
    if not wanted.all():
        env_beam[:] = 0.0
        image_beam[:] = 0
    for a, b in _runs(wanted):
        _kernels.envelope(
            iq_psf[a:b], noise, off_c + a, off_r, prep.noise_amp, env_beam[a:b], inten[a:b]
        )
        _kernels.log_compress(
            inten[a:b].view(np.int32), config.gain_db, config.dynamic_range_db, image_beam[a:b]
        )
    return Frame(
        image=cv2.transpose(image_beam),
        labels=cv2.transpose(labels_beam),
        envelope=cv2.transpose(env_beam) if envelope else None,
        column_gain=gain_col,
    )
