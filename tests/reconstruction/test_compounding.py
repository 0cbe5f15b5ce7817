import numpy as np
import pytest

from rsv_drake.errors import RsvError
from rsv_drake.reconstruction import (
    Grid,
    HoleFillingElement,
    ReconstructionSettings,
    reconstruct,
    reconstruct_labels,
)
from rsv_drake.reconstruction.synthetic import linear_sweep

H, W = 40, 30


def _sweep(n=10, step=0.5):
    # 0.25 mm pixels; frame n at x = n * step
    return linear_sweep(n, step, (0.25, 0.25))


def _grid(shape=(10, 16, 21), spacing=0.5):
    # covers x 0..4.5 mm (sweep), y 0..7.5 (image columns), z 0..10 (image rows)
    return Grid(shape, (spacing,) * 3, (0.0, 0.0, 0.0))


@pytest.mark.parametrize("interp", ["NEAREST_NEIGHBOR", "LINEAR"])
@pytest.mark.parametrize("fixed", ["FULL", "NONE"])
def test_constant_frames_give_constant_volume(interp, fixed):
    frames = np.full((10, H, W), 77, dtype=np.uint8)
    s = ReconstructionSettings(spacing_mm=(0.5,) * 3, interpolation=interp, optimization=fixed)
    vol = reconstruct(frames, _sweep(), s, grid=_grid())
    hit = vol.info["accumulation"] > 0
    assert hit.mean() > 0.9
    assert np.all(vol.data[hit] == 77)
    assert np.all(vol.data[~hit] == 0)
    assert vol.info["frames_used"] == 10


def test_mean_max_latest_of_two_frames_at_the_same_place():
    mats = np.repeat(_sweep(1), 2, axis=0)
    frames = np.stack([np.full((H, W), 100, np.uint8), np.full((H, W), 201, np.uint8)])
    out = {}
    for mode in ("MEAN", "MAXIMUM", "LATEST"):
        s = ReconstructionSettings(compounding=mode)
        vol = reconstruct(frames, mats, s, grid=_grid())
        out[mode] = vol.data[vol.info["accumulation"] > 0]
    # PLUS's running mean truncates at every pixel: floor(mean) or one below, never above
    assert set(np.unique(out["MEAN"])) == {149, 150}
    assert np.all(out["MAXIMUM"] == 201)
    assert np.all(out["LATEST"] == 201)
    # reversed order: LATEST follows the order, MAXIMUM does not
    s = ReconstructionSettings(compounding="LATEST")
    vol = reconstruct(frames[::-1].copy(), mats, s, grid=_grid())
    assert np.all(vol.data[vol.info["accumulation"] > 0] == 100)


def test_pixel_rejection_keeps_dark_columns_out():
    frames = np.full((10, H, W), 120, dtype=np.uint8)
    frames[:, :, :10] = 0  # uncoupled columns: dark
    s = ReconstructionSettings(pixel_rejection_threshold=5)
    vol = reconstruct(frames, _sweep(), s, grid=_grid())
    hit = vol.info["accumulation"] > 0
    assert np.all(vol.data[hit] == 120)
    # columns 0..9 span y 0..2.25 mm: no voxel below y = 2.5 mm is hit
    assert not hit[:, :5, :].any()
    plain = reconstruct(frames, _sweep(), ReconstructionSettings(), grid=_grid())
    assert plain.data[plain.info["accumulation"] > 0].min() < 120  # MEAN darkened without it


def test_clip_rectangle():
    frames = np.full((10, H, W), 50, dtype=np.uint8)
    s = ReconstructionSettings(clip_rectangle_origin=(10, 0), clip_rectangle_size=(10, H))
    vol = reconstruct(frames, _sweep(), s, grid=_grid())
    hit = vol.info["accumulation"] > 0
    js = np.nonzero(hit.any(axis=(0, 2)))[0]
    # columns 10..20 (inclusive, as PLUS) -> y 2.5..5.0 mm -> voxel rows 5..10
    assert js.min() == 5 and js.max() == 10


def test_fan_clipping_removes_corners():
    frames = np.full((1, 200, 200), 90, dtype=np.uint8)
    mats = linear_sweep(1, 0.5, (0.1, 0.1))
    s = ReconstructionSettings(
        spacing_mm=(0.1,) * 3,
        fan_angles_deg=(-30, 30),
        fan_origin_pixel=(100, 0),
        fan_radius_start_pixel=20,
        fan_radius_stop_pixel=150,
    )
    g = Grid((1, 200, 200), (0.1,) * 3, (0.0, 0.0, 0.0))
    hit = reconstruct(frames, mats, s, grid=g).info["accumulation"][:, :, 0] > 0  # [row, col]
    rows, cols = np.nonzero(hit)
    r = np.hypot(cols - 100, rows)
    ang = np.degrees(np.arctan2(cols - 100, rows))
    assert r.min() >= 20 - 1 and r.max() <= 150 + 1
    assert np.abs(ang).max() <= 30 + 1
    assert hit[100, 100] and not hit[5, 100] and not hit[10, 10]


