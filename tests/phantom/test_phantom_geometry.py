"""Numerics under the phantom: ray intervals, polar unions, exact half areas, depth, meshes."""

import numpy as np
import pytest

from rsv_drake.phantom.geometry import (
    depth_below_skin,
    ellipse_area_above,
    ellipse_ray_interval,
    union_polar_measure,
)
from rsv_drake.phantom.mesh_volume import marching_tetrahedra, mesh_volume


def _fan(n):
    phi = (np.arange(n) + 0.5) * 2 * np.pi / n
    return phi, 2 * np.pi / n


def test_ray_fan_area_of_an_offset_ellipse_matches_pi_a_b():
    a, b, c = 0.012, 0.007, np.array([0.02, 0.005])
    phi, w = _fan(20000)
    d = np.stack([np.sin(phi), np.cos(phi)], -1)
    lo, hi = ellipse_ray_interval(-c[0], -c[1], d[:, 0], d[:, 1], a, b)
    area = (0.5 * (hi**2 - lo**2) * w).sum()
    assert area == pytest.approx(np.pi * a * b, rel=1e-5)


def test_ray_interval_endpoints_lie_on_the_ellipse():
    a, b = 3.0, 2.0
    lo, hi = ellipse_ray_interval(np.array(-5.0), np.array(0.5), 1.0, 0.0, a, b)
    for t in (lo, hi):
        x, y = -5.0 + t, 0.5
        assert (x / a) ** 2 + (y / b) ** 2 == pytest.approx(1.0)
    lo, hi = ellipse_ray_interval(np.array(-5.0), np.array(3.0), 1.0, 0.0, a, b)
    assert lo == hi  # misses


def test_union_measure_of_overlapping_intervals():
    lo = np.array([[1.0, 2.0, 5.0]])
    hi = np.array([[3.0, 4.0, 6.0]])
    # union = [1, 4] u [5, 6]: (16 - 1) / 2 + (36 - 25) / 2
    assert union_polar_measure(lo, hi)[0] == pytest.approx(7.5 + 5.5)
    nested = union_polar_measure(np.array([[1.0, 1.5]]), np.array([[4.0, 2.0]]))
    assert nested[0] == pytest.approx(7.5)


@pytest.mark.parametrize("cy", [-0.004, 0.0, 0.003, 0.02])
def test_exact_half_area_matches_raster(cy):
    a, b, t = 0.01, 0.006, np.radians(35)
    e1, e2 = np.array([np.cos(t), -np.sin(t)]), np.array([np.sin(t), np.cos(t)])
    exact = ellipse_area_above(a, b, cy, e1[0], e2[0])
    g = np.arange(-0.012, 0.012, 2e-5) + 1e-5
    yy, zz = np.meshgrid(g + cy, g, indexing="ij")
    dy, dz = yy - cy, zz
    q = ((dy * e1[0] + dz * e1[1]) / a) ** 2 + ((dy * e2[0] + dz * e2[1]) / b) ** 2
    raster = np.count_nonzero((q <= 1) & (yy > 0)) * 4e-10
    assert exact == pytest.approx(raster, abs=2e-8)


def test_depth_below_skin_inverts_shrunk_ellipses():
    ay, az = 0.06, 0.05
    th = np.linspace(0, np.pi, 50)
    for d in (0.0, 0.002, 0.011):
        y, z = (ay - d) * np.cos(th), (az - d) * np.sin(th)
        assert np.allclose(depth_below_skin(y, z, ay, az), d, atol=1e-10)
    assert np.isnan(depth_below_skin(np.array(0.07), np.array(0.0), ay, az))


def test_marching_tetrahedra_sphere_closed_outward_and_accurate():
    r, c = 0.01, np.array([0.0011, -0.0004, 0.0002])
    verts, tris = marching_tetrahedra(
        lambda p: np.linalg.norm(p - c, axis=-1) - r, c - r, c + r, 5e-4
    )
    edges = np.sort(np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert set(counts.tolist()) == {2}  # watertight
    vol = mesh_volume(verts, tris)
    assert vol > 0  # outward
    assert vol == pytest.approx(4 / 3 * np.pi * r**3, rel=3e-3)
