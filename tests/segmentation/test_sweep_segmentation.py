"""Segmenting recorded sweeps: the training geometry, windows, mapping back, the training domain."""

import cv2
import numpy as np
import pytest

from rsv_drake.reconstruction import Sequence
from rsv_drake.segmentation.sweep_segmentation import (
    plan_segmentation,
    segment_frame,
    segment_sweep,
    sweep_pixel_spacing,
    training_geometry,
)

TRAIN_PX = (0.038 / 254 * 1e3, 0.05)  # the preset's (lateral, axial) pixel, mm


def _dice(a, b):
    a, b = a.astype(bool), b.astype(bool)
    return 2.0 * (a & b).sum() / max(a.sum() + b.sum(), 1)


@pytest.fixture(scope="module")
def segmenter():
    from rsv_drake.segmentation.inference import ThyroidSegmenter

    return ThyroidSegmenter(threads=2)


@pytest.fixture(scope="module")
def domain():
    from rsv_drake.segmentation.domain import load_domain
    from rsv_drake.segmentation.weights import DEFAULT_WEIGHTS

    d = load_domain(DEFAULT_WEIGHTS)
    assert d is not None, "the shipped weights come with their training-domain statistics"
    return d


@pytest.fixture(scope="module")
def neck_frame():
    """A synthesized neck frame of the preset geometry (900 x 254) with a lobe in view."""
    from rsv_drake.phantom import load_phantom
    from rsv_drake.segmentation.data import SynthesizedSweepSource

    img, mask = SynthesizedSweepSource([load_phantom("cirs074")]).frame(
        np.random.default_rng([7, 4])
    )
    assert mask.mean() > 0.1  # a lobe fills about 12 % of this frame
    return img


def test_training_geometry_is_the_probe_preset():
    g = training_geometry()
    assert g.width_mm == pytest.approx(38.0)
    assert g.depth_mm == pytest.approx(45.0)
    assert g.depth_range_mm == pytest.approx((37.0, 55.0))
    assert g.pixel_mm == pytest.approx(TRAIN_PX)


def test_plans_for_other_geometries():
    same = plan_segmentation((900, 254), TRAIN_PX)
    assert (same.lateral, same.depth, len(same.windows)) == ("matches", "matches", 1)
    assert same.windows[0] == type(same.windows[0])(0, 254, 0, 900)
    assert same.min_component_px == 200 and same.notes == ()
    # the IGSIO spine sweep's frames: 70 x 48.7 mm -> three overlapping 38 mm windows
    spine = plan_segmentation((616, 820), (0.0854, 0.0790))
    assert spine.lateral == "tiled" and spine.depth == "matches"
    cols = [(w.c0, w.c1) for w in spine.windows]
    assert cols == [(0, 445), (188, 633), (375, 820)]  # 445 px = 38 mm; overlaps >= 25 %
    assert spine.min_component_px == 222  # 1.5 mm^2, as the live segmenter's 200 pixels
    # 70 mm deep: the top 45 mm segmented, nothing below
    deep = plan_segmentation((700, 254), (0.1496, 0.1))
    assert deep.depth == "cut" and deep.windows[0].r1 == 450
    assert deep.segmented_fraction == pytest.approx(450 / 700)
    assert "not (no thyroid is marked there)" in deep.notes[0]
    # 20 mm wide, 30 mm deep: centred in a 38 mm window, padded to 37 mm
    small = plan_segmentation((300, 200), (0.1, 0.1))
    assert small.lateral == "padded" and small.depth == "padded"
    assert small.windows[0] == type(small.windows[0])(-90, 290, 0, 370)
    # a scanner frame holding the image in a clip rectangle: depth 0 at its top row
    clip = plan_segmentation((616, 820), (0.1, 0.1), clip_rectangle=(200, 40, 380, 450))
    assert clip.region == (200, 40, 580, 490) and clip.lateral == clip.depth == "matches"
    assert clip.windows[0] == type(clip.windows[0])(200, 580, 40, 490)
    assert clip.segmented_fraction == pytest.approx(380 * 450 / (616 * 820))
    assert "only the clip rectangle" in clip.notes[0]


def test_training_geometry_frame_is_predict(segmenter, neck_frame):
    """A frame of the training geometry is one window: exactly the live segmenter's mask."""
    plan = plan_segmentation(neck_frame.shape, TRAIN_PX)
    mask, r = segment_frame(neck_frame, plan, segmenter)
    assert np.array_equal(mask, segmenter.predict(neck_frame))
    assert r.status == "segmented" and r.mask_px == int(mask.sum()) > 10_000


def test_other_spacing_and_extent_map_back(segmenter, domain, neck_frame):
    """The same anatomy recorded at 0.1 x 0.1 mm, 10 mm of black either side and 25 mm more
    depth: windows in millimetres find the mask of the preset frame again (Dice >= 0.95) and
    nothing below the trained depth, where squashing the whole frame into the network marks
    thyroid there."""
    direct, _ = segment_frame(neck_frame, plan_segmentation(neck_frame.shape, TRAIN_PX), segmenter)
    core = cv2.resize(neck_frame, (380, 450), interpolation=cv2.INTER_AREA)  # 38 x 45 mm at 0.1
    frame = np.zeros((700, 580), np.uint8)  # 58 mm wide, 70 mm deep
    frame[:450, 100:480] = core
    frame[450:, 100:480] = core[-250:]  # tissue below 45 mm too
    plan = plan_segmentation(frame.shape, (0.1, 0.1))
    assert plan.lateral == "tiled" and plan.depth == "cut" and len(plan.windows) == 2
    mask, r = segment_frame(frame, plan, segmenter, domain)
    assert r.status == "segmented"
    back = cv2.resize(mask[:450, 100:480], (254, 900), interpolation=cv2.INTER_NEAREST)
    dice = _dice(back, direct)
    assert dice >= 0.95
    assert not mask[450:].any()  # below the trained depth: never thyroid
    whole = segmenter.predict(frame)
    squashed = cv2.resize(whole[:450, 100:480], (254, 900), interpolation=cv2.INTER_NEAREST)
    print(f"windows: Dice {dice:.3f}; whole frame squashed: {_dice(squashed, direct):.3f}")
    # Squashed, the tissue below the trained depth is read as thyroid (11,801 px measured with
    # the weights trained on sampled necks, which match the preset frame at 0.97 against the
    # windows' 0.99; the cirs074-trained weights matched it at 0.90).
    assert int(whole[450:].sum()) >= 2000
    assert _dice(squashed, direct) < dice


