"""Pose interpolation to image timestamps: linear translation, slerp rotation.

Tracking and imaging run on different clocks and rates; each image needs the probe pose at its own
time. ``interpolate_poses`` interpolates 4x4 rigid poses between tracked samples, applies a
temporal calibration offset, and never extrapolates: query times outside the tracked range are
reported invalid (dropped and counted by the caller).

Each query is interpolated on its own by :func:`interpolate_pose`, in scalar arithmetic, from the
two samples around it: its result is the same bits whether the poses are interpolated after the
scan, all at once, or one by one as frames arrive (the online compounder relies on this; a
vectorized slerp may round differently for different batch sizes).
"""

from __future__ import annotations

import math

import numpy as np

from rsv_drake.errors import RsvError

_ORTHO_TOL = 1e-3


def _quat(R) -> tuple[float, float, float, float]:
    """Unit quaternion (w, x, y, z) of a rotation matrix (nested lists), Shepperd's method."""
    m00, m01, m02 = R[0][0], R[0][1], R[0][2]
    m10, m11, m12 = R[1][0], R[1][1], R[1][2]
    m20, m21, m22 = R[2][0], R[2][1], R[2][2]
    tr = m00 + m11 + m22
    big = max(tr, m00, m11, m22)
    if big == tr:
        w = 1.0 + tr
        q = (w, m21 - m12, m02 - m20, m10 - m01)
    elif big == m00:
        x = 1.0 + m00 - m11 - m22
        q = (m21 - m12, x, m01 + m10, m02 + m20)
    elif big == m11:
        y = 1.0 - m00 + m11 - m22
        q = (m02 - m20, m01 + m10, y, m12 + m21)
    else:
        z = 1.0 - m00 - m11 + m22
        q = (m10 - m01, m02 + m20, m12 + m21, z)
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def _qmul(a, b) -> tuple[float, float, float, float]:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def interpolate_pose(
    t0: float, X0: np.ndarray, t1: float, X1: np.ndarray, query_time: float
) -> np.ndarray:
    """The rigid pose at ``t0 <= query_time <= t1`` between two samples (4x4; t0 < t1).

    Translation linear in time; rotation the slerp from X0's to X1's, the short way
    (``R0 exp(u log(R0^T R1))``, u = (t - t0) / (t1 - t0)). Exact at the samples' own times.
    """
    if query_time == t0:
        return np.array(X0, dtype=float)
    if query_time == t1:
        return np.array(X1, dtype=float)
    u = (query_time - t0) / (t1 - t0)
    A = X0.tolist()
    B = X1.tolist()
    q0 = _quat(A)
    q1 = _quat(B)
    rw, rx, ry, rz = _qmul((q0[0], -q0[1], -q0[2], -q0[3]), q1)
    if rw < 0.0:  # the short way round
        rw, rx, ry, rz = -rw, -rx, -ry, -rz
    s = math.sqrt(rx * rx + ry * ry + rz * rz)
    if s > 0.0:
        half = u * math.atan2(s, rw)
        k = math.sin(half) / s
        w, x, y, z = _qmul(q0, (math.cos(half), rx * k, ry * k, rz * k))
    else:
        w, x, y, z = q0
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    out = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w), 0.0],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w), 0.0],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y), 0.0],
        [0.0, 0.0, 0.0, 1.0],
    ]
    for r in range(3):
        a, b = A[r][3], B[r][3]
        out[r][3] = a + u * (b - a)
    return np.array(out)


def check_rigid(poses: np.ndarray) -> None:
    """Raise RsvError unless every (M, 4, 4) pose is finite with an orthonormal rotation."""
    from rsv_drake.reconstruction import kernels

    poses = np.ascontiguousarray(poses, dtype=float)
    if not np.all(np.isfinite(poses)):
        raise RsvError("tracked poses contain NaN; mark those samples INVALID")
    err = np.empty(poses.shape[0])
    det = np.empty(poses.shape[0])
    kernels.rigid_errors(poses, err, det)
    bad = (err > _ORTHO_TOL) | (det < 0)
    if bad.any():
        i = int(np.argmax(bad))
        raise RsvError(
            f"tracked pose {i} has a non-orthonormal rotation (error {err[i]:.2g}); "
            "only rigid transforms can be interpolated"
        )


def interpolate_poses(
    times: np.ndarray,
    poses: np.ndarray,
    query_times: np.ndarray,
    offset_s: float = 0.0,
    valid: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Interpolate rigid poses at query times.

    Args:
        times: (M,) strictly increasing tracking timestamps (s).
        poses: (M, 4, 4) rigid transforms (rotation orthonormal, translation in mm or m).
        query_times: (N,) image timestamps (s), any order.
        offset_s: temporal calibration: the pose for an image stamped t is the pose at
            ``t + offset_s`` on the tracking clock.
        valid: (M,) tracked samples to use (False: INVALID samples are left out before
            interpolating).

    Returns:
        (N, 4, 4) poses and (N,) bool valid mask; invalid entries (outside the tracked range, or
        NaN query) hold the identity.

    Raises:
        RsvError: non-monotonic or NaN timestamps, NaN or non-rigid poses, shape mismatch.
    """
    times = np.asarray(times, dtype=float)
    poses = np.asarray(poses, dtype=float)
    q = np.asarray(query_times, dtype=float) + float(offset_s)
    if poses.shape != (times.shape[0], 4, 4) or times.ndim != 1:
        raise RsvError(f"need (M,) times and (M, 4, 4) poses, got {times.shape} and {poses.shape}")
    if valid is not None:
        keep = np.asarray(valid, dtype=bool)
        times, poses = times[keep], poses[keep]
    if not np.all(np.isfinite(times)):
        raise RsvError("tracking timestamps contain NaN; repair or drop those samples")
    if times.size < 1:
        raise RsvError("no valid tracked pose to interpolate from")
    if np.any(np.diff(times) <= 0):
        bad = int(np.argmax(np.diff(times) <= 0))
        raise RsvError(
            f"tracking timestamps are not strictly increasing (sample {bad + 1}: "
            f"{times[bad + 1]:.6f} s after {times[bad]:.6f} s); sort or de-duplicate them"
        )
    check_rigid(poses)
    n = q.shape[0]
    out = np.tile(np.eye(4), (n, 1, 1))
    ok = np.isfinite(q) & (q >= times[0]) & (q <= times[-1])
    if not ok.any():
        return out, ok
    if times.size == 1:
        out[ok] = poses[0]
        return out, ok
    idx = np.flatnonzero(ok)
    seg = np.clip(np.searchsorted(times, q[idx], side="right") - 1, 0, times.size - 2)
    t = times.tolist()
    for i, s in zip(idx.tolist(), seg.tolist(), strict=True):
        out[i] = interpolate_pose(t[s], poses[s], t[s + 1], poses[s + 1], float(q[i]))
    return out, ok
