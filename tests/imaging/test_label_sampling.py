"""Label samplers: the voxel lookup, its fused fast path, and the analytic neck."""

from __future__ import annotations

import numpy as np
import pytest

from rsv_drake.errors import RsvError
from rsv_drake.imaging.bmode import synthesize_frame
from rsv_drake.imaging.probe import ProbeConfig
from rsv_drake.imaging.sampling import VolumeLabelSampler
from rsv_drake.imaging.testing import AnalyticNeck, probe_pose
from rsv_drake.imaging.tissue import TissueAcoustics
from rsv_drake.phantom.labels import TISSUE_IDS as T


@pytest.fixture(scope="module")
def neck_volume():
    neck = AnalyticNeck()
    vol, origin, spacing = neck.voxelize(spacing_m=0.4e-3, half_extent_m=(0.004, 0.03))
    return neck, VolumeLabelSampler(vol, origin, spacing), vol, origin, spacing


def test_voxel_lookup_matches_the_analytic_labels_at_voxel_centres(neck_volume):
    neck, sampler, vol, origin, spacing = neck_volume
    rng = np.random.default_rng(0)
    idx = rng.integers(0, vol.shape, size=(2000, 3))
    centres = origin + idx * spacing
    assert np.array_equal(sampler(centres), vol[tuple(idx.T)])
    assert np.mean(sampler(centres) == neck(centres)) > 0.99  # (rounding on shape boundaries)
    # Nearest voxel: a point a third of a voxel off still gets that voxel's label.
    assert np.array_equal(sampler(centres + spacing / 3), vol[tuple(idx.T)])
    far = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 0.5]])
    assert np.all(sampler(far) == T["outside"])


def test_fast_path_gives_the_same_frame_as_the_generic_sampler(neck_volume):
    _, sampler, *_ = neck_volume
    cfg = ProbeConfig()
    ac = TissueAcoustics()
    X = probe_pose(x_m=0.001, y_m=-0.01, face_z_m=-0.002, roll_rad=0.05)
    d = np.full(cfg.n_cols, 0.002)
    ones = np.ones(cfg.n_elements)
    fast = synthesize_frame(X, sampler, ones, d, cfg, ac, 3)
    generic = synthesize_frame(X, lambda p: sampler(p), ones, d, cfg, ac, 3)
    assert np.array_equal(fast.labels, generic.labels)
    assert fast.image.tobytes() == generic.image.tobytes()


def test_bad_volumes_raise():
    with pytest.raises(RsvError):
        VolumeLabelSampler(np.zeros((2, 2), np.uint8), np.zeros(3), np.ones(3))
    with pytest.raises(RsvError):
        VolumeLabelSampler(np.zeros((2, 2, 2), np.float32), np.zeros(3), np.ones(3))
    with pytest.raises(RsvError):
        VolumeLabelSampler(np.zeros((2, 2, 2), np.uint8), np.zeros(3), np.array([1.0, 0.0, 1.0]))


def test_scatterer_field_statistics_and_occupancy():
    from rsv_drake.imaging._kernels import sample_scatterers
    from rsv_drake.imaging.bmode import _seed_hash

    rng = np.random.default_rng(1)
    pts = rng.uniform(-0.02, 0.02, size=(100_000, 3))
    one = np.array([0.0]), np.array([1.0])
    inv_cell = 1.0 / np.array([0.5e-3, 0.1e-3, 0.04e-3])
    elev = np.array([1.0, 0.0, 0.0])
    full = sample_scatterers(pts, elev, *one, inv_cell, _seed_hash(9), np.uint64(1 << 24))
    assert abs(full.mean()) < 0.01
    assert full[:, 0].var() == pytest.approx(0.5, rel=0.03)
    assert full[:, 1].var() == pytest.approx(0.5, rel=0.03)
    assert abs(np.corrcoef(full[:, 0], full[:, 1])[0, 1]) < 0.02
    quarter = sample_scatterers(pts, elev, *one, inv_cell, _seed_hash(9), np.uint64(1 << 22))
    occupied = np.mean(np.abs(quarter[:, 0]) + np.abs(quarter[:, 1]) > 0)
    assert occupied == pytest.approx(0.25, abs=0.01)
    # World-anchored: the same points give the same values; another seed other values.
    again = sample_scatterers(pts, elev, *one, inv_cell, _seed_hash(9), np.uint64(1 << 24))
    assert np.array_equal(full, again)
    other = sample_scatterers(pts, elev, *one, inv_cell, _seed_hash(10), np.uint64(1 << 24))
    assert abs(np.corrcoef(full[:, 0], other[:, 0])[0, 1]) < 0.02
