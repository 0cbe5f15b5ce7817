"""Pose interpolation to image timestamps: linear translation, slerp rotation.

Tracking and imaging run on different clocks and rates; each image needs the probe pose at its own
time. ``interpolate_poses`` interpolates 4x4 rigid poses between tracked samples (scipy's
``Slerp`` for the rotation), applies a temporal calibration offset, and never extrapolates:
query times outside the tracked range are reported invalid (dropped and counted by the caller).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from rsv_drake.errors import RsvError

_ORTHO_TOL = 1e-3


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
    if not np.all(np.isfinite(poses)):
        raise RsvError("tracked poses contain NaN; mark those samples INVALID")
    rot = poses[:, :3, :3]
    err = np.abs(np.einsum("nji,njk->nik", rot, rot) - np.eye(3)).max(axis=(1, 2))
    if np.any(err > _ORTHO_TOL) or np.any(np.linalg.det(rot) < 0):
        bad = int(np.argmax((err > _ORTHO_TOL) | (np.linalg.det(rot) < 0)))
        raise RsvError(
            f"tracked pose {bad} has a non-orthonormal rotation (error {err[bad]:.2g}); "
            "only rigid transforms can be interpolated"
        )
    n = q.shape[0]
    out = np.tile(np.eye(4), (n, 1, 1))
    ok = np.isfinite(q) & (q >= times[0]) & (q <= times[-1])
    if not ok.any():
        return out, ok
    qq = q[ok]
    if times.size == 1:
        out[ok] = poses[0]
        return out, ok
    # slerp wants exactly orthonormal input
    rotations = Rotation.from_matrix(rot)
    out[ok, :3, :3] = Slerp(times, rotations)(qq).as_matrix()
    seg = np.clip(np.searchsorted(times, qq, side="right") - 1, 0, times.size - 2)
    u = (qq - times[seg]) / (times[seg + 1] - times[seg])
    t0 = poses[seg, :3, 3]
    t1 = poses[seg + 1, :3, 3]
    out[ok, :3, 3] = t0 + u[:, None] * (t1 - t0)
    # exact at knots (Slerp reproduces the knot rotation to rounding; keep it bit-exact)
    at_knot = np.isin(qq, times)
    if at_knot.any():
        idx = np.searchsorted(times, qq[at_knot])
        sub = out[ok]
        sub[at_knot] = poses[idx]
        out[ok] = sub
    return out, ok
