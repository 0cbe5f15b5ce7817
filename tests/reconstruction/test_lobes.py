import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw

from rsv_drake.errors import RsvError
from rsv_drake.imaging.probe import ProbeConfig, pixel_points_P
from rsv_drake.reconstruction import read_plus_config, read_sequence
from rsv_drake.reconstruction.lobes import (
    compound_lobes,
    image_to_probe_mm,
    lobe_sweeps,
    write_lobe_sweep,
)
from rsv_drake.recording.sweep_log import SweepLogWriter, read_sweep_log

CFG = ProbeConfig(width_m=0.03, depth_m=0.03, n_elements=128, axial_spacing_m=0.1e-3)
X_WN = RigidTransform(RollPitchYaw(0, 0, np.pi / 2), [0.6, 0.0, 0.2]).GetAsMatrix4()
CENTRES = [np.array([0.0, -0.02, 0.03]), np.array([0.0, 0.02, 0.03])]
AXES = np.array([0.020, 0.008, 0.007])  # semi-axes (m) of each "lobe"


def _X_NP(x, y):
    # Probe over the lobe looking down (-z of N), x along N x.
    R = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])
    X = np.eye(4)
    X[:3, :3] = R
    X[:3, 3] = [x, y, 0.05]
    return X


def test_image_to_probe_maps_pixel_centres():
    M = image_to_probe_mm(CFG)
    pts = pixel_points_P(CFG) * 1e3
    for u, v in [(0, 0), (10, 200), (CFG.n_cols - 1, CFG.n_rows - 1)]:
        assert np.allclose((M @ [u, v, 0, 1])[:3], pts[v, u])
    assert np.linalg.det(M[:3, :3]) > 0


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    out = tmp_path_factory.mktemp("scan") / "rec"
    pix = pixel_points_P(CFG)
    with SweepLogWriter(out) as w:
        t = 0.0
        for lobe, c in enumerate(CENTRES):
            xs = np.arange(-0.025, 0.025, 0.0003)
            for x in xs:  # 0.3 mm between frames, 30 frames/s -> 9 mm/s
                X_NP = _X_NP(x, c[1])
                X_WP = X_WN @ X_NP
                for k in range(7):  # robot poses at 5 ms, slightly ahead of the image
                    w.add_pose(t + k * 0.005, lobe, X_WP, np.zeros(7), np.zeros(6), True)
                p_N = pix @ X_NP[:3, :3].T + X_NP[:3, 3]
                mask = (((p_N - c) / AXES) ** 2).sum(-1) <= 1.0
                img = np.where(mask, 200, 60).astype(np.uint8)
                w.add_frame(t + 0.016, lobe, img, mask.astype(np.uint8))
                t += 1 / 30
            t += 1.0
    return read_sweep_log(out)


def test_lobe_sweeps_pair_frames_with_interpolated_poses(recording):
    sweeps = lobe_sweeps(recording, X_WN)
    assert [s.side for s in sweeps] == ["right", "left"]
    s = sweeps[0]
    # The pose at an image time halfway between two frames' poses is the interpolated one.
    assert s.X_NP_mm.shape == (len(s.times), 4, 4)
    assert np.allclose(s.X_NP_mm[5][:3, 3], [(-0.025 + 5 * 0.0003) * 1e3, -20.0, 50.0], atol=1e-6)
    assert s.dropped["outside tracked range"] <= 1


def test_compounded_union_volume_matches_truth(recording):
    sweeps = lobe_sweeps(recording, X_WN)
    vols = compound_lobes(sweeps, CFG, spacing_mm=0.3, bmode=False)
    truth = 2 * 4 / 3 * np.pi * np.prod(AXES) * 1e6  # ml
    assert vols.volume_ml == pytest.approx(truth, rel=0.01)
    assert vols.lobe_ml[0] == pytest.approx(truth / 2, rel=0.01)


def test_written_sweeps_reload_and_recompound(recording, tmp_path):
    from rsv_drake.reconstruction import (
        auto_grid,
        reconstruct_labels,
        sweep_poses,
        voxel_volume_ml,
    )

    sweeps = lobe_sweeps(recording, X_WN)
    paths = write_lobe_sweep(sweeps[0], CFG, tmp_path)
    seq = read_sequence(paths["mask"])
    cfg = read_plus_config(paths["config"])
    assert np.allclose(cfg.image_to_probe, image_to_probe_mm(CFG))
    assert seq.n_frames == len(sweeps[0].times)
    # Label sweeps are compounded as labels (majority vote), from the file and its calibration.
    mats, ok, _ = sweep_poses(seq, cfg.transforms)
    grid = auto_grid(mats, ok, seq.frames.shape[1:], cfg.settings)
    vol = reconstruct_labels(seq.frames, mats, grid, cfg.settings, valid=ok)
    truth = 4 / 3 * np.pi * np.prod(AXES) * 1e6
    assert voxel_volume_ml(vol) == pytest.approx(truth, rel=0.01)


def test_mask_only_volumes_are_written_without_bmode(recording, tmp_path):
    """Study scans (compounder.bmode false) compound masks only; the masks still land."""
    from rsv_drake.apps.scan.outputs import write_volumes
    from rsv_drake.reconstruction import read_volume, voxel_volume_ml

    vols = compound_lobes(lobe_sweeps(recording, X_WN), CFG, spacing_mm=0.3, bmode=False)
    assert vols.bmode == []
    write_volumes(vols, ("right", "left"), tmp_path)
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["left_thyroid.nrrd", "right_thyroid.nrrd", "thyroid_union.nrrd"]
    back = read_volume(tmp_path / "right_thyroid.nrrd", frame="N")
    assert voxel_volume_ml(back) == pytest.approx(vols.lobe_ml[0], rel=1e-6)


