import numpy as np
import pytest

from rsv_drake.reconstruction import (
    Grid,
    Volume,
    interpolate_poses,
    read_volume,
    reconstruct,
    reconstruct_labels,
    union_volumes,
    voxel_volume_ml,
    write_volume,
)
from rsv_drake.reconstruction.interpolation import interpolate_pose
from rsv_drake.reconstruction.lattice import (
    common_lattice_offsets,
    frame_lattice_boxes,
    lattice_box,
    lattice_grid,
    lattice_offset,
    pixel_to_lattice,
    poses_in_frame_mm,
)
from rsv_drake.reconstruction.plus_config import ReconstructionSettings
from rsv_drake.reconstruction.synthetic import ellipsoid_fn, linear_sweep, slice_labels

SETTINGS = ReconstructionSettings(spacing_mm=(0.4,) * 3, optimization="NONE")


def _rigid(rng, n):
    from scipy.spatial.transform import Rotation

    X = np.tile(np.eye(4), (n, 1, 1))
    X[:, :3, :3] = Rotation.random(n, random_state=rng).as_matrix()
    X[:, :3, 3] = rng.normal(scale=0.1, size=(n, 3))
    return X


def _calib(du=0.3, dv=0.25):
    M = np.zeros((4, 4))
    M[1, 0], M[2, 1], M[0, 2], M[3, 3] = du, dv, 1.0, 1.0
    M[1, 3] = -5.0
    return M


def test_matrices_are_the_same_bits_alone_or_in_a_stack():
    """The online path composes one pose at a time, the offline path thousands at once."""
    rng = np.random.default_rng(1)
    X_NW = _rigid(rng, 1)[0]
    X_WP = _rigid(rng, 37)
    stack = poses_in_frame_mm(X_NW, X_WP)
    alone = np.stack([poses_in_frame_mm(X_NW, X) for X in X_WP])
    assert np.array_equal(stack, alone)
    assert np.allclose(stack[:, :3, :3], X_NW[:3, :3] @ X_WP[:, :3, :3])
    assert np.allclose(
        stack[:, :3, 3], 1e3 * (X_NW[:3, :3] @ X_WP[:, :3, 3].T).T + 1e3 * X_NW[:3, 3]
    )
    L = pixel_to_lattice(stack, _calib(), 0.3)
    assert np.array_equal(
        L, np.concatenate([pixel_to_lattice(X[None], _calib(), 0.3) for X in stack])
    )
    ref = np.diag([1 / 0.3, 1 / 0.3, 1 / 0.3, 1.0]) @ stack @ _calib()
    assert np.allclose(L, ref, rtol=1e-12, atol=1e-9)


def test_interpolation_is_the_same_bits_one_query_at_a_time():
    rng = np.random.default_rng(2)
    t = np.cumsum(rng.uniform(0.004, 0.006, 40))
    X = _rigid(rng, 40)
    q = rng.uniform(t[0], t[-1], 25)
    q[:3] = t[[0, 7, -1]]  # knots are exact
    batch, ok = interpolate_poses(t, X, q)
    assert ok.all()
    for i, qi in enumerate(q):
        one, _ = interpolate_poses(t, X, [qi])
        assert np.array_equal(one[0], batch[i])
        s = min(int(np.searchsorted(t, qi, side="right")) - 1, t.size - 2)
        assert np.array_equal(interpolate_pose(t[s], X[s], t[s + 1], X[s + 1], qi), batch[i])
    assert np.array_equal(batch[:3], X[[0, 7, -1]])


def test_slerp_matches_scipy():
    from scipy.spatial.transform import Rotation, Slerp

    rng = np.random.default_rng(3)
    t = np.array([0.0, 0.3, 1.0])
    X = _rigid(rng, 3)
    q = np.linspace(0, 1, 11)
    out, _ = interpolate_poses(t, X, q)
    ref = Slerp(t, Rotation.from_matrix(X[:, :3, :3]))(q).as_matrix()
    assert np.allclose(out[:, :3, :3], ref, atol=1e-12)


