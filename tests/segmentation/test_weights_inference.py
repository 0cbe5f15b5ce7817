import numpy as np
import pytest
import torch

from rsv_drake.errors import RsvError
from rsv_drake.segmentation.inference import (
    ThyroidSegmenter,
    fold_batchnorm,
    optimize_for_cpu,
    presence,
)
from rsv_drake.segmentation.quicknat import QuickNAT
from rsv_drake.segmentation.weights import (
    DEFAULT_WEIGHTS,
    checksum_path,
    load_model,
    read_weights,
    save_weights,
)


def _net(seed=0, filters=4):
    torch.manual_seed(seed)
    net = QuickNAT(filters=filters, kernel=3)
    # Non-trivial BN statistics so that folding has something to fold.
    for m in net.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-0.5, 0.5)
            m.running_var.uniform_(0.5, 2.0)
            m.weight.data.uniform_(0.5, 1.5)
            m.bias.data.uniform_(-0.2, 0.2)
    return net.eval()


def test_save_load_round_trip(tmp_path):
    net = _net()
    path = save_weights(tmp_path / "w.pt", net, (32, 16), meta={"seed": 3})
    assert checksum_path(path).read_text().split()[1] == "w.pt"
    model, wf = load_model(path)
    assert wf.input_size == (32, 16) and wf.meta == {"seed": 3}
    assert wf.hyper_parameters["filters"] == 4
    x = torch.rand(1, 1, 32, 16)
    with torch.no_grad():
        assert torch.equal(model(x), net(x))


def test_missing_weights_name_the_command(tmp_path):
    with pytest.raises(RsvError, match=r"not found.*rsv train-segmenter --export"):
        read_weights(tmp_path / "nope.pt")
    if not DEFAULT_WEIGHTS.is_file():
        with pytest.raises(RsvError, match=r"rsv train-segmenter --install"):
            read_weights(DEFAULT_WEIGHTS)


def test_corrupt_weights_are_refused(tmp_path):
    path = save_weights(tmp_path / "w.pt", _net(), (32, 16))
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(RsvError, match=r"corrupt.*rsv train-segmenter"):
        read_weights(path)
    # Garbage with a matching checksum: refused by the safe loader, still one clear line.
    path.write_bytes(b"not a torch file")
    checksum_path(path).unlink()
    with pytest.raises(RsvError, match="checksum .* is missing"):
        read_weights(path)
    with pytest.raises(RsvError, match=r"cannot be read.*rsv train-segmenter"):
        read_weights(path, verify_checksum=False)


def test_mismatched_state_dict_is_refused(tmp_path):
    path = save_weights(tmp_path / "w.pt", _net(), (32, 16))
    payload = torch.load(path, weights_only=True)
    payload["hyper_parameters"]["filters"] = 8
    torch.save(payload, path)
    with pytest.raises(RsvError, match=r"does not match.*rsv train-segmenter"):
        load_model(path, verify_checksum=False)


def test_pickled_code_is_not_executed(tmp_path):
    class Evil:
        def __reduce__(self):
            return (print, ("pwned",))

    path = tmp_path / "evil.pt"
    torch.save({"format": "rsv_quicknat", "x": Evil()}, path)
    with pytest.raises(RsvError, match="cannot be read"):
        read_weights(path, verify_checksum=False)


def test_batchnorm_folding_and_script_are_exact():
    net = _net(seed=5)
    x = torch.rand(1, 1, 32, 48)
    with torch.no_grad():
        ref = net(x)
        folded = fold_batchnorm(net)
        n_bn = sum(isinstance(m, torch.nn.BatchNorm2d) for m in folded.modules())
        assert n_bn == 0  # all scales positive here: every BN folded
        assert torch.allclose(folded(x), ref, atol=1e-5)
        scripted, cl = optimize_for_cpu(net, (32, 48), channels_last=True)
        assert cl
        xc = x.contiguous(memory_format=torch.channels_last)
        assert torch.allclose(scripted(xc), ref, atol=1e-5)
    # A negative BN scale cannot be folded through PReLU: that BN stays, results unchanged.
    net.encoders[0].bn2.weight.data[0] = -1.0
    with torch.no_grad():
        ref = net(x)
        folded = fold_batchnorm(net)
        assert sum(isinstance(m, torch.nn.BatchNorm2d) for m in folded.modules()) == 1
        assert torch.allclose(folded(x), ref, atol=1e-5)


def _segmenter(tmp_path, size=(32, 16)):
    path = save_weights(tmp_path / "w.pt", _net(seed=7), size)
    return ThyroidSegmenter(path)


def test_predict_shapes_dtypes_and_resizing(tmp_path):
    seg = _segmenter(tmp_path)
    assert seg.input_size == (32, 16)
    rng = np.random.default_rng(0)
    img = rng.integers(0, 255, size=(45, 25), dtype=np.uint8)  # another size: resized
    mask = seg.predict(img)
    assert mask.shape == (45, 25) and mask.dtype == np.uint8
    assert set(np.unique(mask)) <= {0, 1}
    # At the network size the mask equals the argmax of the scores.
    img2 = rng.integers(0, 255, size=(32, 16), dtype=np.uint8)
    s = seg.scores(img2)
    assert s.shape == (2, 32, 16)
    assert np.array_equal(seg.predict(img2), (s[1] > s[0]).astype(np.uint8))


def test_resizing_back_and_forth_follows_the_image(tmp_path):
    # Replace the network by a fixed threshold "network" (thyroid where intensity > 0.5), so the
    # mask must reproduce the bright disc of the frame through both resizes.
    seg = _segmenter(tmp_path, size=(32, 16))
    seg._net = lambda x: torch.cat([torch.zeros_like(x), x - 0.5], dim=1)
    vv, uu = np.mgrid[0:90, 0:50]
    disc = (vv - 45) ** 2 / 30**2 + (uu - 25) ** 2 / 15**2 <= 1
    img = np.where(disc, 200, 40).astype(np.uint8)
    mask = seg.predict(img)
    assert mask.shape == (90, 50)
    inter = np.logical_and(mask, disc).sum()
    dice = 2 * inter / (mask.sum() + disc.sum())
    assert dice > 0.95


def test_eval_determinism_and_invalid_frames(tmp_path):
    seg = _segmenter(tmp_path)
    img = np.random.default_rng(1).integers(0, 255, size=(40, 30), dtype=np.uint8)
    assert np.array_equal(seg.predict(img), seg.predict(img))
    blank = np.full((40, 30), 17, dtype=np.uint8)
    assert seg.predict(blank).sum() == 0 and seg.predict(blank).shape == (40, 30)
    nan = img.astype(np.float32)
    nan[3, 4] = np.nan
    assert seg.predict(nan).sum() == 0
    with pytest.raises(RsvError, match="grey image"):
        seg.predict(np.zeros((4, 4, 3), dtype=np.uint8))


def test_model_argument_and_bad_size():
    net = _net()
    with pytest.raises(RsvError, match="multiples of 16"):
        ThyroidSegmenter(model=net, input_size=(30, 16))
    with pytest.raises(RsvError, match="needs input_size"):
        ThyroidSegmenter(model=net)
    seg = ThyroidSegmenter(model=net, input_size=(16, 16), optimize=False)
    assert seg.predict(np.arange(256, dtype=np.uint8).reshape(16, 16)).shape == (16, 16)


def test_presence_rule():
    m = np.zeros((10, 10), dtype=np.uint8)
    m[:3, :3] = 1
    assert presence(m, 9) and not presence(m, 10)
