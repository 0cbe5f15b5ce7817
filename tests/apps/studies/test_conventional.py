"""Conventional 2D measurement: caliper geometry on label images, and on synthesized frames."""

from __future__ import annotations

import numpy as np
import pytest

from rsv_drake.apps.studies.conventional import (
    caliper_length,
    extent_across,
    lobe_region,
    longest_line,
    touches_edges,
)

PX = (0.15, 0.15)  # mm


def _ellipse(shape, centre, axes):
    r, c = np.mgrid[: shape[0], : shape[1]]
    return ((r - centre[0]) / axes[0]) ** 2 + ((c - centre[1]) / axes[1]) ** 2 <= 1.0


def test_lobe_region_drops_a_thin_isthmus_and_the_other_lobe():
    shape = (200, 500)
    lobe = _ellipse(shape, (100, 120), (60, 90))  # 18 x 27 mm
    other = _ellipse(shape, (100, 420), (40, 60))
    bridge = np.zeros(shape, bool)
    bridge[90:110, 120:420] = True  # 3 mm thick isthmus
    region = lobe_region(lobe | other | bridge, PX, min_thickness_mm=6.0)
    assert not region[:, 300:].any()  # neither the bridge far from the lobe nor the other lobe
    assert region[lobe].all()  # the whole lobe
    extra = region & ~lobe
    assert extra.sum() * PX[0] * PX[1] < 3.0 * 3.5  # at most the bridge's first ~3.5 mm


def test_longest_line_and_extent_of_a_rectangle():
    m = np.zeros((120, 300), bool)
    m[10:77, 20:220] = True  # 67 x 200 pixels = 10.05 x 30 mm
    length, direction = longest_line(m, PX)
    assert length == pytest.approx(np.hypot(10.05, 30.0), abs=0.01)
    assert extent_across(m, PX, np.array([0.0, 1.0])) == pytest.approx(10.05, abs=1e-9)
    across = extent_across(m, PX, direction)
    # across the diagonal the caliper span is the projection of the corners: 2 w h / d
    assert across == pytest.approx(2 * 10.05 * 30.0 / np.hypot(10.05, 30.0), abs=0.01)
    assert touches_edges(m) == (False, False)
    m[50, 0] = True
    assert touches_edges(m) == (True, False)


def test_caliper_length():
    rng = np.random.default_rng(0)
    assert caliper_length(40.0, 0.5, 0.0, rng) == pytest.approx(39.0)
    draws = [caliper_length(40.0, 1.0, 1.0, rng) for _ in range(4000)]
    assert np.mean(draws) == pytest.approx(38.0, abs=0.1)
    assert np.std(draws) == pytest.approx(np.sqrt(2.0), abs=0.1)
    assert caliper_length(1.0, 5.0, 0.0, rng) == 0.0


@pytest.mark.slow
def test_measure_lobe_on_synthesized_frames():
    from rsv_drake.apps.studies.conventional import measure_lobe
    from rsv_drake.apps.studies.operators import EXPERT_CONVENTIONAL, NON_EXPERT_CONVENTIONAL
    from rsv_drake.imaging.phantom_imager import PhantomImager
    from rsv_drake.phantom import load_phantom

    ph = load_phantom("cirs074")
    imager = PhantomImager.make(ph)
    truth = ph.ground_truth()["lobes_ml"]["right"]
    fov_mm = imager.config.width_m * 1e3
    e1 = measure_lobe(imager, "right", EXPERT_CONVENTIONAL, np.random.default_rng(4))
    e2 = measure_lobe(imager, "right", EXPERT_CONVENTIONAL, np.random.default_rng(4))
    assert e1 == e2  # deterministic for a seed
    # the 62 mm lobe is longer than the 38 mm image: the expert follows it across two frames
    assert e1["length_truncated"] and e1["length_extended"] and e1["poles_found"]
    assert 50.0 < e1["length_mm"] < 66.0 and 20.0 < e1["width_mm"] < 34.0
    assert 15.0 < e1["depth_mm"] < 25.0
    assert abs(e1["volume_ml"] / truth - 1.0) < 0.3
    n = measure_lobe(imager, "right", NON_EXPERT_CONVENTIONAL, np.random.default_rng(4))
    assert not n["length_extended"] and n["length_mm"] <= fov_mm + 0.5  # what the screen shows
    assert n["volume_ml"] < e1["volume_ml"]
    assert n["frames"] < e1["frames"]
