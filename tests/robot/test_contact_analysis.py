"""Face contact analysis on constructed contact patches (no simulation)."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw

from rsv_drake.errors import RsvError
from rsv_drake.robot.contact_analysis import (
    ContactPatch,
    _fan_triangulate,
    face_contact,
    face_pressure_profile,
    face_triangle_mask,
    merge_patches,
)

W, T = 0.038, 0.010  # face width (P's y) and thickness (P's x)
X_WP = RigidTransform(RollPitchYaw(0.3, -0.2, 1.1), [0.6, -0.1, 0.25])


def _grid_patch(x0, x1, y0, y1, pressure, n=8, z=0.0) -> ContactPatch:
    """A triangulated rectangle on the plane z_P = z, pressure(x, y) at the vertices, in W."""
    xs, ys = np.linspace(x0, x1, n + 1), np.linspace(y0, y1, n + 1)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    pts_P = np.stack([X.ravel(), Y.ravel(), np.full(X.size, z)], axis=1)
    idx = np.arange(X.size).reshape(X.shape)
    a, b, c, d = (
        idx[:-1, :-1].ravel(),
        idx[1:, :-1].ravel(),
        idx[1:, 1:].ravel(),
        idx[:-1, 1:].ravel(),
    )
    tris = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    pts_W = (X_WP.rotation().matrix() @ pts_P.T).T + X_WP.translation()
    return ContactPatch(pts_W, pressure(pts_P[:, 0], pts_P[:, 1]), tris)


def _side_wall(pressure=3e4) -> ContactPatch:
    """Triangles on the probe's side wall x_P = +T/2, 4 mm up from the face (inside the gel)."""
    p = np.array(
        [[T / 2, -W / 2, 0], [T / 2, W / 2, 0], [T / 2, W / 2, -0.004], [T / 2, -W / 2, -0.004]]
    )
    pts_W = (X_WP.rotation().matrix() @ p.T).T + X_WP.translation()
    return ContactPatch(pts_W, np.full(4, pressure), np.array([[0, 1, 2], [0, 2, 3]]))


def test_full_uniform_face():
    p0 = 1.3e4
    patch = merge_patches(
        [_grid_patch(-T / 2, T / 2, -W / 2, W / 2, lambda x, y: p0 + 0 * x), _side_wall()]
    )
    mask = face_triangle_mask(patch, X_WP)
    assert mask.sum() == 128 and not mask[-2:].any()  # the side wall is not the face
    fc = face_contact(patch, X_WP, face_width_m=W, face_thickness_m=T)
    assert fc.area_m2 == pytest.approx(W * T, rel=1e-9)
    assert fc.face_fraction == pytest.approx(1.0)
    assert fc.normal_force_n == pytest.approx(p0 * W * T, rel=1e-9)
    assert np.allclose(fc.centroid_P, 0.0, atol=1e-12)


def test_one_sided_contact_and_linear_centroid():
    # Contact on y > 0 only, pressure rising linearly toward the edge: p = k y.
    k = 1e6
    patch = _grid_patch(-T / 2, T / 2, 0.0, W / 2, lambda x, y: k * y)
    fc = face_contact(patch, X_WP, face_width_m=W, face_thickness_m=T)
    assert fc.face_fraction == pytest.approx(0.5)
    assert fc.normal_force_n == pytest.approx(k * T * (W / 2) ** 2 / 2, rel=1e-9)
    # Centroid of a linear ramp on [0, L]: 2L/3.
    assert fc.centroid_P[1] == pytest.approx(2 / 3 * W / 2, rel=1e-9)
    assert fc.centroid_P[0] == pytest.approx(0.0, abs=1e-12)


def test_pressure_profile_follows_linear_field():
    a, b = 2e4, 5e5
    patch = _grid_patch(-T / 2, T / 2, -W / 2, W / 2, lambda x, y: a + b * y)
    prof = face_pressure_profile(patch, X_WP, face_width_m=W, face_thickness_m=T, n_elements=64)
    y = (np.arange(64) + 0.5) / 64 * W - W / 2
    assert prof.shape == (64,)
    assert np.allclose(prof, a + b * y, rtol=1e-9)


def test_profile_zero_where_uncoupled():
    patch = _grid_patch(-T / 2, T / 2, 0.005, W / 2, lambda x, y: 1e4 + 0 * x)
    prof = face_pressure_profile(patch, X_WP, face_width_m=W, face_thickness_m=T, n_elements=38)
    y = (np.arange(38) + 0.5) / 38 * W - W / 2
    assert np.all(prof[y < 0.0049] == 0.0)
    assert np.allclose(prof[y > 0.0051], 1e4)
    empty = face_pressure_profile(ContactPatch.empty(), X_WP, face_width_m=W, face_thickness_m=T)
    assert np.all(empty == 0) and empty.shape == (128,)


def test_fan_triangulation_of_polygons():
    verts = np.array(
        [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0], [3, 0, 0], [2, 1, 0]], float
    )
    press = np.arange(7, dtype=float)
    patch = _fan_triangulate(verts, press, np.array([4, 0, 1, 2, 3, 3, 4, 5, 6]))
    assert patch.num_triangles == 7
    v = patch.vertices_W[patch.triangles]
    area = 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1)
    assert area.sum() == pytest.approx(1.5)
    assert patch.pressures[7] == pytest.approx(1.5) and patch.pressures[8] == pytest.approx(5.0)


def test_bad_inputs_raise():
    with pytest.raises(RsvError, match="vertices"):
        ContactPatch(np.zeros((3, 2)), np.zeros(3), np.zeros((1, 3), dtype=int))
    with pytest.raises(RsvError, match="finite"):
        ContactPatch(np.full((3, 3), np.nan), np.zeros(3), np.array([[0, 1, 2]]))
    with pytest.raises(RsvError, match="indices"):
        ContactPatch(np.zeros((3, 3)), np.zeros(3), np.array([[0, 1, 5]]))
    with pytest.raises(RsvError, match="4x4"):
        face_triangle_mask(_side_wall(), np.eye(3))
    no = face_contact(ContactPatch.empty(), X_WP, face_width_m=W, face_thickness_m=T)
    assert no.area_m2 == 0 and no.face_fraction == 0 and np.isnan(no.centroid_P).all()