def _sweep():
    mats = linear_sweep(
        30, 0.35, (0.3, 0.3), start_mm=(1.1, -2.3, 0.7), wobble_deg=4.0, width_px=40
    )
    labels = slice_labels(ellipsoid_fn((6.0, 3.5, 4.5), (4.0, 3.0, 3.0)), mats, 32, 40)
    return mats, labels


def _as_lattice(mats, spacing):
    # the synthetic sweep's image-to-reference matrices, divided by the spacing: pixel -> lattice
    return np.diag([1 / spacing] * 3 + [1.0]) @ mats


def test_a_pixel_lands_in_the_same_lattice_voxel_whatever_the_grid():
    mats, labels = _sweep()
    L = _as_lattice(mats, 0.4)
    lo, hi = lattice_box(L, labels.shape[1:])
    tight = lattice_grid(lo, hi, 0.4)
    big = lattice_grid(lo - [3, 5, 1], hi + [2, 0, 4], 0.4)
    a = reconstruct_labels(labels, L, tight, SETTINGS, fill_radius_voxels=0, lattice_offset=lo)
    b = reconstruct_labels(
        labels, L, big, SETTINGS, fill_radius_voxels=0, lattice_offset=lo - [3, 5, 1]
    )
    assert np.array_equal(b.data[1 : 1 + a.data.shape[0], 5 : 5 + a.data.shape[1], 3:-2], a.data)
    assert voxel_volume_ml(a) == voxel_volume_ml(b) > 0
    images = np.where(labels > 0, 180, 40).astype(np.uint8)
    for interpolation in ("NEAREST_NEIGHBOR", "LINEAR"):
        st = ReconstructionSettings(
            spacing_mm=(0.4,) * 3, optimization="NONE", interpolation=interpolation
        )
        va = reconstruct(images, L, st, grid=tight, lattice_offset=lo)
        vb = reconstruct(images, L, st, grid=big, lattice_offset=lo - [3, 5, 1])
        sub = vb.data[1 : 1 + va.data.shape[0], 5 : 5 + va.data.shape[1], 3:-2]
        assert np.array_equal(sub, va.data), interpolation
        # the tight box's margin keeps every pixel (and every splat corner) inside it
        assert va.info["pixels_inserted"] == vb.info["pixels_inserted"] == images.size
    # the pixel's voxel centre is its position rounded to the lattice
    p = mats[0] @ [0, 0, 0, 1]
    centre = np.floor(p[:3] / 0.4 + 0.5) * 0.4
    idx = np.round((centre - np.asarray(tight.origin_mm)) / 0.4).astype(int)
    assert a.info["voxels_hit"] > 0 and 0 <= idx.min() and np.all(idx < tight.shape_xyz)


def test_lattice_box_is_the_union_of_frame_boxes_and_refuses_a_grid_off_the_lattice():
    mats, labels = _sweep()
    L = _as_lattice(mats, 0.4)
    lo, hi = lattice_box(L, labels.shape[1:])
    flo, fhi = frame_lattice_boxes(L, labels.shape[1:])
    assert np.array_equal(lo, flo.min(0)) and np.array_equal(hi, fhi.max(0))
    grid = lattice_grid(lo, hi, 0.4)
    assert np.array_equal(lattice_offset(grid), lo)
    assert np.allclose(grid.origin_mm, lo * 0.4)
    shifted = Grid(grid.shape_xyz, grid.spacing_mm, tuple(np.add(grid.origin_mm, 0.1)))
    assert lattice_offset(shifted) is None
    from rsv_drake.errors import RsvError

    with pytest.raises(RsvError, match="not lattice point"):
        reconstruct_labels(labels, L, shifted, SETTINGS, lattice_offset=lo)


def _block(lo, shape, spacing=0.5, fill=((1, 3), (2, 5), (0, 4))):
    data = np.zeros(shape[::-1], np.uint8)
    (x0, x1), (y0, y1), (z0, z1) = fill
    data[z0:z1, y0:y1, x0:x1] = 1
    return Volume(data, lattice_grid(np.array(lo), np.array(lo) + shape - 1, spacing))


