"""Ultrasound frames over LCM: ``drake.lcmt_image`` on channel ``US_IMAGE``.

One message per frame: raw 8-bit grey pixels (``PIXEL_FORMAT_GRAY``, ``CHANNEL_TYPE_UINT8``,
not compressed), ``header.utime`` the sender's image time (microseconds), ``header.seq`` a frame
counter (a gap at the receiver counts dropped frames), ``header.frame_name`` ``"us"``.

- :class:`UsImageLcmPublisher` (``rsv robot-sim``) publishes each new frame of a station's
  ``us.image`` / ``us.image_time``.
- :class:`LcmImageDecoder` (the hardware station) turns the subscriber's last message back into
  ``us.image`` / ``us.image_time``, stamped like a frame grabber: with the receiving host's clock
  at arrival. The sender's time is kept as ``us.image_device_time`` (for the device offset).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from drake import lcmt_image
from pydrake.common.value import AbstractValue
from pydrake.lcm import DrakeLcmInterface
from pydrake.systems.framework import EventStatus, LeafSystem

from rsv_drake.errors import DefinitionError, RsvError
from rsv_drake.hardware.lcm_bus import DEFAULT_IMAGE_LCM_URL, IMAGE_CHANNEL
from rsv_drake.imaging.calibration import ImageGeometry, configured_geometry
from rsv_drake.state_values import SharedDict
from rsv_drake.timing import timed


def _sim_probe_spacing_mm() -> list[float]:
    from rsv_drake.imaging.probe import ProbeConfig

    cfg = ProbeConfig()
    return [cfg.dy * 1e3, cfg.dz * 1e3]


def _sim_probe_shape() -> list[int]:
    from rsv_drake.imaging.probe import ProbeConfig

    return list(ProbeConfig().shape)


@dataclass
class LcmImages:
    """Frames as ``lcmt_image`` on an LCM channel: ``rsv robot-sim``, or a bridge from a scanner.

    The defaults describe the frames rsv robot-sim sends (our simulated probe); for a real
    scanner give its calibration.
    """

    # Frames have their own bus, so that 200-300 kB images never queue in front of the status.
    lcm_url: str = DEFAULT_IMAGE_LCM_URL
    channel: str = IMAGE_CHANNEL
    latency_s: float = 0.0  # device latency subtracted from the arrival time (s)
    # "arrival": a frame is stamped with the loop's clock at arrival less latency_s (a bridge
    # from a scanner); "robot_clock": the sender stamps frames on the robot's clock (rsv
    # robot-sim: its simulation time, also the stamp of its IIWA_STATUS), and a frame is as old
    # on the loop's clock as its stamp is behind the newest status's.
    time_stamps: str = "arrival"
    # PLUS's ImageToProbe (16 numbers, row-major, mm); empty: the image centred on the probe
    # face with pixel_spacing_mm.
    image_to_probe: list[float] = field(default_factory=list)
    pixel_spacing_mm: list[float] = field(default_factory=_sim_probe_spacing_mm)  # lat, axial
    image_shape: list[int] = field(default_factory=_sim_probe_shape)  # [rows, cols]

    def geometry(self) -> ImageGeometry:
        return configured_geometry(self, self.image_shape)

    def validate(self) -> None:
        from rsv_drake.hardware.lcm_bus import check_lcm_url

        check_lcm_url(self.lcm_url)
        if not self.latency_s >= 0:
            raise DefinitionError(f"ultrasound.latency_s must be >= 0 s, got {self.latency_s}")
        if self.time_stamps not in LCM_TIME_STAMPS:
            raise DefinitionError(
                f"ultrasound.time_stamps must be one of {list(LCM_TIME_STAMPS)}, "
                f"got {self.time_stamps!r}"
            )
        self.geometry()

    def add_to(self, builder, *, poll_period_s: float, robot_time=None) -> dict:
        """Add the subscriber and the decoder to ``builder``; returns the station's image ports
        (``us.image``, ``us.image_time``, ``us.frames_received``, ``us.dropped_frames``).
        ``robot_time``: the output port of the newest status's stamp (``robot_clock``)."""
        from pydrake.systems.lcm import LcmSubscriberSystem

        from rsv_drake.hardware.lcm_bus import add_lcm_bus

        lcm = add_lcm_bus(builder, self.lcm_url)
        sub = builder.AddNamedSystem(
            "us.image_subscriber", LcmSubscriberSystem.Make(self.channel, lcmt_image, lcm)
        )
        decoder = builder.AddNamedSystem(
            "us.image_receiver",
            LcmImageDecoder(
                poll_period_s=poll_period_s,
                latency_s=self.latency_s,
                robot_clock=self.time_stamps == "robot_clock",
            ),
        )
        builder.Connect(sub.get_output_port(), decoder.GetInputPort("lcmt_image"))
        if self.time_stamps == "robot_clock":
            if robot_time is None:
                raise DefinitionError(
                    "ultrasound.time_stamps robot_clock needs the robot's status (robot: !LcmIiwa)"
                )
            builder.Connect(robot_time, decoder.GetInputPort("robot_time"))
        names = ("us.image", "us.image_time", "us.frames_received", "us.dropped_frames")
        return {name: decoder.GetOutputPort(name) for name in names}


