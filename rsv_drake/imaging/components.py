"""Connected components of a binary image, as the guidance and the segmenter read them.

OpenCV 5's default labelling (Spaghetti) computes its statistics about 2.5 times slower than
BBDT on one thread (900 x 254 scan masks on an AMD EPYC: 1.77 against 0.69 ms), and with
OpenCV's own threads it takes a second core that the control loop or a worker needs. The labels,
their order and the statistics are the same (checked on 675 masks, scan and random, at 4- and
8-connectivity; ``tests/imaging/test_components.py``), so BBDT changes the time, not a result.
"""

from __future__ import annotations

import cv2
import numpy as np  # noqa: F401 - the type in the signature


def connected_components(mask: np.ndarray, connectivity: int = 8):
    """``cv2.connectedComponentsWithStats`` of ``mask`` (uint8, nonzero = foreground):
    ``(n, labels, stats, centroids)``, labelled by BBDT."""
    return cv2.connectedComponentsWithStatsWithAlgorithm(
        mask, connectivity, cv2.CV_32S, cv2.CCL_BBDT
    )
