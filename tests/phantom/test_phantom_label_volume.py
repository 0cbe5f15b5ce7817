"""Label volumes: grid equals the continuous labels; files keep spacing, origin and axis order."""

import numpy as np
import pytest
import SimpleITK as sitk

from rsv_drake.errors import FileFormatError, RsvError
from rsv_drake.phantom import LabelVolume, build_label_volume, load_phantom, read_label_volume


@pytest.fixture(scope="module")
def coarse():
    ph = load_phantom("substernal")  # has every kind of structure, the clavicle included
    return ph, build_label_volume(ph, voxel_mm=1.0)


def test_grid_covers_the_neck_with_correct_centres(coarse):
    ph, vol = coarse
    assert vol.shape == (160, 122, 102)  # 160 mm long, 120 x 100 mm section + 1 voxel margins
    assert np.allclose(vol.spacing_m, 1e-3)
    assert np.allclose(vol.origin_m, [-0.0795, -0.0605, -0.0505])
    assert np.allclose(vol.centres(0)[[0, -1]], [-0.0795, 0.0795])


def test_grid_equals_labels_at_voxel_centres(coarse):
    ph, vol = coarse
    rng = np.random.default_rng(1)
    idx = np.stack([rng.integers(0, n, 100_000) for n in vol.shape], -1)
    pts = vol.origin_m + idx * vol.spacing_m
    assert np.array_equal(vol.data[idx[:, 0], idx[:, 1], idx[:, 2]], ph.labels_at(pts))
    assert (vol.data == 13).any()  # bone: the vertebra and the clavicle bar


def test_sample_is_nearest_voxel_and_zero_outside(coarse):
    _, vol = coarse
    rng = np.random.default_rng(2)
    idx = np.stack([rng.integers(0, n, 5000) for n in vol.shape], -1)
    jitter = rng.uniform(-0.49, 0.49, idx.shape)
    pts = vol.origin_m + (idx + jitter) * vol.spacing_m
    assert np.array_equal(vol.sample(pts), vol.data[idx[:, 0], idx[:, 1], idx[:, 2]])
    far = np.array([[0.2, 0, 0], [0, -0.07, 0], [0, 0, 0.0511], [np.nan, 0, 0]])
    assert vol.sample(far).tolist() == [0, 0, 0, 0]
    assert vol.sample(pts.reshape(50, 100, 3)).shape == (50, 100)


@pytest.mark.parametrize("suffix", [".nrrd", ".mha", ".nii.gz", ".nhdr"])
def test_write_read_round_trip(tmp_path, suffix):
    rng = np.random.default_rng(3)
    data = rng.integers(0, 14, (7, 5, 4)).astype(np.uint8)
    vol = LabelVolume(data, spacing_m=[2e-4, 3e-4, 5e-4], origin_m=[-0.01, 0.002, -0.03])
    path = vol.write(tmp_path / f"v{suffix}")
    back = read_label_volume(path)
    assert np.array_equal(back.data, data)
    assert np.allclose(back.spacing_m, vol.spacing_m) and np.allclose(back.origin_m, vol.origin_m)
    # The file is in millimetres; SimpleITK's array is (z, y, x).
    img = sitk.ReadImage(str(path))
    assert np.allclose(img.GetSpacing(), [0.2, 0.3, 0.5])
    assert np.allclose(img.GetOrigin(), [-10.0, 2.0, -30.0])
    arr = sitk.GetArrayFromImage(img)
    assert arr.shape == (4, 5, 7) and arr[3, 2, 1] == data[1, 2, 3]
    i, j, k = 6, 1, 2
    phys = img.TransformIndexToPhysicalPoint((i, j, k))
    assert np.allclose(np.array(phys) * 1e-3, vol.origin_m + np.array([i, j, k]) * vol.spacing_m)


def test_bad_files_and_arguments(tmp_path):
    vol = LabelVolume(np.zeros((2, 2, 2), np.uint8), [1e-3] * 3, [0, 0, 0])
    with pytest.raises(RsvError, match="cannot write a label volume as v.png"):
        vol.write(tmp_path / "v.png")
    broken = tmp_path / "broken.nrrd"
    broken.write_bytes(b"NRRD0004\ntype: uchar\ndimension: 3\nsizes: 9 9 9\nencoding: raw\n\n12")
    with pytest.raises(FileFormatError, match="broken.nrrd"):
        read_label_volume(broken)
    with pytest.raises(RsvError, match="does not exist"):
        read_label_volume(tmp_path / "none.nrrd")
    with pytest.raises(RsvError, match="spacing"):
        LabelVolume(np.zeros((2, 2, 2), np.uint8), [0, 1, 1], [0, 0, 0])
    with pytest.raises(RsvError, match="voxel size"):
        build_label_volume(load_phantom("cirs074"), voxel_mm=-1)


def test_reversed_axes_is_the_contiguous_transpose():
    from rsv_drake.phantom.label_volume import reversed_axes

    rng = np.random.default_rng(3)
    a = rng.integers(0, 14, size=(37, 70, 33), dtype=np.uint8)  # not multiples of the block
    view = a[:, ::-1, :]  # strided, read-only-like input as SimpleITK views are
    view.flags.writeable = False
    out = reversed_axes(view)
    assert out.flags.c_contiguous and out.shape == (33, 70, 37)
    assert np.array_equal(out, np.transpose(view, (2, 1, 0)))
