"""Ultrasound frames and tracked probe poses over OpenIGTLink: a PlusServer as the image source.

PLUS (PlusServer) streams every scanner, frame grabber and tracker it supports over OpenIGTLink
(a TCP protocol; PlusServer listens on port 18944). With ``ultrasound: !IgtlImages {...}`` the
hardware station connects to it as a client (3D Slicer's OpenIGTLinkIF does the same) and turns

- ``IMAGE`` messages of ``image_device`` (PlusServer's ``Image_Reference``: the image named
  ``Image`` with its matrix to the frame ``Reference``) into ``us.image`` (8-bit grey, rows =
  depth), ``us.image_time`` and ``us.image_device_time``;
- ``TRANSFORM`` messages of ``transform_device`` (e.g. ``ProbeToReference``, an external
  tracker's probe pose) into ``us.tracked_pose`` (X_RefP, a RigidTransform in metres) and
  ``us.tracked_pose_time``;

and counts ``us.frames_received``, ``us.dropped_frames`` and ``us.link_disconnects``.
The Image-to-Probe calibration and the image size come from the configuration (as for
``!LcmImages`` and ``!FrameGrabber``: PLUS's fCal ``ImageToProbe``), never from the messages.

**Clocks.** A message's 64-bit time stamp is the device's time of acquisition; PlusServer sends
UTC seconds since 1970 (its frame time converted with ``GetUniversalTimeFromSystemTime``).
``stamp + device_time_offset_s`` is that instant on the host's clock; ``time_stamps`` says which:

- ``host_clock`` (PlusServer on this computer, or on one synchronized to it; the offset corrects a
  constant difference, e.g. measured with PLUS's temporal calibration): the instant is mapped to
  the loop's clock through the host clock read at the update that takes the message,
  ``image_time = t_loop - (time.time() - (stamp + offset))``: the frame is as old on the loop's
  clock as it is on the host's. A hardware loop is paced at real time, so the two clocks run at
  the same rate; re-reading both at every update keeps the mapping right after a pacing slip;
- ``loop_clock``: ``stamp + offset`` already is the loop's time (a sender stepped with this
  diagram: ``rsv robot-sim`` in one process, the tests).

Either way an image time is never later than the update that takes the frame and always later
than the previous frame's (a frame stamped out of order gets the next representable time).

**Threads.** A background thread owned by the receiving system (a context-independent resource,
started by ``Simulator.Initialize()``, which waits up to ``connect_timeout_s`` for the
connection) reads the socket, checks each message's CRC, decodes IMAGE and TRANSFORM messages of
the configured devices and keeps the latest of each. The diagram's periodic update only takes
that latest message under a lock: it never waits for the network. A server that goes away is
counted (``us.link_disconnects``) and reconnected every ``reconnect_period_s``; meanwhile no new
frame arrives and the safety supervisor pauses the scan (no frame for 0.5 s). A frame that a
newer one replaced before the update took it counts as dropped, as do gaps in the time stamps
of more than 1.5 frame periods when ``frame_rate_hz`` is given. Call :meth:`IgtlImageReceiver.close`
(``ScanDiagram.close()`` does) to stop the thread; it is a daemon thread otherwise.

**pyigtl.** Messages are packed and parsed with pyigtl's message classes (the OpenIGTLink library
of SlicerIGT, pure Python). Its ``OpenIGTLinkServer`` installs SIGINT and SIGTERM handlers in its
constructor and leaves them installed, and its client and server print tracebacks on a dropped
connection, keep only the latest message per device and do not notice a peer that closed: we use
neither, only the message classes and our own sockets and threads, and install no signal handler.
"""

from __future__ import annotations

import itertools
import logging
import math
import socket
import struct
import threading
import time
import weakref
from dataclasses import dataclass, field, replace

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import EventStatus, LeafSystem

from rsv_drake.errors import DefinitionError, RsvError
from rsv_drake.imaging.calibration import ImageGeometry, configured_geometry
from rsv_drake.state_values import SharedOnCopy

logger = logging.getLogger(__name__)

