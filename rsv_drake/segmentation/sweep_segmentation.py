"""Segment a recorded B-mode sweep (a PLUS sequence file) frame by frame with QuickNAT.

The network learned from synthesized frames of one geometry (:func:`training_geometry`): our
linear probe's full face, 38 mm wide, imaged 45 mm deep (37-55 mm under the training's depth
randomization), row 0 at the face, every frame stretched to the network input. A recorded frame of
another pixel spacing or extent is not squashed whole into the network: it is cut into windows of
that geometry in millimetres (:func:`plan_segmentation`), each window resampled to the network
input exactly as a training frame was (:func:`~rsv_drake.segmentation.inference.preprocess`), and
the thyroid score (logit difference) mapped back onto the frame's own pixels (bilinearly; the mean
where windows overlap), thresholded at zero; components smaller than the live segmenter's smallest
(its pixel count at the training pixel size, converted to mm^2) are dropped. A frame of the
training geometry is one window covering it, which gives exactly
:meth:`~rsv_drake.segmentation.inference.ThyroidSegmenter.predict`'s mask.

What lies outside the training is never turned into thyroid, and the result says what was done:

- lateral: a frame narrower than 38 mm is centred in a 38 mm window padded with black (as
  uncoupled elements look); a wider one is covered by overlapping 38 mm windows;
- depth: a frame deeper than 55 mm has its top 45 mm segmented and the rest left empty; one
  shallower than 37 mm is padded below with black to 37 mm;
- appearance: a window whose network input lies outside the training domain
  (:class:`~rsv_drake.segmentation.domain.TrainingDomain`) is not used; a frame with no window in
  the domain keeps an empty mask and is counted, with the pixels the network would have marked.

Pixel spacing comes from the sweep's Image-to-Probe calibration (a PLUS configuration or a
per-frame ``ImageToProbe`` transform; any Image-to-X chain gives it), its ``ElementSpacing`` when
that is not PLUS's ``1 1 1``, or the caller. The image region is the configuration's clip
rectangle (PLUS's ClipRectangleOrigin / Size: where a scanner's frame holds the ultrasound image);
its top row is the transducer face, and nothing outside it is segmented.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from rsv_drake.errors import RsvError

if TYPE_CHECKING:
    from rsv_drake.reconstruction.sequence_io import Sequence
    from rsv_drake.segmentation.domain import TrainingDomain
    from rsv_drake.segmentation.inference import ThyroidSegmenter

SPACING_TOLERANCE = 0.01  # relative spread of the pixel scaling allowed between frames
WINDOW_OVERLAP = 0.25  # at least this fraction of a window shared by neighbours when tiling


@dataclass(frozen=True)
class TrainingGeometry:
    """The image geometry the network was trained on (mm)."""

    width_mm: float  # lateral extent of every training frame (the probe face)
    depth_mm: float  # the preset imaging depth
    depth_range_mm: tuple[float, float]  # depths the training frames spanned
    pixel_mm: tuple[float, float]  # (lateral, axial) pixel size of the preset's frame
    width_tolerance_mm: float = 1.0  # frames this close to width_mm are one window

    @property
    def pixel_area_mm2(self) -> float:
        return float(self.pixel_mm[0] * self.pixel_mm[1])


def training_geometry() -> TrainingGeometry:
    """The geometry of the training frames, from the synthesizer's probe and the training's
    depth randomization (``rsv_drake.segmentation.data.DomainRandomization``)."""
    from rsv_drake.imaging.probe import ProbeConfig
    from rsv_drake.segmentation.data import DomainRandomization

    probe = ProbeConfig()
    lo, hi = DomainRandomization().imaging.get("depth_m", (0.0, 0.0))
    return TrainingGeometry(
        width_mm=probe.width_m * 1e3,
        depth_mm=probe.depth_m * 1e3,
        depth_range_mm=((probe.depth_m + lo) * 1e3, (probe.depth_m + hi) * 1e3),
        pixel_mm=(probe.dy * 1e3, probe.dz * 1e3),
    )


@dataclass(frozen=True)
class Window:
    """One network view of a frame: frame columns ``[c0, c1)`` and rows ``[r0, r1)``; parts
    outside the frame are padded with black."""

    c0: int
    c1: int
    r0: int
    r1: int


@dataclass(frozen=True)
class SegmentationPlan:
    """How the frames of a sweep are fed to the network (the same for every frame)."""

    frame_shape_hw: tuple[int, int]
    pixel_mm: tuple[float, float]  # (lateral, axial)
    windows: tuple[Window, ...]  # in frame pixels
    lateral: str  # "matches", "padded" or "tiled"
    depth: str  # "matches", "padded" or "cut"
    min_component_px: int  # smallest mask component kept, in this frame's pixels
    notes: tuple[str, ...]  # what was done, in words
    region: tuple[int, int, int, int] = (0, 0, 0, 0)  # image region (c0, r0, c1, r1) segmented

    @property
    def region_mm(self) -> tuple[float, float]:
        """(width, depth) of the image region in mm."""
        c0, r0, c1, r1 = self.region
        return ((c1 - c0) * self.pixel_mm[0], (r1 - r0) * self.pixel_mm[1])

    @property
    def segmented_fraction(self) -> float:
        """Fraction of the frame's pixels that some window covers inside the region."""
        c0, r0, c1, r1 = self.region
        covered = np.zeros(self.frame_shape_hw, dtype=bool)
        for w in self.windows:
            covered[max(w.r0, r0) : min(w.r1, r1), max(w.c0, c0) : min(w.c1, c1)] = True
        return float(covered.mean())

    def to_dict(self) -> dict:
        width, depth = self.region_mm
        return {
            "frame_shape_hw": list(self.frame_shape_hw),
            "region_px": list(self.region),
            "pixel_mm": [float(v) for v in self.pixel_mm],
            "frame_mm": [float(width), float(depth)],
            "windows": len(self.windows),
            "window_px": [[w.c0, w.c1, w.r0, w.r1] for w in self.windows],
            "lateral": self.lateral,
            "depth": self.depth,
            "segmented_fraction": self.segmented_fraction,
            "min_component_px": self.min_component_px,
            "notes": list(self.notes),
        }


