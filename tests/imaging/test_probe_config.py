"""Probe configuration: defaults required by the issue, validation, geometry and compression."""

from __future__ import annotations

import numpy as np
import pytest

from rsv_drake.errors import RsvError
from rsv_drake.imaging.probe import (
    ProbeConfig,
    column_elements,
    pixel_points_N,
    pixel_points_P,
    pixels_to_N,
    undeformed_coordinates,
)
from rsv_drake.imaging.testing import probe_pose


def test_defaults_match_the_issue():
    cfg = ProbeConfig()
    assert cfg.frequency_hz == 12e6
    assert cfg.width_m == pytest.approx(0.038)
    assert cfg.depth_m == pytest.approx(0.045)
    assert cfg.n_elements >= 128
    assert cfg.dz <= 0.1e-3 + 1e-12
    assert cfg.dy <= 0.15e-3 + 1e-12
    # Pixels finer than the PSF so speckle is not pixel-limited.
    assert cfg.dz < cfg.axial_fwhm_theory_m
    assert cfg.dy < cfg.lateral_fwhm_theory_m
    assert cfg.shape == (900, 254)


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"depth_m": 0.0}, "depth_m"),
        ({"depth_m": -0.01}, "depth_m"),
        ({"frequency_hz": -1.0}, "frequency_hz"),
        ({"frequency_hz": float("nan")}, "frequency_hz"),
        ({"n_elements": 300}, "n_elements"),
        ({"n_elements": 0}, "n_elements"),
        ({"f_number": 0.0}, "f_number"),
        ({"gain_db": float("inf")}, "gain_db"),
        ({"scatterer_cell_m": (0.0, 1e-4, 1e-4)}, "scatterer_cell_m"),
    ],
)
def test_impossible_configurations_raise_one_line_errors(changes, field):
    with pytest.raises(RsvError) as info:
        ProbeConfig(**changes)
    message = str(info.value)
    assert field in message
    assert "\n" not in message


def test_pixel_points_P_grid():
    cfg = ProbeConfig()
    pts = pixel_points_P(cfg)
    assert pts.shape == (900, 254, 3)
    assert pts[0, 0, 1] == pytest.approx(-0.019 + cfg.dy / 2)
    assert pts[0, -1, 1] == pytest.approx(0.019 - cfg.dy / 2)
    assert pts[0, 0, 2] == pytest.approx(cfg.dz / 2)
    assert np.all(pts[..., 0] == 0.0)


def test_columns_map_to_elements_by_lateral_position():
    cfg = ProbeConfig()
    e = column_elements(cfg)
    assert e[0] == 0 and e[-1] == cfg.n_elements - 1
    assert np.all(np.diff(e) >= 0)
    assert set(np.unique(e)) == set(range(cfg.n_elements))


def test_compression_model_is_continuous_and_starts_at_the_skin():
    cfg = ProbeConfig(compression_depth_m=0.025, compression_transition_m=0.0)
    d, dc = 0.004, 0.025
    z = np.array([0.0, 0.5 * (dc - d), dc - d - 1e-9, dc - d, 0.03])
    s, _ = undeformed_coordinates(z, d, cfg)
    assert s[0] == pytest.approx(-d)  # image row 0 shows the undeformed skin
    assert s[1] == pytest.approx(0.5 * dc - d)  # linear squeeze of [0, D_c] into [0, D_c - d]
    assert s[2] == pytest.approx(s[3], abs=1e-8)  # continuous at the compression depth
    assert s[4] == pytest.approx(0.03)  # deeper tissue is not displaced
    assert np.all(np.diff(s) >= 0)


def test_pixels_to_N_with_pose_indentation_and_elevation():
    cfg = ProbeConfig()
    X = probe_pose(x_m=0.01, y_m=0.002, face_z_m=-0.003)
    d = np.full(cfg.n_cols, 0.003)
    pts = pixel_points_N(X, cfg, d)
    # Row 0 of every column is at the undeformed skin (z = 0 in N), P z = -N z.
    lam = 1.0 - 0.003 / (cfg.compression_depth_m + 0.5 * cfg.compression_transition_m)
    assert np.allclose(pts[0, :, 2], -cfg.dz / 2 / lam, atol=1e-9)
    # Column 0 is at the most negative P y = most positive N y.
    assert pts[0, 0, 1] > pts[0, -1, 1]
    p = pixels_to_N(X, 10, 20, cfg, d, elevation_m=0.001)
    assert p[0] == pytest.approx(0.011)
    with pytest.raises(RsvError, match="NaN"):
        pixels_to_N(np.full((4, 4), np.nan), 0, 0, cfg)
    with pytest.raises(RsvError, match="indentation_m"):
        pixels_to_N(X, 0, 0, cfg, np.zeros(3))