PLUS_SERVER_PORT = 18944  # PlusServer's (and Slicer OpenIGTLinkIF's) default port
# PlusServer names an IMAGE device <Name>_<EmbeddedTransformToFrame>: its default configurations
# send <Image Name="Image" EmbeddedTransformToFrame="Reference"/>.
PLUS_IMAGE_DEVICE = "Image_Reference"
PROBE_TRANSFORM_DEVICE = "ProbeToReference"
TIME_STAMPS = ("host_clock", "loop_clock")

_HEADER = struct.Struct(">H12s20sIIQQ")  # version, type, device, stamp s, stamp frac, size, crc
MAX_BODY_BYTES = 64 << 20  # a larger body is not a frame: the stream is corrupt
_RIGID_TOLERANCE = 1e-3  # float32 matrices on the wire: orthonormal to about 1e-7


def _sim_probe_spacing_mm() -> list[float]:
    from rsv_drake.imaging.probe import ProbeConfig

    cfg = ProbeConfig()
    return [cfg.dy * 1e3, cfg.dz * 1e3]


def _sim_probe_shape() -> list[int]:
    from rsv_drake.imaging.probe import ProbeConfig

    return list(ProbeConfig().shape)


def pyigtl_messages():
    """pyigtl's message module (raises RsvError naming the install when it is missing)."""
    try:
        from pyigtl import messages
    except ImportError:  # pragma: no cover - a declared dependency
        raise RsvError(
            "OpenIGTLink needs the pyigtl package: pip install 'pyigtl>=0.3.4'"
        ) from None
    return messages


def check_host_port(host: str, port: int, what: str, *, allow_zero: bool = False) -> None:
    """Raise DefinitionError unless ``host`` is a name and ``port`` a TCP port number."""
    if not isinstance(host, str) or not host.strip():
        raise DefinitionError(f"{what}.host must be a host name or address, e.g. 127.0.0.1")
    low = 0 if allow_zero else 1
    if not (isinstance(port, int) and low <= port <= 65535):
        raise DefinitionError(
            f"{what}.port must be a TCP port in [{low}, 65535], got {port!r}"
            + (" (0: any free port)" if allow_zero else "")
        )


@dataclass
class IgtlImages:
    """Frames (IMAGE) and tracked probe poses (TRANSFORM) from an OpenIGTLink server: PlusServer,
    or ``rsv robot-sim --igtl``. The defaults describe the frames robot-sim sends (our simulated
    probe); for a real scanner give its calibration and image size."""

    host: str = "127.0.0.1"  # the server (loopback: PlusServer on this computer)
    port: int = PLUS_SERVER_PORT  # PlusServer's default
    # The IMAGE device: PlusServer names it <image name>_<embedded transform's frame>.
    image_device: str = PLUS_IMAGE_DEVICE
    # The TRANSFORM device of the tracked probe pose (X_RefP); "": no tracker.
    transform_device: str = PROBE_TRANSFORM_DEVICE
    # host_clock: stamps are the host's UTC seconds (PlusServer); loop_clock: the loop's time
    # (a sender stepped with this diagram). See the module docstring.
    time_stamps: str = "host_clock"
    device_time_offset_s: float = 0.0  # added to every stamp: the device clock's lag (s)
    connect_timeout_s: float = 5.0  # Simulator.Initialize() waits this long for the server (s)
    reconnect_period_s: float = 0.5  # after a lost connection, retry this often (s)
    # The device's frame rate: stamp gaps of more than 1.5 periods count as dropped frames;
    # 0: only frames replaced before the loop took them count.
    frame_rate_hz: float = 0.0
    # PLUS's ImageToProbe (16 numbers, row-major, mm); empty: the image centred on the probe
    # face with pixel_spacing_mm.
    image_to_probe: list[float] = field(default_factory=list)
    pixel_spacing_mm: list[float] = field(default_factory=_sim_probe_spacing_mm)  # lat, axial
    image_shape: list[int] = field(default_factory=_sim_probe_shape)  # [rows, cols]

    def geometry(self) -> ImageGeometry:
        return configured_geometry(self, self.image_shape)

    def validate(self) -> None:
        check_host_port(self.host, self.port, "ultrasound")
        for name in ("image_device", "transform_device"):
            value = getattr(self, name)
            if len(value.encode()) > 20:
                raise DefinitionError(
                    f"ultrasound.{name} {value!r} is longer than OpenIGTLink's 20-byte device name"
                )
        if not self.image_device:
            raise DefinitionError("ultrasound.image_device is empty: name the IMAGE device")
        if self.time_stamps not in TIME_STAMPS:
            raise DefinitionError(
                f"ultrasound.time_stamps must be one of {list(TIME_STAMPS)}, "
                f"got {self.time_stamps!r}"
            )
        if not math.isfinite(self.device_time_offset_s):
            raise DefinitionError("ultrasound.device_time_offset_s must be a finite time (s)")
        if not (self.connect_timeout_s > 0 and self.reconnect_period_s > 0):
            raise DefinitionError(
                "ultrasound.connect_timeout_s and reconnect_period_s must be > 0 s"
            )
        if not self.frame_rate_hz >= 0:
            raise DefinitionError("ultrasound.frame_rate_hz must be >= 0 (0: unknown)")
        self.geometry()

    def add_to(self, builder, *, poll_period_s: float, robot_time=None) -> dict:
        """Add the :class:`IgtlImageReceiver` named ``us.igtl_receiver``; returns the station's
        image ports and the tracked pose's (``us.tracked_pose``, ``us.tracked_pose_time``),
        the device time and the disconnect counter."""
        receiver = builder.AddNamedSystem(
            "us.igtl_receiver", IgtlImageReceiver(self, poll_period_s=poll_period_s)
        )
        return {name: receiver.GetOutputPort(name) for name in IgtlImageReceiver.OUTPUTS}


