import numpy as np
import pytest

from rsv_drake.guidance.placement import OperatorModel, nominal_placement
from rsv_drake.phantom.neck import NeckGeometry


def test_nominal_placement_on_skin_with_z_along_inward_normal():
    neck = NeckGeometry()
    X = nominal_placement(neck, 0.0, -0.022)
    p = X.translation()
    assert p[2] == pytest.approx(neck.skin_z(-0.022))
    R = X.rotation().matrix()
    ny, nz = neck.skin_normal(-0.022)
    assert np.allclose(R[:, 2], [0, -ny, -nz])
    assert np.allclose(R[:, 0], [1, 0, 0])
    assert np.linalg.det(R) == pytest.approx(1.0)
    assert R[2, 2] < -0.9  # pointing down into a supine neck


def test_operator_placements_are_spread_and_bounded_and_seeded():
    neck = NeckGeometry()
    centre = np.array([0.0, -0.022, 0.0])
    a = [OperatorModel().sample(neck, centre, np.random.default_rng(s)) for s in range(200)]
    b = [OperatorModel().sample(neck, centre, np.random.default_rng(s)) for s in range(200)]
    assert all(np.allclose(x.GetAsMatrix4(), y.GetAsMatrix4()) for x, y in zip(a, b, strict=True))
    offsets = np.array([X.translation()[:2] - centre[:2] for X in a])
    assert np.all(np.abs(offsets) <= 0.010 + 1e-12)
    assert 0.003 < offsets.std(axis=0).min() < 0.006
    angles = []
    for X in a:
        nominal = nominal_placement(neck, *X.translation()[:2]).rotation()
        angles.append(np.rad2deg(X.rotation().multiply(nominal.inverse()).ToAngleAxis().angle()))
    assert 3 < np.median(angles) < 12 and max(angles) < 17
