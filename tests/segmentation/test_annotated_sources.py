"""Training and evaluation on annotated recordings (``--source sequences DIR``, issue 21).

The recordings are written here with the project's own PLUS writer (and cv2 for PNGs): frames
with a known thyroid rectangle, at a pixel spacing other than the network's, so the mapping into
the training geometry is exercised and checked against the rectangle's place computed in mm.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from rsv_drake.cli import main
from rsv_drake.errors import RsvError
from rsv_drake.reconstruction.lobes import write_plus_config
from rsv_drake.reconstruction.sequence_io import Sequence, write_sequence
from rsv_drake.segmentation.annotated import (
    FRAME_SHAPE,
    AnnotatedFrameSource,
    discover,
    load_pair,
    load_recordings,
    split_recordings,
)

# 30 mm wide at 0.12 mm, 50 mm deep at 0.2 mm: narrower than the 38 mm training frames (padded
# laterally), of a depth inside the trained 37-55 mm (stretched like a training frame)
PX = (0.12, 0.2)
SHAPE = (250, 250)
THYROID_MM = ((10.0, 20.0), (20.0, 30.0))  # lateral and depth extent of the rectangle


def _frames(n: int, rng: np.random.Generator, empty_every: int = 3):
    h, w = SHAPE
    (x0, x1), (z0, z1) = THYROID_MM
    c0, c1 = round(x0 / PX[0]), round(x1 / PX[0])
    r0, r1 = round(z0 / PX[1]), round(z1 / PX[1])
    imgs = rng.integers(20, 90, size=(n, h, w)).astype(np.uint8)
    masks = np.zeros((n, h, w), np.uint8)
    for i in range(n):
        if i % empty_every == empty_every - 1:
            continue  # a frame beyond the lobe's pole: no thyroid
        imgs[i, r0:r1, c0:c1] += 120
        masks[i, r0:r1, c0:c1] = 3  # any label > 0 is thyroid
    return imgs, masks


def _write_pair(
    folder, base, n=6, seed=0, *, config=True, spacing=(1.0, 1.0, 1.0), ext=".igs.mha", bmode=""
):
    """``base{bmode}{ext}`` + ``base_mask{ext}`` (+ ``base_config.xml``)."""
    folder.mkdir(parents=True, exist_ok=True)
    imgs, masks = _frames(n, np.random.default_rng(seed))
    probe = np.tile(np.eye(4), (n, 1, 1))
    probe[:, 0, 3] = np.arange(n) * 0.5  # a sweep along x
    for frames, name in ((imgs, f"{base}{bmode}{ext}"), (masks, f"{base}_mask{ext}")):
        seq = Sequence(
            frames=frames,
            timestamps=np.arange(n) / 30.0,
            transforms={"ProbeToReference": probe},
            spacing=spacing,
        )
        write_sequence(folder / name, seq)
    if config:
        write_plus_config(np.diag([PX[0], PX[1], 1.0, 1.0]), folder / f"{base}_config.xml")
    return imgs, masks


def test_pairing_rules(tmp_path):
    _write_pair(tmp_path / "scan1" / "sweeps", "right", bmode="_bmode")  # as rsv scan writes
    _write_pair(tmp_path / "other", "neck_bmode")  # neck_bmode + neck_bmode_mask
    _write_pair(tmp_path / "slicer", "neck", ext=".seq.mha")
    (tmp_path / "slicer" / "neck_mask.seq.mha").rename(tmp_path / "slicer" / "neck-label.seq.mha")
    pngs = tmp_path / "pngs"
    pngs.mkdir()
    img, mask = _frames(1, np.random.default_rng(1))
    for i in range(3):
        cv2.imwrite(str(pngs / f"sweepA_{i:03d}.png"), img[0])
        cv2.imwrite(str(pngs / f"sweepA_{i:03d}_mask.png"), mask[0])
    for sub in ("images", "masks"):
        (tmp_path / "folders" / sub).mkdir(parents=True)
    cv2.imwrite(str(tmp_path / "folders" / "images" / "b7.png"), img[0])
    cv2.imwrite(str(tmp_path / "folders" / "masks" / "b7.png"), mask[0])
    (tmp_path / "scan1" / "volumes").mkdir()
    (tmp_path / "scan1" / "volumes" / "right_bmode.nrrd").write_text("a volume, not a sweep")
    (tmp_path / "notes.txt").write_text("not data")
    pairs = discover(tmp_path)
    got = {(p.recording, p.image.name, p.label.name, p.kind) for p in pairs}
    assert got == {
        ("scan1/sweeps/right_bmode.igs.mha", "right_bmode.igs.mha", "right_mask.igs.mha",
         "sequence"),
        ("slicer/neck.seq.mha", "neck.seq.mha", "neck-label.seq.mha", "sequence"),
        ("other/neck_bmode.igs.mha", "neck_bmode.igs.mha", "neck_bmode_mask.igs.mha", "sequence"),
        ("pngs/sweepA", "sweepA_000.png", "sweepA_000_mask.png", "png"),
        ("pngs/sweepA", "sweepA_001.png", "sweepA_001_mask.png", "png"),
        ("pngs/sweepA", "sweepA_002.png", "sweepA_002_mask.png", "png"),
        ("folders/images/b", "b7.png", "b7.png", "png"),
    }  # fmt: skip
    seq = next(p for p in pairs if p.recording.startswith("scan1"))
    assert seq.config.name == "right_config.xml"  # the calibration rsv scan writes beside it


def test_frames_map_into_the_training_geometry(tmp_path):
    """The rectangle lands where its millimetres put it in a 38 mm wide training frame."""
    imgs, _ = _write_pair(tmp_path, "s")
    (pair,) = discover(tmp_path)
    xs, ys, info = load_pair(pair)
    assert info["pixel_mm"] == pytest.approx(PX) and "s_config.xml" in info["pixel_spacing_source"]
    assert info["lateral"] == "padded" and info["depth"] == "matches"
    assert xs.shape == ys.shape == (6, *FRAME_SHAPE) and set(np.unique(ys)) == {0, 1}
    # truth in mm: the 38 mm window is centred on the 30 mm frame (317 px of 0.12 mm from
    # column -34), the 50 mm depth spans the frame's 900 rows
    left_mm = -34 * PX[0]
    width_mm = 317 * PX[0]
    h, w = FRAME_SHAPE
    (x0, x1), (z0, z1) = THYROID_MM
    want_cols = ((x0 - left_mm) / width_mm * w, (x1 - left_mm) / width_mm * w)
    want_rows = (z0 / 50.0 * h, z1 / 50.0 * h)
    rows = np.flatnonzero(ys[0].any(axis=1))
    cols = np.flatnonzero(ys[0].any(axis=0))
    assert rows[0] == pytest.approx(want_rows[0], abs=1.5)
    assert rows[-1] + 1 == pytest.approx(want_rows[1], abs=1.5)
    assert cols[0] == pytest.approx(want_cols[0], abs=1.5)
    assert cols[-1] + 1 == pytest.approx(want_cols[1], abs=1.5)
    assert not ys[2].any()  # the frame without thyroid stays empty
    # the image went through the same mapping: bright where the mask is, black padding beside
    assert xs[0][ys[0] > 0].mean() > xs[0][ys[0] == 0].mean() + 80
    pad = int(-left_mm / width_mm * w)
    assert xs[0][:, : pad - 1].max() == 0 and xs[0][:, -(pad - 1) :].max() == 0
    # FRAME_SHAPE is the synthesizer's frame
    from rsv_drake.segmentation.annotated import _frame_shape

    assert _frame_shape() == FRAME_SHAPE


def test_spacing_from_element_spacing_or_the_flag(tmp_path):
    _write_pair(tmp_path / "a", "s", config=False, spacing=(PX[0], PX[1], 1.0))
    (pair,) = discover(tmp_path / "a")
    assert load_pair(pair)[2]["pixel_spacing_source"] == "ElementSpacing"
    _write_pair(tmp_path / "b", "s", config=False)
    (pair,) = discover(tmp_path / "b")
    with pytest.raises(RsvError, match="s.igs.mha gives no pixel spacing.*s_config.xml"):
        load_pair(pair)
    info = load_pair(pair, pixel_spacing_mm=PX)[2]
    assert info["pixel_spacing_source"] == "--pixel-spacing-mm"


def test_split_is_by_recording_and_deterministic():
    names = [f"scan{i}/sweeps/right_bmode.igs.mha" for i in range(5)]
    train, val = split_recordings(names, 0.4)
    assert len(val) == 2 and sorted(train + val) == sorted(names) and not set(train) & set(val)
    assert split_recordings(list(reversed(names)), 0.4) == (train, val)
    # adding a recording moves at most one other between training and held-out
    new = "scan9/sweeps/left_bmode.igs.mha"
    for extra in ([new], [new, "scan8/a.igs.mha"]):
        _, val_more = split_recordings(names + extra, 0.4)
        assert len((set(val) ^ set(val_more)) - set(extra)) <= len(extra)
    assert split_recordings(names, 0.0) == (sorted(names), [])
    assert split_recordings(names, 0.4, ["scan3"])[1] == ["scan3/sweeps/right_bmode.igs.mha"]
    with pytest.raises(RsvError, match="only one recording"):
        split_recordings(names[:1], 0.2)
    with pytest.raises(RsvError, match="no such recording"):
        split_recordings(names, 0.2, ["scan7"])


def test_source_holds_whole_recordings(tmp_path):
    for i in range(3):
        _write_pair(tmp_path / f"scan{i}", "s", n=4, seed=i)
    recs = load_recordings(discover(tmp_path), progress=False)
    train, val = split_recordings([r.name for r in recs], 0.34)
    src = AnnotatedFrameSource([r for r in recs if r.name in train])
    assert len(src) == 8
    x, y = src(np.random.default_rng(0), 8)  # without replacement: every frame once
    assert x.shape == (8, *FRAME_SHAPE)
    held = next(r for r in recs if r.name in val)
    assert not any(np.array_equal(a, b) for a in x for b in held.images)


def test_png_pairs_need_a_spacing(tmp_path):
    img, mask = _frames(1, np.random.default_rng(2))
    cv2.imwrite(str(tmp_path / "f.png"), cv2.cvtColor(img[0], cv2.COLOR_GRAY2BGR))
    cv2.imwrite(str(tmp_path / "f_mask.png"), mask[0] * 80)
    (pair,) = discover(tmp_path)
    with pytest.raises(RsvError, match="f.png: a PNG carries no pixel spacing"):
        load_pair(pair)
    xs, ys, info = load_pair(pair, pixel_spacing_mm=PX)
    assert info["lateral"] == "padded" and ys.shape == (1, *FRAME_SHAPE) and ys.any()


def _err(capsys, argv) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err
    errors = [ln for ln in err.splitlines() if ln.startswith("rsv ") and ": error: " in ln]
    assert "Traceback" not in err and len(errors) == 1
    return errors[0]


def test_errors_are_one_line_with_the_file_and_fix(tmp_path, capsys):
    ev = ["eval-segmenter", "--source", "sequences", "--threads", "1"]
    (tmp_path / "empty").mkdir()
    assert "holds no annotated recordings" in _err(capsys, [*ev, str(tmp_path / "empty")])
    assert "needs the folder" in _err(capsys, ev)
    # a B-mode sweep without its labels
    d = tmp_path / "nolabel"
    _write_pair(d, "s")
    (d / "s_mask.igs.mha").unlink()
    err = _err(capsys, [*ev, str(d)])
    assert "s.igs.mha has no label file" in err and "s_mask.igs.mha" in err
    # labels of another frame count
    d = tmp_path / "count"
    _write_pair(d, "s", n=6)
    (d / "s_mask.igs.mha").unlink()
    _, masks = _frames(5, np.random.default_rng(0))
    write_sequence(d / "s_mask.igs.mha", Sequence(frames=masks, timestamps=np.arange(5.0)))
    err = _err(capsys, [*ev, str(d)])
    assert "s.igs.mha has 6 frames but its labels" in err and "every frame" in err
    # labels of another size
    d = tmp_path / "size"
    _write_pair(d, "s", n=3)
    (d / "s_mask.igs.mha").unlink()
    small = np.zeros((3, 100, 120), np.uint8)
    write_sequence(d / "s_mask.igs.mha", Sequence(frames=small, timestamps=np.arange(3.0)))
    err = _err(capsys, [*ev, str(d)])
    assert "250 x 250 pixels but its labels" in err and "120 x 100" in err
    # an unreadable file
    d = tmp_path / "broken"
    _write_pair(d, "s", n=3)
    (d / "s.igs.mha").write_bytes(b"ObjectType = Image\nNDims = 3\ngarbage")
    assert "s.igs.mha" in _err(capsys, [*ev, str(d)])
    # no pixel spacing
    d = tmp_path / "nospacing"
    _write_pair(d, "s", n=3, config=False)
    err = _err(capsys, [*ev, str(d)])
    assert "gives no pixel spacing" in err and "--pixel-spacing-mm" in err
    # a PNG whose mask has another size
    d = tmp_path / "png"
    d.mkdir()
    cv2.imwrite(str(d / "a.png"), np.full((50, 40), 9, np.uint8))
    cv2.imwrite(str(d / "a_mask.png"), np.zeros((40, 40), np.uint8))
    assert "export both at one size" in _err(capsys, [*ev, str(d), "--pixel-spacing-mm", "1", "1"])


def test_fine_tune_export_resume_and_evaluate(tmp_path, capsys):
    """A few steps of fine-tuning the shipped weights through the CLI, resumed, evaluated."""
    data = tmp_path / "data"
    for i in range(3):
        _write_pair(data / f"scan{i}", "right", n=4, seed=i, bmode="_bmode")
    weights = tmp_path / "ft.pt"
    train = [
        "train-segmenter", "--source", "sequences", str(data),
        "--out", str(tmp_path / "run"), "--steps", "2", "--batch-size", "2",
        "--val-frames", "4", "--val-every", "0", "--threads", "1", "--val-fraction", "0.34",
        "--export", str(weights), "--json", str(tmp_path / "train.json"),
    ]  # fmt: skip
    assert main(train) == 0
    summary = json.loads((tmp_path / "train.json").read_text())
    split = summary["split"]
    assert len(split["val"]) == 1 and len(split["train"]) == 2
    assert summary["config"]["filters"] == 16 and summary["config"]["input_size"] == [160, 96]
    assert summary["init_weights_sha256"] == summary["config"]["init_weights_sha256"]
    # resumable: two more steps from the checkpoint
    assert main([*train, "--resume", "--steps", "4"]) == 0
    assert json.loads((tmp_path / "train.json").read_text())["steps"] == 4
    from rsv_drake.segmentation.weights import read_weights

    meta = read_weights(weights).meta
    assert meta["source"] == "sequences" and json.loads(meta["split"])["val"] == split["val"]
    out = tmp_path / "eval.json"
    ev = ["eval-segmenter", "--source", "sequences", "--data", str(data), "--threads", "1"]
    assert main([*ev, "--weights", str(weights), "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert [r["phantom"] for r in result["per_phantom"]] == [
        f"scan{i}/right_bmode.igs.mha" for i in range(3)
    ]
    assert result["frames"] == 12 and result["frames_with_thyroid"] == 9
    assert 0.0 <= result["dice"] <= 1.0 and 0.0 <= result["presence_accuracy"] <= 1.0
    assert "scan0/right_bmode.igs.mha" in capsys.readouterr().out
    err = _err(capsys, ["train-segmenter", "--source", "toy", "--mix-synthetic", "0.5"])
    assert "--source sequences only" in err
    assert "--export FILE" in _err(capsys, [*train[:4], "--install"])  # shipped weights kept
    # a width other than the initial weights' is refused with the fix
    err = _err(capsys, [*train[:4], "--out", str(tmp_path / "r2"), "--width", "8"])
    assert "--width 8 differs from the initial weights' 16" in err


def test_mixed_source_draws_the_fraction_from_each():
    from rsv_drake.segmentation.annotated import CachedFrames, MixedFrameSource
    from rsv_drake.segmentation.toy import EllipseFrameSource

    def blank(rng, n):
        return np.zeros((n, 32, 32), np.uint8), np.zeros((n, 32, 32), np.uint8)

    cache = CachedFrames(EllipseFrameSource((32, 32), p_empty=0.0), 10, np.random.default_rng(0))
    assert len(cache) == 10
    mixed = MixedFrameSource(blank, cache, 0.25)
    x, y = mixed(np.random.default_rng(1), 400)
    from_cache = np.count_nonzero(x.reshape(400, -1).any(axis=1))
    assert x.shape == y.shape == (400, 32, 32) and 70 <= from_cache <= 130
    assert set(np.unique(y)) <= {0, 1}
    with pytest.raises(RsvError, match="between 0 and 1"):
        MixedFrameSource(blank, cache, 1.0)


def test_wide_deep_frames_are_tiled_and_cut_and_invalid_frames_left_out(tmp_path):
    """60 mm wide, 70 mm deep at 0.1 mm: two 38 mm windows per frame, the top 45 mm of each; a
    thyroid below 45 mm is never a training label; INVALID and blank frames are not read."""
    from rsv_drake.segmentation.sweep_segmentation import plan_segmentation, training_frames

    frame = np.random.default_rng(3).integers(20, 90, size=(700, 600)).astype(np.uint8)
    mask = np.zeros_like(frame)
    mask[100:200, 50:100] = 1  # lateral 5-10 mm, depth 10-20 mm: in the first window only
    mask[500:600, 300:400] = 1  # 50-60 mm deep: below the trained depth
    plan = plan_segmentation(frame.shape, (0.1, 0.1))
    ys = training_frames(mask, plan, FRAME_SHAPE, labels=True)
    xs = training_frames(frame, plan, FRAME_SHAPE)
    assert plan.lateral == "tiled" and plan.depth == "cut" and ys.shape == xs.shape
    assert len(ys) == len(plan.windows) == 2
    h, w = FRAME_SHAPE  # each window: 380 columns (38 mm), 450 rows (45 mm)
    rows, cols = np.flatnonzero(ys[0].any(axis=1)), np.flatnonzero(ys[0].any(axis=0))
    assert rows[0] == pytest.approx(10 / 45 * h, abs=1.5) and rows[-1] + 1 == pytest.approx(
        20 / 45 * h, abs=1.5
    )
    assert cols[0] == pytest.approx(5 / 38 * w, abs=1.5) and cols[-1] + 1 == pytest.approx(
        10 / 38 * w, abs=1.5
    )
    assert not ys[1].any()  # the deep rectangle is cut off, the shallow one lies in window 0
    # a sweep with one INVALID and one blank frame: four of six frames are read
    imgs, masks = _frames(6, np.random.default_rng(4))
    imgs[4] = 50
    status = np.array([True, True, False, True, True, True])
    for frames, name in ((imgs, "s.igs.mha"), (masks, "s_mask.igs.mha")):
        seq = Sequence(frames=frames, timestamps=np.arange(6.0), image_status=status)
        write_sequence(tmp_path / name, seq)
    (pair,) = discover(tmp_path)
    xs, _, info = load_pair(pair, pixel_spacing_mm=PX)
    assert (info["frames_read"], info["frames_used"], info["invalid"], info["blank"]) == (
        6,
        4,
        1,
        1,
    )
    assert len(xs) == 4
