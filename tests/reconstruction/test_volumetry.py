import numpy as np
import pytest

from rsv_drake.reconstruction import (
    Grid,
    Volume,
    ellipsoid_volume_ml,
    grid_from_extent,
    label_extents_mm,
    largest_component,
    midline_split_ml,
    reconstruct_labels,
    resample_labels,
    union_volumes,
    voxel_volume_ml,
)
from rsv_drake.reconstruction.synthetic import ellipsoid_fn, linear_sweep, slice_labels


def test_ellipsoid_voxel_volume_within_one_percent_at_0p3mm():
    a, b, c = 18.0, 7.0, 6.0
    center = (20.0, 10.0, 8.0)
    true_ml = 4 / 3 * np.pi * a * b * c / 1000
    du = 0.12
    w, h = 170, 140  # 20.4 mm x 16.8 mm
    mats = linear_sweep(int(40 / 0.25), 0.25, (du, du), wobble_deg=2.0, width_px=w)
    labels = slice_labels(ellipsoid_fn(center, (a, b, c)), mats, h, w)
    lo = np.array(center) - [a + 1, b + 1, c + 1]
    hi = np.array(center) + [a + 1, b + 1, c + 1]
    vol = reconstruct_labels(labels, mats, grid_from_extent(lo, hi, 0.3), method="majority")
    err = voxel_volume_ml(vol) / true_ml - 1
    print(f"ellipsoid {true_ml:.3f} ml: voxel-count error {100 * err:+.3f} % at 0.3 mm")
    assert abs(err) < 0.01
    ext = label_extents_mm(vol)
    assert np.allclose(ext, [2 * a, 2 * b, 2 * c], atol=0.7)


def _box(lo, hi, spacing=0.5, label=1):
    g = Grid((40, 40, 40), (spacing,) * 3, (0.0, 0.0, 0.0))
    pts = g.centers_mm()
    inside = np.all((pts >= lo) & (pts < hi), axis=-1)
    return Volume(data=(inside * label).astype(np.uint8), grid=g)


def test_voxel_volume_and_extents_of_a_box():
    v = _box((2.0, 3.0, 4.0), (12.0, 8.0, 6.0))  # 10 x 5 x 2 mm
    assert voxel_volume_ml(v) == pytest.approx(0.1)
    assert voxel_volume_ml(v, ids=[2]) == 0.0
    assert np.allclose(label_extents_mm(v), [10.0, 5.0, 2.0])


def test_midline_split_shares_the_voxels_on_the_plane():
    # voxel centres at multiples of 0.5 mm in y from -10 mm; a box from y = -3 to 6 mm holds the
    # centres -3.0 ... 5.5: 6 on the right (-y), 11 on the left, and the one at y = 0 shared
    g = Grid((8, 40, 4), (0.5,) * 3, (0.0, -10.0, 0.0))
    inside = np.all((g.centers_mm() >= (0, -3.0, 0)) & (g.centers_mm() < (4, 6.0, 2)), axis=-1)
    v = Volume(data=inside.astype(np.uint8), grid=g)
    column = 8 * 4 * 0.125 / 1000  # ml per voxel row along y
    split = midline_split_ml(v)
    assert split["left"] == pytest.approx(11.5 * column)
    assert split["right"] == pytest.approx(6.5 * column)
    assert split["left"] + split["right"] == pytest.approx(voxel_volume_ml(v))
    # a grid whose y axis runs toward the patient's right: the same points, the same split
    flipped = Grid((8, 40, 4), (0.5,) * 3, (0.0, 9.5, 0.0), direction=np.diag([1.0, -1.0, 1.0]))
    w = Volume(data=v.data[:, ::-1, :].copy(), grid=flipped)
    assert midline_split_ml(w) == pytest.approx(split)
    assert midline_split_ml(Volume(np.zeros_like(v.data), g)) == {"left": 0.0, "right": 0.0}


def test_union_of_lobes_in_one_grid():
    left = _box((1.0, 1.0, 1.0), (6.0, 6.0, 6.0))
    right_grid = Grid((40, 40, 40), (0.5,) * 3, (10.0, 0.0, 0.0))
    pts = right_grid.centers_mm()
    inside = np.all((pts >= (12.0, 1.0, 1.0)) & (pts < (16.0, 5.0, 5.0)), axis=-1)
    right = Volume(data=inside.astype(np.uint8), grid=right_grid)
    u = union_volumes([left, right])
    assert voxel_volume_ml(u) == pytest.approx(voxel_volume_ml(left) + voxel_volume_ml(right))
    overlap = union_volumes([left, left])
    assert voxel_volume_ml(overlap) == pytest.approx(voxel_volume_ml(left))


