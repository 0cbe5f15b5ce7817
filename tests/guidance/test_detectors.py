"""The paper's shadow detector on constructed images: where it fires and where it must not."""

from __future__ import annotations

import numpy as np
import pytest

from rsv_drake.errors import RsvError
from rsv_drake.guidance.detectors import detect_shadow


def _speckle(shape=(400, 200), seed=0, level=120):
    rng = np.random.default_rng(seed)
    return np.clip(rng.normal(level, 25, size=shape), 0, 255).astype(np.uint8)


def test_bright_image_has_no_shadow():
    r = detect_shadow(_speckle())
    assert not r.left and not r.right
    assert len(r.left_segments) == 8 and not any(r.left_segments + r.right_segments)


def test_dark_left_band_fires_left_only():
    img = _speckle()
    img[:, :20] = 10  # 10 % of the width dark, wider than the 5 % margin
    r = detect_shadow(img)
    assert r.left and not r.right
    assert all(r.left_segments)


def test_dark_right_band_fires_right_only_and_both_sides():
    img = _speckle()
    img[:, -10:] = 0  # exactly the 5 % margin
    r = detect_shadow(img)
    assert r.right and not r.left
    img[:, :10] = 0
    r = detect_shadow(img)
    assert r.left and r.right


def test_one_bright_segment_prevents_firing():
    img = _speckle()
    img[:, :20] = 10
    img[200:250, :20] = 150  # segment 5 of 8 (rows 200-250) is bright
    r = detect_shadow(img)
    assert not r.left
    assert r.left_segments == (True, True, True, True, False, True, True, True)


def test_ninety_percent_rule_and_strict_threshold():
    img = _speckle()
    img[:, :10] = 0
    img[::10, :10] = 200  # exactly 10 % bright pixels in every segment: 90 % dark -> shadow
    assert detect_shadow(img).left
    img[1::10, :10] = 200  # 20 % bright -> not shadow
    assert not detect_shadow(img).left
    img[:, :10] = 70  # not below the threshold 70
    assert not detect_shadow(img).left
    img[:, :10] = 69
    assert detect_shadow(img).left


def test_dark_centre_does_not_fire():
    img = _speckle()
    img[:, 30:170] = 0  # e.g. the trachea shadow in the middle
    r = detect_shadow(img)
    assert not r.left and not r.right


@pytest.mark.parametrize(
    "kwargs",
    [{"margin_fraction": 0.0}, {"segments": 0}, {"segments": 1000}, {"dark_fraction": 1.5}],
)
def test_bad_parameters_raise(kwargs):
    with pytest.raises(RsvError):
        detect_shadow(_speckle(), **kwargs)