def test_grid_over_memory_budget_is_refused_before_allocation():
    frames = np.zeros((2, H, W), dtype=np.uint8)
    s = ReconstructionSettings(spacing_mm=(0.0005,) * 3)
    with pytest.raises(RsvError, match="memory budget"):
        reconstruct(frames, _sweep(2), s)


def test_nan_pose_is_skipped_and_counted():
    frames = np.full((10, H, W), 60, dtype=np.uint8)
    mats = _sweep()
    mats[3, 0, 0] = np.nan
    vol = reconstruct(frames, mats, ReconstructionSettings(), grid=_grid())
    assert vol.info["frames_used"] == 9 and vol.info["frames_skipped"] == 1


def test_no_valid_frame_is_an_error():
    frames = np.zeros((2, H, W), dtype=np.uint8)
    with pytest.raises(RsvError, match="no frame has a valid pose"):
        reconstruct(frames, _sweep(2), valid=[False, False])


def test_stick_fills_gap_between_frames():
    # frames 2 mm apart into a 0.5 mm grid leave 3 empty voxel planes between them
    n = 4
    frames = np.stack([np.full((H, W), 40 + 60 * i, np.uint8) for i in range(n)])
    mats = linear_sweep(n, 2.0, (0.25, 0.25))
    g = Grid((13, 16, 21), (0.5,) * 3, (0.0, 0.0, 0.0))
    s = ReconstructionSettings(
        fill_holes=True, hole_filling=[HoleFillingElement(type="STICK", stick_length_limit=9)]
    )
    vol = reconstruct(frames, mats, s, grid=g)
    line = vol.data[10, 10, :].astype(int)  # along the sweep (x)
    assert line[0] == 40 and line[4] == 100 and line[8] == 160 and line[12] == 220
    # PLUS's stick weights: forward end (rvs + 1) / (fwd + rvs + 1), values truncated
    assert line[1:4].tolist() == [64, 76, 88]
    assert line[5:8].tolist() == [124, 136, 148]
    assert vol.info["holes_filled"] > 0


def test_labels_are_never_blended():
    rng = np.random.default_rng(1)
    labels = rng.choice(np.array([0, 3, 7], dtype=np.uint8), size=(10, H, W))
    for method in ("majority", "nearest"):
        vol = reconstruct_labels(labels, _sweep(), _grid(), method=method)
        assert set(np.unique(vol.data)) <= {0, 3, 7}


def test_majority_vote_picks_the_most_frequent_label():
    labels = np.zeros((3, H, W), dtype=np.uint8)
    labels[0] = 5
    labels[1] = 5
    labels[2] = 9
    mats = np.repeat(_sweep(1), 3, axis=0)
    vol = reconstruct_labels(labels, mats, _grid(), method="majority", fill_radius_voxels=0)
    assert set(np.unique(vol.data[:, :, 0])) == {5}
    near = reconstruct_labels(labels, mats, _grid(), method="nearest", fill_radius_voxels=0)
    assert set(np.unique(near.data[:, :, 0])) == {9}


def test_label_hole_filling_in_the_box_equals_the_whole_grid_transform():
    from scipy import ndimage

    from rsv_drake.reconstruction.compounding import _label_ids, fill_label_holes

    rng = np.random.default_rng(5)
    shape = (40, 60, 50)
    hit = rng.random(shape) > 0.3  # a sparse sweep: many holes everywhere
    hit[:, :, 40:] = False  # and a region no frame reached
    zz, yy, xx = np.indices(shape)
    lobe = ((zz - 20) / 8.0) ** 2 + ((yy - 25) / 12.0) ** 2 + ((xx - 20) / 9.0) ** 2 < 1
    out = np.where(hit & lobe, rng.integers(1, 3, shape), 0).astype(np.uint16)
    ref = out.copy()
    dist, (ki, ji, ii) = ndimage.distance_transform_edt(~hit, return_indices=True)
    holes = (~hit) & (dist <= 2.0)
    ref[holes] = ref[ki[holes], ji[holes], ii[holes]]
    filled = fill_label_holes(out, hit, 2.0)
    assert np.array_equal(out, ref)
    assert 0 < filled < int(holes.sum())  # counted near the labels only
    assert np.array_equal(_label_ids(ref), np.unique(ref))
    for mask in (ref > 0, ref > 9, np.ones(shape, bool)):  # masks: 0 and 1, 0 alone, 1 alone
        m = mask.astype(np.uint8)
        assert np.array_equal(_label_ids(m), np.unique(m)) and _label_ids(m).dtype == np.uint8
    assert fill_label_holes(np.zeros(shape, np.uint16), hit, 2.0) == 0
