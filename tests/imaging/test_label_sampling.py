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
    from rsv_drake.imaging._kernels import sample_field
    from rsv_drake.imaging.bmode import _lattice, _seed_hash
    from rsv_drake.imaging.psf import elevation_half_length

    cfg = ProbeConfig()
    half = elevation_half_length(cfg)
    lat = _lattice(cfg, np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, -1.0]), half)
    assert list(lat.perm) == [0, 1, 2]  # transverse view: coarse along the neck axis N x
    rng = np.random.default_rng(1)
    pts = rng.uniform(-0.02, 0.02, size=(100_000, 3))

    def field(seed, q16=1 << 16):
        args = (lat.perm, lat.inv_cell, half, lat.rates, lat.n_cells, lat.norm)
        return sample_field(pts, *args, _seed_hash(seed), np.uint64(q16))

    full = field(9)
    assert abs(full.mean()) < 0.01
    assert full[:, 0].var() == pytest.approx(0.5, rel=0.05)
    assert full[:, 1].var() == pytest.approx(0.5, rel=0.05)
    assert abs(np.corrcoef(full[:, 0], full[:, 1])[0, 1]) < 0.02
    # A quarter occupancy keeps the mean intensity (amplitudes are scaled in the frame loop).
    quarter = field(9, 1 << 14)
    assert np.mean(np.sum(quarter**2, axis=1)) == pytest.approx(0.25, rel=0.05)
    # World-anchored: the same points give the same values; another seed other values.
    assert np.array_equal(full, field(9))
    assert abs(np.corrcoef(full[:, 0], field(10)[:, 0])[0, 1]) < 0.02
    # A longitudinal view moves the coarse axis to N y.
    turned = _lattice(cfg, np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, -1.0]), half)
    assert list(turned.perm) == [1, 0, 2]