def test_union_of_lattice_volumes_is_exact_also_after_a_nrrd_round_trip(tmp_path):
    a = _block([-7, 3, 11], np.array([6, 7, 5]))
    b = _block([-5, 6, 9], np.array([8, 4, 9]), fill=((0, 8), (0, 4), (0, 9)))
    u = union_volumes([a, b])
    assert u.info.get("exact")
    assert np.array_equal(lattice_offset(u.grid), [-7, 3, 9])
    assert u.grid.shape_xyz == (10, 7, 9)
    # every voxel of each lobe is in the union at its own lattice position: OR, no resampling
    expect = np.zeros((9, 7, 10), np.uint8)
    expect[2:7, 0:7, 0:6] |= a.data
    expect[0:9, 3:7, 2:10] |= b.data
    assert np.array_equal(u.data, expect)
    assert voxel_volume_ml(u) == pytest.approx(
        voxel_volume_ml(a) + voxel_volume_ml(b) - 0.125e-3 * np.count_nonzero(a.data[:, 3:, 2:])
    )
    back = [
        read_volume(write_volume(tmp_path / f"{n}.nrrd", v), frame="N")
        for n, v in (("a", a), ("b", b))
    ]
    assert common_lattice_offsets([v.grid for v in back]) is not None
    ub = union_volumes(back)
    assert ub.info.get("exact") and np.array_equal(ub.data, u.data)
    assert np.allclose(ub.grid.origin_mm, u.grid.origin_mm, atol=1e-12)


def test_union_resamples_volumes_off_a_common_lattice():
    a = _block([0, 0, 0], np.array([6, 7, 5]))
    g = a.grid
    off = Volume(a.data.copy(), Grid(g.shape_xyz, g.spacing_mm, (0.2, 0.0, 0.0), frame=g.frame))
    assert common_lattice_offsets([a.grid, off.grid]) is None
    u = union_volumes([a, off])
    assert not u.info.get("exact")
    other = Volume(a.data.copy(), lattice_grid(np.zeros(3), np.array([5, 6, 4]), 0.6))
    assert not union_volumes([a, other]).info.get("exact")


def _frame(x_mm=0.0, y_mm=0.0, z_mm=0.0, tilt_rad=0.0):
    """A probe pose in N: translation, and a tilt about the image's depth (v) axis."""
    c, s = np.cos(tilt_rad), np.sin(tilt_rad)
    T = np.eye(4)
    T[:3, :3] = [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]
    T[:3, 3] = x_mm, y_mm, z_mm
    return T


def test_largest_frame_gap_is_the_distance_out_of_the_image_plane():
    from rsv_drake.reconstruction.lattice import largest_frame_gap_mm

    calib = np.diag([0.15, 0.1, 1.0, 1.0])  # pixel (u, v, 0) -> probe x, y: the plane z = 0
    shape_hw = (100, 50)
    steps = [0.2] * 10 + [2.0] + [0.2] * 5  # a sweep along z with one 2 mm gap
    z = np.concatenate([[0.0], np.cumsum(steps)])
    sweep = np.stack([_frame(z_mm=v) for v in z])
    assert largest_frame_gap_mm(sweep, calib, shape_hw) == pytest.approx(2.0, abs=1e-12)
    # sideways and in-depth moves in the plane (a centering step, an extra sweep's shift)
    inplane = np.stack([_frame(x_mm=5.0 * k, y_mm=-1.0 * k) for k in range(4)])
    assert largest_frame_gap_mm(inplane, calib, shape_hw) == pytest.approx(0.0, abs=1e-12)
    # a tilt about the image's left edge: its right corners leave the plane by w sin(theta)
    theta = np.radians(3.0)
    tilted = np.stack([_frame(), _frame(tilt_rad=theta)])
    width_mm = (shape_hw[1] - 1) * 0.15
    assert largest_frame_gap_mm(tilted, calib, shape_hw) == pytest.approx(
        width_mm * np.sin(theta), rel=1e-12
    )
    assert largest_frame_gap_mm(sweep[:1], calib, shape_hw) == 0.0
