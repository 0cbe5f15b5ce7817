"""The training's off-lobe poses and population necks (rsv train-segmenter's synthetic data)."""

import dataclasses
import json

import numpy as np
import pytest

from rsv_drake.errors import RsvError
from rsv_drake.phantom.neck import NeckGeometry
from rsv_drake.segmentation.data import (
    LEGACY_SYNTHETIC,
    TRAIN_POSE_RANGES,
    PoseRanges,
    make_sources,
    population_phantoms,
    sample_probe_pose,
    synthetic_from_meta,
)

NECK = NeckGeometry()


def _lateral(ranges: PoseRanges, n: int = 400, seed: int = 3) -> np.ndarray:
    """The drawn lateral positions: with no indentation the pose's origin is the skin point."""
    rng = np.random.default_rng(seed)
    ranges = dataclasses.replace(ranges, indentation_m=(0.0, 0.0))
    return np.array([sample_probe_pose(rng, NECK, ranges).X_NP[1, 3] for _ in range(n)])


def test_vessel_poses_lie_outward_of_the_lobe():
    lo, hi = 0.014, 0.030
    y = _lateral(PoseRanges(vessel_fraction=1.0, vessel_offset_m=(lo, hi)))
    off = np.abs(y) - PoseRanges().lobe_y_m  # outward distance from the lobe centre
    reach = 0.75 * NECK.semi_axis_y_m
    assert np.all((off >= lo - 1e-9) | np.isclose(np.abs(y), reach))
    assert np.all(np.abs(y) <= reach + 1e-9) and np.all(off <= hi + 1e-9)
    assert (y > 0).mean() == pytest.approx(0.5, abs=0.08)  # both sides


def test_midline_poses_lie_over_the_trachea():
    y = _lateral(PoseRanges(midline_fraction=1.0, midline_half_m=0.006))
    assert np.all(np.abs(y) <= 0.006 + 1e-12) and np.ptp(y) > 0.01


def test_training_mixture_and_unchanged_evaluation_stream():
    y = _lateral(TRAIN_POSE_RANGES, n=2000)
    lobe = PoseRanges()
    spread = lobe.lateral_spread_m + 1e-12
    near_lobe = np.abs(np.abs(y) - lobe.lobe_y_m) <= spread
    midline = np.abs(y) <= TRAIN_POSE_RANGES.midline_half_m
    vessel = np.abs(y) - lobe.lobe_y_m >= TRAIN_POSE_RANGES.vessel_offset_m[0] - 1e-12
    # The training's poses: about its off-lobe fractions over the vessels and the midline.
    assert (near_lobe | midline | vessel).all()
    assert vessel.mean() == pytest.approx(TRAIN_POSE_RANGES.vessel_fraction, abs=0.025)
    assert midline.mean() == pytest.approx(TRAIN_POSE_RANGES.midline_fraction, abs=0.02)
    # The evaluation's distribution keeps every frame within the lobe's spread.
    assert np.all(np.abs(np.abs(_lateral(lobe)) - lobe.lobe_y_m) <= spread)
    # With no off-lobe fraction no extra number is drawn: the evaluation's frames are the ones
    # drawn before off-lobe poses existed (the old code's first draws: the side, then y).
    rng = np.random.default_rng(7)
    side = 1 if rng.random() < 0.5 else -1
    y_old = side * lobe.lobe_y_m + rng.uniform(-lobe.lateral_spread_m, lobe.lateral_spread_m)
    assert _lateral(lobe, n=1, seed=7)[0] == pytest.approx(y_old, abs=1e-12)


@pytest.mark.slow  # draws five necks
def test_population_phantoms_are_the_sampled_necks():
    from rsv_drake.phantom.population import draw_neck

    necks = population_phantoms((5, 3))
    assert len(necks) == 3 and population_phantoms(None) == []
    again = draw_neck(5, 2, fine=False)
    assert necks[2].definition.resolved == again.phantom.definition.resolved
    train, val = make_sources(
        0, ("cirs074",), (), 0, 0, train_population=(5, 3), val_population=(6, 2)
    )
    assert len(train.phantoms) == 4 and len(val.phantoms) == 2
    assert train.pose_ranges.vessel_fraction > 0 and val.pose_ranges.vessel_fraction == 0
    with pytest.raises(RsvError, match="share seed 5"):
        make_sources(0, ("cirs074",), (), 0, 0, train_population=(5, 1), val_population=(5, 1))


def test_synthetic_meta_of_older_weights_is_the_old_default():
    assert synthetic_from_meta({}) == LEGACY_SYNTHETIC
    got = synthetic_from_meta({"synthetic": json.dumps({"train_population": [300, 60]})})
    assert got["train_population"] == [300, 60] and got["random_train_variants"] == 12
    with pytest.raises(RsvError, match="damaged"):
        synthetic_from_meta({"synthetic": "{not json"})
