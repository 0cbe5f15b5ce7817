"""The compression model conserves tissue area in the image plane (issue 22, item 2).

Truth is computed another way: the gland's cross-section area of an analytic ellipse (pi a b)
against the imaged gland's pixel count, and the numpy model against the compiled kernels.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from rsv_drake.imaging._kernels import label_points, undeformed_at
from rsv_drake.imaging.bmode import synthesize_frame
from rsv_drake.imaging.probe import (
    ProbeConfig,
    compression_parameters,
    pixel_points_N,
    undeformed_coordinates,
)
from rsv_drake.imaging.sampling import VolumeLabelSampler
from rsv_drake.imaging.testing import probe_pose
from rsv_drake.imaging.tissue import TissueAcoustics
from rsv_drake.phantom.labels import TISSUE_IDS as T

CFG = ProbeConfig(model_speed_of_sound=False)
AC = TissueAcoustics()
ONES = np.ones(CFG.n_elements)

# A gland just under a flat skin (N z = 0, tissue at z < 0): an elliptic cylinder along x whose
# top is 3 mm deep, inside the compliant layer the probe squeezes.
SEMI_Y, SEMI_T, CENTRE_T = 0.008, 0.0045, 0.0075


def _gland(points: np.ndarray) -> np.ndarray:
    p = np.asarray(points, dtype=float)
    t = -p[..., 2]
    inside = (p[..., 1] / SEMI_Y) ** 2 + ((t - CENTRE_T) / SEMI_T) ** 2 <= 1.0
    out = np.where(t >= 0.0, T["fat"], 0).astype(np.uint8)
    out[inside & (t >= 0.0)] = T["thyroid"]
    return out


def _gland_volume_sampler() -> VolumeLabelSampler:
    h = 0.05e-3
    y = np.arange(-0.03, 0.03, h)
    z = np.arange(-0.05, 0.002, h)
    x = np.array([-h, 0.0, h])
    grid = np.stack(np.meshgrid(x, y, z, indexing="ij"), axis=-1)
    return VolumeLabelSampler(_gland(grid), np.array([x[0], y[0], z[0]]), np.full(3, h))


def _level_skin_indentation(X: np.ndarray, cfg: ProbeConfig) -> np.ndarray:
    """Each column's face depth below the flat skin z = 0, along the beam (the contact model's)."""
    R = X[:3, :3]
    y = -0.5 * cfg.width_m + (np.arange(cfg.n_cols) + 0.5) * cfg.dy
    face_z = X[2, 3] + y * R[2, 1]
    return np.clip(face_z / R[2, 2], 0.0, None)


def _imaged_area(cfg: ProbeConfig, X: np.ndarray) -> float:
    labels = _gland(pixel_points_N(X, cfg, _level_skin_indentation(X, cfg)))
    return np.count_nonzero(labels == T["thyroid"]) * cfg.dy * cfg.dz


def test_numpy_model_and_compiled_kernel_agree():
    comp = compression_parameters(CFG)
    z = np.linspace(0.0, 0.04, 4001)
    for d in (0.0, 0.001, 0.004, 0.009):
        off, r = undeformed_coordinates(z, d, CFG)
        for zi, oi, ri in zip(z[::37], off[::37], r[::37], strict=True):
            o2, r2 = undeformed_at(zi, d, comp)
            assert o2 == pytest.approx(oi, abs=1e-12)
            assert r2 == pytest.approx(ri, abs=1e-12)


@pytest.mark.parametrize("d", [0.001, 0.004, 0.008])
def test_the_squeeze_starts_at_the_skin_is_continuous_and_totals_the_indentation(d):
    z = np.linspace(0.0, 0.04, 40001)
    off, r = undeformed_coordinates(z, d, CFG)
    t = off + d  # undeformed depth below the skin
    assert t[0] == pytest.approx(0.0)
    assert np.all(np.diff(t) > 0)
    # No jump anywhere: the steepest step is the squeeze's 1 / lam times the sample spacing.
    lam = 1.0 - d / (CFG.compression_depth_m + 0.5 * CFG.compression_transition_m)
    assert np.max(np.diff(t)) <= (z[1] - z[0]) / lam * (1 + 1e-9)
    assert np.max(np.abs(np.diff(r))) < 1e-3  # r fades smoothly: no tear in the image
    # Area conservation, locally: dt/dz (axial stretch back) is 1 / r (lateral squeeze back).
    dtdz = np.diff(t) / np.diff(z)
    assert np.allclose(dtdz * 0.5 * (r[1:] + r[:-1]), 1.0, atol=1e-3)
    deep = z > CFG.compression_depth_m + CFG.compression_transition_m
    assert np.allclose(t[deep], z[deep] + d) and np.all(r[deep] == 1.0)


@pytest.mark.parametrize("d", [0.002, 0.004, 0.006])
def test_a_gland_just_under_the_skin_keeps_its_imaged_area(d):
    truth = math.pi * SEMI_Y * SEMI_T
    area = _imaged_area(CFG, probe_pose(face_z_m=-d))
    assert area == pytest.approx(truth, rel=0.01)
    # The axial squeeze alone (the earlier model) loses what it squeezes.
    old = ProbeConfig(
        model_speed_of_sound=False, compression_widening=False, compression_transition_m=0.0
    )
    lost = _imaged_area(old, probe_pose(face_z_m=-d)) / truth - 1.0
    assert lost < -0.8 * d / old.compression_depth_m


@pytest.mark.parametrize("roll_rad", [0.05, -0.1])
def test_a_rolled_probe_keeps_the_area_within_two_percent(roll_rad):
    # Rolled about its x, the face is pressed 4 mm at its centre and 4 -+ 1 to 2 mm at its edges.
    X = probe_pose(face_z_m=-0.004, roll_rad=roll_rad)
    d_col = _level_skin_indentation(X, CFG)
    assert d_col.max() - d_col.min() > 0.03 * abs(roll_rad)
    labels = _gland(pixel_points_N(X, CFG, d_col))
    # The top row of every column is the skin: nothing above it (air) is imaged.
    assert np.all(labels[0] != 0)
    assert _imaged_area(CFG, X) == pytest.approx(math.pi * SEMI_Y * SEMI_T, rel=0.02)


def test_off_centre_the_gland_widens_about_the_probe_axis_and_keeps_its_area():
    # The squeezed layer's field of view narrows to lam x 38 mm (26 mm at 4 mm): 3 mm off
    # centre the 16 mm gland still lies inside it.
    d = 0.004
    truth = math.pi * SEMI_Y * SEMI_T
    X = probe_pose(y_m=0.003, face_z_m=-d)
    assert _imaged_area(CFG, X) == pytest.approx(truth, rel=0.01)


def test_fast_path_kernels_image_the_same_labels_as_the_points():
    d = 0.004
    X = probe_pose(y_m=0.003, face_z_m=-d, roll_rad=0.05)
    d_col = _level_skin_indentation(X, CFG)
    sampler = _gland_volume_sampler()
    f = synthesize_frame(X, sampler, ONES, d_col, CFG, AC, 1, envelope=False)
    expected = sampler(pixel_points_N(X, CFG, d_col))
    assert np.mean(f.labels == expected) > 0.9999
    # The materialised points of label_points are pixel_points_N's too.
    R = X[:3, :3]
    y = -0.5 * CFG.width_m + (np.arange(CFG.n_cols) + 0.5) * CFG.dy
    face = X[:3, 3][None, :] + y[:, None] * R[:, 1][None, :]
    out = np.empty((CFG.n_cols, CFG.n_rows, 3))
    label_points(
        face,
        np.ascontiguousarray(R[:, 2]),
        d_col,
        CFG.dz,
        CFG.n_rows,
        compression_parameters(CFG),
        out,
    )
    assert np.allclose(out.transpose(1, 0, 2), pixel_points_N(X, CFG, d_col), atol=1e-12)
    # The gland's imaged area through the synthesizer (fast path) is its true area.
    X = probe_pose(y_m=0.003, face_z_m=-d)
    f = synthesize_frame(X, sampler, ONES, np.full(CFG.n_cols, d), CFG, AC, 1, envelope=False)
    area = np.count_nonzero(f.labels == T["thyroid"]) * CFG.dy * CFG.dz
    assert area == pytest.approx(math.pi * SEMI_Y * SEMI_T, rel=0.01)


def _curved_neck(points: np.ndarray, radius: float = 0.055) -> np.ndarray:
    """A round neck (skin apex at z = 0) with a 24 x 14 mm gland whose top is 3 mm deep."""
    p = np.asarray(points, dtype=float)
    rad = np.hypot(p[..., 1], p[..., 2] + radius)
    t = radius - rad  # depth below the skin, radially
    out = np.where(t >= 0.0, T["fat"], 0).astype(np.uint8)
    gland = (p[..., 1] / 0.012) ** 2 + ((t - 0.010) / 0.007) ** 2 <= 1.0
    out[gland & (t >= 0.0)] = T["thyroid"]
    return out


@pytest.mark.parametrize("width_m", [0.038, 0.06])
def test_a_flat_face_on_a_curved_neck_keeps_the_area(width_m):
    # Pressed 2 and 4 mm at the apex of a 55 mm radius neck, the face's indentation falls
    # toward its edges (to nothing 15-21 mm out): the squeeze and the widening vary across the
    # face. The imaged gland keeps the area it has under the unpressed face within 0.3 %.
    cfg = ProbeConfig(
        width_m=width_m, lateral_spacing_m=0.15e-3 * width_m / 0.038, model_speed_of_sound=False
    )
    y = -0.5 * cfg.width_m + (np.arange(cfg.n_cols) + 0.5) * cfg.dy
    skin_z = np.sqrt(np.maximum(0.055**2 - y**2, 0.0)) - 0.055

    def area(d: float, config: ProbeConfig) -> float:
        d_col = np.clip(skin_z + d, 0.0, None)
        labels = _curved_neck(pixel_points_N(probe_pose(face_z_m=-d), config, d_col))
        return np.count_nonzero(labels == T["thyroid"]) * config.dy * config.dz

    free = area(0.0, cfg)
    for d in (0.002, 0.004):
        assert area(d, cfg) == pytest.approx(free, rel=0.003)
    old = dataclasses.replace(cfg, compression_widening=False, compression_transition_m=0.0)
    assert area(0.004, old) < 0.85 * free
