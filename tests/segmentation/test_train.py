import io

import numpy as np
import pytest
import torch

from rsv_drake.errors import RsvError
from rsv_drake.segmentation.evaluate import dice_score, evaluate_frames
from rsv_drake.segmentation.toy import EllipseFrameSource
from rsv_drake.segmentation.train import TrainConfig, prepare_batch, train
from rsv_drake.segmentation.weights import load_model


def _config(**kw):
    base = dict(
        seed=3,
        steps=40,
        batch_size=6,
        filters=6,
        kernel=3,
        drop_rate=0.0,
        input_size=(32, 32),
        lr=5e-3,
        val_every=0,
        val_frames=16,
        checkpoint_every=10,
        log_every=5,
        class_weight_frames=16,
        min_area_px=20,
        threads=None,
        pool_size=0,
    )
    base.update(kw)
    return TrainConfig(**base)


def test_tiny_training_run_lowers_the_loss_and_exports(tmp_path):
    src = EllipseFrameSource((48, 48))
    result = train(
        src,
        src,
        _config(steps=25),
        tmp_path / "run",
        export_path=tmp_path / "w.pt",
        log=io.StringIO(),
    )
    losses = [h["loss"] for h in result.history if "loss" in h]
    assert len(losses) == 5
    assert np.mean(losses[-2:]) < 0.7 * np.mean(losses[:2])
    assert result.finished and result.step == 25
    assert 0.0 <= result.best_val["dice"] <= 1.0
    model, wf = load_model(result.export_path)
    assert wf.input_size == (32, 32) and wf.hyper_parameters["filters"] == 6
    x = torch.rand(1, 1, 32, 32)
    with torch.no_grad():
        assert torch.equal(model(x), result.model(x))


def test_resume_repeats_an_uninterrupted_run(tmp_path):
    src = EllipseFrameSource((40, 40))
    cfg = _config(steps=12, drop_rate=0.2, flip=True)
    full = train(src, src, cfg, tmp_path / "a", log=None)
    part = train(src, src, cfg, tmp_path / "b", stop_after=5, log=None)
    assert not part.finished and part.step == 5
    with pytest.raises(RsvError, match="--resume"):
        train(src, src, cfg, tmp_path / "b", log=None)
    resumed = train(src, src, cfg, tmp_path / "b", resume=True, log=None)
    assert resumed.finished and resumed.step == 12
    for k, v in full.model.state_dict().items():
        assert torch.allclose(v.float(), resumed.model.state_dict()[k].float(), atol=1e-6), k
    with pytest.raises(RsvError, match="filters"):
        train(src, src, _config(steps=12, filters=8), tmp_path / "b", resume=True, log=None)


def test_same_seed_same_batches():
    src = EllipseFrameSource((24, 24))
    a = src(np.random.default_rng([1, 7]), 3)
    b = src(np.random.default_rng([1, 7]), 3)
    assert all(np.array_equal(p, q) for p, q in zip(a, b, strict=True))
    x, y = prepare_batch(*a, (16, 16), flip=np.array([True, False, False]))
    assert x.shape == (3, 1, 16, 16) and x.dtype == torch.float32 and y.dtype == torch.int64
    x2, y2 = prepare_batch(*a, (16, 16))
    assert torch.equal(x[0], x2[0].flip(-1)) and torch.equal(y[1], y2[1])


def test_evaluate_frames_numbers():
    truth = np.zeros((3, 10, 10), dtype=np.uint8)
    truth[0, :5, :4] = 1  # 20 px, present
    truth[1, :1, :3] = 1  # 3 px: below the 10 px rule, counts as absent
    pred = truth.copy()
    pred[0, :5, :2] = 0  # prediction of frame 0 covers half: dice 2*10/(10+20)
    pred[2, :4, :4] = 1  # false positive of 16 px on an empty frame
    # Frame i is filled with the value i, so the stand-in predictor knows which frame it sees.
    images = np.broadcast_to(np.arange(3, dtype=np.uint8)[:, None, None], truth.shape).copy()
    out = evaluate_frames(lambda im: pred[int(im[0, 0])], images, truth, min_area_px=10)
    assert out["frames"] == 3 and out["frames_with_thyroid"] == 1
    assert np.isclose(out["dice"], 20 / 30)
    assert np.isclose(out["presence_accuracy"], 2 / 3)
    assert dice_score(np.zeros(4), np.zeros(4)) == 1.0


class _Counting:
    def __init__(self, src):
        self.src, self.frames = src, 0

    def __call__(self, rng, n):
        self.frames += n
        return self.src(rng, n)


def test_frame_pool_is_cached_and_resumes_exactly(tmp_path):
    src = EllipseFrameSource((40, 40))
    cfg = _config(steps=8, pool_size=12, pool_chunk=5, gain_jitter=0.2)
    full = train(src, src, cfg, tmp_path / "a", log=None)
    counting = _Counting(src)
    part = train(counting, src, cfg, tmp_path / "b", stop_after=3, log=None)
    assert sorted(p.name for p in (tmp_path / "b" / "pool").iterdir()) == [
        "chunk_0000.npz",
        "chunk_0001.npz",
        "chunk_0002.npz",
    ]
    assert counting.frames == 16 + 12  # class-weight frames + the pool, nothing per step
    counting.frames = 0
    resumed = train(counting, src, cfg, tmp_path / "b", resume=True, log=None)
    assert counting.frames == 0  # the pool came from its cache
    assert part.step == 3 and resumed.step == 8
    for k, v in full.model.state_dict().items():
        assert torch.allclose(v.float(), resumed.model.state_dict()[k].float(), atol=1e-6), k
