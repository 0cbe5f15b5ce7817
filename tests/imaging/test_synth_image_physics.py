"""Synthesizer physics: speckle statistics, point spread function, tissue contrast, shadowing."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from synth_helpers import fwhm_samples

from rsv_drake.imaging.bmode import synthesize_frame
from rsv_drake.imaging.probe import ProbeConfig, pixels_to_N
from rsv_drake.imaging.testing import AnalyticNeck, homogeneous_sampler, probe_pose
from rsv_drake.imaging.tissue import TissueAcoustics
from rsv_drake.phantom.labels import TISSUE_IDS as T

CFG = ProbeConfig()
AC = TissueAcoustics()
ONES = np.ones(CFG.n_elements)


@pytest.mark.parametrize("seed", [1, 7])
def test_speckle_envelope_is_rayleigh(seed):
    f = synthesize_frame(probe_pose(), homogeneous_sampler("thyroid"), ONES, None, CFG, AC, seed)
    env = f.envelope[100:850, 10:-10].astype(float)
    ratio = env.mean() / env.std()
    assert ratio == pytest.approx(1.91, abs=0.15)
    # The grain is set by the PSF, not by the pixels: neighbours along depth are correlated.
    a = env[:-1].ravel() - env.mean()
    b = env[1:].ravel() - env.mean()
    assert 0.2 < np.mean(a * b) / env.var() < 0.9


def test_low_scatterer_density_gives_sub_rayleigh_speckle():
    ac = TissueAcoustics.with_overrides({"thyroid": {"scatterer_density_per_mm3": 20.0}})
    f = synthesize_frame(probe_pose(), homogeneous_sampler("thyroid"), ONES, None, CFG, ac, 3)
    env = f.envelope[100:850, 10:-10].astype(float)
    assert env.mean() / env.std() < 1.7


def _point_target_frame(row: int, col: int, config: ProbeConfig):
    ac = TissueAcoustics.with_overrides(
        {
            "cyst": {"speed_of_sound_m_s": 1540.0, "impedance_mrayl": 1.5},
            "lesion": {"speed_of_sound_m_s": 1540.0, "impedance_mrayl": 1.5, "backscatter_db": 60},
        }
    )
    X = probe_pose()
    p0 = pixels_to_N(X, row, col, config)

    def sampler(p):
        near = np.sum((p - p0) ** 2, axis=-1) < (0.02e-3) ** 2
        inside = np.where(near, T["lesion"], T["cyst"])
        return np.where(p[..., 2] > 0, T["outside"], inside).astype(np.uint8)

    return synthesize_frame(X, sampler, np.ones(config.n_elements), None, config, ac, 1)


@pytest.mark.parametrize(
    ("config", "row", "col"),
    [
        (CFG, 450, 127),
        (CFG, 200, 40),
        (ProbeConfig(frequency_hz=7.5e6, bandwidth_fraction=0.6, f_number=3.0), 600, 180),
    ],
)
def test_point_target_fwhm_matches_theory(config, row, col):
    env = _point_target_frame(row, col, config).envelope.astype(float)
    r, c = np.unravel_index(np.argmax(env), env.shape)
    assert (r, c) == (row, col)
    axial = fwhm_samples(env[:, c], r) * config.dz
    lateral = fwhm_samples(env[r, :], c) * config.dy
    assert axial == pytest.approx(config.axial_fwhm_theory_m, rel=0.25)
    assert lateral == pytest.approx(config.lateral_fwhm_theory_m, rel=0.25)


@pytest.fixture(scope="module")
def neck_frame():
    X = probe_pose(x_m=0.005, y_m=-0.013)  # over the right lobe, in the plane of its cyst
    return synthesize_frame(X, AnalyticNeck(), ONES, None, CFG, AC, 1)


def _interior(labels, names, erode=(21, 5)):
    mask = np.isin(labels, [T[n] for n in names]).astype(np.uint8)
    return cv2.erode(mask, np.ones(erode, np.uint8)).astype(bool)


def test_anatomy_contrast(neck_frame):
    img = neck_frame.image.astype(float)
    lab = neck_frame.labels
    thyroid = img[_interior(lab, ["thyroid"])].mean()
    for anechoic in (["cyst"], ["carotid", "jugular"]):
        m = _interior(lab, anechoic)
        assert m.sum() > 500, anechoic
        assert img[m].mean() < 0.10 * thyroid, anechoic
    muscle = img[_interior(lab, ["strap_muscle"])].mean()
    assert thyroid > muscle * 1.1
    assert 60 < thyroid < 200  # mid-grey at the default gain


def test_trachea_bright_interface_then_total_shadow(neck_frame):
    img = neck_frame.image.astype(float)
    lab = neck_frame.labels
    cols = np.where((lab == T["trachea_air"]).any(axis=0))[0]
    assert cols.size > 40
    above, below, interface = [], [], []
    for c in cols[5:-5]:
        ring = np.where(lab[:, c] == T["cartilage"])[0][0]
        air = np.where(lab[:, c] == T["trachea_air"])[0][0]
        above.append(img[40 : ring - 10, c])
        below.append(img[air + 20 :, c])
        interface.append(img[air - 3 : air + 3, c].max())
    above_mean = np.concatenate(above).mean()
    assert np.concatenate(below).mean() < 0.05 * above_mean
    assert np.median(interface) > 200  # bright air interface


def test_labels_follow_the_clinical_layer_order(neck_frame):
    column = neck_frame.labels[:, 127]  # through the lobe centre
    first = {}
    for i, v in enumerate(column):
        first.setdefault(int(v), i)
    assert column[0] == T["skin"]  # the image starts at the skin
    assert first[T["skin"]] < first[T["fat"]] < first[T["strap_muscle"]] < first[T["thyroid"]]


def test_specular_echoes_fade_where_the_interface_is_steep():
    f = synthesize_frame(probe_pose(y_m=0.0), AnalyticNeck(), ONES, None, CFG, AC, 1)
    img, lab = f.image.astype(float), f.labels
    centre = CFG.n_cols // 2
    side = centre + int(round(0.007 / CFG.dy))  # air wall tilted ~55 degrees from the lateral

    def interface_peak(col, img=img):
        air = np.where(lab[:, col] == T["trachea_air"])[0][0]
        return img[air - 3 : air + 3, col].max()

    assert interface_peak(centre) > 200
    assert interface_peak(side) < 0.6 * interface_peak(centre)
    flat = synthesize_frame(
        probe_pose(y_m=0.0),
        AnalyticNeck(),
        ONES,
        None,
        ProbeConfig(specular_width_deg=90.0),
        AC,
        1,
    )
    # Without directivity the steep wall is bright.
    assert interface_peak(side, flat.image.astype(float)) > 200
