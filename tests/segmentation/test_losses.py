import numpy as np
import pytest
import torch

from rsv_drake.errors import RsvError
from rsv_drake.segmentation.losses import (
    class_frequencies,
    edge_mask,
    median_frequency_weights,
    pixel_weights,
    quicknat_loss,
    soft_dice,
)


def _square_mask():
    labels = np.zeros((8, 8), dtype=np.uint8)
    labels[2:4, 2:4] = 1  # 4 thyroid pixels of 64
    return labels


def test_median_frequency_weights_numbers():
    f = class_frequencies(_square_mask(), 2)
    assert np.allclose(f, [60 / 64, 4 / 64])
    cw, w0 = median_frequency_weights(f)
    f_med = (60 / 64 + 4 / 64) / 2
    assert np.allclose(cw, [f_med / (60 / 64), f_med / (4 / 64)])
    assert np.isclose(w0, 2 * f_med / (4 / 64))
    # Three classes: median is the middle frequency.
    cw3, w03 = median_frequency_weights(np.array([0.7, 0.2, 0.1]))
    assert np.allclose(cw3, [0.2 / 0.7, 1.0, 2.0]) and np.isclose(w03, 4.0)


def test_edge_mask_marks_both_sides_of_the_boundary():
    edge = edge_mask(_square_mask())
    # The 2x2 square is all boundary; its 4-neighbour ring outside: 8 pixels.
    assert edge[2:4, 2:4].all()
    assert edge.sum() == 4 + 8
    assert not edge[0, 0] and not edge[5, 5]


def test_pixel_weights_sum_of_class_and_edge_terms():
    labels = _square_mask()
    cw, w0 = np.array([0.5, 8.0]), 16.0
    w = pixel_weights(labels, cw, w0)
    assert w.dtype == np.float32
    assert w[0, 0] == 0.5  # background, no edge
    assert w[2, 2] == 8.0 + 16.0  # thyroid on the edge
    assert w[1, 2] == 0.5 + 16.0  # background on the edge
    assert np.isclose(w.sum(), 52 * 0.5 + 8 * 16.5 + 4 * 24.0)


def test_absent_class_is_a_clear_error():
    with pytest.raises(RsvError, match="every class must occur"):
        median_frequency_weights(np.array([1.0, 0.0]))
    with pytest.raises(RsvError, match="labels must lie"):
        class_frequencies(np.array([0, 3]), 2)


def test_soft_dice_numbers():
    g = torch.zeros(1, 2, 2, 2)
    g[0, 1, 0, 0] = 1
    g[0, 0] = 1 - g[0, 1]
    p = torch.full((1, 2, 2, 2), 0.5)
    d = soft_dice(p, g, eps=0.0)
    # thyroid: 2 * 0.5 / (4 * 0.25 + 1) = 0.5 ; background: 2 * 1.5 / (1 + 3) = 0.75
    assert torch.allclose(d, torch.tensor([0.75, 0.5]))


def test_loss_is_low_for_the_right_answer_and_matches_formula():
    labels = torch.from_numpy(_square_mask()).long()[None]
    cw = torch.tensor([0.5, 8.0])
    good = torch.where(labels[:, None] == torch.arange(2)[None, :, None, None], 10.0, -10.0)
    bad = -good
    loss_good, parts = quicknat_loss(good, labels, cw, 16.0)
    loss_bad, _ = quicknat_loss(bad, labels, cw, 16.0)
    assert loss_good < 1e-3 < 10.0 < loss_bad
    assert parts["dice"] > 0.999
    # Uniform logits: CE = log 2 everywhere -> weighted CE = mean(w) * log 2, Dice as above.
    flat = torch.zeros(1, 2, 8, 8)
    loss_flat, parts = quicknat_loss(flat, labels, cw, 16.0)
    mean_w = (52 * 0.5 + 8 * 16.5 + 4 * 24.0) / 64
    assert np.isclose(parts["ce"], mean_w * np.log(2), rtol=1e-5)
    d_fg = 2 * 4 * 0.5 / (64 * 0.25 + 4)
    d_bg = 2 * 60 * 0.5 / (64 * 0.25 + 60)
    assert np.isclose(parts["dice"], (d_fg + d_bg) / 2, rtol=1e-5)
    assert np.isclose(float(loss_flat), parts["ce"] + 1 - parts["dice"], rtol=1e-5)
