"""QuickNAT training loss: cross-entropy with median-frequency and edge weights, plus Dice.

Guha Roy et al. (2019), eq. 1-3. For a pixel x with label L(x):

    w(x) = sum_l (f_med / f_l) * I(L(x) == l) + w0 * I(|grad L(x)| > 0),   w0 = 2 f_med / f_min

where f_l is the frequency of class l over the training data, f_med the median and f_min the
minimum of those frequencies. ``|grad L| > 0`` marks pixels whose 4-neighbourhood holds another
label (both sides of every boundary). The loss is

    loss = mean_x( w(x) * CE(x) ) + (1 - mean_l Dice_l),
    Dice_l = 2 sum_x p_l g_l / (sum_x p_l^2 + sum_x g_l^2)   (soft Dice of the paper, per class)

The weight computation on label arrays is plain numpy (:func:`median_frequency_weights`,
:func:`edge_mask`, :func:`pixel_weights`); :func:`quicknat_loss` is the torch loss.
"""

from __future__ import annotations

import numpy as np
import torch
from torch.nn import functional as F

from rsv_drake.errors import RsvError


def class_frequencies(labels: np.ndarray, num_classes: int) -> np.ndarray:
    """Fraction of pixels of each class 0..num_classes-1 in an integer label array (any shape)."""
    labels = np.asarray(labels)
    if labels.size == 0:
        raise RsvError("class_frequencies: empty label array; give at least one labelled frame")
    if labels.min() < 0 or labels.max() >= num_classes:
        raise RsvError(
            f"class_frequencies: labels must lie in [0, {num_classes - 1}], "
            f"got range [{labels.min()}, {labels.max()}]"
        )
    counts = np.bincount(labels.ravel().astype(np.int64), minlength=num_classes)
    return counts / counts.sum()


def median_frequency_weights(frequencies: np.ndarray) -> tuple[np.ndarray, float]:
    """Median-frequency class weights f_med / f_l and the edge weight w0 = 2 f_med / f_min.

    Args:
        frequencies: per-class pixel frequencies (num_classes,), all positive.

    Returns:
        (class_weights (num_classes,), w0).

    Raises:
        RsvError: when a class never occurs (its weight would be infinite).
    """
    f = np.asarray(frequencies, dtype=float)
    if f.ndim != 1 or f.size < 2:
        raise RsvError(f"median_frequency_weights: need one frequency per class, got {f.shape}")
    if not np.all(np.isfinite(f)) or np.any(f <= 0):
        raise RsvError(
            f"median_frequency_weights: every class must occur in the training data, got "
            f"frequencies {np.round(f, 6).tolist()}; draw more frames or include positives"
        )
    f_med = float(np.median(f))
    return f_med / f, 2.0 * f_med / float(f.min())


def edge_mask(labels: np.ndarray) -> np.ndarray:
    """Boolean mask of pixels whose 4-neighbourhood holds another label; labels (..., H, W)."""
    labels = np.asarray(labels)
    edge = np.zeros(labels.shape, dtype=bool)
    dv = labels[..., 1:, :] != labels[..., :-1, :]
    du = labels[..., :, 1:] != labels[..., :, :-1]
    edge[..., 1:, :] |= dv
    edge[..., :-1, :] |= dv
    edge[..., :, 1:] |= du
    edge[..., :, :-1] |= du
    return edge


def pixel_weights(labels: np.ndarray, class_weights: np.ndarray, w0: float) -> np.ndarray:
    """QuickNAT per-pixel weight w(x) for integer labels (..., H, W); float32, same shape."""
    labels = np.asarray(labels).astype(np.int64)
    cw = np.asarray(class_weights, dtype=np.float32)
    return (cw[labels] + np.float32(w0) * edge_mask(labels)).astype(np.float32)


def _edge_mask_torch(labels: torch.Tensor) -> torch.Tensor:
    edge = torch.zeros_like(labels, dtype=torch.bool)
    dv = labels[..., 1:, :] != labels[..., :-1, :]
    du = labels[..., :, 1:] != labels[..., :, :-1]
    edge[..., 1:, :] |= dv
    edge[..., :-1, :] |= dv
    edge[..., :, 1:] |= du
    edge[..., :, :-1] |= du
    return edge


def soft_dice(probs: torch.Tensor, onehot: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    """Per-class soft Dice 2 sum(p g) / (sum p^2 + sum g^2) over batch and pixels; (C,)."""
    dims = (0, 2, 3)
    inter = (probs * onehot).sum(dims)
    denom = (probs * probs).sum(dims) + (onehot * onehot).sum(dims)
    return (2.0 * inter + eps) / (denom + eps)


def quicknat_loss(
    logits: torch.Tensor,
    labels: torch.Tensor,
    class_weights: torch.Tensor,
    w0: float,
    dice_weight: float = 1.0,
) -> tuple[torch.Tensor, dict[str, float]]:
    """Weighted cross-entropy plus soft Dice loss (QuickNAT).

    Args:
        logits: network output (N, C, H, W).
        labels: integer class per pixel (N, H, W), values in [0, C).
        class_weights: median-frequency weights (C,).
        w0: edge weight added on label boundaries.
        dice_weight: factor on the Dice term (1 in the paper).

    Returns:
        (scalar loss, {"ce": weighted CE, "dice": mean soft Dice}) with floats for logging.
    """
    labels = labels.long()
    num_classes = logits.shape[1]
    w = class_weights.to(logits.dtype)[labels] + float(w0) * _edge_mask_torch(labels).to(
        logits.dtype
    )
    ce = (F.cross_entropy(logits, labels, reduction="none") * w).mean()
    probs = torch.softmax(logits, dim=1)
    onehot = F.one_hot(labels, num_classes).permute(0, 3, 1, 2).to(logits.dtype)
    dice = soft_dice(probs, onehot).mean()
    loss = ce + dice_weight * (1.0 - dice)
    return loss, {"ce": float(ce.detach()), "dice": float(dice.detach())}