# -- the wire ------------------------------------------------------------------------------------


class PeerClosed(ConnectionError):
    """The other end closed the connection."""


class ProtocolError(ConnectionError):
    """The byte stream is not OpenIGTLink (a header that cannot be one): drop the connection."""


def recv_exact(sock: socket.socket, n: int, stop: threading.Event) -> bytes | None:
    """``n`` bytes from ``sock`` (whose timeout bounds each wait); None when ``stop`` is set.

    Raises:
        PeerClosed: the peer closed the connection.
    """
    chunks, got = [], 0
    while got < n:
        if stop.is_set():
            return None
        try:
            chunk = sock.recv(min(n - got, 1 << 20))
        except TimeoutError:
            continue
        if not chunk:
            raise PeerClosed("the peer closed the connection")
        chunks.append(chunk)
        got += len(chunk)
    return b"".join(chunks)


@dataclass(frozen=True)
class WireMessage:
    """One OpenIGTLink message off the wire: header fields and the raw body."""

    version: int
    message_type: str
    device: str
    stamp_s: float
    body: bytes
    crc_ok: bool


def read_message(sock: socket.socket, stop: threading.Event) -> WireMessage | None:
    """The next whole message on ``sock`` (None when ``stop`` is set while waiting).

    Raises:
        PeerClosed: the peer closed the connection.
        ProtocolError: a header that no OpenIGTLink sender writes (version, size).
    """
    messages = pyigtl_messages()
    head = recv_exact(sock, _HEADER.size, stop)
    if head is None:
        return None
    version, mtype, device, seconds, frac, size, crc = _HEADER.unpack(head)
    if version not in (1, 2) or size > MAX_BODY_BYTES:
        raise ProtocolError(
            f"not an OpenIGTLink stream (header version {version}, body of {size} bytes)"
        )
    body = recv_exact(sock, size, stop) if size else b""
    if body is None:
        return None
    stamp = seconds + frac / 2.0**32  # OpenIGTLink: 32-bit seconds, 32-bit fraction
    return WireMessage(
        version=version,
        message_type=mtype.decode("ascii", "replace").rstrip(" \0"),
        device=device.decode("utf8", "replace").rstrip(" \0"),
        stamp_s=stamp,
        body=body,
        crc_ok=messages.CRC64(body) == crc,
    )


