"""The isthmus's thickness at the midline from a thyroid volume, against its definition."""

from __future__ import annotations

import numpy as np
import pytest

from rsv_drake.errors import RsvError
from rsv_drake.phantom.anatomy import load_phantom
from rsv_drake.reconstruction import isthmus_thickness_mm
from rsv_drake.reconstruction.grid import Grid, Volume


def _volume(contains, lo, hi, h=0.2):
    """A label volume on an axis-aligned grid in N (mm) of ``contains(points_m)``."""
    axes = [np.arange(a, b + 1e-9, h) for a, b in zip(lo, hi, strict=True)]
    z, y, x = np.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
    points = np.stack([x, y, z], axis=-1) * 1e-3
    data = contains(points).astype(np.uint8)
    grid = Grid((len(axes[0]), len(axes[1]), len(axes[2])), (h, h, h), tuple(lo), frame="N")
    return Volume(data=data, grid=grid)


def test_a_band_of_known_thickness():
    def band(p):  # 3.0 mm thick over 10 mm of x, across the midline, and a lobe beside it
        x, y, z = (p[..., i] * 1e3 for i in range(3))
        isthmus = (np.abs(x) < 5) & (np.abs(y) < 8) & (z > 10) & (z <= 13)
        lobe = (np.abs(x) < 20) & (y > 8) & (y < 20) & (z > 0) & (z < 20)
        return isthmus | lobe

    v = _volume(band, (-25, -10, -2), (25, 25, 25))
    assert isthmus_thickness_mm(v) == pytest.approx(3.0, abs=0.2)
    none = Volume(data=np.zeros_like(v.data), grid=v.grid)
    assert isthmus_thickness_mm(none) == 0.0


def test_cirs074_isthmus_matches_its_definition():
    ph = load_phantom("cirs074")
    top = ph.skin_apex_z * 1e3
    v = _volume(ph.thyroid_contains, (-15, -3, top - 30), (25, 3, top))
    thickness = ph.definition.thyroid.isthmus.thickness_m * ph.definition.thyroid.scale * 1e3
    assert isthmus_thickness_mm(v) == pytest.approx(thickness, abs=0.3)


def test_an_oblique_grid_is_refused():
    g = Grid(
        (4, 4, 4),
        (1.0, 1.0, 1.0),
        (0.0, 0.0, 0.0),
        direction=np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),
    )
    with pytest.raises(RsvError, match="axis-aligned"):
        isthmus_thickness_mm(Volume(data=np.ones((4, 4, 4), np.uint8), grid=g))