def test_sweeps_read_without_images_compound_the_same_masks(recording, tmp_path):
    """Mask-only scans skip stacking the images (about 100 MB a sweep): the same lobe volumes."""
    with_images = compound_lobes(lobe_sweeps(recording, X_WN), CFG, spacing_mm=0.3, bmode=False)
    sweeps = lobe_sweeps(recording, X_WN, images=False)
    assert all(sw.images is None for sw in sweeps)
    without = compound_lobes(sweeps, CFG, spacing_mm=0.3, bmode=False)
    assert without.lobe_ml == with_images.lobe_ml
    with pytest.raises(RsvError, match="read without images"):
        compound_lobes(sweeps, CFG, spacing_mm=0.3, bmode=True)
    with pytest.raises(RsvError, match="read without images"):
        write_lobe_sweep(sweeps[0], CFG, tmp_path / "sweeps")
    assert not (tmp_path / "sweeps").exists()


def _box_sweep(z: np.ndarray):
    """A box-shaped lobe (3 x 3 mm) swept along z: in the frames 1 mm or more from either end
    (the sweep runs past the lobe's poles, as the scan's does)."""
    from rsv_drake.reconstruction.lobes import LobeSweep

    box = np.zeros((60, 60), np.uint8)
    box[15:45, 15:45] = 1
    inside = (z >= z[0] + 1.0 - 1e-9) & (z <= z[-1] - 1.0 + 1e-9)
    masks = np.where(inside[:, None, None], box[None], 0).astype(np.uint8)
    poses = np.repeat(np.eye(4)[None], z.size, axis=0)
    poses[:, 2, 3] = z
    return LobeSweep(0, "right", np.arange(z.size) / 30.0, None, masks, poses)


def _with_gap(gap_mm: float) -> np.ndarray:
    return np.concatenate([np.arange(0.0, 6.0, 0.2), 5.8 + gap_mm + np.arange(0.0, 4.0, 0.2)])


CALIB = np.diag([0.1, 0.1, 1.0, 1.0])  # pixel (u, v, 0) -> the probe's x, y (mm)


def test_the_fill_radius_is_the_least_that_bridges_the_largest_gap():
    from rsv_drake.reconstruction.lobes import (
        LABEL_FILL_RADIUS_VOXELS,
        MAX_BRIDGED_GAP_MM,
        fill_reach_mm,
        label_fill_radius_voxels,
    )

    for spacing in (0.2, 0.3, 0.5):
        assert label_fill_radius_voxels(0.5, spacing) == LABEL_FILL_RADIUS_VOXELS
        for gap in np.linspace(fill_reach_mm(spacing), MAX_BRIDGED_GAP_MM, 23):
            r = label_fill_radius_voxels(gap, spacing)
            assert fill_reach_mm(spacing, r) >= gap - 1e-9
            if r > LABEL_FILL_RADIUS_VOXELS:
                assert fill_reach_mm(spacing, r - 1) < gap
        # a wider gap is a missing part: not bridged, nor grown into
        assert label_fill_radius_voxels(1.01 * MAX_BRIDGED_GAP_MM, spacing) == (
            LABEL_FILL_RADIUS_VOXELS
        )


@pytest.mark.parametrize("gap_mm", [0.4, 1.9, 2.9, 6.0])
def test_gaps_between_frames_are_bridged_up_to_the_limit(gap_mm):
    """Against the same box swept without a gap (its voxelised cross-section times its length):
    a gap up to MAX_BRIDGED_GAP_MM is filled (one body, the gapless sweep's volume within a
    voxel layer), a wider one is not (the largest-body rule keeps the longer part). At the
    default radius (a 1.5 mm reach at 0.3 mm voxels) the 1.9 and 2.9 mm gaps split the mask."""
    from rsv_drake.reconstruction.lobes import MAX_BRIDGED_GAP_MM, compound_lobes

    spacing = 0.3

    def compound(z):
        return compound_lobes(
            [_box_sweep(z)], None, image_to_probe=CALIB, spacing_mm=spacing, bmode=False
        )

    z = _with_gap(gap_mm)
    vols = compound(z)
    assert vols.largest_gap_mm[0] == pytest.approx(gap_mm, abs=1e-9)
    layer_ml = 9.0 * spacing * 1e-3  # one voxel layer of the cross-section
    if gap_mm <= MAX_BRIDGED_GAP_MM:
        gapless = compound(np.arange(0.0, z[-1] + 1e-9, 0.2))  # the same lobe length
        assert gapless.lobe_ml[0] == pytest.approx(9.0 * (z[-1] - 2.0) * 1e-3, abs=2 * layer_ml)
        assert vols.fill_reach_mm[0] >= gap_mm
        assert vols.dropped_ml[0] == 0.0
        assert vols.lobe_ml[0] == pytest.approx(gapless.lobe_ml[0], abs=layer_ml)
    else:
        sweep = _box_sweep(z)
        first = np.flatnonzero(z < 6.0)  # the part before the gap, on its own
        sweep.masks, sweep.X_NP_mm = sweep.masks[first], sweep.X_NP_mm[first]
        sweep.times = sweep.times[first]
        longer = compound_lobes(
            [sweep], None, image_to_probe=CALIB, spacing_mm=spacing, bmode=False
        )
        assert vols.fill_reach_mm[0] < gap_mm
        assert vols.dropped_ml[0] > 0.0
        assert vols.lobe_ml[0] == pytest.approx(longer.lobe_ml[0], abs=layer_ml)