def unpack(wire: WireMessage):
    """pyigtl's message object of ``wire`` (ImageMessage, TransformMessage, StringMessage, ...);
    None for a type pyigtl does not know (PlusServer's STATUS keep-alives, for one)."""
    messages = pyigtl_messages()
    message = messages.MessageBase.create_message(wire.message_type)
    if message is None:
        return None
    message.unpack(
        {
            "header_version": wire.version,
            "message_type": wire.message_type,
            "device_name": wire.device,
            "timestamp": wire.stamp_s,
        },
        wire.body,
    )
    return message


_LPS_TO_RAS = np.diag([-1.0, -1.0, 1.0, 1.0])


def decode_image(message) -> tuple[np.ndarray, np.ndarray]:
    """The 8-bit grey frame (rows, cols) and its IJK-to-RAS matrix (mm) of a pyigtl
    ImageMessage of one slice (i = column, j = row, k = 0, as PLUS sends frames).

    Raises:
        RsvError: not one slice, not 8-bit, or colour other than RGB(A).
    """
    image = np.asarray(message.image)
    matrix = np.asarray(message.ijk_to_world_matrix, dtype=float)
    if image.ndim == 3 and image.shape[0] != 1 and image.shape[2] == 1:
        # pyigtl's packing of a 2-D array: rows along k, columns along j, i of size 1
        image = np.transpose(image, (2, 0, 1))
        matrix = matrix[:, [1, 2, 0, 3]]
    if image.ndim not in (3, 4) or image.shape[0] != 1:
        raise RsvError(
            f"IMAGE {message.device_name!r} is a volume of {image.shape[0]} slices, not a 2D "
            "frame: stream the B-mode frames"
        )
    frame = image[0]
    if frame.dtype != np.uint8:
        raise RsvError(
            f"IMAGE {message.device_name!r} has {frame.dtype} pixels: rsv_drake takes 8-bit "
            "B-mode frames (set the PLUS device's image type to BRIGHTNESS)"
        )
    if frame.ndim == 3:  # colour: (rows, cols, components)
        if frame.shape[2] not in (3, 4):
            raise RsvError(
                f"IMAGE {message.device_name!r} has {frame.shape[2]} components: send grey "
                "or RGB frames"
            )
        rgb = frame[..., :3].astype(np.float32)
        frame = np.rint(rgb @ np.array([0.299, 0.587, 0.114], np.float32)).astype(np.uint8)
    if message.world_coordinate_system == "lps":
        matrix = _LPS_TO_RAS @ matrix  # as Slicer shows it
    return np.array(frame, dtype=np.uint8), matrix  # a copy: the body's bytes are read-only


def rigid_from_mm(matrix_mm: np.ndarray) -> RigidTransform:
    """A 4x4 rigid matrix in millimetres (OpenIGTLink's TRANSFORM) as a RigidTransform (m).

    Raises:
        RsvError: not a rigid transform (non-orthonormal rotation, not finite).
    """
    m = np.asarray(matrix_mm, dtype=float)
    R = m[:3, :3]
    if not np.all(np.isfinite(m)) or np.abs(R.T @ R - np.eye(3)).max() > _RIGID_TOLERANCE:
        raise RsvError("TRANSFORM is not a rigid transform: check the tracker's calibration")
    if np.linalg.det(R) < 0:
        raise RsvError("TRANSFORM is a reflection: check the tracker's calibration")
    return RigidTransform(RotationMatrix.ProjectToRotationMatrix(R), m[:3, 3] * 1e-3)


def loop_time(
    stamp_s: float, *, offset_s: float, time_stamps: str, loop_now_s: float, host_now_s: float
) -> float:
    """The loop-clock time of a message stamp (see the module docstring; not yet clamped).

    Args:
        stamp_s: the message's time stamp (s).
        offset_s: ``device_time_offset_s``.
        time_stamps: ``host_clock`` or ``loop_clock``.
        loop_now_s: the diagram's time at the update that takes the message (s).
        host_now_s: the host clock (``time.time()``) read at that update (s).
    """
    device = stamp_s + offset_s
    if time_stamps == "loop_clock":
        return device
    return loop_now_s - (host_now_s - device)


