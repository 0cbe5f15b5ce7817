"""The online compounder reaches the offline volumes bit for bit, whatever the interleaving."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rsv_drake.errors import RsvError
from rsv_drake.reconstruction import incremental as incremental_module
from rsv_drake.reconstruction import reconstruct_labels, union_volumes, voxel_volume_ml
from rsv_drake.reconstruction.incremental import IncrementalCompounder
from rsv_drake.reconstruction.lattice import (
    frame_lattice_boxes,
    lattice_box,
    lattice_grid,
    pixel_to_lattice,
)
from rsv_drake.reconstruction.lobes import compound_lobes, lobe_settings, lobe_sweeps
from rsv_drake.recording.sweep_log import SweepLog

H, W = 32, 40
SPACING = 0.4
X_WN = np.eye(4)
X_WN[:3, :3] = Rotation.from_euler("zyx", [90, -3, 5], degrees=True).as_matrix()
X_WN[:3, 3] = [0.6, 0.05, 0.2]
CALIB = np.array(
    [
        [0.0, 0.0, 1.0, 0.0],
        [0.45, 0.0, 0.0, -0.5 * W * 0.45 + 0.225],
        [0.0, 0.4, 0.0, 0.2],
        [0.0, 0.0, 0.0, 1.0],
    ]
)
LOBES = [  # (start s, end s, lateral centre mm): ellipsoids that overlap near y = 0
    (0.2, 3.2, -5.0),
    (3.5, 6.5, 5.0),
]
SEMI_AXES = np.array([6.0, 6.0, 4.0])


def _X_NP_mm(t: float) -> np.ndarray:
    """The probe's true pose in N (mm): it sweeps +x then -x past its start, wanders laterally
    and in depth both ways, and wobbles, so the accumulator must grow on every side."""
    lobe = 0 if t < 3.35 else 1
    t0, _, y0 = LOBES[lobe]
    s = t - t0
    look_down = np.diag([1.0, -1.0, -1.0])
    wobble = Rotation.from_euler(
        "zx", [5 * np.sin(2 * np.pi * s / 1.7), 4 * np.sin(2 * np.pi * s / 2.3)], degrees=True
    )
    X = np.eye(4)
    X[:3, :3] = look_down @ wobble.as_matrix()
    X[:3, 3] = [
        8.0 * np.sin(2 * np.pi * s / 3.0),
        y0 + 2.0 * np.sin(2 * np.pi * s / 2.1),
        25.0 + 1.5 * np.sin(2 * np.pi * s / 1.3),
    ]
    return X


def _frame(t: float, lobe: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    v, u = np.mgrid[0:H, 0:W]
    pix = np.stack([u.ravel(), v.ravel(), np.zeros(u.size), np.ones(u.size)])
    p = (_X_NP_mm(t) @ CALIB @ pix)[:3].T
    centre = np.array([0.0, LOBES[lobe][2], 19.0])
    mask = ((((p - centre) / SEMI_AXES) ** 2).sum(-1) <= 1.0).reshape(H, W)
    image = np.where(mask, 170, 50) + (3 * u + 5 * v + n) % 40
    image[:, 0] = 2  # an uncoupled column: pixel rejection keeps it out
    return image.astype(np.uint8), mask.astype(np.uint8)


@pytest.fixture(scope="module")
def streams():
    """What a Recorder writes: poses at ~200 Hz (jittered), frames at 30 Hz on their own clock,
    every 9th frame without a mask, one frame before the first pose, the last frames after the
    last pose."""
    rng = np.random.default_rng(7)
    pose_t = np.cumsum(np.r_[0.0, rng.uniform(0.004, 0.006, 1289)])
    pose_t = pose_t[pose_t <= 6.45]
    X_WP = []
    for t in pose_t:
        X = _X_NP_mm(t)
        X[:3, 3] *= 1e-3
        X_WP.append(X_WN @ X)
    frames = [(-0.02, 0, *_frame(0.2, 0, 0))]
    n = 1
    for lobe, (t0, t1, _) in enumerate(LOBES):
        for t in np.arange(t0 + 0.0131, t1, 1 / 30):
            image, mask = _frame(t, lobe, n)
            frames.append((float(t), lobe, image, None if n % 9 == 0 else mask))
            n += 1
    assert frames[-1][0] > pose_t[-1]
    return pose_t, np.array(X_WP), frames


def _log(streams) -> SweepLog:
    pose_t, X_WP, frames = streams
    n = len(pose_t)
    return SweepLog(
        frame_times=np.array([f[0] for f in frames]),
        frame_lobes=np.array([f[1] for f in frames]),
        images=[f[2] for f in frames],
        masks=[f[3] for f in frames],
        pose_times=pose_t,
        pose_lobes=np.zeros(n, int),
        pose_recording=np.ones(n, bool),
        X_WP=X_WP,
        q=np.zeros((n, 7)),
        wrench=np.zeros((n, 6)),
        events=[],
    )


def _feed(inc: IncrementalCompounder, streams, order: str, seed: int = 0) -> None:
    pose_t, X_WP, frames = streams
    poses = [("pose", i) for i in range(len(pose_t))]
    shots = [("frame", i) for i in range(len(frames))]
    if order == "poses first":
        events = poses + shots
    elif order == "frames first":
        events = shots + poses
    elif order == "arrival":  # frames reach the compounder 40 ms after their image time
        events = sorted(
            poses + shots,
            key=lambda e: pose_t[e[1]] if e[0] == "pose" else frames[e[1]][0] + 0.04,
        )
    else:  # a random merge of the two streams, each in its own order
        rng = np.random.default_rng(seed)
        take = rng.permutation([True] * len(poses) + [False] * len(shots))
        ip = iter(poses)
        ish = iter(shots)
        events = [next(ip) if t else next(ish) for t in take]
    for kind, i in events:
        if kind == "pose":
            inc.add_pose(pose_t[i], X_WP[i])
        else:
            t, lobe, image, mask = frames[i]
            inc.add_frame(t, lobe, image, mask)
            inc.lobe_volume_ml()
            inc.volume_ml()


def assert_same_volumes(a, b) -> None:
    assert a.sides == b.sides and a.frames == b.frames
    assert a.dropped_frames == b.dropped_frames
    assert len(a.bmode) == len(b.bmode) and len(a.masks) == len(b.masks)
    for va, vb in zip(a.masks + a.bmode + [a.union], b.masks + b.bmode + [b.union], strict=True):
        assert va.grid.shape_xyz == vb.grid.shape_xyz
        assert va.grid.origin_mm == vb.grid.origin_mm
        assert va.grid.spacing_mm == vb.grid.spacing_mm
        assert va.data.dtype == vb.data.dtype
        assert np.array_equal(va.data, vb.data)
    for va, vb in zip(a.bmode, b.bmode, strict=True):
        assert np.array_equal(va.info["accumulation"], vb.info["accumulation"])
        for key in ("frames_used", "pixels_inserted", "accumulation_overflows", "voxels_hit"):
            assert va.info[key] == vb.info[key], key
    assert a.lobe_ml == b.lobe_ml and a.volume_ml == b.volume_ml
    assert a.dropped_ml == b.dropped_ml
    assert a.largest_gap_mm == b.largest_gap_mm and a.fill_reach_mm == b.fill_reach_mm
    assert len(a.largest_gap_mm) == len(a.fill_reach_mm) == len(a.sides)


@pytest.fixture(scope="module")
def offline(streams):
    sweeps = lobe_sweeps(_log(streams), X_WN)
    return sweeps, compound_lobes(sweeps, None, image_to_probe=CALIB, spacing_mm=SPACING)


def _online(**kwargs) -> IncrementalCompounder:
    return IncrementalCompounder(image_to_probe_mm=CALIB, X_WN=X_WN, spacing_mm=SPACING, **kwargs)


@pytest.mark.parametrize("order", ["arrival", "poses first", "frames first", "random"])
def test_online_volumes_equal_offline_bit_for_bit(streams, offline, order):
    sweeps, ref = offline
    inc = _online()
    _feed(inc, streams, order)
    out = inc.finish()
    assert_same_volumes(out, ref)
    # the very poses, to the last bit (a volume hides most last-bit differences: few pixels lie
    # within rounding of a voxel boundary)
    for lobe, sw in enumerate(sweeps):
        times, poses = inc.compounded_frames(lobe)
        assert np.array_equal(times, sw.times)
        assert np.array_equal(poses, sw.X_NP_mm)
    # the scan exercised every path: two lobes that overlap, frames without masks, a frame before
    # the first pose and frames after the last one (waiting, then dropped at the end)
    assert ref.sides == ["right", "left"]
    assert ref.volume_ml < sum(ref.lobe_ml)
    assert all(d["no mask"] > 0 for d in ref.dropped_frames)
    assert [d["outside tracked range"] > 0 for d in ref.dropped_frames] == [True, True]
    assert inc.frames_pending == ref.dropped_frames[1]["outside tracked range"]


def test_the_accumulator_grows_on_every_side_and_still_matches(streams, offline, monkeypatch):
    sweeps, ref = offline
    monkeypatch.setattr(incremental_module, "GROW_MIN_VOXELS", 1)
    inc = _online()
    _feed(inc, streams, "random", seed=3)
    assert_same_volumes(inc.finish(), ref)
    for sw, vol in zip(sweeps, ref.masks, strict=True):
        L0 = pixel_to_lattice(sw.X_NP_mm[:1], CALIB, SPACING)
        first_lo, first_hi = (b[0] for b in frame_lattice_boxes(L0, (H, W)))
        lo = np.round(np.asarray(vol.grid.origin_mm) / SPACING).astype(int)
        hi = lo + np.asarray(vol.grid.shape_xyz) - 1
        # beyond the first frame's box and the first allocation's one-voxel slack, both ways
        assert np.all(lo < first_lo - 1) and np.all(hi > first_hi + 1)


def test_mask_only_compounding_keeps_no_images_and_matches(streams):
    inc = _online(bmode=False)
    _feed(inc, streams, "arrival")
    ref = compound_lobes(
        lobe_sweeps(_log(streams), X_WN, images=False),
        None,
        image_to_probe=CALIB,
        spacing_mm=SPACING,
        bmode=False,
    )
    out = inc.finish()
    assert out.bmode == []
    assert_same_volumes(out, ref)


def test_running_volumes_are_the_majority_of_the_votes_so_far(streams, offline):
    sweeps, _ = offline
    settings = lobe_settings(SPACING, 4.0)
    raw = []
    for sw in sweeps:  # majority without hole filling, computed offline
        L = pixel_to_lattice(sw.X_NP_mm, CALIB, SPACING)
        lo, hi = lattice_box(L, (H, W))
        grid = lattice_grid(lo, hi, SPACING)
        raw.append(
            reconstruct_labels(sw.masks, L, grid, settings, fill_radius_voxels=0, lattice_offset=lo)
        )
    inc = _online(bmode=False)
    assert inc.lobe_volume_ml() == 0.0 and inc.volume_ml() == 0.0
    _feed(inc, streams, "arrival")
    assert inc.lobe_volume_ml(0) == pytest.approx(voxel_volume_ml(raw[0]), rel=1e-12)
    assert inc.lobe_volume_ml() == inc.lobe_volume_ml(1)
    assert inc.lobe_volume_ml(1) == pytest.approx(voxel_volume_ml(raw[1]), rel=1e-12)
    union = voxel_volume_ml(union_volumes(raw))
    assert union < voxel_volume_ml(raw[0]) + voxel_volume_ml(raw[1])
    assert inc.volume_ml() == pytest.approx(union, rel=1e-12)


def test_finish_is_idempotent_and_leaves_the_compounding_going(streams, offline):
    pose_t, X_WP, frames = streams
    inc = _online(bmode=False)
    half = len(pose_t) // 2
    for i in range(half):
        inc.add_pose(pose_t[i], X_WP[i])
    for t, lobe, image, mask in frames:
        inc.add_frame(t, lobe, image, mask)
    with pytest.raises(RsvError, match="left lobe has 0 recorded frames"):
        inc.finish()
    for i in range(half, len(pose_t)):
        inc.add_pose(pose_t[i], X_WP[i])
    first = inc.finish()
    assert inc.finish() is first
    ref = compound_lobes(offline[0], None, image_to_probe=CALIB, spacing_mm=SPACING, bmode=False)
    assert_same_volumes(first, ref)
    inc.add_pose(pose_t[-1] + 1.0, X_WP[-1])  # the waiting frames now have a later pose
    assert inc.frames_pending == 0
    assert inc.finish() is not first
    assert inc.finish().frames[1] > first.frames[1]


def test_samples_out_of_order_and_duplicates():
    pose_t = [0.0, 0.01]
    inc = _online()
    inc.add_pose(pose_t[1], np.eye(4))
    inc.add_pose(pose_t[1], np.eye(4))  # the same time again: ignored, as offline
    with pytest.raises(RsvError, match="time order"):
        inc.add_pose(pose_t[0], np.eye(4))
    image = np.zeros((H, W), np.uint8)
    assert inc.add_frame(0.005, 0, image, image)
    assert not inc.add_frame(0.005, 0, image, image)
    assert inc.duplicate_frames == 1
    with pytest.raises(RsvError, match="does not match"):
        inc.add_frame(0.006, 0, image, image[:3])
    with pytest.raises(RsvError, match="fewer than two probe poses"):
        inc.finish()