def plan_segmentation(
    shape_hw: tuple[int, int],
    pixel_mm: tuple[float, float],
    geometry: TrainingGeometry | None = None,
    min_component_px_at_training: int | None = None,
    *,
    clip_rectangle: tuple[int, int, int, int] | None = None,
) -> SegmentationPlan:
    """The windows that cover a frame of ``shape_hw`` pixels of ``pixel_mm`` (lateral, axial)
    in the training geometry (see the module docstring).

    ``clip_rectangle``: the ultrasound image inside the frame, (column, row, width, height) in
    pixels as PLUS's ClipRectangleOrigin and ClipRectangleSize; its top row is depth 0 and
    nothing outside it is segmented (default: the whole frame)."""
    from rsv_drake.segmentation.inference import DEFAULT_MIN_COMPONENT_PX

    g = geometry or training_geometry()
    fh, fw = (int(v) for v in shape_hw)
    sx, sy = (float(v) for v in pixel_mm)
    if not (fh > 0 and fw > 0 and math.isfinite(sx) and math.isfinite(sy) and sx > 0 and sy > 0):
        raise RsvError(f"frames of {fw} x {fh} pixels of {sx} x {sy} mm cannot be segmented")
    notes = []
    x0, y0, x1, y1 = 0, 0, fw, fh
    if clip_rectangle is not None and clip_rectangle[2] > 0 and clip_rectangle[3] > 0:
        cx, cy, cw, ch = (int(v) for v in clip_rectangle)
        x0, y0 = max(cx, 0), max(cy, 0)
        x1, y1 = min(cx + cw, fw), min(cy + ch, fh)
        if x1 <= x0 or y1 <= y0:
            raise RsvError(
                f"clip rectangle {cx} {cy} {cw} {ch} lies outside the {fw} x {fh} frames: fix "
                "ClipRectangleOrigin / ClipRectangleSize in the configuration"
            )
        if (x0, y0, x1, y1) != (0, 0, fw, fh):
            notes.append(
                f"only the clip rectangle (columns {x0}-{x1 - 1}, rows {y0}-{y1 - 1}) is "
                "segmented, its top row taken as the transducer face; outside it nothing is "
                "marked"
            )
    h, w = y1 - y0, x1 - x0
    width, depth = w * sx, h * sy
    # lateral
    win_px = max(1, round(g.width_mm / sx))
    if abs(width - g.width_mm) <= g.width_tolerance_mm:
        lateral, cols = "matches", [(0, w)]
    elif width < g.width_mm:
        lateral = "padded"
        c0 = (w - win_px) // 2
        cols = [(c0, c0 + win_px)]
        notes.append(
            f"frames are {width:.1f} mm wide, narrower than the {g.width_mm:.0f} mm the network "
            f"was trained on: each is centred in a {g.width_mm:.0f} mm window padded with black"
        )
    else:
        lateral = "tiled"
        k = math.ceil((w - win_px) / ((1.0 - WINDOW_OVERLAP) * win_px)) + 1
        starts = np.round(np.linspace(0, w - win_px, k)).astype(int)
        cols = [(int(c), int(c) + win_px) for c in starts]
        notes.append(
            f"frames are {width:.1f} mm wide, wider than the {g.width_mm:.0f} mm the network was "
            f"trained on: each is segmented in {k} overlapping {g.width_mm:.0f} mm windows"
        )
    # depth
    lo, hi = g.depth_range_mm
    if lo - 1e-6 <= depth <= hi + 1e-6:
        depth_kind, rows = "matches", (0, h)
    elif depth > hi:
        depth_kind = "cut"
        rows = (0, min(h, max(1, round(g.depth_mm / sy))))
        notes.append(
            f"frames are {depth:.1f} mm deep, deeper than the {lo:.0f}-{hi:.0f} mm the network "
            f"was trained on: the top {g.depth_mm:.0f} mm are segmented, the "
            f"{depth - rows[1] * sy:.1f} mm below are not (no thyroid is marked there)"
        )
    else:
        depth_kind = "padded"
        rows = (0, max(h, round(lo / sy)))
        notes.append(
            f"frames are {depth:.1f} mm deep, shallower than the {lo:.0f}-{hi:.0f} mm the "
            f"network was trained on: each is padded below with black to {lo:.0f} mm"
        )
    base = (
        DEFAULT_MIN_COMPONENT_PX
        if min_component_px_at_training is None
        else int(min_component_px_at_training)
    )
    min_px = max(1, math.ceil(base * g.pixel_area_mm2 / (sx * sy) - 1e-9)) if base > 0 else 0
    windows = tuple(Window(x0 + c0, x0 + c1, y0 + rows[0], y0 + rows[1]) for c0, c1 in cols)
    return SegmentationPlan(
        (fh, fw), (sx, sy), windows, lateral, depth_kind, min_px, tuple(notes), (x0, y0, x1, y1)
    )


