"""Synthesizer contact model (coupling, compression) and tissue anchoring of speckle."""

from __future__ import annotations

import numpy as np
import pytest

from rsv_drake.errors import RsvError
from rsv_drake.guidance.detectors import detect_shadow
from rsv_drake.imaging.bmode import column_gain, synthesize_frame
from rsv_drake.imaging.probe import ProbeConfig, pixel_points_N
from rsv_drake.imaging.testing import AnalyticNeck, homogeneous_sampler, probe_pose
from rsv_drake.imaging.tissue import TissueAcoustics
from rsv_drake.phantom.labels import TISSUE_IDS as T

CFG = ProbeConfig()
AC = TissueAcoustics()
ONES = np.ones(CFG.n_elements)
NECK = AnalyticNeck()
HOMOGENEOUS = homogeneous_sampler("thyroid")


def test_uncoupled_elements_give_dark_columns_and_the_detector_fires_there_only():
    X = probe_pose(y_m=-0.013)
    n_off = int(0.25 * CFG.n_elements)
    cpl = ONES.copy()
    cpl[:n_off] = 0.0
    f = synthesize_frame(X, NECK, cpl, None, CFG, AC, 1)
    edge = int(0.25 * CFG.n_cols)
    uncoupled = f.image[:, : edge - 10].astype(float).mean()
    coupled = f.image[:, edge + 10 :].astype(float).mean()
    assert uncoupled < 0.05 * coupled
    # Short transition: within +-2 mm of the contact edge the gain goes from < 1 % to > 99 %.
    g = f.column_gain
    assert g[edge - 14] < 0.01 and g[edge + 14] > 0.99
    r = detect_shadow(f.image)
    assert r.left and not r.right
    cpl = ONES.copy()
    cpl[-n_off:] = 0.0
    r = detect_shadow(synthesize_frame(X, NECK, cpl, None, CFG, AC, 1).image)
    assert r.right and not r.left


@pytest.mark.parametrize("y_m", [-0.013, 0.0, 0.013])
def test_full_coupling_never_fires_the_shadow_detector(y_m):
    f = synthesize_frame(probe_pose(y_m=y_m), NECK, ONES, None, CFG, AC, 1)
    r = detect_shadow(f.image)
    assert not r.left and not r.right


def test_column_gain_validation_and_partial_coupling():
    assert np.allclose(column_gain(np.full(CFG.n_elements, 0.5), CFG), 0.25)  # two-way
    with pytest.raises(RsvError, match="coupling"):
        column_gain(np.ones(5), CFG)
    with pytest.raises(RsvError, match="NaN"):
        column_gain(np.full(CFG.n_elements, np.nan), CFG)


def test_indentation_compresses_tissue_without_gap_or_skipped_anatomy():
    d = 0.004
    X = probe_pose(y_m=0.02, face_z_m=-d)  # pressed 4 mm into the neck, lateral to the trachea
    f_flat = synthesize_frame(probe_pose(y_m=0.02), NECK, ONES, None, CFG, AC, 1)
    f_press = synthesize_frame(X, NECK, ONES, np.full(CFG.n_cols, d), CFG, AC, 1)
    col = 127
    flat, press = f_flat.labels[:, col], f_press.labels[:, col]
    assert press[0] == T["skin"]  # no air gap, the skin is imaged first
    for tissue in ("skin", "fat", "strap_muscle"):
        assert T[tissue] in press  # nothing skipped
    # Superficial layers (within D_c) are squeezed by lam = 1 - d / (D_c + T / 2).
    ratio = np.count_nonzero(press == T["fat"]) / np.count_nonzero(flat == T["fat"])
    lam = 1.0 - d / (CFG.compression_depth_m + 0.5 * CFG.compression_transition_m)
    assert ratio == pytest.approx(lam, abs=0.03)
    # Deep tissue is not displaced: below D_c + T - d, image depth z shows undeformed z + d.
    k = int(0.030 / CFG.dz)
    shift = int(round(d / CFG.dz))
    assert np.mean(press[k : k + 200] == flat[k + shift : k + shift + 200]) > 0.98
    # Without speed-of-sound effects the labels are exactly the sampler at pixel_points_N.
    cfg = ProbeConfig(model_speed_of_sound=False)
    f = synthesize_frame(X, NECK, ONES, np.full(cfg.n_cols, d), cfg, AC, 1)
    assert np.array_equal(f.labels, NECK(pixel_points_N(X, cfg, np.full(cfg.n_cols, d))))


