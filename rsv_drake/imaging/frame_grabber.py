"""``FrameGrabberSource``: B-mode frames from a real scanner through an OpenCV capture.

A USB frame grabber (the paper's setup), a video file or a stream URL is opened with
``cv2.VideoCapture``; each frame is converted to grey, cropped to the ultrasound region and stamped
with the host clock at arrival (minus the configured device latency). The Image-to-Probe
calibration and pixel spacing come from the scenario, as a PLUS configuration holds them.

Dropped frames: a capture that reports its frame rate (``CAP_PROP_FPS``) is checked against the
arrival times; a gap longer than 1.5 frame periods counts the missing frames as dropped (less the
failed reads in that gap, already counted). A failed read counts as a lost frame and repeats the
last image (its time does not advance, so downstream consumers see no new frame). A video file
that has played to its end is not losing frames: once the capture's position reaches its frame
count, further reads set ``us.end_of_stream`` and count nothing.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from rsv_drake.errors import DefinitionError, RsvError
from rsv_drake.imaging.calibration import ImageGeometry, configured_geometry
from rsv_drake.state_values import SharedDict


@dataclass
class FrameGrabber:
    """Frames from an OpenCV capture (a USB frame grabber, a video file or a stream URL), the
    part of them that is the ultrasound image and its calibration (from PLUS's fCal)."""

    source: str = "0"  # device index ("0"), a video file path or a stream URL
    crop: list[int] = field(default_factory=list)  # [x, y, width, height] in pixels; [] = whole
    pixel_spacing_mm: list[float] = field(default_factory=lambda: [0.15, 0.1])  # [lateral, axial]
    # PLUS's ImageToProbe of the cropped image (16 numbers, row-major, mm); empty: the image
    # centred on the probe face with pixel_spacing_mm.
    image_to_probe: list[float] = field(default_factory=list)
    latency_s: float = 0.0  # device latency subtracted from the arrival time
    period_s: float = 1.0 / 30.0  # polling period of the diagram event

    def image_shape(self) -> tuple[int, int]:
        """(rows, cols) of the delivered images: the crop's, else the capture's frame size."""
        if self.crop:
            if len(self.crop) != 4:
                raise DefinitionError("ultrasound.crop must be [x, y, width, height] or []")
            return int(self.crop[3]), int(self.crop[2])
        cap = open_capture(self.source)
        try:
            w, h = int(cap.get(3) or 0), int(cap.get(4) or 0)  # CAP_PROP_FRAME_WIDTH, _HEIGHT
        finally:
            cap.release()
        if w <= 0 or h <= 0:
            raise DefinitionError(
                f"frame source '{self.source}' does not report its frame size: give "
                "ultrasound.crop [x, y, width, height]"
            )
        return h, w

    def geometry(self) -> ImageGeometry:
        return configured_geometry(self, self.image_shape())

    def validate(self) -> None:
        if not (self.latency_s >= 0 and self.period_s > 0):
            raise DefinitionError("ultrasound: latency_s must be >= 0 s and period_s > 0 s")
        if self.crop and (len(self.crop) != 4 or min(self.crop[2:]) <= 0 or min(self.crop[:2]) < 0):
            raise DefinitionError(
                f"ultrasound.crop must be [x, y, width, height] with x, y >= 0 and a positive "
                f"size, got {self.crop}"
            )

    def add_to(self, builder, *, poll_period_s: float, robot_time=None) -> dict:
        """Add the :class:`FrameGrabberSource` (stamping frames with the diagram's time, which a
        hardware diagram keeps at real time); returns the station's image ports."""
        source = builder.AddNamedSystem("us.frame_grabber", FrameGrabberSource(self, clock=None))
        names = ("us.image", "us.image_time", "us.frames_received", "us.dropped_frames")
        return {name: source.GetOutputPort(name) for name in names}


FrameGrabberConfig = FrameGrabber  # the name before the scenario's image-source union


def open_capture(source: str):
    import cv2

    cap = cv2.VideoCapture(int(source) if source.isdigit() else source)
    if not cap.isOpened():
        raise RsvError(
            f"cannot open frame source '{source}': check the device index, file path or URL"
        )
    return cap


def to_grey_crop(frame: np.ndarray, crop: list[int]) -> np.ndarray:
    """Grey uint8 image of the crop rectangle [x, y, w, h] (whole frame when empty)."""
    import cv2

    if frame.ndim == 3:
        frame = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
    if crop:
        x, y, w, h = crop
        if x < 0 or y < 0 or w <= 0 or h <= 0 or y + h > frame.shape[0] or x + w > frame.shape[1]:
            raise RsvError(
                f"crop {crop} does not fit the {frame.shape[1]}x{frame.shape[0]} frame: "
                "fix frame_grabber.crop in the scenario"
            )
        frame = frame[y : y + h, x : x + w]
    return np.ascontiguousarray(frame, dtype=np.uint8)


class FrameGrabberSource(LeafSystem):
    """Frames from an OpenCV capture, polled periodically.

    .. pydrake_system::

        name: FrameGrabberSource
        output_ports:
        - us.image
        - us.image_time
        - us.frames_received
        - us.dropped_frames
        - us.end_of_stream

    ``us.image`` is an abstract numpy uint8 array (rows = depth); ``us.image_time`` the host-clock
    arrival time minus the latency (s, relative to the first frame's arrival, or the diagram time
    with ``clock=None``); ``us.frames_received`` and ``us.dropped_frames`` the counts so far;
    ``us.end_of_stream`` 1
    once a video file has no more frames.

    Args:
        config: source, crop, spacing, latency and polling period.
        capture: an opened capture (anything with ``read()`` and ``get(prop)``); default: open
            ``config.source``.
        clock: host clock (s) for arrival times; None stamps arrivals with the diagram's time
            instead (a hardware diagram paced at real time, whose robot status shares that clock).
    """

    def __init__(self, config: FrameGrabber, *, capture=None, clock=time.monotonic):
        super().__init__()
        self._config = config
        self._capture = capture if capture is not None else open_capture(config.source)
        self._clock = clock
        fps = float(self._capture.get(5) or 0.0)  # cv2.CAP_PROP_FPS == 5
        self._nominal_period = 1.0 / fps if fps > 0 else None
        self._clock_origin: float | None = None
        empty = np.zeros((1, 1), np.uint8)
        # a new dict each grab, shared by Drake's copies (a frame is 0.2 MB)
        self._state = self.DeclareAbstractState(
            AbstractValue.Make(
                SharedDict(
                    image=empty,
                    time=-np.inf,
                    dropped=0,
                    frames=0,
                    failed=0,  # failed reads since the last frame
                    ended=False,
                )
            )
        )
        self.DeclarePeriodicUnrestrictedUpdateEvent(config.period_s, 0.0, self._grab)
        self.DeclareAbstractOutputPort(
            "us.image",
            lambda: AbstractValue.Make(empty),
            lambda c, out: out.set_value(self._get(c)["image"]),
            prerequisites_of_calc={self.abstract_state_ticket(self._state)},
        )
        self.DeclareVectorOutputPort(
            "us.image_time",
            1,
            lambda c, out: out.SetAtIndex(0, max(self._get(c)["time"], -1.0)),
            prerequisites_of_calc={self.abstract_state_ticket(self._state)},
        )
        self.DeclareVectorOutputPort(
            "us.frames_received",
            1,
            lambda c, out: out.SetAtIndex(0, self._get(c)["frames"]),
            prerequisites_of_calc={self.abstract_state_ticket(self._state)},
        )
        self.DeclareVectorOutputPort(
            "us.dropped_frames",
            1,
            lambda c, out: out.SetAtIndex(0, self._get(c)["dropped"]),
            prerequisites_of_calc={self.abstract_state_ticket(self._state)},
        )
        self.DeclareVectorOutputPort(
            "us.end_of_stream",
            1,
            lambda c, out: out.SetAtIndex(0, float(self._get(c)["ended"])),
            prerequisites_of_calc={self.abstract_state_ticket(self._state)},
        )

    def _at_end_of_file(self) -> bool:
        """True when a file capture's position has reached its frame count (live sources
        report no frame count)."""
        count = float(self._capture.get(7) or 0.0)  # cv2.CAP_PROP_FRAME_COUNT == 7
        position = float(self._capture.get(1) or 0.0)  # cv2.CAP_PROP_POS_FRAMES == 1
        return count > 0 and position >= count

    def _get(self, context) -> dict:
        return context.get_abstract_state(self._state).get_value()

    def _grab(self, context, state) -> None:
        s = SharedDict(self._get(context))
        if s["ended"]:
            return
        ok, frame = self._capture.read()
        arrival = self._clock() if self._clock is not None else context.get_time()
        if not ok or frame is None:
            if self._at_end_of_file():
                s["ended"] = True
            else:
                s["dropped"] += 1
                s["failed"] += 1  # this frame's gap is already counted
        else:
            if self._clock_origin is None:
                # Host clock: relative to the first arrival; diagram time is already relative.
                self._clock_origin = arrival if self._clock is not None else 0.0
            t = arrival - self._clock_origin - self._config.latency_s
            if self._nominal_period and np.isfinite(s["time"]):
                gap = t - s["time"]
                if gap > 1.5 * self._nominal_period:
                    missing = int(round(gap / self._nominal_period)) - 1
                    s["dropped"] += max(0, missing - s["failed"])
            if t <= s["time"]:
                t = np.nextafter(s["time"], np.inf)  # keep image times strictly increasing
            s["image"] = to_grey_crop(frame, self._config.crop)
            s["time"] = t
            s["frames"] += 1
            s["failed"] = 0
        state.get_mutable_abstract_state(self._state).set_value(s)