def test_clip_rectangle_is_the_image_region(segmenter, domain, neck_frame):
    """A scanner frame with the image inside a clip rectangle and bright overlays around it:
    only the rectangle is segmented, its top row taken as the face."""
    direct, _ = segment_frame(neck_frame, plan_segmentation(neck_frame.shape, TRAIN_PX), segmenter)
    frame = np.full((616, 820), 200, np.uint8)  # a bright user interface around the image
    frame[40:490, 200:580] = cv2.resize(neck_frame, (380, 450), interpolation=cv2.INTER_AREA)
    plan = plan_segmentation(frame.shape, (0.1, 0.1), clip_rectangle=(200, 40, 380, 450))
    mask, r = segment_frame(frame, plan, segmenter, domain)
    assert r.status == "segmented"
    inside = cv2.resize(mask[40:490, 200:580], (254, 900), interpolation=cv2.INTER_NEAREST)
    assert _dice(inside, direct) >= 0.95
    outside = mask.copy()
    outside[40:490, 200:580] = 0
    assert not outside.any()


def test_frames_outside_the_training_domain_are_not_thyroid(segmenter, domain, neck_frame):
    """A frame of bright speckle-free blobs (not a neck): far outside the domain, left empty,
    what the network marked counted; a neck frame lies inside."""
    plan = plan_segmentation(neck_frame.shape, TRAIN_PX)
    from rsv_drake.segmentation.inference import preprocess

    assert domain.distance(preprocess(neck_frame, segmenter.input_size)) <= domain.threshold
    rng = np.random.default_rng(3)
    other = cv2.GaussianBlur(rng.integers(0, 256, (900, 254)).astype(np.uint8), (0, 0), 12)
    other = cv2.normalize(other, None, 0, 255, cv2.NORM_MINMAX)
    mask, r = segment_frame(other, plan, segmenter, domain)
    assert r.status == "out of domain" and r.domain_distance > 2 * domain.threshold
    assert mask.sum() == 0
    kept, r2 = segment_frame(other, plan, segmenter, domain, keep_out_of_domain=True)
    assert r2.status == "out of domain" and kept.sum() == r2.mask_px
    assert r.network_px_out_of_domain >= 0


def test_sweep_statuses_and_pixel_spacing(segmenter, domain, neck_frame):
    n = 3
    frames = np.stack([neck_frame, np.zeros_like(neck_frame), neck_frame])
    calib = np.diag([TRAIN_PX[0], TRAIN_PX[1], 1.0, 1.0])
    seq = Sequence(
        frames=frames,
        timestamps=np.arange(n) / 30,
        transforms={"ProbeToReference": np.tile(np.eye(4), (n, 1, 1))},
        image_status=np.array([True, True, False]),
    )
    with pytest.raises(ValueError, match="no pixel spacing"):
        sweep_pixel_spacing(seq)
    sp, source = sweep_pixel_spacing(seq, {"ImageToProbe": calib})
    assert sp == pytest.approx(TRAIN_PX) and source == "Image-to-Probe calibration"
    assert sweep_pixel_spacing(seq, pixel_spacing_mm=(0.2, 0.1))[0] == (0.2, 0.1)
    out = segment_sweep(seq, segmenter, static={"ImageToProbe": calib}, domain=domain)
    assert [r.status for r in out.frames] == ["segmented", "blank", "invalid image"]
    assert out.masks[0].sum() > 0 and not out.masks[1:].any()
    s = out.summary()
    assert s["out_of_domain_fraction"] == 0.0 and s["frames_with_thyroid"] == 1


def test_mask_sweep_keeps_the_sweeps_orientation_transforms_and_times(tmp_path):
    from rsv_drake.reconstruction import read_sequence
    from rsv_drake.segmentation.sweep_segmentation import write_mask_sweep

    rng = np.random.default_rng(1)
    n = 4
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 0, 3] = np.arange(n)
    seq = Sequence(
        frames=rng.integers(0, 255, (n, 6, 5), dtype=np.uint8),
        timestamps=0.5 + np.arange(n) / 30,
        transforms={"ProbeToReference": poses},
        statuses={"ProbeToReference": np.array([True, False, True, True])},
        image_status=np.array([True, True, True, False]),
        orientation="UF",
    )
    masks = (rng.random((n, 6, 5)) > 0.5).astype(np.uint8)
    path = write_mask_sweep(tmp_path / "m.igs.mha", seq, masks)
    back = read_sequence(path)
    assert back.orientation == "UF" and np.array_equal(back.frames, masks)  # MF in memory
    assert np.allclose(back.timestamps, seq.timestamps, atol=1e-6)
    assert np.array_equal(back.transforms["ProbeToReference"], poses)
    assert back.statuses["ProbeToReference"].tolist() == [True, False, True, True]
    assert back.image_status.tolist() == [True, True, True, False]
    with pytest.raises(ValueError, match="do not match"):
        write_mask_sweep(tmp_path / "x.igs.mha", seq, masks[:3])
