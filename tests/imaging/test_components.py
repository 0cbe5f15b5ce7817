"""The guidance's connected components (BBDT) against OpenCV's default labelling."""

import cv2
import numpy as np
import pytest

from rsv_drake.imaging.components import connected_components


def _masks(seed: int, n: int):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        field = rng.random((900, 254)).astype(np.float32)
        blurred = cv2.GaussianBlur(field, (0, 0), rng.uniform(1.0, 15.0))
        yield (blurred > rng.uniform(0.49, 0.53)).astype(np.uint8)
    yield np.zeros((900, 254), np.uint8)
    yield np.ones((900, 254), np.uint8)


@pytest.mark.parametrize("connectivity", [4, 8])
def test_labels_order_and_statistics_are_opencvs_default(connectivity):
    threads = cv2.getNumThreads()
    try:
        for mask in _masks(7, 40):
            cv2.setNumThreads(2)  # the default labelling on its parallel path, as by default
            n0, l0, s0, c0 = cv2.connectedComponentsWithStats(mask, connectivity=connectivity)
            cv2.setNumThreads(1)
            n1, l1, s1, c1 = connected_components(mask, connectivity)
            assert n1 == n0
            np.testing.assert_array_equal(l1, l0)
            np.testing.assert_array_equal(s1, s0)
            np.testing.assert_array_equal(c1, c0)
    finally:
        cv2.setNumThreads(threads)