def test_same_seed_and_pose_give_identical_frames_other_seed_other_speckle():
    X = probe_pose(x_m=0.003, y_m=-0.01, roll_rad=0.1)
    a = synthesize_frame(X, NECK, ONES, None, CFG, AC, 5)
    b = synthesize_frame(X.copy(), NECK, ONES.copy(), None, CFG, AC, 5)
    assert a.image.tobytes() == b.image.tobytes()
    assert a.envelope.tobytes() == b.envelope.tobytes()
    assert np.array_equal(a.labels, b.labels)
    c = synthesize_frame(X, NECK, ONES, None, CFG, AC, 6)
    assert np.array_equal(a.labels, c.labels)
    assert a.image.tobytes() != c.image.tobytes()
    # In a homogeneous region the speckle of two seeds is uncorrelated.
    # (The rolled face leaves an air gap that shadows whole columns, so compare level poses.)
    X = probe_pose(x_m=0.003, y_m=-0.01)
    e1 = synthesize_frame(X, HOMOGENEOUS, ONES, None, CFG, AC, 5).envelope[50:850]
    e2 = synthesize_frame(X, HOMOGENEOUS, ONES, None, CFG, AC, 6).envelope[50:850]
    assert abs(np.corrcoef(e1.ravel(), e2.ravel())[0, 1]) < 0.02


def test_speckle_moves_with_the_tissue_under_lateral_motion():
    a = synthesize_frame(probe_pose(), HOMOGENEOUS, ONES, None, CFG, AC, 1).envelope
    b = synthesize_frame(probe_pose(y_m=CFG.dy), HOMOGENEOUS, ONES, None, CFG, AC, 1).envelope
    # P y = -N y: moving the probe +dy along N y moves the tissue one column right in the image.
    r = np.corrcoef(a[50:850, 5:-6].ravel(), b[50:850, 6:-5].ravel())[0, 1]
    assert r > 0.99


def _turned(yaw_rad=0.0, pitch_rad=0.0):
    cy, sy, cp, sp = np.cos(yaw_rad), np.sin(yaw_rad), np.cos(pitch_rad), np.sin(pitch_rad)
    Rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    Ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    X = probe_pose(face_z_m=-0.01)  # 1 cm inside the homogeneous tissue: no air under the face
    X[:3, :3] = Rz @ Ry @ X[:3, :3]
    return X


@pytest.mark.parametrize(
    ("yaw_deg", "pitch_deg"), [(0.0, 0.0), (7.0, 0.0), (0.0, 10.0), (30.0, 5.0), (90.0, 0.0)]
)
def test_correlation_falls_monotonically_with_elevational_shift(yaw_deg, pitch_deg):
    X0 = _turned(np.radians(yaw_deg), np.radians(pitch_deg))
    shifts = np.arange(0.0, 2.0001e-3, 0.25e-3)
    base = synthesize_frame(X0, HOMOGENEOUS, ONES, None, CFG, AC, 1).envelope[50:850]
    corr = []
    for dx in shifts:
        X = X0.copy()
        X[:3, 3] += dx * X0[:3, 0]  # along the probe's elevation axis
        e = synthesize_frame(X, HOMOGENEOUS, ONES, None, CFG, AC, 1).envelope
        corr.append(np.corrcoef(base.ravel(), e[50:850].ravel())[0, 1])
    corr = np.array(corr)
    assert corr[0] == pytest.approx(1.0)
    assert np.all(np.diff(corr) < -0.02)  # strictly falling, by more than the estimate noise
    assert 0.3 < corr[4] < 0.6  # about half at 1 mm for a 2 mm slice thickness
    assert corr[-1] < 0.1


def test_slow_tissue_looks_thicker_as_on_a_scanner_assuming_c0():
    X = probe_pose(y_m=0.02)
    on = synthesize_frame(X, NECK, ONES, None, CFG, AC, 1).labels[:, 127]
    off = synthesize_frame(
        X, NECK, ONES, None, ProbeConfig(model_speed_of_sound=False), AC, 1
    ).labels[:, 127]
    fat_on = np.count_nonzero(on == T["fat"])
    fat_off = np.count_nonzero(off == T["fat"])
    c_fat = AC["fat"].speed_of_sound_m_s
    assert fat_off == pytest.approx(0.003 / CFG.dz, abs=1)
    assert fat_on / fat_off == pytest.approx(CFG.speed_of_sound_m_s / c_fat, abs=0.02)


