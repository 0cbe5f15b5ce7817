"""Drake LeafSystems that segment the thyroid in the live ultrasound stream.

:class:`Segmenter` runs QuickNAT (:class:`rsv_drake.segmentation.inference.ThyroidSegmenter`) on
``us.image``; :class:`OracleSegmenter` thresholds the synthesizer's ground-truth ``us.label_truth``
to thyroid tissue (simulation only, for ablations). Both have the same outputs, so the application
wires either one without branching.

Timing: inline, both run a periodic unrestricted update (default period 1/30 s, i.e. every frame
of the 30 Hz ultrasound stream) that stores the latest mask in abstract state; the outputs read
that state. The scan runs them in the background instead (:class:`_PeriodicMask`).
Drake processes simultaneous events from the state before that instant's updates, so an update at
the same instant as the frame producer's would see the previous frame; the default offset of 1 ms
places each segmentation just after the frame it segments.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import cv2
import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem

from rsv_drake.errors import DefinitionError, RsvError
from rsv_drake.phantom.labels import THYROID_IDS
from rsv_drake.state_values import SharedOnCopy
from rsv_drake.timing import timed

DEFAULT_PERIOD_S = 1.0 / 30.0
DEFAULT_OFFSET_S = 1e-3
DEFAULT_MIN_AREA_PX = 200  # about 3 mm^2 at 0.1 x 0.15 mm pixels
DEFAULT_IMAGE_SHAPE = (450, 254)  # (depth, lateral) pixels of the simulated B-mode frame


@dataclass(frozen=True)
class _MaskState(SharedOnCopy):
    """The last mask and the frame it segments (never modified after they are stored, so
    Drake's copies of the state share them)."""

    mask: np.ndarray
    image: np.ndarray  # the B-mode frame the mask belongs to
    time: float  # its image time (s); -1 before the first


class _PeriodicMask(LeafSystem):
    """Shared plumbing: the segmentation input, the frame and its time, a periodic mask update,
    and the outputs: the mask, presence, and the frame the mask belongs to.

    In the background (``background=True``, the scan's mode) the network runs in a
    :class:`~rsv_drake.worker.Worker` thread: an update every ``poll_s`` takes the finished mask
    (with its frame) and hands the newest unsegmented frame to the worker when it is free, so a
    slow network never delays the robot's control loop; a frame that came and went while the
    worker was busy is not segmented (counted). With ``modelled_latency_s`` (the in-process
    lockstep runs) the same structure is deterministic: a job's mask is taken, waited for if
    need be, at the first update ``modelled_latency_s`` after its submission (the simulated scan
    and the lockstep runs). The bookkeeping of
    the background is the system's own (one run: the hardware client's), not the Context's.
    """

    def __init__(
        self,
        input_name: str,
        *,
        period_s: float,
        offset_s: float,
        min_area_px: int,
        image_shape: tuple[int, int],
        background: bool = False,
        poll_s: float = 0.005,
        modelled_latency_s: float | None = None,
    ):
        super().__init__()
        if not (np.isfinite(period_s) and period_s > 0):
            raise RsvError(f"segmenter period_s must be positive, got {period_s}")
        if not (np.isfinite(offset_s) and offset_s >= 0):
            raise RsvError(f"segmenter offset_s must be non-negative, got {offset_s}")
        if int(min_area_px) < 1:
            raise RsvError(f"min_area_px must be at least 1 pixel, got {min_area_px}")
        self._min_area_px = int(min_area_px)
        h, w = (int(v) for v in image_shape)
        blank = np.zeros((h, w), dtype=np.uint8)
        self._input = self.DeclareAbstractInputPort(input_name, AbstractValue.Make(blank))
        self._image = (
            self._input
            if input_name == "us.image"
            else self.DeclareAbstractInputPort("us.image", AbstractValue.Make(blank))
        )
        self._image_time = self.DeclareVectorInputPort("us.image_time", 1)
        self._mask_index = self.DeclareAbstractState(
            AbstractValue.Make(_MaskState(blank, blank, -1.0))
        )
        self._worker = None
        if background:
            from rsv_drake.worker import LatencyModel, Worker

            self._worker = Worker("segmenter (worker)")
            self._last_seen = self._last_submitted = -np.inf
            self.frames_seen = self.frames_segmented = 0
            self._frame_latency: list[float] = []  # image time to mask available (s)
            self._latency = LatencyModel(self._worker, modelled_latency_s)
            # offset 0: the polls share the steps of the 5 ms control period (a step of their
            # own costs the control loop time); a frame is seen one poll after it arrives
            self.DeclarePeriodicUnrestrictedUpdateEvent(
                period_sec=float(poll_s), offset_sec=0.0, update=self._poll
            )
        else:
            self.DeclarePeriodicUnrestrictedUpdateEvent(
                period_sec=float(period_s), offset_sec=float(offset_s), update=self._update
            )
        ticket = {self.abstract_state_ticket(self._mask_index)}
        self._mask_port = self.DeclareAbstractOutputPort(
            "thyroid_mask",
            lambda: AbstractValue.Make(blank),
            self._calc_mask,
            prerequisites_of_calc=ticket,
        )
        self._present_port = self.DeclareVectorOutputPort(
            "thyroid_present", 1, self._calc_present, prerequisites_of_calc=ticket
        )
        self.DeclareAbstractOutputPort(
            "segmented.image",
            lambda: AbstractValue.Make(blank),
            lambda c, out: out.set_value(self._last(c).image),
            prerequisites_of_calc=ticket,
        )
        self.DeclareVectorOutputPort(
            "segmented.image_time",
            1,
            lambda c, out: out.SetAtIndex(0, self._last(c).time),
            prerequisites_of_calc=ticket,
        )

    def _segment(self, frame: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def _frame_time(self, context) -> float:
        if self._image_time.HasValue(context):
            return float(self._image_time.Eval(context)[0])
        return float(context.get_time())  # a bare segmenter (tests): the update's time

    def _mask_of(self, frame: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(self._segment(np.asarray(frame)), dtype=np.uint8)

    def _frame_image(self, context, frame: np.ndarray) -> np.ndarray:
        """The B-mode frame the mask belongs to (the oracle's ``us.image`` may be unconnected:
        then a blank one)."""
        if self._image is self._input:
            return frame
        if self._image.HasValue(context):
            return self._image.Eval(context)
        return np.zeros(np.shape(frame)[:2], np.uint8)

    @timed("segmenter")
    def _update(self, context, state) -> None:
        frame = self._input.Eval(context)
        image = self._frame_image(context, frame)
        value = _MaskState(self._mask_of(frame), image, self._frame_time(context))
        state.get_mutable_abstract_state(self._mask_index).set_value(value)

    def _job(self, frame: np.ndarray, image: np.ndarray, t: float):
        return self._mask_of(frame), image, t

    @timed("segmenter")
    def _poll(self, context, state) -> None:
        done = self._latency.take(context.get_time())
        if done is not None:
            mask, image, t = done[0]
            self.frames_segmented += 1
            self._frame_latency.append(context.get_time() - t)
            state.get_mutable_abstract_state(self._mask_index).set_value(_MaskState(mask, image, t))
        t = self._frame_time(context)
        if t > self._last_seen:
            self._last_seen = t
            self.frames_seen += 1
        if t > self._last_submitted and t >= 0 and not self._worker.busy:
            frame = np.array(self._input.Eval(context), copy=True)
            image = np.array(self._frame_image(context, frame), copy=True)
            self._worker.submit(self._job, frame, image, t)
            self._last_submitted = t
            self._latency.submitted(context.get_time())

    def background_summary(self) -> dict | None:
        """The background's figures: frames seen and segmented, the latency from a frame's time
        to its mask (ms), the worker's CPU time (None when segmenting inline)."""
        if self._worker is None:
            return None
        lat = np.asarray(self._frame_latency) * 1e3
        return {
            "frames_seen": self.frames_seen,
            "frames_segmented": self.frames_segmented,
            "frames_not_segmented": self.frames_seen
            - self.frames_segmented
            - int(self._worker.busy),
            "mask_latency_ms": {
                "p50": float(np.percentile(lat, 50)) if lat.size else None,
                "p99": float(np.percentile(lat, 99)) if lat.size else None,
                "max": float(lat.max()) if lat.size else None,
            },
            "worker": self._worker.stats.summary(),
        }

    def close(self) -> None:
        """Stop the background worker (idempotent)."""
        if self._worker is not None:
            self._worker.close()

    def _last(self, context) -> _MaskState:
        return context.get_abstract_state(self._mask_index).get_value()

    def _mask(self, context) -> np.ndarray:
        return self._last(context).mask

    def _calc_mask(self, context, output) -> None:
        output.set_value(self._mask(context))

    def _calc_present(self, context, output: BasicVector) -> None:
        mask = self._mask(context)
        output.SetAtIndex(0, 1.0 if np.count_nonzero(mask) >= self._min_area_px else 0.0)

    def get_mask_output_port(self):
        return self._mask_port

    def get_present_output_port(self):
        return self._present_port


class Segmenter(_PeriodicMask):
    """Online QuickNAT thyroid segmentation of the live B-mode frame.

    .. pydrake_system::

        name: Segmenter
        input_ports:
        - us.image
        - us.image_time (optional)
        output_ports:
        - thyroid_mask
        - thyroid_present
        - segmented.image
        - segmented.image_time

    ``us.image``: abstract numpy uint8 (H, W) (depth x lateral). ``thyroid_mask``: abstract numpy
    uint8 (H, W), 1 on thyroid, the same size as the last segmented frame (frames of any size are
    resized to the network input and the mask back; blank or non-finite frames give an empty mask).
    ``thyroid_present``: BasicVector of size 1, 1.0 when the mask has at least ``min_area_px``
    pixels, else 0.0. ``segmented.image`` and ``segmented.image_time``: the frame the mask
    belongs to and its ``us.image_time`` (the update's time when that input is not connected):
    what the recorder, the compounder and the guidance pair with the mask. Before the first
    update both report an empty (H, W) = ``image_shape`` mask, time -1.

    Args:
        segmenter: a ready :class:`ThyroidSegmenter`; default: one built from ``weights``.
        weights: weights file for the default segmenter (default: the shipped weights).
        period_s: segmentation period (s); the default 1/30 s segments every 30 Hz frame.
        offset_s: time of the first update (s); see the module docstring.
        min_area_px: presence rule, minimum mask area in pixels.
        image_shape: (H, W) of the input port's model value and of the initial mask.
        threads: torch threads for the default segmenter (None: torch's default).
        background: run the network in a worker thread (see :class:`_PeriodicMask`): the
            hardware client's mode; inline (False) the mask of a frame is there at once.
        modelled_latency_s: in the background, take each mask this long after its frame was
            handed over (deterministic: the lockstep runs); None: as soon as it is done.
    """

    def __init__(
        self,
        segmenter=None,
        *,
        weights: Path | str | None = None,
        period_s: float = DEFAULT_PERIOD_S,
        offset_s: float = DEFAULT_OFFSET_S,
        min_area_px: int = DEFAULT_MIN_AREA_PX,
        image_shape: tuple[int, int] = DEFAULT_IMAGE_SHAPE,
        threads: int | None = None,
        background: bool = False,
        modelled_latency_s: float | None = None,
    ):
        super().__init__(
            "us.image",
            period_s=period_s,
            offset_s=offset_s,
            min_area_px=min_area_px,
            image_shape=image_shape,
            background=background,
            modelled_latency_s=modelled_latency_s,
        )
        if segmenter is None:
            from rsv_drake.segmentation.inference import ThyroidSegmenter

            segmenter = ThyroidSegmenter(weights, threads=threads)
        # The network is a fixed parameter of the system, like a model; all runtime state (the
        # latest mask) lives in the Context.
        self._segmenter = segmenter

    def _segment(self, frame: np.ndarray) -> np.ndarray:
        return self._segmenter.predict(frame)


_THYROID_LUT = np.isin(np.arange(256), THYROID_IDS).astype(np.uint8)  # per uint8 tissue id


def oracle_mask(label_truth: np.ndarray) -> np.ndarray:
    """Thyroid mask (uint8 0/1) of a tissue-id label slice: ids in ``THYROID_IDS``."""
    labels = np.asarray(label_truth)
    if labels.dtype == np.uint8 and labels.size:  # the synthesizer's: a table lookup per pixel
        flat = np.ascontiguousarray(labels).reshape(-1, 1)
        return cv2.LUT(flat, _THYROID_LUT).reshape(labels.shape)
    return np.isin(labels, THYROID_IDS).astype(np.uint8)


class OracleSegmenter(_PeriodicMask):
    """Ground-truth "segmentation" for ablations: the label slice thresholded to thyroid tissue.

    .. pydrake_system::

        name: OracleSegmenter
        input_ports:
        - us.label_truth
        - us.image
        - us.image_time (optional)
        output_ports:
        - thyroid_mask
        - thyroid_present
        - segmented.image
        - segmented.image_time

    ``us.label_truth``: abstract numpy (H, W) of tissue ids (rsv_drake.phantom.labels); simulation
    only. Outputs and timing as :class:`Segmenter`; thyroid = parenchyma, cyst and lesion ids.
    """

    def __init__(
        self,
        *,
        period_s: float = DEFAULT_PERIOD_S,
        offset_s: float = DEFAULT_OFFSET_S,
        min_area_px: int = DEFAULT_MIN_AREA_PX,
        image_shape: tuple[int, int] = DEFAULT_IMAGE_SHAPE,
        background: bool = False,
        modelled_latency_s: float | None = None,
    ):
        super().__init__(
            "us.label_truth",
            period_s=period_s,
            offset_s=offset_s,
            min_area_px=min_area_px,
            image_shape=image_shape,
            background=background,
            modelled_latency_s=modelled_latency_s,
        )

    def _segment(self, frame: np.ndarray) -> np.ndarray:
        return oracle_mask(frame)


# -- configurations: the scenario's ``segmenter`` union ------------------------------------------


def _min_area_px(min_area_mm2: float, pixel_area_mm2: float) -> int:
    return max(1, int(round(min_area_mm2 / pixel_area_mm2)))


@dataclass
class QuickNat:
    """The QuickNAT network on the live B-mode frames (simulation and hardware)."""

    name: ClassVar[str] = "quicknat"

    weights: str = ""  # weights file; empty: the shipped weights
    # torch threads; one leaves a core to the control loop (on 2 busy cores, 2 threads took
    # 440 ms a frame, 1 thread 33 ms)
    threads: int | None = 1
    min_area_mm2: float = 3.0  # presence rule: thyroid present when the mask covers this much
    # The network's latency (s) where it is modelled rather than measured: the simulated scan
    # and a hardware scenario on an in-memory bus (the lockstep runs) take each mask this long
    # after the worker got its frame, which keeps those runs deterministic; about one frame of
    # QuickNAT on one core of a 2-core machine. On a real bus the mask is taken as soon as the
    # worker thread has it.
    latency_s: float = 0.04

    def validate(self) -> None:
        if self.threads is not None and self.threads < 1:
            raise DefinitionError(f"segmenter.threads must be >= 1 or null, got {self.threads}")
        if not (math.isfinite(self.latency_s) and self.latency_s >= 0):
            raise DefinitionError(f"segmenter.latency_s must be >= 0 s, got {self.latency_s}")
        if not (math.isfinite(self.min_area_mm2) and self.min_area_mm2 > 0):
            raise DefinitionError("segmenter.min_area_mm2 must be positive")

    def add_to(
        self,
        builder,
        station,
        *,
        geometry,
        period_s: float,
        offset_s: float,
        background: bool = False,
        deterministic: bool = False,
    ):
        """Add the :class:`Segmenter` named ``segmenter``, reading the station's ``us.image``
        (``background``: in a worker thread; ``deterministic``: its masks taken ``latency_s``
        after their frames, as simulation and the in-process lockstep runs need).

        Loads (and checks) the weights now: a missing or corrupt file is an error before any
        simulation."""
        from rsv_drake.segmentation.inference import ThyroidSegmenter

        network = ThyroidSegmenter(self.weights or None, threads=self.threads)
        return _add_segmenter(
            builder,
            station,
            lambda **kw: Segmenter(network, **kw),
            period_s=period_s,
            offset_s=offset_s,
            min_area_px=_min_area_px(self.min_area_mm2, geometry.pixel_area_mm2),
            image_shape=geometry.shape,
            background=background,
            modelled_latency_s=self.latency_s if deterministic else None,
        )


def _add_segmenter(builder, station, make, **kwargs):
    """Add ``make(**kwargs)`` named ``segmenter``, each input port fed by the station's port of
    its name."""
    seg = builder.AddNamedSystem("segmenter", make(**kwargs))
    for i in range(seg.num_input_ports()):
        port = seg.get_input_port(i)
        builder.Connect(station.GetOutputPort(port.get_name()), port)
    return seg


ORACLE_ON_HARDWARE = (
    "the oracle segmenter reads the simulation's ground-truth labels (us.label_truth), which "
    "hardware has not: use segmenter !QuickNat (rsv scan --segmenter quicknat)"
)


@dataclass
class Oracle:
    """The ground-truth labels thresholded to thyroid (simulation only: ablations)."""

    name: ClassVar[str] = "oracle"
    needs_ground_truth: ClassVar[bool] = True

    min_area_mm2: float = 3.0  # presence rule, as QuickNat's

    def validate(self) -> None:
        if not (math.isfinite(self.min_area_mm2) and self.min_area_mm2 > 0):
            raise DefinitionError("segmenter.min_area_mm2 must be positive")

    def add_to(
        self,
        builder,
        station,
        *,
        geometry,
        period_s: float,
        offset_s: float,
        background: bool = False,
        deterministic: bool = False,
    ):
        """Add the :class:`OracleSegmenter` named ``segmenter``, reading the sim station's
        ground-truth ``us.label_truth`` (``background``, ``deterministic``: as QuickNat's)."""
        return _add_segmenter(
            builder,
            station,
            OracleSegmenter,
            period_s=period_s,
            offset_s=offset_s,
            min_area_px=_min_area_px(self.min_area_mm2, geometry.pixel_area_mm2),
            image_shape=geometry.shape,
            background=background,
            modelled_latency_s=0.0 if deterministic else None,
        )
