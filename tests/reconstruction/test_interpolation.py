import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rsv_drake.errors import RsvError
from rsv_drake.reconstruction import interpolate_poses


def _pose(rot, t):
    m = np.eye(4)
    m[:3, :3] = rot.as_matrix()
    m[:3, 3] = t
    return m


def _poses():
    rots = Rotation.from_euler("zyx", [[0, 0, 0], [90, 0, 0], [90, 30, 10]], degrees=True)
    return np.array([0.0, 1.0, 3.0]), np.stack(
        [_pose(rots[i], [i * 10.0, -i, 2 * i]) for i in range(3)]
    )


def test_exact_at_knots():
    t, p = _poses()
    out, ok = interpolate_poses(t, p, t)
    assert ok.all() and np.array_equal(out, p)


def test_slerp_midpoint_and_linear_translation():
    t, p = _poses()
    out, ok = interpolate_poses(t, p, [0.5])
    assert ok.all()
    angle = Rotation.from_matrix(out[0, :3, :3]).as_euler("zyx", degrees=True)
    assert np.allclose(angle, [45, 0, 0], atol=1e-9)
    assert np.allclose(out[0, :3, 3], [5.0, -0.5, 1.0])


def test_q_and_minus_q_equivalent():
    t = np.array([0.0, 1.0])
    q0 = Rotation.from_euler("z", 10, degrees=True).as_quat()
    q1 = Rotation.from_euler("z", 80, degrees=True).as_quat()
    a = np.stack(
        [_pose(Rotation.from_quat(q0), [0, 0, 0]), _pose(Rotation.from_quat(q1), [1, 0, 0])]
    )
    b = np.stack(
        [_pose(Rotation.from_quat(q0), [0, 0, 0]), _pose(Rotation.from_quat(-q1), [1, 0, 0])]
    )
    qa, _ = interpolate_poses(t, a, [0.25, 0.5])
    qb, _ = interpolate_poses(t, b, [0.25, 0.5])
    assert np.allclose(qa, qb, atol=1e-12)
    angle = Rotation.from_matrix(qa[1, :3, :3]).as_euler("zyx", degrees=True)[0]
    assert angle == pytest.approx(45.0)  # the short way, not through 225 degrees


def test_outside_range_dropped_and_offset():
    t, p = _poses()
    out, ok = interpolate_poses(t, p, [-0.1, 0.5, 3.01, np.nan])
    assert ok.tolist() == [False, True, False, False]
    assert np.array_equal(out[0], np.eye(4))
    shifted, ok2 = interpolate_poses(t, p, [0.0], offset_s=1.0)
    assert ok2.all() and np.array_equal(shifted[0], p[1])


def test_invalid_samples_skipped():
    t, p = _poses()
    out, ok = interpolate_poses(t, p, [1.0, 2.0], valid=[True, False, True])
    assert ok.all()
    full, _ = interpolate_poses(t[[0, 2]], p[[0, 2]], [1.0])
    assert np.allclose(out[0], full[0])


@pytest.mark.parametrize(
    "times,match",
    [
        ([0.0, 2.0, 1.0], "strictly increasing"),
        ([0.0, 1.0, 1.0], "strictly increasing"),
        ([0.0, np.nan, 3.0], "NaN"),
    ],
)
def test_bad_timestamps(times, match):
    _, p = _poses()
    with pytest.raises(RsvError, match=match):
        interpolate_poses(times, p, [0.5])


def test_non_rigid_and_nan_poses():
    t, p = _poses()
    q = p.copy()
    q[1, :3, :3] *= 2
    with pytest.raises(RsvError, match="non-orthonormal"):
        interpolate_poses(t, q, [0.5])
    q = p.copy()
    q[2, 0, 3] = np.nan
    with pytest.raises(RsvError, match="NaN"):
        interpolate_poses(t, q, [0.5])
