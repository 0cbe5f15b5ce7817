import numpy as np
import pytest

from rsv_drake.errors import RsvError
from rsv_drake.guidance.centering import CenteringCase, centering_shift

W, H, DY = 250, 100, 0.15e-3


def _mask(c0, c1):
    m = np.zeros((H, W), np.uint8)
    m[30:60, c0:c1] = 1
    return m


def test_no_thyroid_and_centered_need_no_shift():
    assert centering_shift(np.zeros((H, W)), DY).case is CenteringCase.NO_THYROID
    r = centering_shift(_mask(80, 170), DY)
    assert r.case is CenteringCase.CENTERED and r.shift_m == 0.0


def test_right_band_only_aligns_left_outer_edge_at_six_percent():
    # Thyroid runs off the right border (isthmus side); its left edge at column 100.
    r = centering_shift(_mask(100, W), DY)
    assert r.case is CenteringCase.RIGHT_ONLY
    # Moving the probe by shift moves anatomy by -shift: edge 100 -> 0.06 * 250 = 15.
    assert r.shift_m == pytest.approx((100 - 15) * DY)


def test_left_band_only_aligns_right_outer_edge():
    r = centering_shift(_mask(0, 120), DY)
    assert r.case is CenteringCase.LEFT_ONLY
    assert r.shift_m == pytest.approx((120 - (W - 15)) * DY)
    assert r.shift_m < 0


def test_corrected_lobe_does_not_retrigger():
    # After the shift the edge sits at 6 %, outside the 4 % band: no further correction.
    r = centering_shift(_mask(15, 140), DY)
    assert r.case is CenteringCase.CENTERED


def test_both_bands_moves_centre_of_mass_to_centre():
    m = np.zeros((H, W), np.uint8)
    m[:, 0:W] = 0
    m[40:50, 0:W] = 1
    m[10:90, 150:W] = 1  # more thyroid on the right: COM right of centre
    r = centering_shift(m, DY)
    _, cols = np.nonzero(m)
    assert r.case is CenteringCase.BOTH
    assert r.shift_m == pytest.approx((cols.mean() + 0.5 - W / 2) * DY)
    assert r.shift_m > 0


def test_band_edges_match_four_percent():
    # Column 9 is inside the 10-column band (4 % of 250), column 10 is not.
    assert centering_shift(_mask(9, 120), DY).case is CenteringCase.LEFT_ONLY
    assert centering_shift(_mask(10, 120), DY).case is CenteringCase.CENTERED


def test_centering_response_measures_how_far_the_feature_followed():
    from rsv_drake.guidance.centering import centering_response

    # the probe moved 2 mm toward -y: anatomy moves 2 mm toward +y, 13.3 columns at 0.15 mm
    assert centering_response(100.0, 100.0 + 2 / 0.15, -0.002, 0.15e-3) == pytest.approx(1.0)
    assert centering_response(100.0, 100.0, -0.002, 0.15e-3) == 0.0  # kept its place
    assert centering_response(100.0, 90.0, -0.002, 0.15e-3) < 0  # moved the wrong way
    with pytest.raises(RsvError, match="must have moved"):
        centering_response(1.0, 2.0, 0.0, 0.15e-3)
    with pytest.raises(RsvError, match="spacing"):
        centering_response(1.0, 2.0, 0.001, 0.0)


def test_centering_reports_the_column_it_aligns():
    mask = np.zeros((50, 250), np.uint8)
    mask[10:30, 150:250] = 1
    assert centering_shift(mask, 0.15e-3).feature_px == 150  # right band only: the left edge
    mask[:] = 0
    mask[10:30, 0:90] = 1
    assert centering_shift(mask, 0.15e-3).feature_px == 90  # left band only: the right edge


def test_largest_body_drops_a_separate_false_region_at_the_border():
    from rsv_drake.guidance.centering import largest_body

    lobe_and_blob = _mask(60, 190)
    lobe_and_blob[10:40, 235:250] = 1  # a separate false region touching the right band
    assert centering_shift(lobe_and_blob, DY).case is CenteringCase.RIGHT_ONLY
    kept = largest_body(lobe_and_blob)
    assert kept.dtype == np.uint8 and kept.sum() == _mask(60, 190).sum()
    assert centering_shift(kept, DY).case is CenteringCase.CENTERED
    assert (largest_body(_mask(60, 190)) == _mask(60, 190)).all()  # one body: unchanged
    assert not largest_body(np.zeros((H, W), np.uint8)).any()