def test_pose_off_the_phantom_gives_a_dark_image_without_error():
    X = probe_pose(face_z_m=0.05)  # 5 cm above the skin, in air
    for cpl in (ONES, np.zeros(CFG.n_elements)):
        f = synthesize_frame(X, NECK, cpl, None, CFG, AC, 1)
        assert f.image.shape == CFG.shape
        assert f.image.mean() < 2.0
        assert np.all(f.labels == T["outside"])


def test_bad_inputs_raise_clear_errors():
    X = probe_pose()
    bad = X.copy()
    bad[0, 3] = np.nan
    with pytest.raises(RsvError, match="NaN"):
        synthesize_frame(bad, NECK, ONES, None, CFG, AC, 1)
    with pytest.raises(RsvError, match="indentation_m"):
        synthesize_frame(X, NECK, ONES, np.zeros(3), CFG, AC, 1)
    with pytest.raises(RsvError, match="label_sampler"):
        synthesize_frame(X, lambda p: np.zeros(3, np.uint8), ONES, None, CFG, AC, 1)
    with pytest.raises(RsvError, match="tissue id"):
        synthesize_frame(X, lambda p: np.full(p.shape[:-1], 200, np.uint8), ONES, None, CFG, AC, 1)


def _column_masks():
    from rsv_drake.guidance.detectors import shadow_margin_columns

    scattered = np.zeros(CFG.n_cols, dtype=bool)
    scattered[[0, 1, 40, 41, 42, 120, 200, CFG.n_cols - 1]] = True
    return {
        "margins": shadow_margin_columns(CFG.n_cols, 0.05),
        "scattered": scattered,
        "none": np.zeros(CFG.n_cols, dtype=bool),
    }


@pytest.mark.parametrize("name", ["margins", "scattered", "none"])
def test_wanted_columns_are_those_of_the_full_frame_bit_for_bit(name):
    wanted = _column_masks()[name]
    X = probe_pose(y_m=0.006)
    cpl = ONES.copy()
    cpl[:20] = 0.3  # a partly coupled edge: the column gain varies across the margin
    d = np.linspace(0.0, 0.003, CFG.n_cols)  # uneven indentation
    full = synthesize_frame(X, NECK, cpl, d, CFG, AC, 5)
    part = synthesize_frame(X, NECK, cpl, d, CFG, AC, 5, columns=wanted)
    assert np.array_equal(part.image[:, wanted], full.image[:, wanted])
    assert np.array_equal(part.envelope[:, wanted], full.envelope[:, wanted])
    assert not part.image[:, ~wanted].any() and not part.envelope[:, ~wanted].any()
    assert np.array_equal(part.labels, full.labels)
    assert np.array_equal(part.column_gain, full.column_gain)
    again = synthesize_frame(X, NECK, cpl, d, CFG, AC, 5)  # the scratch arrays are reused
    assert np.array_equal(again.image, full.image)
    lean = synthesize_frame(X, NECK, cpl, d, CFG, AC, 5, columns=wanted, envelope=False)
    assert lean.envelope is None and np.array_equal(lean.image, part.image)
    assert np.array_equal(lean.labels, part.labels)


def test_wanted_columns_must_be_one_bool_per_column():
    with pytest.raises(RsvError, match="one value per image column"):
        synthesize_frame(probe_pose(), NECK, ONES, None, CFG, AC, 1, columns=np.ones(3, bool))
    with pytest.raises(RsvError, match="bool"):
        synthesize_frame(probe_pose(), NECK, ONES, None, CFG, AC, 1, columns=np.ones(CFG.n_cols))


def test_the_shadow_detector_decides_the_same_on_a_margins_only_frame():
    from rsv_drake.guidance.detectors import shadow_margin_columns

    margins = shadow_margin_columns(CFG.n_cols, 0.05)
    X = probe_pose(y_m=-0.013)
    for cpl in (ONES, np.where(np.arange(CFG.n_elements) < CFG.n_elements // 4, 0.0, 1.0)):
        full = detect_shadow(synthesize_frame(X, NECK, cpl, None, CFG, AC, 1).image)
        frame = synthesize_frame(X, NECK, cpl, None, CFG, AC, 1, columns=margins)
        part = detect_shadow(frame.image)
        assert part == full
    assert part.left and not part.right  # the uncoupled left quarter: a shadow, seen in both