# -- the receiving thread -----------------------------------------------------------------------


@dataclass(frozen=True)
class _Frame:
    seq: int  # arrival counter of this device's messages
    stamp_s: float
    image: np.ndarray  # (rows, cols) uint8, never changed after it is stored
    ijk_to_ras_mm: np.ndarray


@dataclass(frozen=True)
class _Pose:
    seq: int
    stamp_s: float
    X_RefP: RigidTransform


class IgtlClientLink:
    """The receiving socket and its thread: connects to ``host:port``, reconnects after a lost
    connection, keeps the latest frame of ``image_device`` and pose of ``transform_device``.

    Thread-safe: :meth:`latest_frame` and :meth:`latest_pose` take a lock for a reference copy
    only. Counters (read any time): ``connects``, ``disconnects``, ``bad_messages``,
    ``frames_in``, ``poses_in``; ``error`` holds the last message that could not be used, as an
    RsvError the loop raises (a frame of the wrong kind), or None.
    """

    def __init__(
        self,
        host: str,
        port: int,
        *,
        image_device: str,
        transform_device: str = "",
        reconnect_period_s: float = 0.5,
    ):
        self.host, self.port = host, int(port)
        self._image_device, self._transform_device = image_device, transform_device
        self._reconnect = float(reconnect_period_s)
        self._lock = threading.Lock()
        self._frame: _Frame | None = None
        self._pose: _Pose | None = None
        self._frame_seq = itertools.count()
        self._pose_seq = itertools.count()
        self._stop = threading.Event()
        self._connected = threading.Event()
        self._thread: threading.Thread | None = None
        self._sock: socket.socket | None = None
        self.connects = self.disconnects = self.bad_messages = 0
        self.frames_in = self.poses_in = self.invalid_poses = 0
        self.error: RsvError | None = None

    @property
    def started(self) -> bool:
        return self._thread is not None

    @property
    def connected(self) -> bool:
        return self._connected.is_set()

    def start(self) -> None:
        if self._thread is not None:
            return
        self._stop.clear()
        self._thread = threading.Thread(
            target=self._run, name=f"rsv-igtl-receiver-{self.host}:{self.port}", daemon=True
        )
        self._thread.start()

    def wait_connected(self, timeout_s: float) -> bool:
        return self._connected.wait(timeout_s)

    def latest_frame(self) -> _Frame | None:
        with self._lock:
            return self._frame

    def latest_pose(self) -> _Pose | None:
        with self._lock:
            return self._pose

    def close(self, timeout_s: float = 2.0) -> None:
        """Stop the thread and close the socket (idempotent)."""
        self._stop.set()
        sock = self._sock
        if sock is not None:
            try:
                sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                sock = socket.create_connection((self.host, self.port), timeout=1.0)
            except OSError:
                self._stop.wait(self._reconnect)
                continue
            sock.settimeout(0.1)  # each wait is short, so that close() is prompt
            self._sock = sock
            self.connects += 1
            self._connected.set()
            try:
                self._receive(sock)
            except (PeerClosed, ProtocolError, OSError) as exc:
                if not self._stop.is_set():
                    self.disconnects += 1
                    logger.warning(
                        "OpenIGTLink server %s:%d: %s; reconnecting every %.1f s",
                        self.host,
                        self.port,
                        exc,
                        self._reconnect,
                    )
            finally:
                self._connected.clear()
                self._sock = None
                sock.close()
            self._stop.wait(self._reconnect)

    def _receive(self, sock: socket.socket) -> None:
        wanted = {self._image_device: "IMAGE"}
        if self._transform_device:
            wanted[self._transform_device] = "TRANSFORM"
        crc_warned = False
        while not self._stop.is_set():
            wire = read_message(sock, self._stop)
            if wire is None:
                return
            if wanted.get(wire.device) != wire.message_type:
                continue  # other devices, STATUS keep-alives, ...
            if not wire.crc_ok:
                self.bad_messages += 1
                if not crc_warned:
                    crc_warned = True
                    logger.warning(
                        "OpenIGTLink %s %s from %s:%d fails its CRC check: dropped (and counted)",
                        wire.message_type,
                        wire.device,
                        self.host,
                        self.port,
                    )
                continue
            try:
                message = unpack(wire)
                if wire.message_type == "IMAGE":
                    self._take_image(message)
                else:
                    self._take_transform(message)
            except RsvError as exc:
                self.bad_messages += 1
                self.error = exc
            except (ValueError, struct.error, KeyError, NotImplementedError) as exc:
                self.bad_messages += 1
                logger.warning(
                    "OpenIGTLink %s %s unreadable: %s", wire.message_type, wire.device, exc
                )

    def _take_image(self, message) -> None:
        image, matrix = decode_image(message)
        frame = _Frame(next(self._frame_seq), float(message.timestamp), image, matrix)
        with self._lock:
            self._frame = frame
        self.frames_in += 1

    def _take_transform(self, message) -> None:
        status = message.metadata.get("TransformStatus", "OK")
        if status != "OK":  # PLUS marks a tracker's lost sight so
            self.invalid_poses += 1
            return
        pose = _Pose(next(self._pose_seq), float(message.timestamp), rigid_from_mm(message.matrix))
        with self._lock:
            self._pose = pose
        self.poses_in += 1