def _inside(win: Window, region: tuple[int, int, int, int]) -> tuple[int, int, int, int]:
    """(r0, r1, c0, c1): the part of a window inside the image region, in frame pixels."""
    x0, y0, x1, y1 = region
    return max(win.r0, y0), min(win.r1, y1), max(win.c0, x0), min(win.c1, x1)


def window_pixels(frame: np.ndarray, win: Window, region: tuple[int, int, int, int]) -> np.ndarray:
    """The window's pixels as float32, black (0) where it reaches outside the image region."""
    out = np.zeros((win.r1 - win.r0, win.c1 - win.c0), dtype=np.float32)
    r0, r1, c0, c1 = _inside(win, region)
    if r1 > r0 and c1 > c0:
        out[r0 - win.r0 : r1 - win.r0, c0 - win.c0 : c1 - win.c0] = frame[r0:r1, c0:c1]
    return out


def training_frames(
    frame: np.ndarray, plan: SegmentationPlan, shape_hw: tuple[int, int], *, labels: bool = False
) -> np.ndarray:
    """A frame's windows in the training geometry: (windows, h, w) uint8 at ``shape_hw``.

    The windows and their padding are the ones :func:`segment_frame` feeds the network, each
    resampled to ``shape_hw`` as :func:`~rsv_drake.segmentation.inference.preprocess` resamples
    (``labels=False``: grey levels) or nearest-neighbour (``labels=True``: a label map, returned
    as 0/1 with label > 0 taken as thyroid). Training on recorded annotated sweeps
    (:mod:`rsv_drake.segmentation.annotated`) goes through this function, so its frames and masks
    are what ``rsv segment`` would show the network."""
    from rsv_drake.segmentation.inference import resize_frame, resize_labels

    frame = np.asarray(frame)
    if frame.shape != plan.frame_shape_hw:
        raise RsvError(
            f"frame of shape {frame.shape} does not match the plan's {plan.frame_shape_hw}"
        )
    out = np.empty((len(plan.windows), *shape_hw), dtype=np.uint8)
    for i, win in enumerate(plan.windows):
        crop = window_pixels(frame, win, plan.region)
        if labels:
            out[i] = resize_labels((crop > 0).astype(np.uint8), shape_hw)
        else:
            out[i] = np.clip(np.rint(resize_frame(crop, shape_hw)), 0, 255).astype(np.uint8)
    return out


