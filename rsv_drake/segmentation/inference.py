"""Frame-by-frame thyroid segmentation with a trained QuickNAT on the CPU.

:class:`ThyroidSegmenter` turns one B-mode frame (uint8, (H, W) = depth x lateral pixels) into a
thyroid mask (uint8 0/1, same (H, W)).

Resizing: the network runs at its deployed input size (stored in the weights file). A frame of any
other size is resized to it with OpenCV (area averaging when shrinking, bilinear when growing);
the thyroid-versus-background score map (logit difference) is resized back to the frame's own size
bilinearly and thresholded at zero, so the mask boundary is interpolated below the network's pixel
size rather than blocky.

Invalid frames: a frame that holds any non-finite value (NaN, inf) or is blank (all pixels equal,
as when the probe is in the air or the frame grabber delivers nothing) gives an empty mask without
running the network.

Speed-ups (each measured by ``benchmarks/bench_segment.py``): eval mode and
``torch.inference_mode``; batch-norm folding (:func:`fold_batchnorm`); channels_last memory
format; TorchScript with ``torch.jit.freeze``.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch
from torch import nn

from rsv_drake.errors import RsvError
from rsv_drake.imaging.components import connected_components
from rsv_drake.segmentation.quicknat import DenseBlock, QuickNAT

THYROID_CLASS = 1  # class index of the thyroid in the network output


def preprocess(image: np.ndarray, input_size: tuple[int, int]) -> np.ndarray:
    """Resize a frame to the network size (OpenCV) and scale to [0, 1]; float32 (h, w).

    Training and inference both go through this function, so they see identical inputs.
    """
    return resize_frame(image, input_size) * np.float32(1.0 / 255.0)


def resize_frame(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Resize a grey frame to (h, w) as :func:`preprocess` does (area averaging when shrinking,
    bilinear otherwise); float32 grey levels."""
    img = np.asarray(image, dtype=np.float32)
    h, w = size
    if img.shape != (h, w):
        shrink = img.shape[0] >= h and img.shape[1] >= w
        interp = cv2.INTER_AREA if shrink else cv2.INTER_LINEAR
        img = cv2.resize(img, (w, h), interpolation=interp)
    return img


def resize_labels(labels: np.ndarray, input_size: tuple[int, int]) -> np.ndarray:
    """Resize an integer label image to the network size with nearest-neighbour sampling."""
    h, w = input_size
    labels = np.asarray(labels)
    if labels.shape == (h, w):
        return labels
    return cv2.resize(labels.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST)


def is_valid_frame(image: np.ndarray) -> bool:
    """False for frames with a non-finite value or with all pixels equal (blank)."""
    img = np.asarray(image)
    if img.size == 0:
        return False
    if img.dtype.kind == "f" and not np.all(np.isfinite(img)):
        return False
    return bool(img.max() != img.min())


def presence(mask: np.ndarray, min_area_px: int) -> bool:
    """Thyroid presence rule: at least ``min_area_px`` mask pixels."""
    return int(np.count_nonzero(mask)) >= int(min_area_px)


class _ShiftPReLU(nn.Module):
    """PReLU(x + shift): what a positive-scale BN followed by PReLU becomes after folding."""

    def __init__(self, shift: torch.Tensor, prelu: nn.PReLU):
        super().__init__()
        self.register_buffer("shift", shift.reshape(1, -1, 1, 1).clone())
        self.prelu = prelu

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.prelu(x + self.shift)


def _fold_preact(bn: nn.BatchNorm2d, prelu: nn.PReLU, conv: nn.Conv2d) -> nn.Module | None:
    """Fold an eval-mode BN into the conv after its PReLU; None when a scale is not positive.

    BN is y = a x + b per channel. PReLU is positively homogeneous, PReLU(a t) = a PReLU(t) for
    a > 0, so conv(PReLU(a x + b)) = conv'(PReLU(x + b / a)) with conv' = conv scaled by a along its
    input channels: the BN's multiply disappears into the conv's weights.
    """
    a = bn.weight.detach() / torch.sqrt(bn.running_var + bn.eps)
    b = bn.bias.detach() - bn.running_mean * a
    if not bool(torch.all(a > 0)):
        return None
    with torch.no_grad():
        conv.weight.mul_(a.reshape(1, -1, 1, 1))
    return _ShiftPReLU(b / a, prelu)


def fold_batchnorm(model: QuickNAT) -> QuickNAT:
    """Return a copy of an eval-mode QuickNAT with batch norms folded into the convolutions.

    Each BN-PReLU-conv triple becomes (x + shift)-PReLU-conv' (see :func:`_fold_preact`); triples
    with a non-positive BN scale keep their BN. The result computes the same function (to float
    rounding) and is for inference only.
    """
    import copy

    folded = copy.deepcopy(model).eval()
    for block in folded.modules():
        if not isinstance(block, DenseBlock):
            continue
        for i in (1, 2, 3):
            bn, act, conv = (
                getattr(block, f"bn{i}"),
                getattr(block, f"act{i}"),
                getattr(block, f"conv{i}"),
            )
            new = _fold_preact(bn, act, conv)
            if new is not None:
                setattr(block, f"bn{i}", nn.Identity())
                setattr(block, f"act{i}", new)
    return folded


