"""Segmentation accuracy on labelled frames: Dice on frames with thyroid, presence accuracy.

Definitions (used by training validation and ``rsv eval-segmenter`` alike):

- A frame *contains thyroid* when its true mask has at least ``min_area_px`` pixels (the same rule
  the Segmenter's ``thyroid_present`` output applies to the predicted mask); slivers below that
  size at the lobe poles count as absent for both.
- ``dice``: mean over frames that contain thyroid of 2 |P & T| / (|P| + |T|), computed at the
  frame's own resolution (after the prediction is resized back).
- ``presence_accuracy``: fraction of all frames where presence(prediction) == presence(truth).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from rsv_drake.errors import RsvError


def dice_score(pred: np.ndarray, truth: np.ndarray) -> float:
    """Dice coefficient of two binary masks; 1.0 when both are empty."""
    p = np.asarray(pred) > 0
    t = np.asarray(truth) > 0
    denom = int(p.sum()) + int(t.sum())
    if denom == 0:
        return 1.0
    return 2.0 * int(np.logical_and(p, t).sum()) / denom


def evaluate_frames(
    predict: Callable[[np.ndarray], np.ndarray],
    images: np.ndarray,
    masks: np.ndarray,
    min_area_px: int,
) -> dict[str, float | int]:
    """Run ``predict`` on every frame and score it against the true masks.

    Args:
        predict: frame (H, W) uint8 -> mask (H, W) uint8.
        images: (n, H, W) uint8 frames.
        masks: (n, H, W) true thyroid masks (non-zero = thyroid).
        min_area_px: presence rule (pixels).

    Returns:
        {"dice", "presence_accuracy", "frames", "frames_with_thyroid", "dice_min"}; ``dice`` and
        ``dice_min`` are NaN when no frame contains thyroid.
    """
    images = np.asarray(images)
    masks = np.asarray(masks)
    if images.shape != masks.shape or images.ndim != 3:
        raise RsvError(
            f"evaluation needs images and masks of equal shape (n, H, W), got {images.shape} "
            f"and {masks.shape}"
        )
    dices: list[float] = []
    correct = 0
    for img, truth in zip(images, masks, strict=True):
        pred = predict(img)
        truth_present = int(np.count_nonzero(truth)) >= min_area_px
        pred_present = int(np.count_nonzero(pred)) >= min_area_px
        correct += int(truth_present == pred_present)
        if truth_present:
            dices.append(dice_score(pred, truth))
    n = len(images)
    return {
        "dice": float(np.mean(dices)) if dices else float("nan"),
        "dice_min": float(np.min(dices)) if dices else float("nan"),
        "presence_accuracy": correct / n if n else float("nan"),
        "frames": n,
        "frames_with_thyroid": len(dices),
    }


def false_regions(pred: np.ndarray, truth: np.ndarray, *, margin_px: int = 20) -> dict:
    """How one predicted mask departs from the true one, in the terms guidance reads.

    Returns:
        ``dice``; ``beyond``: the prediction reaches more than ``margin_px`` columns past the
        true thyroid's lateral extent on either side (what moves centering's edges; False when
        either mask is empty); ``false_bodies``: 8-connected bodies of the prediction that touch
        no true thyroid (regions centering and the presence rule can follow); ``false_px``.
    """
    import cv2

    p = (np.asarray(pred) > 0).astype(np.uint8)
    t = np.asarray(truth) > 0
    if p.shape != t.shape:
        raise RsvError(f"prediction {p.shape} and truth {t.shape} differ in shape")
    pc, tc = np.flatnonzero(p.any(axis=0)), np.flatnonzero(t.any(axis=0))
    beyond = bool(
        pc.size and tc.size and (pc[0] < tc[0] - margin_px or pc[-1] > tc[-1] + margin_px)
    )
    n, labels = cv2.connectedComponents(p, connectivity=8)
    touching = np.unique(labels[t & (p > 0)])
    return {
        "dice": dice_score(p, t),
        "beyond": beyond,
        "false_bodies": int(n - 1 - np.count_nonzero(touching)),
        "false_px": int(np.count_nonzero(p.astype(bool) & ~t)),
    }


def combine(rows: list[dict]) -> dict[str, float | int]:
    """Pool :func:`evaluate_frames` results of disjoint frame sets without predicting again:
    Dice is the mean over frames with thyroid (weighted by them), presence by all frames."""
    frames = sum(int(r["frames"]) for r in rows)
    with_thyroid = sum(int(r["frames_with_thyroid"]) for r in rows)
    dice = sum(r["dice"] * r["frames_with_thyroid"] for r in rows if r["frames_with_thyroid"])
    mins = [r["dice_min"] for r in rows if r["frames_with_thyroid"]]
    correct = sum(r["presence_accuracy"] * r["frames"] for r in rows if r["frames"])
    return {
        "dice": dice / with_thyroid if with_thyroid else float("nan"),
        "dice_min": float(min(mins)) if mins else float("nan"),
        "presence_accuracy": correct / frames if frames else float("nan"),
        "frames": frames,
        "frames_with_thyroid": with_thyroid,
    }