def test_largest_component_drops_bodies_apart_from_the_lobe():
    lobe = _box((2.0, 2.0, 2.0), (12.0, 8.0, 6.0))  # 10 x 6 x 4 mm = 0.24 ml
    stray = _box((14.0, 2.0, 2.0), (17.0, 5.0, 4.0), label=7)  # 3 x 3 x 2 mm, 2 mm away
    both = Volume(data=np.maximum(lobe.data, stray.data), grid=lobe.grid)
    kept, dropped = largest_component(both)
    assert voxel_volume_ml(kept) == pytest.approx(0.24)
    assert dropped == pytest.approx(0.018)
    assert kept.info["dropped_components"] == 1
    assert set(np.unique(kept.data)) == {0, 1}  # the lobe's labels kept as they were
    # a body touching the lobe only at a corner is part of it (26-connectivity)
    corner = _box((12.0, 8.0, 6.0), (13.0, 9.0, 7.0))
    touching = Volume(data=np.maximum(lobe.data, corner.data), grid=lobe.grid)
    kept, dropped = largest_component(touching)
    assert dropped == 0.0 and voxel_volume_ml(kept) == pytest.approx(voxel_volume_ml(touching))
    # nothing labelled: nothing dropped
    empty = Volume(data=np.zeros_like(lobe.data), grid=lobe.grid)
    assert largest_component(empty)[1] == 0.0


def test_ellipsoid_formula():
    assert ellipsoid_volume_ml(50, 20, 20) == pytest.approx(9.6)
    assert ellipsoid_volume_ml(50, 20, 20, c=np.pi / 6) == pytest.approx(10.472, rel=1e-4)


@pytest.mark.slow
def test_cirs074_lobes_with_perfect_tracking():
    from rsv_drake.phantom import load_phantom
    from rsv_drake.phantom.labels import THYROID_IDS

    ph = load_phantom("cirs074")
    truth = ph.ground_truth()["thyroid_ml"]
    lo, hi = (np.asarray(b) * 1e3 for b in ph.thyroid_bounds())  # mm in N
    # Sweep the whole gland crosswise: frames in the y-z plane, advancing along x (the neck
    # axis), 0.25 mm apart, with 0.15 mm pixels and 3 mm of margin around the gland.
    du, margin = 0.15, 3.0
    start = lo - margin
    w = int(np.ceil((hi[1] - lo[1] + 2 * margin) / du)) + 1
    h = int(np.ceil((hi[2] - lo[2] + 2 * margin) / du)) + 1
    n = int(np.ceil((hi[0] - lo[0] + 2 * margin) / 0.25)) + 1
    mats = linear_sweep(n, 0.25, (du, du), start_mm=tuple(start), width_px=w)

    def fn(pts_mm):
        return np.isin(ph.labels_at(pts_mm * 1e-3), THYROID_IDS).astype(np.uint8)

    labels = slice_labels(fn, mats, h, w)
    pts = np.concatenate(
        [mats[[0, -1]] @ np.array([0, 0, 0, 1.0]), mats[[0, -1]] @ np.array([w - 1, h - 1, 0, 1.0])]
    )[:, :3]
    vol = reconstruct_labels(labels, mats, grid_from_extent(pts.min(0), pts.max(0), 0.3))
    err = voxel_volume_ml(vol) / truth - 1
    print(f"cirs074 thyroid {truth:.2f} ml: voxel-count error {100 * err:+.2f} % at 0.3 mm")
    assert abs(err) < 0.01
    # split at the mid-sagittal plane, on a grid whose voxels do not sit on it: each lobe as the
    # ground truth defines it (the gland split at y = 0), within the same 1 %
    split = midline_split_ml(vol)
    assert sum(split.values()) == pytest.approx(voxel_volume_ml(vol))
    for side, ml in ph.ground_truth()["lobes_ml"].items():
        assert abs(split[side] / ml - 1) < 0.01, (side, split[side], ml)


def _resample_reference(volume, grid):
    """Whole-slice numpy nearest-neighbour resampling (the compiled kernel must match it)."""
    nx, ny, nz = grid.shape_xyz
    src = volume.grid.frame_to_index() @ grid.index_to_frame()
    out = np.zeros((nz, ny, nx), dtype=volume.data.dtype)
    sx, sy, sz = volume.grid.shape_xyz
    jj, ii = np.meshgrid(np.arange(ny), np.arange(nx), indexing="ij")
    for k in range(nz):
        p = (
            src[:3, 0, None, None] * ii
            + src[:3, 1, None, None] * jj
            + (src[:3, 2] * k + src[:3, 3])[:, None, None]
        )
        idx = np.floor(p + 0.5).astype(np.int64)
        inside = np.all((idx >= 0) & (idx < np.array([sx, sy, sz])[:, None, None]), axis=0)
        out[k][inside] = volume.data[idx[2][inside], idx[1][inside], idx[0][inside]]
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_resample_labels_matches_whole_slice_arithmetic_bit_for_bit(seed):
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    data = rng.integers(0, 4, (23, 17, 29)).astype(np.uint8)  # (nz, ny, nx)
    direction = Rotation.random(random_state=seed).as_matrix()
    src = Volume(data=data, grid=Grid((29, 17, 23), (0.31, 0.27, 0.4), (1.3, -2.1, 0.7), direction))
    # a larger, finer, axis-aligned target that holds the source with room around it
    dst = Grid((41, 37, 33), (0.25, 0.3, 0.35), (-6.0, -8.0, -5.5))
    out = resample_labels(src, dst).data
    assert np.array_equal(out, _resample_reference(src, dst))
    assert out.any() and not out.all()  # some voxels inside the source, some outside
