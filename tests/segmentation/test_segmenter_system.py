import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from rsv_drake.errors import RsvError
from rsv_drake.phantom.labels import TISSUE_IDS
from rsv_drake.segmentation.system import OracleSegmenter, Segmenter, oracle_mask


class _ThresholdSegmenter:
    """Stands in for ThyroidSegmenter: thyroid where the frame is brighter than 128."""

    def __init__(self):
        self.calls = 0

    def predict(self, image):
        self.calls += 1
        return (np.asarray(image) > 128).astype(np.uint8)


def _frame(n_bright):
    img = np.zeros((20, 30), dtype=np.uint8)
    img.flat[:n_bright] = 200
    return img


def test_segmenter_outputs_after_periodic_update():
    seg = _ThresholdSegmenter()
    system = Segmenter(seg, min_area_px=50, image_shape=(20, 30))
    assert system.get_input_port(0).get_name() == "us.image"
    assert [system.get_output_port(i).get_name() for i in range(2)] == [
        "thyroid_mask",
        "thyroid_present",
    ]
    builder = DiagramBuilder()
    builder.AddSystem(system)
    diagram = builder.Build()
    sim = Simulator(diagram)
    ctx = system.GetMyContextFromRoot(sim.get_mutable_context())
    system.get_input_port(0).FixValue(ctx, _frame(60))
    # Before the first update (t = 1 ms): empty mask of image_shape, not present.
    mask0 = system.get_mask_output_port().Eval(ctx)
    assert mask0.shape == (20, 30) and mask0.sum() == 0
    assert system.get_present_output_port().Eval(ctx)[0] == 0.0
    sim.AdvanceTo(0.01)
    mask = system.get_mask_output_port().Eval(ctx)
    assert mask.dtype == np.uint8 and mask.sum() == 60
    assert system.get_present_output_port().Eval(ctx)[0] == 1.0
    # Default period 1/30 s, offset 1 ms: updates at 1, 34.3, 67.7 ms (next 101 ms) by t = 0.1 s.
    sim.AdvanceTo(0.1)
    assert seg.calls == 3
    # Below the minimum area: mask kept, presence false.
    system.get_input_port(0).FixValue(ctx, _frame(49))
    sim.AdvanceTo(0.14)
    assert system.get_mask_output_port().Eval(ctx).sum() == 49
    assert system.get_present_output_port().Eval(ctx)[0] == 0.0


def test_configurable_rate():
    seg = _ThresholdSegmenter()
    system = Segmenter(seg, period_s=0.1, offset_s=0.0, image_shape=(20, 30))
    sim = Simulator(system)
    system.get_input_port(0).FixValue(sim.get_mutable_context(), _frame(10))
    sim.AdvanceTo(0.35)
    assert seg.calls == 4  # t = 0, 0.1, 0.2, 0.3


def test_runtime_state_lives_in_the_context():
    system = Segmenter(_ThresholdSegmenter(), min_area_px=1, image_shape=(20, 30))
    sims = [Simulator(system), Simulator(system)]
    for sim, n in zip(sims, (5, 70), strict=True):
        system.get_input_port(0).FixValue(sim.get_mutable_context(), _frame(n))
        sim.AdvanceTo(0.01)
    sums = [system.get_mask_output_port().Eval(s.get_context()).sum() for s in sims]
    assert sums == [5, 70]


def test_oracle_thresholds_label_truth_to_thyroid():
    labels = np.full((10, 12), TISSUE_IDS["fat"], dtype=np.uint8)
    labels[2:5, 2:6] = TISSUE_IDS["thyroid"]  # 12 px
    labels[6, 0:3] = TISSUE_IDS["cyst"]  # 3 px, part of the gland
    labels[8, 0:4] = TISSUE_IDS["carotid"]  # not thyroid
    expected = np.zeros_like(labels)
    expected[2:5, 2:6] = 1
    expected[6, 0:3] = 1
    assert np.array_equal(oracle_mask(labels), expected)
    system = OracleSegmenter(min_area_px=15, image_shape=(10, 12))
    assert system.get_input_port(0).get_name() == "us.label_truth"
    sim = Simulator(system)
    ctx = sim.get_mutable_context()
    system.get_input_port(0).FixValue(ctx, labels)
    sim.AdvanceTo(0.01)
    assert np.array_equal(system.get_mask_output_port().Eval(ctx), expected)
    assert system.get_present_output_port().Eval(ctx)[0] == 1.0  # 15 px >= 15


@pytest.mark.parametrize(
    "kwargs, words",
    [
        ({"period_s": 0.0}, "period_s"),
        ({"offset_s": -1.0}, "offset_s"),
        ({"min_area_px": 0}, "min_area"),
    ],
)
def test_bad_settings(kwargs, words):
    with pytest.raises(RsvError, match=words):
        OracleSegmenter(**kwargs)


def test_segmenter_without_weights_names_the_command(tmp_path):
    with pytest.raises(RsvError, match=r"not found.*rsv train-segmenter"):
        Segmenter(weights=tmp_path / "missing.pt")


def test_segmenter_with_a_real_network(tmp_path):
    import torch

    from rsv_drake.segmentation.quicknat import QuickNAT
    from rsv_drake.segmentation.weights import save_weights

    torch.manual_seed(0)
    path = save_weights(tmp_path / "w.pt", QuickNAT(filters=4, kernel=3), (32, 16))
    system = Segmenter(weights=path, image_shape=(45, 25), threads=1)
    sim = Simulator(system)
    ctx = sim.get_mutable_context()
    frame = np.random.default_rng(0).integers(0, 255, size=(45, 25), dtype=np.uint8)
    system.get_input_port(0).FixValue(ctx, frame)
    sim.AdvanceTo(0.01)
    mask = system.get_mask_output_port().Eval(ctx)
    assert mask.shape == (45, 25) and mask.dtype == np.uint8
    expected = system._segmenter.predict(frame)
    assert np.array_equal(mask, expected)
    present = system.get_present_output_port().Eval(ctx)[0]
    assert present == float(expected.sum() >= 200)
