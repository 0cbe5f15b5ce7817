"""Segmentation accuracy measures."""

import numpy as np
import pytest

from rsv_drake.errors import RsvError


def test_false_regions_counts_what_guidance_would_follow():
    from rsv_drake.segmentation.evaluate import false_regions

    truth = np.zeros((40, 100), np.uint8)
    truth[10:30, 30:60] = 1
    assert false_regions(truth, truth) == {
        "dice": 1.0,
        "beyond": False,
        "false_bodies": 0,
        "false_px": 0,
    }
    pred = truth.copy()
    pred[5:15, 90:100] = 1  # a separate false region at the right border
    pred[10:30, 60:70] = 1  # and the lobe bleeding 10 columns to the right
    r = false_regions(pred, truth)
    assert r["beyond"] and r["false_bodies"] == 1 and r["false_px"] == 100 + 200
    assert not false_regions(np.zeros_like(truth), truth)["beyond"]  # empty prediction
    with pytest.raises(RsvError, match="differ in shape"):
        false_regions(pred[:, :50], truth)