# -- the system ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Received(SharedOnCopy):
    """What the loop has taken from the link (immutable: each update stores a new one)."""

    image: np.ndarray = field(default_factory=lambda: np.zeros((1, 1), np.uint8))
    time: float = -1.0
    device_time: float = -1.0
    seq: int = -1
    frames: int = 0
    dropped: int = 0
    pose: RigidTransform = field(default_factory=RigidTransform)
    pose_time: float = -1.0
    pose_device_time: float = -1.0
    pose_seq: int = -1
    poses: int = 0
    disconnects: int = 0


class IgtlImageReceiver(LeafSystem):
    """``us.image`` and the tracked probe pose from an OpenIGTLink server (see the module
    docstring).

    .. pydrake_system::

        name: IgtlImageReceiver
        output_ports:
        - us.image
        - us.image_time
        - us.image_device_time
        - us.frames_received
        - us.dropped_frames
        - us.tracked_pose
        - us.tracked_pose_time
        - us.link_disconnects

    Every ``poll_period_s`` the update takes the link's latest frame and pose if they are new.
    ``us.image`` is a numpy uint8 (rows, cols) array (1 x 1 black before the first frame);
    ``us.image_time`` its time on the loop's clock (s; -1 before the first frame);
    ``us.image_device_time`` its stamp (s); ``us.tracked_pose`` X_RefP (RigidTransform, m;
    identity before the first pose) and ``us.tracked_pose_time`` its loop time (s; -1 before);
    the counters are 1-vectors.

    A frame of another size than ``config.image_shape`` (the calibration would not fit it), or
    of a kind rsv_drake cannot take (16-bit, a volume), raises RsvError from the update.

    Args:
        config: the :class:`IgtlImages` source.
        poll_period_s: update period (s); at most half the frame period.
    """

    OUTPUTS = (
        "us.image",
        "us.image_time",
        "us.image_device_time",
        "us.frames_received",
        "us.dropped_frames",
        "us.tracked_pose",
        "us.tracked_pose_time",
        "us.link_disconnects",
    )

    def __init__(self, config: IgtlImages, *, poll_period_s: float = 0.005):
        super().__init__()
        config.validate()
        self._config = config
        self._shape = tuple(int(v) for v in config.image_shape)
        self._link = IgtlClientLink(
            config.host,
            config.port,
            image_device=config.image_device,
            transform_device=config.transform_device,
            reconnect_period_s=config.reconnect_period_s,
        )
        weakref.finalize(self, self._link.close, 0.0)
        self._state = self.DeclareAbstractState(AbstractValue.Make(_Received()))
        self.DeclareInitializationUnrestrictedUpdateEvent(self._initialize)
        self.DeclarePeriodicUnrestrictedUpdateEvent(poll_period_s, 0.0, self._poll)
        ticket = {self.abstract_state_ticket(self._state)}
        empty = np.zeros((1, 1), np.uint8)
        self.DeclareAbstractOutputPort(
            "us.image",
            lambda: AbstractValue.Make(empty),
            lambda c, out: out.set_value(self._get(c).image),
            prerequisites_of_calc=ticket,
        )
        self.DeclareAbstractOutputPort(
            "us.tracked_pose",
            lambda: AbstractValue.Make(RigidTransform()),
            lambda c, out: out.set_value(self._get(c).pose),
            prerequisites_of_calc=ticket,
        )
        for name, key in (
            ("us.image_time", "time"),
            ("us.image_device_time", "device_time"),
            ("us.frames_received", "frames"),
            ("us.dropped_frames", "dropped"),
            ("us.tracked_pose_time", "pose_time"),
            ("us.link_disconnects", "disconnects"),
        ):
            self.DeclareVectorOutputPort(
                name,
                1,
                lambda c, out, key=key: out.SetAtIndex(0, float(getattr(self._get(c), key))),
                prerequisites_of_calc=ticket,
            )

    @property
    def link(self) -> IgtlClientLink:
        """The receiving socket and thread (shared by every Context of this system)."""
        return self._link

    def close(self) -> None:
        """Stop the receiving thread and close its socket."""
        self._link.close()

    def _get(self, context) -> _Received:
        return context.get_abstract_state(self._state).get_value()

    def _initialize(self, context, state) -> EventStatus:
        c = self._config
        self._link.start()
        if not self._link.wait_connected(c.connect_timeout_s):
            self._link.close()
            raise RsvError(
                f"no OpenIGTLink server at {c.host}:{c.port} within {c.connect_timeout_s:g} s: "
                "start PlusServer (or rsv robot-sim --igtl) or fix ultrasound.host / .port"
            )
        state.get_mutable_abstract_state(self._state).set_value(_Received())
        return EventStatus.Succeeded()

    def _poll(self, context, state) -> EventStatus:
        link = self._link
        if link.error is not None:
            error, link.error = link.error, None
            raise error
        s = self._get(context)
        frame, pose = link.latest_frame(), link.latest_pose()
        new_frame = frame is not None and frame.seq != s.seq
        new_pose = pose is not None and pose.seq != s.pose_seq
        if not (new_frame or new_pose or link.disconnects != s.disconnects):
            return EventStatus.DidNothing()
        c = self._config
        t_loop, t_host = context.get_time(), time.time()
        updates = {"disconnects": link.disconnects}

        def on_loop_clock(stamp: float, previous: float) -> float:
            t = loop_time(
                stamp,
                offset_s=c.device_time_offset_s,
                time_stamps=c.time_stamps,
                loop_now_s=t_loop,
                host_now_s=t_host,
            )
            return max(min(t, t_loop), float(np.nextafter(previous, np.inf)))

        if new_frame:
            if frame.image.shape != self._shape:
                rows, cols = frame.image.shape
                raise RsvError(
                    f"IMAGE {c.image_device!r} frames are {rows} x {cols} pixels but "
                    f"ultrasound.image_shape is {list(self._shape)}: set image_shape (and the "
                    "calibration) to the frames the server sends"
                )
            dropped = s.dropped
            if s.seq >= 0:
                replaced = frame.seq - s.seq - 1
                missing = 0
                if c.frame_rate_hz > 0:
                    gap = (frame.stamp_s - s.device_time) * c.frame_rate_hz
                    missing = int(round(gap)) - 1 if gap > 1.5 else 0
                dropped += max(replaced, missing)
            updates.update(
                image=frame.image,
                time=on_loop_clock(frame.stamp_s, s.time),
                device_time=frame.stamp_s,
                seq=frame.seq,
                frames=s.frames + 1,
                dropped=dropped,
            )
        if new_pose:
            updates.update(
                pose=pose.X_RefP,
                pose_time=on_loop_clock(pose.stamp_s, s.pose_time),
                pose_device_time=pose.stamp_s,
                pose_seq=pose.seq,
                poses=s.poses + 1,
            )
        state.get_mutable_abstract_state(self._state).set_value(replace(s, **updates))
        return EventStatus.Succeeded()
