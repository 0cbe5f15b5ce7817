"""A toy :class:`~rsv_drake.segmentation.train.FrameSource`: noisy bright ellipses on speckle.

For tests and for smoke runs of the training command (``rsv train-segmenter --source toy``) only;
it has nothing to do with ultrasound physics and never produces the shipped weights. A fraction of
frames holds no ellipse, so presence detection has negatives.
"""

from __future__ import annotations

import numpy as np


class EllipseFrameSource:
    """Frames (n, H, W) uint8 with one random ellipse (label 1) in about ``1 - p_empty`` of them.

    Args:
        shape: frame (H, W) in pixels.
        p_empty: probability that a frame has no ellipse.
        contrast: mean brightness difference between the ellipse and the background (grey levels).
    """

    def __init__(
        self, shape: tuple[int, int] = (64, 64), p_empty: float = 0.2, contrast: float = 60.0
    ):
        self.shape = (int(shape[0]), int(shape[1]))
        self.p_empty = float(p_empty)
        self.contrast = float(contrast)

    def __call__(self, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
        h, w = self.shape
        vv, uu = np.mgrid[0:h, 0:w].astype(np.float32)
        images = np.empty((n, h, w), dtype=np.uint8)
        masks = np.zeros((n, h, w), dtype=np.uint8)
        for i in range(n):
            gain = rng.uniform(0.7, 1.3)
            base = rng.rayleigh(40.0, size=(h, w)).astype(np.float32)
            if rng.random() >= self.p_empty:
                cv, cu = rng.uniform(0.3, 0.7) * h, rng.uniform(0.3, 0.7) * w
                av, au = rng.uniform(0.12, 0.25) * h, rng.uniform(0.12, 0.3) * w
                inside = ((vv - cv) / av) ** 2 + ((uu - cu) / au) ** 2 <= 1.0
                base[inside] += self.contrast
                masks[i] = inside
            images[i] = np.clip(gain * base, 0, 255).astype(np.uint8)
        return images, masks