def _thyroid_score(scores: np.ndarray) -> np.ndarray:
    """Thyroid-versus-rest logit difference from class scores (num_classes, h, w)."""
    from rsv_drake.segmentation.inference import THYROID_CLASS

    others = np.delete(scores, THYROID_CLASS, axis=0)
    return scores[THYROID_CLASS] - others.max(axis=0)


@dataclass
class FrameResult:
    """What segmenting one frame did."""

    status: str  # segmented, partly out of domain, out of domain, blank, invalid image
    mask_px: int = 0
    domain_distance: float | None = None  # the largest over the frame's windows
    windows_out_of_domain: int = 0
    network_px_out_of_domain: int = 0  # frame pixels the network marked in windows not used


def segment_frame(
    frame: np.ndarray,
    plan: SegmentationPlan,
    segmenter: ThyroidSegmenter,
    domain: TrainingDomain | None = None,
    *,
    keep_out_of_domain: bool = False,
) -> tuple[np.ndarray, FrameResult]:
    """The thyroid mask (uint8 0/1, the frame's shape) of one MF-oriented frame."""
    from rsv_drake.segmentation.inference import (
        is_valid_frame,
        preprocess,
        remove_small_components,
    )

    frame = np.asarray(frame)
    if frame.shape != plan.frame_shape_hw:
        raise RsvError(
            f"frame of shape {frame.shape} does not match the plan's {plan.frame_shape_hw}"
        )
    h, w = frame.shape
    if not is_valid_frame(frame):
        return np.zeros((h, w), np.uint8), FrameResult("blank")
    acc = np.zeros((h, w), dtype=np.float32)
    cnt = np.zeros((h, w), dtype=np.uint16)
    acc_out = np.zeros((h, w), dtype=np.float32)  # windows outside the domain, for the count
    cnt_out = np.zeros((h, w), dtype=np.uint16)
    result = FrameResult("segmented")
    for win in plan.windows:
        crop = window_pixels(frame, win, plan.region)
        x = preprocess(crop, segmenter.input_size)
        inside = True
        if domain is not None:
            dist = domain.distance(x)
            result.domain_distance = max(result.domain_distance or 0.0, dist)
            inside = dist <= domain.threshold
        d = _thyroid_score(segmenter.scores_of_input(x))
        ch, cw = crop.shape
        if d.shape != (ch, cw):
            d = cv2.resize(d, (cw, ch), interpolation=cv2.INTER_LINEAR)
        r0, r1, c0, c1 = _inside(win, plan.region)
        part = d[r0 - win.r0 : r1 - win.r0, c0 - win.c0 : c1 - win.c0]
        if not inside:
            result.windows_out_of_domain += 1
            acc_out[r0:r1, c0:c1] += part
            cnt_out[r0:r1, c0:c1] += 1
            if not keep_out_of_domain:
                continue
        acc[r0:r1, c0:c1] += part
        cnt[r0:r1, c0:c1] += 1
    if result.windows_out_of_domain:
        seen = cnt_out > 0
        result.network_px_out_of_domain = int((acc_out[seen] / cnt_out[seen] > 0).sum())
        n = len(plan.windows)
        result.status = (
            "out of domain" if result.windows_out_of_domain == n else "partly out of domain"
        )
    covered = cnt > 0
    mask = np.zeros((h, w), dtype=np.uint8)
    mask[covered] = acc[covered] / cnt[covered] > 0
    mask = remove_small_components(mask, plan.min_component_px)
    result.mask_px = int(mask.sum())
    return mask, result


