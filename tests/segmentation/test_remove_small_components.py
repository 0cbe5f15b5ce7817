import numpy as np

from rsv_drake.segmentation.inference import remove_small_components


def test_small_components_go_and_large_ones_stay_whole():
    m = np.zeros((100, 80), np.uint8)
    m[10:40, 10:40] = 1  # 900 px
    m[60:65, 60:65] = 1  # 25 px
    m[90, 5] = 1  # 1 px
    out = remove_small_components(m, 200)
    assert out.dtype == np.uint8
    assert out.sum() == 900 and out[10:40, 10:40].all() and out[60:, :].sum() == 0
    assert remove_small_components(m, 0).sum() == m.sum()  # 0: the raw mask
    assert remove_small_components(m, 26).sum() == 900


def test_diagonal_neighbours_are_one_component():
    m = np.zeros((30, 30), np.uint8)
    idx = np.arange(20)
    m[idx, idx] = 1  # a 20-pixel diagonal line: one 8-connected component
    assert remove_small_components(m, 20).sum() == 20
    assert remove_small_components(m, 21).sum() == 0
