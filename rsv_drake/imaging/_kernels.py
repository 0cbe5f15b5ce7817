"""Compiled per-pixel loops of the B-mode synthesizer (numba, single-threaded, deterministic).

Internal arrays are beam-major, shape (cols, rows): one contiguous beam per column, so the
sequential depth recurrences (attenuation, transmission, speed-of-sound depth mapping) run along
memory. The public API in :mod:`rsv_drake.imaging.bmode` returns (rows, cols) images.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_MIX1 = np.uint64(0xBF58476D1CE4E5B9)
_KX = np.uint64(0x9E3779B97F4A7C15)
_KY = np.uint64(0xC2B2AE3D27D4EB4F)
_KZ = np.uint64(0x165667B19E3779F9)
_S29 = np.uint64(29)
_TWO_THIRDS_NEG = -2.0 / 3.0
_S8 = np.uint64(8)
_S16 = np.uint64(16)
_S24 = np.uint64(24)
_S32 = np.uint64(32)
_S40 = np.uint64(40)
_S48 = np.uint64(48)
_M8 = np.uint64(0xFF)
_CELL_OFFSET = float(1 << 30)  # keeps cell coordinates positive so truncation is floor
# Each part is a centred sum of three 8-bit uniforms (variance 3 (256^2 - 1) / 12), scaled to 1/2.
_UNIFORM_SCALE = math.sqrt(0.5 / (3.0 * (256.0**2 - 1.0) / 12.0))


@njit(cache=True, nogil=True)
def _field_block(c0, c1, c2, q, half_len, rate0, rate1, rate2, n_cells, seed, acc_re, acc_im):
    """Elevation-integrated scatterer field of n samples (vectorisable: no branches, no gathers).

    The scatterer lattice has one coarse axis (most aligned with the elevation direction) and two
    fine axes; c0, c1, c2 are a sample's lattice coordinates in cells (offset positive). The
    elevational line p + x e, |x| <= half_len, crosses at most ``n_cells`` coarse cells; each
    crossed cell contributes its scatterer times the integral of the slice profile (biweight
    (1 - (x / half_len)^2)^2) over the part of the line inside it, looked up in the fine axes at
    that part's midpoint. Moving the probe changes these weights continuously, so frame
    correlation falls smoothly with elevational shift. ``rate*`` are cells per metre along e.

    A cell's key (odd-constant products of its indices, xor the seed, which must be well mixed)
    goes through one multiply-xorshift round. The cell holds a scatterer when the top 16 bits
    fall below q (occupancy * 2**16); its real and imaginary parts are each a centred sum of three
    8-bit uniforms from the other bits (zero mean, unit complex variance after _UNIFORM_SCALE).
    """
    n = c0.shape[0]
    v_prev = np.empty(n)  # profile coordinate and its integral at the last cell boundary
    f_prev = np.empty(n)
    for i in range(n):
        acc_re[i] = 0.0
        acc_im[i] = 0.0
        v_prev[i] = -1.0
        f_prev[i] = -8.0 / 15.0  # integral of the biweight from 0 to -1 (in units of half_len)
    abs_rate = abs(rate0)
    scale_v = 1.0 / (abs_rate * half_len)  # cells -> profile coordinate v = x / half_len
    sign_len = half_len if rate0 >= 0.0 else -half_len
    span = half_len * abs_rate
    for k in range(n_cells):
        for i in range(n):
            x0 = c0[i]
            j = np.int64(x0 - span) + k
            # Upper boundary of cell j along the line, clipped to the profile.
            v = min(max((np.float64(j) + 1.0 - x0) * scale_v, -1.0), 1.0)
            v2 = v * v
            f = v * (1.0 + v2 * (_TWO_THIRDS_NEG + v2 * 0.2))
            weight = (f - f_prev[i]) * half_len
            xm = 0.5 * (v + v_prev[i]) * sign_len
            v_prev[i] = v
            f_prev[i] = f
            iy = np.int64(c1[i] + rate1 * xm)
            iz = np.int64(c2[i] + rate2 * xm)
            h = (np.uint64(j) * _KX) ^ (np.uint64(iy) * _KY) ^ (np.uint64(iz) * _KZ) ^ seed
            h = (h ^ (h >> _S32)) * _MIX1
            h = h ^ (h >> _S29)
            a = (
                np.float64(h & _M8)
                + np.float64((h >> _S8) & _M8)
                + np.float64((h >> _S16) & _M8)
                - 382.5
            )
            b = (
                np.float64((h >> _S24) & _M8)
                + np.float64((h >> _S32) & _M8)
                + np.float64((h >> _S40) & _M8)
                - 382.5
            )
            occ = weight if (h >> _S48) < q[i] else 0.0
            acc_re[i] += occ * a
            acc_im[i] += occ * b


@njit(cache=True, nogil=True)
def sample_field(points, perm, inv_cell, half_len, rates, n_cells, norm, seed, q16):
    """Elevation-integrated complex scatterer field (unit variance) at (n, 3) points in N (m).

    ``perm`` orders N's axes as (coarse, fine 1, fine 2) and ``inv_cell`` holds their inverse
    cell sizes (see bmode._lattice). Returns (n, 2) float64 (re, im): the field the frame loop
    uses, for tests and tools.
    """
    n = points.shape[0]
    c0 = np.empty(n)
    c1 = np.empty(n)
    c2 = np.empty(n)
    q = np.full(n, q16)
    for i in range(n):
        c0[i] = points[i, perm[0]] * inv_cell[0] + _CELL_OFFSET
        c1[i] = points[i, perm[1]] * inv_cell[1] + _CELL_OFFSET
        c2[i] = points[i, perm[2]] * inv_cell[2] + _CELL_OFFSET
    re = np.empty(n)
    im = np.empty(n)
    _field_block(c0, c1, c2, q, half_len, rates[0], rates[1], rates[2], n_cells, seed, re, im)
    out = np.empty((n, 2))
    for i in range(n):
        out[i, 0] = re[i] * _UNIFORM_SCALE * norm
        out[i, 1] = im[i] * _UNIFORM_SCALE * norm
    return out


@njit(cache=True, nogil=True)
def undeformed_at(z, d, comp):
    """Compression model of :mod:`rsv_drake.imaging.probe` at image depth z of a column pressed d.

    ``comp`` is (D_c, T, widening) as :func:`rsv_drake.imaging.probe.compression_parameters`.
    Returns (offset, r): the undeformed point's signed depth along the beam from the face, and
    the axial squeeze r there (1 below the compressed layers).
    """
    dc = comp[0]
    dt = comp[1]
    if d <= 0.0:
        return z, 1.0
    lam = 1.0 - d / (dc + 0.5 * dt)
    z1 = lam * dc
    if z < z1:
        return z / lam - d, lam
    if z < dc + dt - d:
        w = z - z1
        a = (1.0 - lam) / (2.0 * dt)
        u = 2.0 * w / (lam + math.sqrt(lam * lam + 4.0 * a * w))  # a u^2 + lam u = w
        return dc + u - d, lam + (1.0 - lam) * u / dt
    return z, 1.0


@njit(cache=True, nogil=True)
def interp_columns(values, j):
    """``values`` (one per column) linearly interpolated at fractional column j (clamped)."""
    n = values.shape[0]
    j0 = min(max(int(math.floor(j)), 0), n - 2)
    f = min(max(j - j0, 0.0), 1.0)
    return values[j0] * (1.0 - f) + values[j0 + 1] * f


@njit(cache=True, nogil=True)
def source_columns(indentation, dz, n_rows, comp, out):
    """The compression model's lateral map: (cols, rows) material columns of the image pixels.

    At image depth z = (r + 1/2) dz, the tissue of material column y' (the face line and the
    undeformed tissue share the probe's lateral axis, in columns) is squeezed axially by its own
    r(z, d(y')) and so widened by 1 / r: its image column is the face centre plus the integral
    of 1 / r over the material columns between (the flow divides at the centre). Integrating
    along a row of constant image depth is what makes the map's Jacobian exactly 1 for any
    indentation across the face (a curved neck, a tilt): a row is a level curve of image depth,
    along which the lateral coordinate must advance by 1 / r per unit of material (the map's
    characteristics). ``out[c, r]`` holds the map's inverse: the material column imaged at
    column c; the offset along the beam from the face of the undeformed point (its depth below
    the skin there, by that column's squeeze, less that column's press); and the offset's rate
    per unit of image depth (1 / r), for depths between the rows.
    Without widening the material column is c. ``out``: (cols, rows, 3) float64.
    """
    n = indentation.shape[0]
    cc = 0.5 * (n - 1)
    hi = n // 2
    lo = (n - 1) // 2
    inv = np.empty(n)
    fwd = np.empty(n)
    widen = comp[2]
    deep = comp[0] + comp[1]  # no column is squeezed below this image depth
    # Above z_top every column is in its uniform top squeeze: the lateral map is the same on
    # all those rows and the offset linear in z (s = a z - b per image column), computed once.
    z_top = deep
    for c in range(n):
        d = indentation[c]
        if d > 0.0:
            z_top = min(z_top, (1.0 - d / (comp[0] + 0.5 * comp[1])) * comp[0])
    top_a = np.empty(n)
    top_b = np.empty(n)
    top_j = np.empty(n)
    top_ready = False
    for r in range(n_rows):
        z = (r + 0.5) * dz
        if widen != 0.0 and z < z_top and top_ready:
            for c in range(n):
                out[c, r, 0] = top_j[c]
                out[c, r, 1] = top_a[c] * z - top_b[c]
                out[c, r, 2] = top_a[c]
            continue
        if z >= deep:
            for c in range(n):
                out[c, r, 0] = c
                out[c, r, 1] = z
                out[c, r, 2] = 1.0
            continue
        if widen == 0.0:
            for c in range(n):
                s, k = undeformed_at(z, indentation[c], comp)
                out[c, r, 0] = c
                out[c, r, 1] = s
                out[c, r, 2] = 1.0 / k
            continue
        for c in range(n):
            k = undeformed_at(z, indentation[c], comp)[1]
            inv[c] = 1.0 / (1.0 + widen * (k - 1.0))
        if hi == lo:
            fwd[hi] = cc
        else:
            fwd[hi] = cc + 0.5 * inv[hi]
            fwd[lo] = cc - 0.5 * inv[lo]
        for c in range(hi + 1, n):
            fwd[c] = fwd[c - 1] + 0.5 * (inv[c - 1] + inv[c])
        for c in range(lo - 1, -1, -1):
            fwd[c] = fwd[c + 1] - 0.5 * (inv[c + 1] + inv[c])
        k0 = 0
        for c in range(n):  # fwd increases and, widened, spans at least the image
            while k0 < n - 2 and fwd[k0 + 1] < c:
                k0 += 1
            j = k0 + (c - fwd[k0]) / (fwd[k0 + 1] - fwd[k0])
            d0 = interp_columns(indentation, j)
            s, k = undeformed_at(z, d0, comp)
            out[c, r, 0] = j
            out[c, r, 1] = s
            out[c, r, 2] = 1.0 / k
            if z < z_top:
                top_j[c] = j
                top_a[c] = 1.0 / k
                top_b[c] = d0 if d0 > 0.0 else 0.0
        if z < z_top:
            top_ready = True


@njit(cache=True, nogil=True)
def label_points(face, beam, indentation, dz, n_rows, comp, out):
    """Undeformed N points of beam samples at physical depths (r + 1/2) dz, shape (cols, rows, 3).

    Compression model of :mod:`rsv_drake.imaging.probe` (:func:`source_columns`); ``face`` holds
    the evenly spaced face points of the columns.
    """
    n = face.shape[0]
    src = np.empty((n, n_rows, 3))
    source_columns(indentation, dz, n_rows, comp, src)
    ex = face[1, 0] - face[0, 0]
    ey = face[1, 1] - face[0, 1]
    ez = face[1, 2] - face[0, 2]
    for c in range(n):
        for r in range(n_rows):
            j = src[c, r, 0]
            s = src[c, r, 1]
            out[c, r, 0] = face[0, 0] + j * ex + s * beam[0]
            out[c, r, 1] = face[0, 1] + j * ey + s * beam[1]
            out[c, r, 2] = face[0, 2] + j * ez + s * beam[2]


@njit(cache=True, nogil=True)
def pixel_sources(indentation, comp, dz, rows, cols, out):
    """(material column, offset along the beam from the face) of pixels at fractional image rows
    and columns (flat arrays), as :func:`label_points` at their centres; out (n, 2)."""
    n = indentation.shape[0]
    n_rows = 1
    for p in range(rows.shape[0]):
        n_rows = max(n_rows, int(math.floor(rows[p] + 0.5)) + 2)
    src = np.empty((n, n_rows, 3))
    source_columns(indentation, dz, n_rows, comp, src)
    for p in range(rows.shape[0]):
        r0 = min(max(int(math.floor(rows[p] + 0.5)), 0), n_rows - 1)
        c0 = min(max(int(math.floor(cols[p])), 0), n - 2)
        f = cols[p] - c0
        dr = (rows[p] - r0) * dz
        for q in range(2):
            a = src[c0, r0, q] + (dr * src[c0, r0, 2] if q == 1 else 0.0)
            b = src[c0 + 1, r0, q] + (dr * src[c0 + 1, r0, 2] if q == 1 else 0.0)
            out[p, q] = a * (1.0 - f) + b * f


@njit(cache=True, nogil=True)
def lookup_labels(points, volume, origin, inv_spacing, out):
    """Nearest-voxel label of each point (0 outside the volume); the VolumeLabelSampler's."""
    nx, ny, nz = volume.shape
    for i in range(points.shape[0]):
        fx = (points[i, 0] - origin[0]) * inv_spacing[0] + 0.5
        fy = (points[i, 1] - origin[1]) * inv_spacing[1] + 0.5
        fz = (points[i, 2] - origin[2]) * inv_spacing[2] + 0.5
        if fx >= 0.0 and fy >= 0.0 and fz >= 0.0 and fx < nx and fy < ny and fz < nz:
            out[i] = volume[int(fx), int(fy), int(fz)]
        else:
            out[i] = 0


@njit(cache=True, nogil=True)
def lookup_beams(face, beam, indentation, dz, n_rows, comp, src, volume, origin, inv, out):
    """Fused label_points + lookup_labels: labels of beam samples without the points
    (``src``: :func:`source_columns` of the same beams).

    In this module with the compression model it calls, so numba's cache (which checks only the
    file of the cached function) recompiles it whenever the model changes.
    """
    nx, ny, nz = volume.shape
    n = face.shape[0]
    gx = (face[0, 0] - origin[0]) * inv[0] + 0.5
    gy = (face[0, 1] - origin[1]) * inv[1] + 0.5
    gz = (face[0, 2] - origin[2]) * inv[2] + 0.5
    ex = (face[1, 0] - face[0, 0]) * inv[0]
    ey = (face[1, 1] - face[0, 1]) * inv[1]
    ez = (face[1, 2] - face[0, 2]) * inv[2]
    bx = beam[0] * inv[0]
    by = beam[1] * inv[1]
    bz = beam[2] * inv[2]
    # Rows from r_deep on lie below every column's squeeze: material column c, offset z.
    r_deep = min(n_rows, max(0, int(math.ceil((comp[0] + comp[1]) / dz - 0.5))))
    for c in range(n):
        for r in range(r_deep):
            j = src[c, r, 0]
            s = src[c, r, 1]
            fx = gx + j * ex + s * bx
            fy = gy + j * ey + s * by
            fz = gz + j * ez + s * bz
            if fx >= 0.0 and fy >= 0.0 and fz >= 0.0 and fx < nx and fy < ny and fz < nz:
                out[c, r] = volume[int(fx), int(fy), int(fz)]
            else:
                out[c, r] = 0
        hx = gx + c * ex
        hy = gy + c * ey
        hz = gz + c * ez
        for r in range(r_deep, n_rows):
            s = (r + 0.5) * dz
            fx = hx + s * bx
            fy = hy + s * by
            fz = hz + s * bz
            if fx >= 0.0 and fy >= 0.0 and fz >= 0.0 and fx < nx and fy < ny and fz < nz:
                out[c, r] = volume[int(fx), int(fy), int(fz)]
            else:
                out[c, r] = 0


@njit(cache=True, nogil=True)
def _transition_row(labels1, c, i, above, below, window):
    """Row nearest to i in column c where the labels change from ``above`` to ``below``; -1."""
    rows1 = labels1.shape[1]
    for k in range(window + 1):
        for j in (i - k, i + k):
            if 1 <= j < rows1 and labels1[c, j] == below and labels1[c, j - 1] == above:
                return j
    return -1


@njit(cache=True, nogil=True)
def _interface_tilt(labels1, c, i, above, below, half, dz, dy):
    """Angle (rad) between an interface and the image's lateral axis at (column c, row i).

    The same label transition is searched in the columns c - half and c + half (one side at the
    image edges); the slope of the line through the matches gives the tilt. No match (a steep or
    ending interface) returns pi / 2.
    """
    n_cols = labels1.shape[0]
    window = 4 * half * max(1, int(dy / dz))  # slopes up to about 76 degrees
    c_lo = max(0, c - half)
    c_hi = min(n_cols - 1, c + half)
    j_lo = _transition_row(labels1, c_lo, i, above, below, window) if c_lo < c else i
    j_hi = _transition_row(labels1, c_hi, i, above, below, window) if c_hi > c else i
    if j_lo < 0 and j_hi < 0:
        return 0.5 * math.pi
    if j_lo < 0:
        j_lo = i
        c_lo = c
    if j_hi < 0:
        j_hi = i
        c_hi = c
    if c_hi == c_lo:
        return 0.5 * math.pi
    return math.atan(abs(j_hi - j_lo) * dz / ((c_hi - c_lo) * dy))


@njit(cache=True, nogil=True)
def reflectivity(
    labels1,
    face,
    beam,
    indentation,
    dz,
    n_rows,
    comp,
    src,
    c_ratio,
    amp,
    q16,
    att_step,
    impedance,
    lens_impedance,
    tgc_step,
    specular_amp,
    col_gain,
    perm,
    inv_cell,
    half_len,
    rates,
    n_cells,
    field_norm,
    seed,
    dy,
    slope_cols,
    inv_spec_width2,
    field_cols,
    out_iq,
    out_labels,
):
    """Complex echo reflectivity of every pixel before the in-plane PSF, beam-major.

    Per beam (column) walking down in image depth: the speed-of-sound depth mapping (physical depth
    advances by dz * c / c0 of the tissue there), the tissue label actually imaged at each pixel,
    the diffuse echo (elevation-integrated world-anchored scatterers times sqrt backscatter),
    specular echoes at impedance changes (amplitude R), the two-way attenuation and transmission
    losses (1 - R^2 per interface) accumulated so far, TGC and the coupling gain of the column.

    Args:
        labels1: (cols, rows1) uint8 labels at physical depths (r + 1/2) dz (see label_points).
        comp, src: the compression model's parameters and :func:`source_columns` over rows1.
        c_ratio, amp, att_step, impedance: per-label tables (c / c0 clipped, sqrt backscatter
            over sqrt occupancy, two-way amplitude factor per pixel step, impedance in MRayl);
            q16: per-label occupancy threshold out of 2**16 (uint64).
        tgc_step: TGC amplitude gain per pixel step; specular_amp: echo of |R| = 1.
        col_gain: (cols,) two-way coupling amplitude per column.
        dy: lateral pixel size (m); slope_cols: lateral half-baseline (columns) of the interface
            slope estimate; inv_spec_width2: 1 / (angular width of specular echoes in rad)^2.
        field_cols: (cols,) uint8, the columns whose echo is computed; in the others only
            ``out_labels`` is written (``out_iq`` is left as it was).
        out_iq: (cols, rows, 2) float32 written; out_labels: (cols, rows) uint8 written.
    """
    n_cols = face.shape[0]
    rows1 = labels1.shape[1]
    half_step = np.sqrt(att_step) * math.sqrt(tgc_step)
    inv_ratio = 1.0 / c_ratio
    t_edge = np.empty(rows1 + 1)
    a0, a1, a2 = perm[0], perm[1], perm[2]
    bx = np.empty(n_rows)
    by = np.empty(n_rows)
    bz = np.empty(n_rows)
    q = np.empty(n_rows, dtype=np.uint64)
    scale_px = np.empty(n_rows)
    spec_px = np.empty(n_rows)
    acc_re = np.empty(n_rows)
    acc_im = np.empty(n_rows)
    ex = face[1, 0] - face[0, 0]
    ey = face[1, 1] - face[0, 1]
    ez = face[1, 2] - face[0, 2]
    deep = comp[0] + comp[1]
    for c in range(n_cols):
        g = col_gain[c]
        # Display depth of the upper edge of each physical sample: echo time at c0 of the path.
        t_edge[0] = 0.0
        for i in range(rows1):
            t_edge[i + 1] = t_edge[i] + dz * inv_ratio[labels1[c, i]]
        i = 0
        if field_cols[c] == 0:  # the labels only: the same walk as below
            for r in range(n_rows):
                z_disp = (r + 0.5) * dz
                while i < rows1 - 1 and t_edge[i + 1] <= z_disp:
                    i += 1
                out_labels[c, r] = labels1[c, i]
            continue
        a = 1.0  # two-way amplitude after losses and TGC at the upper edge of the pixel
        prev = -1
        z_prev = lens_impedance
        r_lo = n_rows  # rows [r_lo, r_hi) carry diffuse echoes; the field is computed there only
        r_hi = 0
        for r in range(n_rows):
            # Physical sample shown at this display row (monotone two-pointer walk).
            z_disp = (r + 0.5) * dz
            while i < rows1 - 1 and t_edge[i + 1] <= z_disp:
                i += 1
            lab = labels1[c, i]
            zc = i * dz + (z_disp - t_edge[i]) * c_ratio[lab]
            out_labels[c, r] = lab
            # Interface with the tissue above: specular echo and transmission loss.
            spec = 0.0
            if lab != prev:
                z_now = impedance[lab]
                refl = (z_now - z_prev) / (z_now + z_prev)
                if prev >= 0:
                    # The interface echo is not reduced by its own transmission loss; it reaches
                    # the aperture only where the interface faces the beam.
                    tilt = _interface_tilt(labels1, c, i, prev, lab, slope_cols, dz, dy)
                    directivity = math.exp(-0.5 * tilt * tilt * inv_spec_width2)
                    spec = refl * specular_amp * a * g * directivity
                a *= 1.0 - refl * refl
                prev = lab
                z_prev = z_now
            half = half_step[lab]
            a_mid = a * half
            gain = a_mid * g
            if zc >= deep:
                j = float(c)
                s = zc
            else:
                j = src[c, i, 0]
                s = src[c, i, 1] + (zc - (i + 0.5) * dz) * src[c, i, 2]
            px = face[0, 0] + j * ex + s * beam[0]
            py = face[0, 1] + j * ey + s * beam[1]
            pz = face[0, 2] + j * ez + s * beam[2]
            bx[r] = (px if a0 == 0 else (py if a0 == 1 else pz)) * inv_cell[0] + _CELL_OFFSET
            by[r] = (px if a1 == 0 else (py if a1 == 1 else pz)) * inv_cell[1] + _CELL_OFFSET
            bz[r] = (px if a2 == 0 else (py if a2 == 1 else pz)) * inv_cell[2] + _CELL_OFFSET
            q[r] = q16[lab]
            scale_px[r] = amp[lab] * gain * _UNIFORM_SCALE * field_norm
            spec_px[r] = spec
            if scale_px[r] > 0.0:
                if r < r_lo:
                    r_lo = r
                r_hi = r + 1
            a = a_mid * half
            if a < 1e-12:
                a = 0.0
        for r in range(n_rows):
            out_iq[c, r, 0] = spec_px[r]
            out_iq[c, r, 1] = 0.0
        if r_hi > r_lo:
            _field_block(
                bx[r_lo:r_hi],
                by[r_lo:r_hi],
                bz[r_lo:r_hi],
                q[r_lo:r_hi],
                half_len,
                rates[0],
                rates[1],
                rates[2],
                n_cells,
                seed,
                acc_re[r_lo:r_hi],
                acc_im[r_lo:r_hi],
            )
            for r in range(r_lo, r_hi):
                out_iq[c, r, 0] += acc_re[r] * scale_px[r]
                out_iq[c, r, 1] = acc_im[r] * scale_px[r]


# log2(1 + x) on [0, 1) as a polynomial: the log compression runs on float bits, vectorised.
_X = 0.5 - 0.5 * np.cos(np.linspace(0.0, np.pi, 64))
_LOG2_POLY = np.polyfit(_X, np.log2(1.0 + _X), 5)
_P5, _P4, _P3, _P2, _P1, _P0 = (float(v) for v in _LOG2_POLY)
_MANT = np.int32(0x7FFFFF)
_INV_MANT = 1.0 / float(1 << 23)


@njit(cache=True, nogil=True)
def envelope(iq, noise, off_c, off_r, noise_amp, env, inten):
    """Envelope and intensity (float32, beam-major) of the IQ field plus receiver noise."""
    n_cols = iq.shape[0]
    n_rows = iq.shape[1]
    for c in range(n_cols):
        for r in range(n_rows):
            re = iq[c, r, 0] + noise_amp * noise[c + off_c, r + off_r, 0]
            im = iq[c, r, 1] + noise_amp * noise[c + off_c, r + off_r, 1]
            v = re * re + im * im
            inten[c, r] = v
            env[c, r] = np.sqrt(v)


@njit(cache=True, nogil=True)
def log_compress(bits, gain_db, dynamic_range_db, image):
    """uint8 = 255 * clip((10 log10(I) + gain_db + DR) / DR, 0, 1) from float32 bits of I.

    log2(I) = exponent + log2(1 + mantissa) with a fitted polynomial (error < 1e-4, far below
    the 0.24 dB of one grey level at 60 dB).
    """
    scale = 255.0 / dynamic_range_db
    offset = (gain_db + dynamic_range_db) * scale + 0.5
    k = 10.0 * math.log10(2.0) * scale
    n_cols = bits.shape[0]
    n_rows = bits.shape[1]
    for c in range(n_cols):
        for r in range(n_rows):
            b = bits[c, r]
            e = np.float64((b >> 23) - 127)
            x = np.float64(b & _MANT) * _INV_MANT
            p = ((((_P5 * x + _P4) * x + _P3) * x + _P2) * x + _P1) * x + _P0
            v = k * (e + p) + offset
            v = min(max(v, 0.0), 255.0)
            image[c, r] = np.uint8(v)
