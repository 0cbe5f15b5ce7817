import numpy as np
import pytest

from rsv_drake.errors import RsvError
from rsv_drake.phantom.labels import TISSUE_IDS
from rsv_drake.phantom.neck import NeckGeometry
from rsv_drake.segmentation.data import (
    DomainRandomization,
    PoseRanges,
    SynthesizedSweepSource,
    column_indentation,
    element_coupling,
    randomize_config,
    sample_probe_pose,
    skin_frame,
    target_mask,
)

NECK = NeckGeometry()


def test_untilted_probe_on_the_apex():
    X = skin_frame(NECK, 0.01, 0.0)
    assert np.allclose(X[:3, 0], [1, 0, 0])  # x along the neck axis
    assert np.allclose(X[:3, 2], [0, 0, -1])  # z into the tissue
    assert np.allclose(X[:3, :3].T @ X[:3, :3], np.eye(3)) and np.isclose(
        np.linalg.det(X[:3, :3]), 1
    )
    assert np.allclose(X[:3, 3], [0.01, 0.0, 0.050])
    # Pushed 2 mm in: every element of a 38 mm face is inside the neck (skin drops ~3.6 mm at
    # 19 mm off the apex for a 60 x 50 mm ellipse, so the edges are in the air).
    X[:3, 3] += 0.002 * X[:3, 2]
    c = element_coupling(X, NECK, 0.038, 64)
    edge_drop = 0.05 - NECK.skin_z(0.019)
    assert edge_drop > 0.002
    # Elements more than y* off-centre, where skin_z(y*) = 48 mm, are uncoupled.
    y_star = NECK.semi_axis_y_m * np.sqrt(1 - (0.048 / 0.05) ** 2)
    s = (np.arange(64) + 0.5) / 64 * 0.038 - 0.019
    assert np.array_equal(c, np.abs(s) <= y_star)


def test_tilt_lifts_one_side_off_the_skin():
    rng = np.random.default_rng(0)
    ranges = PoseRanges(tilt_x_deg=0.0, yaw_z_deg=0.0, indentation_m=(0.004, 0.004))
    flat = [sample_probe_pose(rng, NECK, ranges, 64) for _ in range(20)]
    assert np.mean([p.coupling.mean() for p in flat]) > 0.9
    tilted = PoseRanges(tilt_x_deg=25.0, yaw_z_deg=0.0, indentation_m=(0.004, 0.004))
    lifted = 0
    for _ in range(50):
        p = sample_probe_pose(rng, NECK, tilted, 64)
        if abs(np.rad2deg(p.tilt_x_rad)) > 20:
            left, right = p.coupling[:16].mean(), p.coupling[-16:].mean()
            assert min(left, right) == 0.0 and max(left, right) == 1.0
            lifted += 1
    assert lifted >= 5


def test_pose_statistics_cover_both_lobes_and_beyond_the_poles():
    rng = np.random.default_rng(1)
    poses = [sample_probe_pose(rng, NECK) for _ in range(400)]
    ys = np.array([p.X_NP[1, 3] for p in poses])
    xs = np.array([p.X_NP[0, 3] for p in poses])
    assert 0.4 < np.mean(ys > 0) < 0.6
    assert np.all(np.abs(np.abs(ys) - 0.022) <= 0.012 + 0.005)
    assert xs.min() < -0.05 and xs.max() > 0.05 and np.all(np.abs(xs) <= 0.065)
    tilts = np.rad2deg([p.tilt_x_rad for p in poses])
    yaws = np.rad2deg([p.yaw_z_rad for p in poses])
    assert np.abs(tilts).max() <= 25 and np.abs(tilts).max() > 20
    assert np.abs(yaws).max() <= 10
    for p in poses[:20]:
        R = p.X_NP[:3, :3]
        assert np.allclose(R.T @ R, np.eye(3)) and np.isclose(np.linalg.det(R), 1.0)
        assert R[2, 2] < -0.55  # z still points into the neck (skin slope + tilt < 57 deg)
    same = sample_probe_pose(np.random.default_rng(5), NECK)
    again = sample_probe_pose(np.random.default_rng(5), NECK)
    assert np.array_equal(same.X_NP, again.X_NP)


