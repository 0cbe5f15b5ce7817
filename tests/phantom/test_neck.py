import numpy as np
import pytest

from rsv_drake.errors import DefinitionError
from rsv_drake.phantom.neck import NeckGeometry, extruded_ellipse_mesh


def _signed_volume(v, t):
    a, b, c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
    return np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0


def test_mesh_volume_matches_ellipse_area_times_length():
    neck = NeckGeometry()
    v, t = extruded_ellipse_mesh(neck, segments=256)
    expected = np.pi * neck.semi_axis_y_m * neck.semi_axis_z_m * neck.length_m
    # Outward orientation gives a positive volume; polygon vs ellipse area differs by ~1e-4.
    assert _signed_volume(v, t) == pytest.approx(expected, rel=2e-4)


def test_skin_apex_and_contains():
    neck = NeckGeometry()
    assert neck.skin_z(0.0) == pytest.approx(0.05)
    assert np.isnan(neck.skin_z(0.07))
    pts = np.array([[0, 0, 0.049], [0, 0, 0.051], [0.09, 0, 0]])
    assert neck.contains(pts).tolist() == [True, False, False]
    assert np.allclose(neck.skin_normal(0.0), [0, 1])


def test_bad_geometry_names_field():
    with pytest.raises(DefinitionError, match="semi_axis_z_m"):
        NeckGeometry(semi_axis_z_m=-1)