LCM_TIME_STAMPS = ("arrival", "robot_clock")


def encode_image(image: np.ndarray, time_s: float, seq: int) -> lcmt_image:
    """An ``lcmt_image`` holding a 2-D uint8 image stamped ``time_s`` (s) with counter ``seq``."""
    image = np.ascontiguousarray(image)
    if image.ndim != 2 or image.dtype != np.uint8:
        raise RsvError(f"US_IMAGE carries 2-D uint8 images, got {image.dtype} {image.shape}")
    msg = lcmt_image()
    msg.header.utime = int(round(time_s * 1e6))
    msg.header.seq = int(seq)
    msg.header.frame_name = "us"
    msg.height, msg.width = image.shape
    msg.row_stride = image.shape[1]
    msg.data = image.tobytes()
    msg.size = len(msg.data)
    msg.bigendian = False
    msg.pixel_format = lcmt_image.PIXEL_FORMAT_GRAY
    msg.channel_type = lcmt_image.CHANNEL_TYPE_UINT8
    msg.compression_method = lcmt_image.COMPRESSION_METHOD_NOT_COMPRESSED
    return msg


def decode_image(msg: lcmt_image) -> np.ndarray:
    """The uint8 image of an uncompressed grey ``lcmt_image`` (raises RsvError otherwise)."""
    if (
        msg.pixel_format != lcmt_image.PIXEL_FORMAT_GRAY
        or msg.channel_type != lcmt_image.CHANNEL_TYPE_UINT8
        or msg.compression_method != lcmt_image.COMPRESSION_METHOD_NOT_COMPRESSED
    ):
        raise RsvError("US_IMAGE message is not uncompressed 8-bit grey: fix the image sender")
    if msg.row_stride < msg.width or len(msg.data) < msg.row_stride * msg.height:
        raise RsvError(
            f"US_IMAGE message of {len(msg.data)} bytes cannot hold a {msg.width}x{msg.height} "
            "image: fix the image sender"
        )
    rows = np.frombuffer(msg.data, np.uint8, count=msg.row_stride * msg.height)
    return rows.reshape(msg.height, msg.row_stride)[:, : msg.width].copy()


class UsImageLcmPublisher(LeafSystem):
    """Publishes each new frame on an LCM channel.

    .. pydrake_system::

        name: UsImageLcmPublisher
        input_ports:
        - us.image
        - us.image_time

    Polls every ``poll_period_s`` and publishes when ``us.image_time`` (s) advanced; the counter
    of sent frames lives in the Context.

    Args:
        lcm: the bus.
        channel: the channel name.
        poll_period_s: polling period (s); use at most half the frame period.
    """

    def __init__(self, lcm: DrakeLcmInterface, channel: str, *, poll_period_s: float = 0.005):
        super().__init__()
        self._lcm, self._channel = lcm, channel
        empty = np.zeros((1, 1), np.uint8)
        self._image = self.DeclareAbstractInputPort("us.image", AbstractValue.Make(empty))
        self._time = self.DeclareVectorInputPort("us.image_time", 1)
        # [time of the last frame sent, frames sent]
        self._sent = self.DeclareDiscreteState(np.array([-np.inf, 0.0]))
        self.DeclarePeriodicUnrestrictedUpdateEvent(poll_period_s, 0.0, self._poll)

    @timed("image link")
    def _poll(self, context, state) -> EventStatus:
        t = float(self._time.Eval(context)[0])
        last, count = context.get_discrete_state(self._sent).value()
        if not t > last:
            return EventStatus.DidNothing()
        image = self._image.Eval(context)
        if image.size <= 1:
            return EventStatus.DidNothing()
        msg = encode_image(image, t, int(count))
        self._lcm.Publish(self._channel, msg.encode(), context.get_time())
        state.get_mutable_discrete_state(self._sent).set_value([t, count + 1])
        return EventStatus.Succeeded()