def test_target_mask_drops_uncoupled_columns():
    labels = np.full((4, 8), TISSUE_IDS["fat"], dtype=np.uint8)
    labels[1:3, :] = TISSUE_IDS["thyroid"]
    labels[3, :] = TISSUE_IDS["lesion"]
    coupling = np.array([False, True, True, True])  # 4 elements over 8 columns
    m = target_mask(labels, coupling)
    assert m[:, :2].sum() == 0 and m[1:, 2:].all() and m[0].sum() == 0


def test_randomize_config_touches_only_known_fields():
    from dataclasses import dataclass

    @dataclass(frozen=True)
    class Cfg:
        gain_db: float = 0.0
        depth_m: float = 0.045
        other: int = 3

    out = randomize_config(Cfg(), np.random.default_rng(0), DomainRandomization())
    assert -3 <= out.gain_db <= 3 and 0.037 <= out.depth_m <= 0.055 and out.other == 3
    # offsets from the config's own preset, not absolute values
    shifted = randomize_config(Cfg(gain_db=-25.0), np.random.default_rng(0), DomainRandomization())
    assert shifted.gain_db == pytest.approx(out.gain_db - 25.0)

    @dataclass
    class Unrelated:
        x: float = 1.0

    with pytest.raises(RsvError, match="update DomainRandomization"):
        randomize_config(Unrelated(), np.random.default_rng(0), DomainRandomization())


def test_missing_synthesizer_is_a_clear_error(monkeypatch):
    import sys

    # A None entry in sys.modules makes the import fail, as on a tree without the synthesizer.
    monkeypatch.setitem(sys.modules, "rsv_drake.imaging.bmode", None)
    with pytest.raises(RsvError, match=r"synthesizer.*--source toy"):
        SynthesizedSweepSource([object()])


def test_column_indentation_follows_the_skin():
    X = skin_frame(NECK, 0.0, 0.0)
    X[:3, 3] += 0.003 * X[:3, 2]
    d = column_indentation(X, NECK, 0.038, 9)
    assert np.isclose(d[4], 0.003, atol=2e-6)  # centre column: the push itself
    assert np.all(np.diff(d[:5]) > 0) and np.allclose(d, d[::-1])  # skin falls off sideways
    s = (np.arange(9) + 0.5) / 9 * 0.038 - 0.019
    expected = np.clip(0.003 - (0.05 - NECK.skin_z(s)), 0.0, None)  # vertical beam at the apex
    assert np.allclose(d, expected, atol=2e-6)
    # Tilted beam: walking back along the beam by d lands on the skin (first row stays inside).
    Xt = X.copy()
    Xt[:3, :3] = Xt[:3, :3] @ np.array(
        [[1, 0, 0], [0, np.cos(0.3), -np.sin(0.3)], [0, np.sin(0.3), np.cos(0.3)]]
    )
    dt = column_indentation(Xt, NECK, 0.038, 9)
    sl = (np.arange(9) + 0.5) / 9 * 0.038 - 0.019
    q = Xt[:3, 3][None] + sl[:, None] * Xt[:3, 1][None] - dt[:, None] * Xt[:3, 2][None]
    on = dt > 0
    r = (q[on, 1] / NECK.semi_axis_y_m) ** 2 + (q[on, 2] / NECK.semi_axis_z_m) ** 2
    assert on.sum() >= 3 and np.all(r < 1) and np.allclose(r, 1, atol=1e-4)
    X[:3, 3] -= 0.0025 * X[:3, 2]  # only 0.5 mm in: the outer columns are in the air
    d = column_indentation(X, NECK, 0.038, 9)
    assert d[0] == 0.0 and d[-1] == 0.0 and np.isclose(d[4], 0.0005, atol=2e-6)