def optimize_for_cpu(
    model: QuickNAT,
    input_size: tuple[int, int],
    *,
    fold_bn: bool = True,
    channels_last: bool = False,
    script: bool = True,
) -> tuple[nn.Module, bool]:
    """Prepare an eval-mode QuickNAT for CPU inference at a fixed input size.

    Returns:
        (module to call, whether inputs must be channels_last).
    """
    m = model.eval()
    if fold_bn:
        m = fold_batchnorm(m)
    if channels_last:
        m = m.to(memory_format=torch.channels_last)
    if script:
        import warnings

        # torch 2.13 marks TorchScript deprecated; it is still the fastest CPU path we measured.
        with warnings.catch_warnings(), torch.inference_mode(False), torch.no_grad():
            warnings.simplefilter("ignore", DeprecationWarning)
            m = torch.jit.freeze(torch.jit.script(m))
            x = torch.zeros(1, model.in_channels, *input_size)
            if channels_last:
                x = x.contiguous(memory_format=torch.channels_last)
            for _ in range(2):  # let the profiling executor specialise
                m(x)
    return m, channels_last


DEFAULT_MIN_COMPONENT_PX = 200  # the presence rule's area (segmentation.system): 3 mm^2


def remove_small_components(mask: np.ndarray, min_px: int) -> np.ndarray:
    """``mask`` (uint8 0/1) without its 8-connected components of fewer than ``min_px`` pixels.

    The network leaves speckle-sized false positives (tens of pixels, often at the tracheal
    wall); the guidance's centering reads the mask's extent, so a stray blob at the medial border
    pulls the probe toward the midline and, past it, onto the other lobe (measured: QuickNAT
    scans of cirs074 that swept the left lobe twice). Components below the presence rule's area
    are what ``thyroid_present`` would ignore anyway.
    """
    mask = np.asarray(mask, dtype=np.uint8)
    if min_px <= 1 or not mask.any():
        return mask
    n, labels, stats, _ = connected_components(mask)
    keep = np.zeros(n, dtype=np.uint8)
    keep[1:] = stats[1:, cv2.CC_STAT_AREA] >= min_px
    return keep[labels]


class ThyroidSegmenter:
    """Segment thyroid in single B-mode frames with a trained QuickNAT.

    Args:
        weights: weights file (default: the shipped
            ``rsv_drake/segmentation/weights/quicknat_thyroid.pt``); or pass ``model=``.
        device: torch device string ("cpu").
        input_size: network input (H, W); default: the size stored in the weights file.
        threads: torch intra-op threads to set (process-wide); None leaves torch's setting.
        model: an already built QuickNAT (then ``weights`` is ignored and ``input_size`` required).
        optimize: apply :func:`optimize_for_cpu` (BN folding + frozen TorchScript).
        channels_last: channels_last memory format (with TorchScript it was the fastest CPU
            path measured: benchmarks/bench_segment.py).
        min_component_px: connected components of the predicted mask smaller than this are
            removed (:func:`remove_small_components`; 0 keeps the raw mask).
    """

    def __init__(
        self,
        weights: Path | str | None = None,
        device: str = "cpu",
        input_size: tuple[int, int] | None = None,
        threads: int | None = None,
        *,
        model: QuickNAT | None = None,
        optimize: bool = True,
        channels_last: bool = True,
        min_component_px: int = DEFAULT_MIN_COMPONENT_PX,
    ):
        from rsv_drake.segmentation.weights import DEFAULT_WEIGHTS, load_model

        if threads is not None:
            if int(threads) < 1:
                raise RsvError(f"threads must be at least 1, got {threads}")
            torch.set_num_threads(int(threads))
        if model is None:
            model, wf = load_model(DEFAULT_WEIGHTS if weights is None else weights)
            if input_size is None:
                input_size = wf.input_size
            self.meta = wf.meta
        else:
            self.meta = {}
            if input_size is None:
                raise RsvError("ThyroidSegmenter(model=...) needs input_size=(H, W)")
        h, w = (int(v) for v in input_size)
        mult = model.size_multiple
        if h < mult or w < mult or h % mult or w % mult:
            raise RsvError(
                f"network input size {(h, w)} must be positive multiples of {mult}; "
                f"choose e.g. {(max(mult, h // mult * mult), max(mult, w // mult * mult))}"
            )
        self.input_size = (h, w)
        self.min_component_px = int(min_component_px)
        self.device = torch.device(device)
        self.num_classes = model.num_classes
        self.model = model.eval().to(self.device)
        if optimize:
            self._net, self._channels_last = optimize_for_cpu(
                self.model, self.input_size, channels_last=channels_last
            )
        else:
            self._net, self._channels_last = self.model, False

    def scores(self, image: np.ndarray) -> np.ndarray:
        """Class scores (logits) at the network size, (num_classes, h, w) float32."""
        return self.scores_of_input(preprocess(image, self.input_size))

    def scores_of_input(self, x: np.ndarray) -> np.ndarray:
        """Class scores of a network input already made by :func:`preprocess` ((h, w) float32
        in [0, 1] at ``input_size``)."""
        x = torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32))[None, None].to(self.device)
        if self._channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        with torch.inference_mode():
            return self._net(x)[0].float().cpu().numpy()

    def predict(self, image: np.ndarray) -> np.ndarray:
        """Thyroid mask (uint8 0/1) of one frame (H, W); empty for blank or non-finite frames."""
        image = np.asarray(image)
        if image.ndim != 2:
            raise RsvError(f"expected a grey image (H, W), got shape {image.shape}")
        out_h, out_w = image.shape
        if not is_valid_frame(image):
            return np.zeros((out_h, out_w), dtype=np.uint8)
        s = self.scores(image)
        if self.num_classes == 2:
            d = s[THYROID_CLASS] - s[0]
            if d.shape != (out_h, out_w):
                d = cv2.resize(d, (out_w, out_h), interpolation=cv2.INTER_LINEAR)
            return remove_small_components((d > 0).astype(np.uint8), self.min_component_px)
        up = np.stack([cv2.resize(c, (out_w, out_h), interpolation=cv2.INTER_LINEAR) for c in s])
        mask = (np.argmax(up, axis=0) == THYROID_CLASS).astype(np.uint8)
        return remove_small_components(mask, self.min_component_px)