@dataclass
class SweepSegmentation:
    """Masks of every frame of a sweep and what was done to get them."""

    masks: np.ndarray  # (N, H, W) uint8 0/1
    plan: SegmentationPlan
    frames: list[FrameResult]
    spacing_source: str  # where the pixel spacing came from
    domain: TrainingDomain | None  # None: frames were not checked against the training domain
    keep_out_of_domain: bool = False
    weights: str = ""
    warnings: list[str] = field(default_factory=list)

    def counts(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for r in self.frames:
            out[r.status] = out.get(r.status, 0) + 1
        return out

    @property
    def out_of_domain_fraction(self) -> float | None:
        """Fraction of the frames with an image that lie wholly outside the training domain
        (None when unchecked)."""
        if self.domain is None:
            return None
        with_image = [r for r in self.frames if r.status not in ("invalid image", "blank")]
        if not with_image:
            return 0.0
        return sum(r.status == "out of domain" for r in with_image) / len(with_image)

    def summary(self) -> dict:
        """Figures for reports (JSON-ready)."""
        n = len(self.frames)
        ood = [r for r in self.frames if r.windows_out_of_domain]
        dists = [r.domain_distance for r in self.frames if r.domain_distance is not None]
        return {
            "frames": n,
            "by_status": self.counts(),
            "frames_with_thyroid": int(sum(r.mask_px > 0 for r in self.frames)),
            "mask_px_mean": float(np.mean([r.mask_px for r in self.frames])) if n else 0.0,
            "domain_checked": self.domain is not None,
            "domain_threshold": None if self.domain is None else float(self.domain.threshold),
            "domain_distance_median": float(np.median(dists)) if dists else None,
            "out_of_domain_fraction": self.out_of_domain_fraction,
            "network_px_out_of_domain_mean": float(
                np.mean([r.network_px_out_of_domain for r in ood])
            )
            if ood
            else 0.0,
            "kept_out_of_domain": self.keep_out_of_domain,
            "plan": self.plan.to_dict(),
            "pixel_spacing_source": self.spacing_source,
            "weights": self.weights,
            "warnings": list(self.warnings),
        }


def sweep_pixel_spacing(
    seq: Sequence,
    static: dict[str, np.ndarray] | None = None,
    pixel_spacing_mm: tuple[float, float] | None = None,
) -> tuple[tuple[float, float], str]:
    """(lateral, axial) pixel size in mm of a sweep's frames and where it came from.

    Order: ``pixel_spacing_mm`` given; the scaling of the Image-to-Probe (or Image-to-Reference,
    Image-to-Tracker) chain of the sweep's transforms and ``static`` ones (a PLUS config); the
    sweep's ElementSpacing when it is not PLUS's ``1 1 1``.

    Raises:
        RsvError: none of these is known, or the chain's scaling varies between frames.
    """
    from rsv_drake.reconstruction.transforms import resolve_chain

    if pixel_spacing_mm is not None:
        sx, sy = (float(v) for v in pixel_spacing_mm)
        if not (math.isfinite(sx) and math.isfinite(sy) and sx > 0 and sy > 0):
            raise RsvError(f"--pixel-spacing-mm {sx} {sy}: give two positive sizes in mm")
        return (sx, sy), "--pixel-spacing-mm"
    for target in ("Probe", "Reference", "Tracker"):
        try:
            mats, ok = resolve_chain("Image", target, seq.transforms, seq.statuses, static)
        except RsvError:
            continue
        use = np.asarray(ok, bool) & np.all(np.isfinite(mats), axis=(1, 2))
        if not use.any():
            continue
        sx_all = np.linalg.norm(mats[use, :3, 0], axis=1)
        sy_all = np.linalg.norm(mats[use, :3, 1], axis=1)
        sx, sy = float(np.median(sx_all)), float(np.median(sy_all))
        spread = max(np.ptp(sx_all) / sx, np.ptp(sy_all) / sy) if sx > 0 and sy > 0 else 1.0
        if not (sx > 0 and sy > 0) or spread > SPACING_TOLERANCE:
            raise RsvError(
                f"the Image-to-{target} pixel scaling varies between frames (lateral "
                f"{sx_all.min():.4g}-{sx_all.max():.4g} mm, axial {sy_all.min():.4g}-"
                f"{sy_all.max():.4g} mm): give the calibration with --plus-config or "
                "--pixel-spacing-mm LATERAL AXIAL"
            )
        return (sx, sy), f"Image-to-{target} calibration"
    sx, sy = (float(v) for v in seq.spacing[:2])
    if not (np.isclose(sx, 1.0) and np.isclose(sy, 1.0)) and sx > 0 and sy > 0:
        return (sx, sy), "ElementSpacing"
    raise RsvError(
        "the sweep gives no pixel spacing (no Image-to-Probe calibration, ElementSpacing 1 1 1): "
        "give --plus-config CONFIG with the calibration or --pixel-spacing-mm LATERAL AXIAL"
    )


def segment_sweep(
    seq: Sequence,
    segmenter: ThyroidSegmenter,
    *,
    static: dict[str, np.ndarray] | None = None,
    pixel_spacing_mm: tuple[float, float] | None = None,
    domain: TrainingDomain | None = None,
    keep_out_of_domain: bool = False,
    clip_rectangle: tuple[int, int, int, int] | None = None,
    weights: str = "",
    progress: bool = False,
) -> SweepSegmentation:
    """Segment every frame of a sweep (frames in MF, as :func:`read_sequence` returns them).

    Frames whose image status is INVALID get an empty mask and are not segmented.
    ``clip_rectangle``: the ultrasound image in the frame (column, row, width, height; a PLUS
    configuration's ClipRectangleOrigin and ClipRectangleSize); None: the whole frame. See the
    module docstring for the geometry and the training-domain check.
    """
    spacing, source = sweep_pixel_spacing(seq, static, pixel_spacing_mm)
    frames = np.asarray(seq.frames)
    if frames.ndim != 3 or frames.shape[0] == 0:
        raise RsvError(f"the sweep holds no frames to segment (shape {frames.shape})")
    plan = plan_segmentation(frames.shape[1:], spacing, clip_rectangle=clip_rectangle)
    masks = np.zeros(frames.shape, dtype=np.uint8)
    results: list[FrameResult] = []
    image_ok = np.asarray(seq.image_status, dtype=bool)
    n = frames.shape[0]
    for i in range(n):
        if not image_ok[i]:
            results.append(FrameResult("invalid image"))
            continue
        masks[i], r = segment_frame(
            frames[i], plan, segmenter, domain, keep_out_of_domain=keep_out_of_domain
        )
        results.append(r)
        if progress and (i + 1) % 50 == 0:
            print(f"rsv segment: {i + 1} of {n} frames", file=sys.stderr)
    out = SweepSegmentation(
        masks, plan, results, source, domain, keep_out_of_domain, weights=str(weights)
    )
    out.warnings = _warnings(out)
    return out


def _warnings(seg: SweepSegmentation) -> list[str]:
    from rsv_drake.segmentation.domain import domain_path

    g = training_geometry()
    out = list(seg.plan.notes)
    if seg.domain is None:
        where = domain_path(seg.weights) if seg.weights else "the weights"
        out.append(
            f"no training-domain statistics ({where}): frames were not checked against the "
            "frames the network was trained on; make them with rsv fit-segmenter-domain"
        )
        return out
    counts = seg.counts()
    n_img = sum(v for k, v in counts.items() if k not in ("invalid image", "blank"))
    n_out = counts.get("out of domain", 0)
    n_part = counts.get("partly out of domain", 0)
    what = (
        f"B-mode neck frames of a {g.width_mm:.0f} mm linear probe, "
        f"{g.depth_range_mm[0]:.0f}-{g.depth_range_mm[1]:.0f} mm deep"
    )
    if n_out:
        px = np.mean(
            [r.network_px_out_of_domain for r in seg.frames if r.status == "out of domain"]
        )
        fate = "segmented anyway" if seg.keep_out_of_domain else "left unsegmented"
        out.append(
            f"{n_out} of {n_img} frames ({100.0 * n_out / max(n_img, 1):.0f} %) lie outside the "
            f"segmenter's training domain ({what}) and were {fate} (the network marked "
            f"{px:.0f} pixels per frame there, which is not thyroid)"
        )
    if n_part:
        out.append(
            f"{n_part} frames lie partly outside the training domain: their windows outside it "
            "were not segmented"
        )
    return out


def write_mask_sweep(path: str | Path, seq: Sequence, masks: np.ndarray) -> Path:
    """Write ``masks`` as a PLUS label sweep with the B-mode sweep's transforms, statuses,
    timestamps, image status and orientation (refuses to overwrite)."""
    from rsv_drake.reconstruction.sequence_io import Sequence as Seq
    from rsv_drake.reconstruction.sequence_io import write_sequence

    masks = np.asarray(masks, dtype=np.uint8)
    if masks.shape != np.asarray(seq.frames).shape:
        raise RsvError(f"masks {masks.shape} do not match the sweep's frames {seq.frames.shape}")
    out = Seq(
        frames=masks,
        timestamps=np.array(seq.timestamps, dtype=float),
        transforms={k: np.array(v) for k, v in seq.transforms.items()},
        statuses={k: np.array(v) for k, v in seq.statuses.items()},
        image_status=np.array(seq.image_status, dtype=bool),
        orientation=seq.orientation,
        spacing=seq.spacing,
    )
    return write_sequence(path, out)


def load_segmenter(weights: str | Path | None = None, threads: int | None = 2):
    """(ThyroidSegmenter, its weights path, its training-domain statistics or None); default
    the shipped weights."""
    from rsv_drake.segmentation.domain import load_domain
    from rsv_drake.segmentation.inference import ThyroidSegmenter
    from rsv_drake.segmentation.weights import DEFAULT_WEIGHTS

    weights = Path(weights) if weights is not None else DEFAULT_WEIGHTS
    seg = ThyroidSegmenter(weights, threads=threads)
    return seg, weights, load_domain(weights)


def segment_sweep_file(
    sweep: str | Path | None,
    *,
    config=None,
    weights: str | Path | None = None,
    pixel_spacing_mm: tuple[float, float] | None = None,
    keep_out_of_domain: bool = False,
    threads: int | None = 2,
    seq: Sequence | None = None,
) -> tuple[Sequence, SweepSegmentation]:
    """Read (unless ``seq`` is given) and segment a sweep file with the shipped (or given)
    weights and their domain statistics: (Sequence, SweepSegmentation). The code path of
    ``rsv segment``, shared with ``rsv volumetry``; ``config`` is a PLUS configuration (its
    static transforms give the calibration, its clip rectangle the image region). The pixel
    spacing is checked before the network loads."""
    from rsv_drake.reconstruction.sequence_io import read_sequence

    if seq is None:
        seq = read_sequence(sweep)
    static = config.transforms if config is not None else None
    clip = None
    if config is not None:
        clip = (*config.settings.clip_rectangle_origin, *config.settings.clip_rectangle_size)
    sweep_pixel_spacing(seq, static, pixel_spacing_mm)  # refuse before loading the network
    seg, wpath, domain = load_segmenter(weights, threads)
    result = segment_sweep(
        seq,
        seg,
        static=static,
        pixel_spacing_mm=pixel_spacing_mm,
        domain=domain,
        keep_out_of_domain=keep_out_of_domain,
        clip_rectangle=clip,
        weights=str(wpath),
        progress=True,
    )
    return seq, result
