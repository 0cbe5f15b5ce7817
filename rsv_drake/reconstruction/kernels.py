"""Compiled inner loops of pixel-based compounding and hole filling (numba).

These reproduce the arithmetic of IGSIO's ``vtkIGSIOPasteSliceIntoVolume`` (pixel order, rounding,
the sequential MEAN update with a 16-bit accumulation buffer in units of 1/256, trilinear splat
weights, fixed-point arithmetic with 14 fractional bits when ``Optimization=FULL``, clip rectangle
and fan geometry) and of ``vtkIGSIOFillHolesInVolume`` (STICK and NEAREST_NEIGHBOR kernels). They
are our own implementation of the published algorithms, written for numpy arrays.

Volumes are flat C-order arrays of a ``(nz, ny, nx)`` grid; frames are ``(N, H, W)``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

# accumulation buffer units (IGSIO): one whole pixel adds 256; saturates at 65535
ACC_MULT = 256
ACC_MAX = 65535
ACC_THRESHOLD = 65279
FIX_BITS = 14
FIX_ONE = 1 << FIX_BITS
FIX_HALF = 1 << (FIX_BITS - 1)

MODE_MEAN = 0
MODE_MAXIMUM = 1
MODE_LATEST = 2


@njit(cache=True, nogil=True)
def _fmul(a, b):
    return (a * b + FIX_HALF) >> FIX_BITS


@njit(cache=True, nogil=True)
def _snap(v):
    # tan(45 deg) is 0.9999999999999999 in double precision; PLUS's reference volumes put fan
    # lines through exact pixel corners there, so a boundary within 1e-9 of an integer is that
    # integer.
    r = np.floor(v + 0.5)
    if abs(v - r) < 1e-9:
        return r
    return v


@njit(cache=True, nogil=True)
def _row_range(y, w, clip, fan, fan_on):
    """Pixel columns [xs, xe] of row y to insert, and the skipped middle segment [ss, se]."""
    xs = 0
    xe = w - 1
    skip = False
    ss = 0
    se = -1
    if fan_on:
        ratio_l, ratio_r, fox, foy, r2start, r2stop, sx2, sy2 = (
            fan[0],
            fan[1],
            fan[2],
            fan[3],
            fan[4],
            fan[5],
            fan[6],
            fan[7],
        )
        yy = y - foy
        lo = -np.floor(-_snap(ratio_l * yy + fox + 1.0))
        if xs < lo:
            xs = int(lo)
        hi = np.floor(_snap(ratio_r * yy + fox - 1.0))
        if xe > hi:
            xe = int(hi)
        sqd = yy * yy * sy2
        dstop = r2stop - sqd
        if dstop < 0:
            xs = 0
            xe = -1
        else:
            dstop = np.sqrt(dstop / sx2)
            lo = -np.floor(-(fox - dstop + 1.0))
            if xs < lo:
                xs = int(lo)
            hi = np.floor(fox + dstop - 1.0)
            if xe > hi:
                xe = int(hi)
            dstart = r2start - sqd
            if dstart > 0:
                dstart = np.sqrt(dstart / sx2)
                ss = int(-np.floor(-(fox - dstart + 1.0)))
                se = int(np.floor(fox + dstart - 1.0))
                skip = True
    if xs < clip[0]:
        xs = clip[0]
    if xe > clip[1]:
        xe = clip[1]
    if xs > xe or y < clip[2] or y > clip[3]:
        xs = 0
        xe = -1
    return xs, xe, skip, ss, se


@njit(cache=True, nogil=True)
def paste_frames(
    frames,
    mats,
    offset,
    use,
    linear,
    mode,
    fixed,
    clip,
    fan,
    fan_on,
    reject_on,
    reject_thr,
    out,
    acc,
    nx,
    ny,
    nz,
):
    """Insert frames into ``out`` (uint8 or label values) and ``acc`` (uint16), in order.

    Args:
        frames: (N, H, W) pixel values (any integer type that fits ``out``).
        mats: (N, 4, 4) image pixel (column, row, 0, 1) -> continuous coordinate (i, j, k) on the
            lattice of the grid's voxels.
        offset: int64[3], the lattice point of the grid's voxel (0, 0, 0): a pixel at continuous
            coordinate q lands in voxel ``floor(q + 1/2) - offset`` (nearest neighbour; the splat
            corners are ``floor(q) - offset`` and one more, with weights from ``q - floor(q)``).
            Zero with matrices that already subtract the grid's origin (PLUS's arithmetic);
            a lattice grid's ``K`` with pixel-to-lattice matrices, so that a pixel's voxel does not
            depend on which grid it is pasted into.
        use: (N,) bool, frames to insert.
        linear: trilinear splat (True) or nearest neighbour.
        mode: MODE_MEAN, MODE_MAXIMUM or MODE_LATEST.
        fixed: IGSIO's fixed-point arithmetic (Optimization=FULL) or double precision.
        clip: int64[4] inclusive pixel bounds (x0, x1, y0, y1).
        fan: float64[8] (tan left, tan right, origin x, origin y, r_start^2, r_stop^2, sx^2, sy^2).
        reject_on, reject_thr: skip pixels darker than the threshold.

    Returns:
        (pixels inserted, accumulation overflow count).
    """
    n, h, w = frames.shape
    inserted = 0
    overflow = 0
    nxy = nx * ny
    o0 = offset[0]
    o1 = offset[1]
    o2 = offset[2]
    fdx_f = np.zeros(8, dtype=np.int64)
    fdx_d = np.zeros(8, dtype=np.float64)
    for f in range(n):
        if not use[f]:
            continue
        m = mats[f]
        if fixed:
            mi = np.empty((3, 4), dtype=np.int64)
            for r in range(3):
                for c in range(4):
                    mi[r, c] = np.int64(np.rint(m[r, c] * FIX_ONE))
        for y in range(h):
            xs, xe, skip, ss, se = _row_range(y, w, clip, fan, fan_on)
            for x in range(xs, xe + 1):
                if skip and x >= ss and x <= se:
                    continue
                v = frames[f, y, x]
                if reject_on and v < reject_thr:
                    continue
                if fixed:
                    p0 = mi[0, 3] + y * mi[0, 1] + x * mi[0, 0]
                    p1 = mi[1, 3] + y * mi[1, 1] + x * mi[1, 0]
                    p2 = mi[2, 3] + y * mi[2, 1] + x * mi[2, 0]
                else:
                    q0 = m[0, 3] + y * m[0, 1] + x * m[0, 0]
                    q1 = m[1, 3] + y * m[1, 1] + x * m[1, 0]
                    q2 = m[2, 3] + y * m[2, 1] + x * m[2, 0]
                if not linear:
                    if fixed:
                        i = ((p0 + FIX_HALF) >> FIX_BITS) - o0
                        j = ((p1 + FIX_HALF) >> FIX_BITS) - o1
                        k = ((p2 + FIX_HALF) >> FIX_BITS) - o2
                    else:
                        i = int(np.floor(q0 + 0.5)) - o0
                        j = int(np.floor(q1 + 0.5)) - o1
                        k = int(np.floor(q2 + 0.5)) - o2
                    if i < 0 or j < 0 or k < 0 or i >= nx or j >= ny or k >= nz:
                        continue
                    idx = k * nxy + j * nx + i
                    inserted += 1
                    if mode == MODE_MEAN:
                        a = np.int64(acc[idx])
                        if a <= ACC_THRESHOLD:
                            newa = a + ACC_MULT
                            if newa > ACC_THRESHOLD:
                                overflow += 1
                            out[idx] = (np.int64(v) * ACC_MULT + np.int64(out[idx]) * a) // newa
                            acc[idx] = newa if newa < ACC_MAX else ACC_MAX
                        else:
                            out[idx] = int(v * (1.0 / 256.0) + out[idx] * (255.0 / 256.0))
                    elif mode == MODE_MAXIMUM:
                        if out[idx] < v:
                            out[idx] = v
                        acc[idx] = ACC_MULT
                    else:
                        out[idx] = v
                        acc[idx] = ACC_MULT
                    continue
                # trilinear splat
                if fixed:
                    i0 = p0 >> FIX_BITS
                    j0 = p1 >> FIX_BITS
                    k0 = p2 >> FIX_BITS
                    fx = p0 - (i0 << FIX_BITS)
                    fy = p1 - (j0 << FIX_BITS)
                    fz = p2 - (k0 << FIX_BITS)
                    has_x = fx != 0
                    has_y = fy != 0
                    has_z = fz != 0
                else:
                    i0 = int(np.floor(q0))
                    j0 = int(np.floor(q1))
                    k0 = int(np.floor(q2))
                    dx = q0 - i0
                    dy = q1 - j0
                    dz = q2 - k0
                    has_x = dx != 0
                    has_y = dy != 0
                    has_z = dz != 0
                # the weights come from the lattice coordinate; the offset only moves the corners
                i0 -= o0
                j0 -= o1
                k0 -= o2
                i1 = i0 + (1 if has_x else 0)
                j1 = j0 + (1 if has_y else 0)
                k1 = k0 + (1 if has_z else 0)
                if i0 < 0 or j0 < 0 or k0 < 0 or i1 >= nx or j1 >= ny or k1 >= nz:
                    continue
                inserted += 1
                if fixed:
                    rx = FIX_ONE - fx
                    ry = FIX_ONE - fy
                    rz = FIX_ONE - fz
                    ryrz = _fmul(ry, rz)
                    ryfz = _fmul(ry, fz)
                    fyrz = _fmul(fy, rz)
                    fyfz = _fmul(fy, fz)
                    fdx_f[0] = _fmul(rx, ryrz)
                    fdx_f[1] = _fmul(rx, ryfz)
                    fdx_f[2] = _fmul(rx, fyrz)
                    fdx_f[3] = _fmul(rx, fyfz)
                    fdx_f[4] = _fmul(fx, ryrz)
                    fdx_f[5] = _fmul(fx, ryfz)
                    fdx_f[6] = _fmul(fx, fyrz)
                    fdx_f[7] = _fmul(fx, fyfz)
                else:
                    rx = 1.0 - dx
                    ry = 1.0 - dy
                    rz = 1.0 - dz
                    fdx_d[0] = rx * ry * rz
                    fdx_d[1] = rx * ry * dz
                    fdx_d[2] = rx * dy * rz
                    fdx_d[3] = rx * dy * dz
                    fdx_d[4] = dx * ry * rz
                    fdx_d[5] = dx * ry * dz
                    fdx_d[6] = dx * dy * rz
                    fdx_d[7] = dx * dy * dz
                for jj in range(7, -1, -1):
                    ci = i1 if (jj >> 2) & 1 else i0
                    cj = j1 if (jj >> 1) & 1 else j0
                    ck = k1 if jj & 1 else k0
                    idx = ck * nxy + cj * nx + ci
                    a_old = np.int64(acc[idx])
                    if fixed:
                        fw = fdx_f[jj]
                        if fw == 0:
                            continue
                        if mode == MODE_MEAN:
                            r = a_old * (FIX_ONE // ACC_MULT)
                            a = fw + r
                            num = fw * np.int64(v) + r * np.int64(out[idx])
                            q = np.int64(np.rint(num / a * FIX_ONE))
                            out[idx] = (q + FIX_HALF) >> FIX_BITS
                            newa = a * ACC_MULT
                        else:
                            newa = a_old << FIX_BITS
                            if fw >= FIX_ONE // 8:
                                if mode == MODE_LATEST or v > out[idx]:
                                    out[idx] = v
                                    newa = fw * ACC_MULT
                        if newa > (ACC_THRESHOLD << FIX_BITS) and a_old <= ACC_THRESHOLD:
                            overflow += 1
                        if newa < (ACC_MAX << FIX_BITS):
                            acc[idx] = (newa + FIX_HALF) >> FIX_BITS
                        else:
                            acc[idx] = ACC_MAX
                    else:
                        fd = fdx_d[jj]
                        if fd == 0:
                            continue
                        if mode == MODE_MEAN:
                            r = a_old / ACC_MULT
                            a = fd + r
                            out[idx] = int(np.floor((fd * v + r * out[idx]) / a + 0.5))
                            newad = a * ACC_MULT
                        else:
                            newad = float(a_old)
                            if fd >= 0.125:
                                if mode == MODE_LATEST or v > out[idx]:
                                    out[idx] = v
                                    newad = fd * ACC_MULT
                        if newad > ACC_THRESHOLD and a_old <= ACC_THRESHOLD:
                            overflow += 1
                        if newad < ACC_MAX:
                            acc[idx] = int(np.floor(newad + 0.5))
                        else:
                            acc[idx] = ACC_MAX
    return inserted, overflow


@njit(cache=True, nogil=True)
def resample_nearest(data, src, out):
    """``out[k, j, i] = data[idx]`` for the source voxel nearest each output voxel, 0 outside.

    ``src`` (4, 4) maps an output voxel index (i, j, k) to a source index; the arithmetic is
    numpy's on whole slices, ``floor((src[a, 0] i + src[a, 1] j) + (src[a, 2] k + src[a, 3])
    + 1/2)``, term for term, so the result is the same bit for bit.
    """
    nz, ny, nx = out.shape
    sz, sy, sx = data.shape
    for k in range(nz):
        c0 = src[0, 2] * k + src[0, 3]
        c1 = src[1, 2] * k + src[1, 3]
        c2 = src[2, 2] * k + src[2, 3]
        for j in range(ny):
            for i in range(nx):
                a = np.int64(np.floor(((src[0, 0] * i) + (src[0, 1] * j)) + c0 + 0.5))
                b = np.int64(np.floor(((src[1, 0] * i) + (src[1, 1] * j)) + c1 + 0.5))
                c = np.int64(np.floor(((src[2, 0] * i) + (src[2, 1] * j)) + c2 + 0.5))
                if a >= 0 and a < sx and b >= 0 and b < sy and c >= 0 and c < sz:
                    out[k, j, i] = data[c, b, a]


@njit(cache=True, nogil=True)
def count_values(values, counts):
    """``counts[v] += 1`` for every value of the flat non-negative integer array ``values``."""
    for i in range(values.shape[0]):
        counts[values[i]] += 1


@njit(cache=True, nogil=True)
def vote_frames(
    frames, lut, mats, offset, use, clip, fan, fan_on, counts, latest, nx, ny, nz, tally
):
    """Nearest-neighbour label votes: ``counts[lut[label], voxel] += 1`` per pixel.

    A pixel at continuous coordinate q (``mats``) votes in voxel ``floor(q + 1/2) - offset``, as
    in :func:`paste_frames`. ``tally``: an empty int64 array, or for a two-label vote (rows 0
    and 1) a one-element one to which the change in the number of voxels where label 1 wins
    (majority, ties to the latest pixel) is added: the running volume of a growing compounding
    at no extra pass over the grid.

    ``lut`` maps a label value to its row in ``counts`` (-1: not voted). Counts saturate at 65535.
    ``latest[voxel]`` is set to the label of the last pixel voted into it (frame order, then
    pixel order: what :func:`paste_frames` leaves in MODE_LATEST), for breaking ties.
    """
    n, h, w = frames.shape
    nxy = nx * ny
    inserted = 0
    o0 = offset[0]
    o1 = offset[1]
    o2 = offset[2]
    track = tally.shape[0] > 0
    before = False
    for f in range(n):
        if not use[f]:
            continue
        m = mats[f]
        for y in range(h):
            xs, xe, skip, ss, se = _row_range(y, w, clip, fan, fan_on)
            for x in range(xs, xe + 1):
                if skip and x >= ss and x <= se:
                    continue
                row = lut[frames[f, y, x]]
                if row < 0:
                    continue
                i = int(np.floor(m[0, 3] + y * m[0, 1] + x * m[0, 0] + 0.5)) - o0
                j = int(np.floor(m[1, 3] + y * m[1, 1] + x * m[1, 0] + 0.5)) - o1
                k = int(np.floor(m[2, 3] + y * m[2, 1] + x * m[2, 0] + 0.5)) - o2
                if i < 0 or j < 0 or k < 0 or i >= nx or j >= ny or k >= nz:
                    continue
                idx = k * nxy + j * nx + i
                if track:
                    before = _thyroid_wins(counts[0, idx], counts[1, idx], latest[idx])
                if counts[row, idx] < 65535:
                    counts[row, idx] += 1
                latest[idx] = frames[f, y, x]
                if track:
                    after = _thyroid_wins(counts[0, idx], counts[1, idx], latest[idx])
                    if after != before:
                        tally[0] += 1 if after else -1
                inserted += 1
    return inserted


@njit(cache=True, nogil=True)
def compose_poses_mm(X_NW, X_WP, out):
    """``out[n] = X_NW @ X_WP[n]`` (metres in), translation then scaled to mm (PLUS's unit).

    Each entry is summed term by term in a fixed order, so a pose's result is the same bits
    whether it is composed alone (as it arrives) or in a stack of thousands (after the scan);
    numpy's matmul and einsum over stacks give no such promise.
    """
    for n in range(X_WP.shape[0]):
        for r in range(4):
            for c in range(4):
                out[n, r, c] = (
                    (X_NW[r, 0] * X_WP[n, 0, c] + X_NW[r, 1] * X_WP[n, 1, c])
                    + X_NW[r, 2] * X_WP[n, 2, c]
                ) + X_NW[r, 3] * X_WP[n, 3, c]
        for r in range(3):
            out[n, r, 3] = out[n, r, 3] * 1e3


@njit(cache=True, nogil=True)
def lattice_matrices(X_NP_mm, calib, spacing, out):
    """``out[n] = diag(1 / spacing, 1) @ X_NP_mm[n] @ calib``: pixel -> lattice coordinate
    (``calib``: the Image-to-Probe calibration, mm).

    Summed term by term in a fixed order per frame, as :func:`compose_poses_mm`.
    """
    for n in range(X_NP_mm.shape[0]):
        for r in range(4):
            for c in range(4):
                X = X_NP_mm[n]
                s = ((X[r, 0] * calib[0, c] + X[r, 1] * calib[1, c]) + X[r, 2] * calib[2, c]) + X[
                    r, 3
                ] * calib[3, c]
                if r < 3:
                    s = s / spacing[r]
                out[n, r, c] = s


@njit(cache=True, nogil=True)
def frame_boxes(mats, corners, lo, hi):
    """Per frame, the lattice box of its image corners (``corners``: (C, 2) pixel (x, y)),
    rounded as the kernels round and grown by one voxel: ``lo[n]``, ``hi[n]`` (inclusive)."""
    for n in range(mats.shape[0]):
        for a in range(3):
            mn = np.inf
            mx = -np.inf
            for c in range(corners.shape[0]):
                x = corners[c, 0]
                y = corners[c, 1]
                q = mats[n, a, 3] + y * mats[n, a, 1] + x * mats[n, a, 0]
                if q < mn:
                    mn = q
                if q > mx:
                    mx = q
            lo[n, a] = int(np.floor(mn + 0.5)) - 1
            hi[n, a] = int(np.floor(mx + 0.5)) + 1


@njit(cache=True, nogil=True)
def rigid_errors(poses, err, det):
    """Per pose, ``err[n] = max |R^T R - I|`` and ``det[n] = det R`` of its rotation block."""
    for n in range(poses.shape[0]):
        R = poses[n]
        e = 0.0
        for i in range(3):
            for k in range(3):
                s = R[0, i] * R[0, k] + R[1, i] * R[1, k] + R[2, i] * R[2, k]
                if i == k:
                    s -= 1.0
                if abs(s) > e:
                    e = abs(s)
        err[n] = e
        det[n] = (
            R[0, 0] * (R[1, 1] * R[2, 2] - R[1, 2] * R[2, 1])
            - R[0, 1] * (R[1, 0] * R[2, 2] - R[1, 2] * R[2, 0])
            + R[0, 2] * (R[1, 0] * R[2, 1] - R[1, 1] * R[2, 0])
        )


@njit(cache=True, nogil=True)
def _thyroid_wins(c0, c1, last):
    # majority of a two-label vote; a tie takes the latest pixel's label (reconstruct_labels)
    return c1 > c0 or (c1 == c0 and c1 > 0 and last == 1)


@njit(cache=True, nogil=True)
def majority_mask_box(counts, latest, lo, hi, out):
    """``out[k - lo[2], j - lo[1], i - lo[0]]``: label 1 wins voxel (i, j, k) of the box
    [lo, hi] (inclusive) in the two-label vote held in ``counts`` ((2, nz, ny, nx): label 0 and
    1) and ``latest``, with the tie rule of majority label compounding."""
    for k in range(lo[2], hi[2] + 1):
        for j in range(lo[1], hi[1] + 1):
            for i in range(lo[0], hi[0] + 1):
                out[k - lo[2], j - lo[1], i - lo[0]] = _thyroid_wins(
                    counts[0, k, j, i], counts[1, k, j, i], latest[k, j, i]
                )


_STICKS = np.array(
    [
        [1, 0, 0],
        [0, 1, 0],
        [0, 0, 1],
        [1, 1, 0],
        [1, 0, 1],
        [0, 1, 1],
        [1, -1, 0],
        [1, 0, -1],
        [0, 1, -1],
        [1, 1, 1],
        [-1, 1, 1],
        [1, -1, 1],
        [-1, -1, 1],
    ],
    dtype=np.int64,
)


@njit(cache=True, nogil=True)
def _stick(vol, acc, nx, ny, nz, x, y, z, sticks, limit, n_use):
    ns = sticks.shape[0]
    values = np.zeros(ns, dtype=np.int64)
    weights = np.zeros(ns, dtype=np.float64)
    nxy = nx * ny
    for s in range(ns):
        dx, dy, dz = sticks[s, 0], sticks[s, 1], sticks[s, 2]
        xt, yt, zt = x, y, z
        fwd = -1
        fval = 0
        for j in range(1, limit):
            xt += dx
            yt += dy
            zt += dz
            if xt < 0 or yt < 0 or zt < 0 or xt >= nx or yt >= ny or zt >= nz:
                break
            idx = zt * nxy + yt * nx + xt
            if acc[idx] != 0:
                fwd = j
                fval = vol[idx]
                break
        if fwd < 0:
            continue
        xt, yt, zt = x, y, z
        rvs = -1
        rval = 0
        j = 1
        while j + fwd + 1 <= limit:
            xt -= dx
            yt -= dy
            zt -= dz
            if xt < 0 or yt < 0 or zt < 0 or xt >= nx or yt >= ny or zt >= nz:
                break
            idx = zt * nxy + yt * nx + xt
            if acc[idx] != 0:
                rvs = j
                rval = vol[idx]
                break
            j += 1
        if rvs < 0:
            continue
        total = float(fwd + rvs + 1)
        w_fwd = (rvs + 1) / total
        w_rvs = 1.0 - w_fwd
        weights[s] = 1.0 / (total * np.sqrt(float(dx * dx + dy * dy + dz * dz)))
        values[s] = int(w_rvs * rval + w_fwd * fval)  # stored in the voxel type: truncation
    used = 0
    sw = 0.0
    swv = 0.0
    while used < n_use:
        best = 0.0
        for s in range(ns):
            if weights[s] > best:
                best = weights[s]
        if best == 0.0:
            break
        for s in range(ns):
            if weights[s] == best:
                swv += values[s] * weights[s]
                sw += weights[s]
                used += 1
                weights[s] = 0.0
    if sw != 0.0:
        return True, int(swv / sw)
    return False, 0


@njit(cache=True, nogil=True)
def _nearest(vol, acc, nx, ny, nz, x, y, z, size, min_ratio):
    nxy = nx * ny
    total = 0.0
    count = 0
    max_range = (size - 1) // 2
    for rng in range(1, max_range + 1):
        for xx in range(x - rng, x + rng + 1):
            for yy in range(y - rng, y + rng + 1):
                for zz in range(z - rng, z + rng + 1):
                    if xx < 0 or yy < 0 or zz < 0 or xx >= nx or yy >= ny or zz >= nz:
                        continue
                    idx = zz * nxy + yy * nx + xx
                    if acc[idx] != 0:
                        total += vol[idx]
                        count += 1
        if count > 0:
            break
    if count == 0:
        return False, 0
    if count / float(size * size * size) > min_ratio:
        return True, int(total / count)
    return False, 0


@njit(cache=True, nogil=True)
def _gaussian(vol, acc, nx, ny, nz, x, y, z, kernel, size, min_ratio, use_acc):
    nxy = nx * ny
    rng = (size - 1) // 2
    s_int = 0.0
    s_w = 0.0
    known = 0
    for xx in range(x - rng, x + rng + 1):
        for yy in range(y - rng, y + rng + 1):
            for zz in range(z - rng, z + rng + 1):
                if xx < 0 or yy < 0 or zz < 0 or xx >= nx or yy >= ny or zz >= nz:
                    continue
                idx = zz * nxy + yy * nx + xx
                a = acc[idx]
                if a != 0:
                    wgt = kernel[zz - z + rng, yy - y + rng, xx - x + rng]
                    if use_acc:
                        wgt = wgt * a
                    s_int += vol[idx] * wgt
                    s_w += wgt
                    known += 1
    if s_w == 0.0:
        return False, 0
    if known / float(size * size * size) > min_ratio:
        return True, int(s_int / s_w)
    return False, 0


@njit(cache=True, nogil=True)
def fill_holes(vol, acc, nx, ny, nz, kinds, sizes, ratios, limits, n_uses, kernels):
    """PLUS hole filling: each voxel with ``acc == 0`` gets the first kernel that succeeds.

    ``kinds``: 0 STICK, 1 NEAREST_NEIGHBOR, 2 GAUSSIAN, 3 GAUSSIAN_ACCUMULATION,
    4 DISTANCE_WEIGHT_INVERSE; ``kernels`` holds one (K, K, K) weight cube per element (the same
    size for all; unused for STICK and NEAREST_NEIGHBOR). Reads only the input volume; returns
    the filled volume and the number of holes filled.
    """
    out = vol.copy()
    nxy = nx * ny
    filled = 0
    for z in range(nz):
        for y in range(ny):
            for x in range(nx):
                idx = z * nxy + y * nx + x
                if acc[idx] != 0:
                    continue
                value = 0
                for e in range(kinds.shape[0]):
                    kind = kinds[e]
                    if kind == 0:
                        ok, value = _stick(
                            vol, acc, nx, ny, nz, x, y, z, _STICKS, limits[e], n_uses[e]
                        )
                    elif kind == 1:
                        ok, value = _nearest(vol, acc, nx, ny, nz, x, y, z, sizes[e], ratios[e])
                    else:
                        ok, value = _gaussian(
                            vol,
                            acc,
                            nx,
                            ny,
                            nz,
                            x,
                            y,
                            z,
                            kernels[e],
                            sizes[e],
                            ratios[e],
                            kind == 3,
                        )
                    if ok:
                        filled += 1
                        break
                out[idx] = value
    return out, filled