class LcmImageDecoder(LeafSystem):
    """``us.image`` and ``us.image_time`` from the last ``lcmt_image`` an LCM subscriber holds.

    .. pydrake_system::

        name: LcmImageDecoder
        input_ports:
        - lcmt_image
        output_ports:
        - us.image
        - us.image_time
        - us.image_device_time
        - us.frames_received
        - us.dropped_frames

    Checks for a new message (by ``header.seq`` and ``utime``) every ``poll_period_s``; a new
    one is decoded and stamped with this diagram's time at that check minus ``latency_s``
    (``us.image_time``, s), as a frame grabber stamps arrivals with the host clock. Before the
    first frame ``us.image`` is a 1 x 1 black image and ``us.image_time`` is -1.
    ``us.image_device_time`` is the sender's stamp (s); ``us.dropped_frames`` counts gaps in
    ``header.seq``. With ``robot_clock`` (input ``robot_time``: the newest status's stamp, s)
    the sender stamps on the robot's clock, and a frame's time is the check's time less the
    stamp's age on that clock, so a frame made late (robot-sim synthesizes in a worker) keeps
    the instant it images.
    """

    def __init__(
        self, *, poll_period_s: float = 0.005, latency_s: float = 0.0, robot_clock: bool = False
    ):
        super().__init__()
        self._latency = float(latency_s)
        empty = np.zeros((1, 1), np.uint8)
        self._msg = self.DeclareAbstractInputPort("lcmt_image", AbstractValue.Make(lcmt_image()))
        self._robot_time = self.DeclareVectorInputPort("robot_time", 1) if robot_clock else None
        # a new dict each frame, shared by Drake's copies at the 5 ms poll (a frame is 0.2 MB)
        self._state = self.DeclareAbstractState(
            AbstractValue.Make(
                SharedDict(image=empty, time=-1.0, device=-1.0, seq=-1, n=0, dropped=0)
            )
        )
        self.DeclarePeriodicUnrestrictedUpdateEvent(poll_period_s, 0.0, self._poll)
        ticket = {self.abstract_state_ticket(self._state)}
        self.DeclareAbstractOutputPort(
            "us.image",
            lambda: AbstractValue.Make(empty),
            lambda c, out: out.set_value(self._get(c)["image"]),
            prerequisites_of_calc=ticket,
        )
        for name, key in (
            ("us.image_time", "time"),
            ("us.image_device_time", "device"),
            ("us.frames_received", "n"),
            ("us.dropped_frames", "dropped"),
        ):
            self.DeclareVectorOutputPort(
                name,
                1,
                lambda c, out, key=key: out.SetAtIndex(0, float(self._get(c)[key])),
                prerequisites_of_calc=ticket,
            )

    def _get(self, context) -> dict:
        return context.get_abstract_state(self._state).get_value()

    @timed("image link")
    def _poll(self, context, state) -> EventStatus:
        msg = self._msg.Eval(context)
        s = self._get(context)
        device = msg.header.utime * 1e-6
        if msg.size == 0 or (msg.header.seq == s["seq"] and device == s["device"]):
            return EventStatus.DidNothing()
        new = SharedDict(s)
        if s["seq"] >= 0 and msg.header.seq > s["seq"] + 1:
            new["dropped"] += msg.header.seq - s["seq"] - 1
        t = context.get_time() - self._latency
        if self._robot_time is not None:
            # the frame is as old on this clock as its stamp is behind the robot's newest status
            t = context.get_time() - max(0.0, float(self._robot_time.Eval(context)[0]) - device)
        new.update(
            image=decode_image(msg),
            time=max(t, np.nextafter(s["time"], np.inf)),  # strictly increasing
            device=device,
            seq=msg.header.seq,
            n=s["n"] + 1,
        )
        state.get_mutable_abstract_state(self._state).set_value(new)
        return EventStatus.Succeeded()
