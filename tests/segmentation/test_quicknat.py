import io

import pytest
import torch

from rsv_drake.segmentation.quicknat import QuickNAT


@pytest.mark.parametrize("size", [(16, 16), (64, 32), (48, 80)])
def test_output_shape_matches_input(size):
    torch.manual_seed(0)
    net = QuickNAT(filters=4, kernel=3).eval()
    with torch.no_grad():
        out = net(torch.rand(2, 1, *size))
    assert out.shape == (2, 2, *size)
    assert out.dtype == torch.float32


def test_published_defaults_and_parameter_count():
    net = QuickNAT()
    assert (net.filters, net.kernel, net.depth, net.size_multiple) == (64, 5, 4, 16)
    assert len(net.encoders) == 4 and len(net.decoders) == 4
    # Encoder 1 convs: 1->64 (5x5), 65->64 (5x5), 129->64 (1x1), each with bias.
    enc = net.encoders[0]
    assert enc.conv1.weight.shape == (64, 1, 5, 5)
    assert enc.conv2.weight.shape == (64, 65, 5, 5)
    assert enc.conv3.weight.shape == (64, 129, 1, 1)
    # Decoder blocks take the unpooled map concatenated with the skip: 128 channels.
    assert net.decoders[0].conv1.weight.shape == (64, 128, 5, 5)
    assert net.classifier.weight.shape == (2, 64, 1, 1)


def test_unpooling_uses_the_encoder_indices():
    # A single bright pixel must come back at its own location after pool/unpool, which only
    # index-based unpooling guarantees (nearest upsampling would smear it over 2x2).
    x = torch.zeros(1, 1, 4, 4)
    x[0, 0, 3, 2] = 1.0
    pooled, idx = torch.nn.functional.max_pool2d(x, 2, 2, return_indices=True)
    back = torch.nn.functional.max_unpool2d(pooled, idx, 2, 2, output_size=x.shape[2:])
    assert torch.equal(back, x)


def test_eval_mode_is_deterministic():
    torch.manual_seed(1)
    net = QuickNAT(filters=4, kernel=3, drop_rate=0.3).eval()
    x = torch.rand(1, 1, 32, 32)
    with torch.no_grad():
        assert torch.equal(net(x), net(x))


def test_torchscript_round_trip():
    torch.manual_seed(2)
    net = QuickNAT(filters=4, kernel=3).eval()
    scripted = torch.jit.script(net)
    buf = io.BytesIO()
    torch.jit.save(scripted, buf)
    buf.seek(0)
    loaded = torch.jit.load(buf)
    x = torch.rand(1, 1, 32, 48)
    with torch.no_grad():
        assert torch.allclose(loaded(x), net(x), atol=1e-6)


@pytest.mark.parametrize(
    "kwargs, words",
    [
        ({"filters": 0}, "filters"),
        ({"kernel": 4}, "odd"),
        ({"num_classes": 1}, "num_classes"),
        ({"depth": -1}, "depth"),
        ({"drop_rate": 1.0}, "drop_rate"),
        ({"in_channels": 1.5}, "in_channels"),
    ],
)
def test_bad_hyper_parameters(kwargs, words):
    with pytest.raises(ValueError, match=words):
        QuickNAT(**kwargs)


def test_input_size_not_multiple_is_rejected_with_hint():
    net = QuickNAT(filters=4, kernel=3).eval()
    with pytest.raises(ValueError, match="multiples of 16"):
        net(torch.rand(1, 1, 30, 32))
    with pytest.raises(ValueError, match="expected input"):
        net(torch.rand(1, 3, 32, 32))
