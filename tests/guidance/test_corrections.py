import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw

from rsv_drake.guidance.corrections import clamp, probe_target_pose, shadow_rotation_update
from rsv_drake.guidance.presence import PresenceWindow

STEP = np.deg2rad(5)


def test_rotation_steps_toward_shadow_and_clamps():
    a = 0.0
    for _ in range(10):
        u = shadow_rotation_update(a, left_shadow=True, right_shadow=False)
        a = u.alpha_rad
    assert a == pytest.approx(-np.deg2rad(30))
    assert not shadow_rotation_update(a, True, False).changed  # at the clamp
    assert shadow_rotation_update(0.0, False, True).alpha_rad == pytest.approx(STEP)


def test_both_sides_shadow_warns_and_does_not_rotate():
    u = shadow_rotation_update(0.1, True, True)
    assert u.both_sides and not u.changed and u.alpha_rad == 0.1
    u = shadow_rotation_update(0.1, False, False)
    assert not u.both_sides and not u.changed


def test_clamp():
    assert clamp(0.09, 0.08) == 0.08 and clamp(-0.2, 0.08) == -0.08 and clamp(0.01, 0.08) == 0.01


def test_pose_formula_translates_in_initial_frame_and_rotates_about_probe_x():
    X = RigidTransform(RollPitchYaw(0.3, -0.2, 1.1), [0.5, 0.1, 0.2])
    R = X.rotation().matrix()
    T = probe_target_pose(X, step_m=0.005, n_steps=3, y_corr_m=0.01, alpha_rad=0.2)
    assert np.allclose(T.translation(), X.translation() + R @ [0.015, 0.01, 0.0])
    # Probe x axis unchanged by a rotation about it; y rotates toward z by alpha.
    Rt = T.rotation().matrix()
    assert np.allclose(Rt[:, 0], R[:, 0])
    assert np.allclose(Rt[:, 1], np.cos(0.2) * R[:, 1] + np.sin(0.2) * R[:, 2])


def test_left_shadow_rotation_pushes_left_edge_into_tissue():
    X = RigidTransform()
    u = shadow_rotation_update(0.0, left_shadow=True, right_shadow=False)
    T = probe_target_pose(X, step_m=0.005, n_steps=0, y_corr_m=0, alpha_rad=u.alpha_rad)
    left_edge = T.multiply(np.array([0.0, -0.019, 0.0]))
    assert left_edge[2] > 0  # +z is into the tissue


def test_presence_window_needs_all_frames_of_last_second():
    w = PresenceWindow(window_s=1.0, min_frames=5)
    assert w.present(0.0) is None
    for i in range(31):
        w.add(i / 30, True)
    assert w.present(1.0) is True
    w.add(31 / 30, False)
    assert w.present(31 / 30) is False
    for i in range(32, 70):
        w.add(i / 30, True)
    assert w.present(69 / 30) is True  # the negative frame left the window
    w.add(69 / 30, False)  # a repeated timestamp is ignored
    assert w.present(69 / 30) is True
