"""A compounded mask against the phantom's ground truth."""

import numpy as np
import pytest

from rsv_drake.errors import RsvError
from rsv_drake.reconstruction.evaluation import mask_agreement, truth_mask_on_grid
from rsv_drake.reconstruction.grid import Grid


def test_agreement_of_two_boxes():
    a = np.zeros((10, 10, 10), bool)
    b = np.zeros_like(a)
    a[:5] = True  # 500 voxels
    b[3:8] = True  # 500 voxels, 200 shared
    r = mask_agreement(a, b, voxel_volume_mm3=8.0)
    assert r["dice"] == pytest.approx(2 * 200 / 1000)
    assert r["mask_ml"] == pytest.approx(4.0) and r["truth_ml"] == pytest.approx(4.0)
    assert r["overlap_ml"] == pytest.approx(1.6)
    assert r["false_positive_ml"] == pytest.approx(2.4) == r["false_negative_ml"]
    assert mask_agreement(a, a, 1.0)["dice"] == 1.0


def test_bad_shapes_and_voxels_are_refused():
    with pytest.raises(RsvError, match="same shape"):
        mask_agreement(np.zeros((2, 2)), np.zeros((2, 3)), 1.0)
    with pytest.raises(RsvError, match="voxel volume must be > 0"):
        mask_agreement(np.zeros(2), np.zeros(2), 0.0)


@pytest.mark.slow
def test_truth_on_a_grid_around_the_lobe_centre():
    from rsv_drake.phantom import load_phantom

    phantom = load_phantom("cirs074")
    c_mm = np.asarray(phantom.lobe_centre_N("right"), float) * 1e3
    # 3 voxels of 1 mm along x at the lobe centre, then one 40 mm lateral (outside the gland).
    grid = Grid((3, 1, 1), (1.0, 1.0, 1.0), tuple(c_mm - [1.0, 0, 0]), frame="N")
    inside = truth_mask_on_grid(phantom, grid)
    assert inside.shape == (1, 1, 3) and inside.all()
    far = Grid((1, 1, 1), (1.0, 1.0, 1.0), tuple(c_mm + [0, np.sign(c_mm[1]) * 40.0, 0]), frame="N")
    assert not truth_mask_on_grid(phantom, far).any()
    with pytest.raises(RsvError, match="phantom frame N"):
        truth_mask_on_grid(phantom, Grid((1, 1, 1), (1, 1, 1), (0, 0, 0), frame="W"))
