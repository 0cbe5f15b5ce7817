"""The live scan over OpenIGTLink, for 3D Slicer (SlicerIGT's OpenIGTLinkIF) or any client.

:class:`IgtlPublisher` serves, for every new frame and stamped with the frame's time, what
PlusServer sends for a tracked ultrasound frame plus what only the robot knows:

- ``IMAGE`` ``image_device`` (``Image_Reference``): the B-mode frame (i = column, j = row, one
  slice, 8-bit) with its image-to-reference matrix, as PLUS embeds it: the probe pose in the
  phantom frame N (the reference) composed with the Image-to-Probe calibration,
  ``ImageToReference = X_NP (mm) @ ImageToProbe``; Slicer places the slice there in 3D;
- ``TRANSFORM`` ``transform_device`` (``ProbeToReference``): X_NP (mm), with PLUS's
  ``TransformStatus: OK`` metadata;
- ``IMAGE`` ``mask_device`` (``Mask_Reference``): the segmenter's thyroid mask (0 / 1, same size
  and matrix), when its input is connected and the mask has the frame's size;
- ``STRING`` ``force_device`` (``ContactForce``): the contact force along the probe axis in
  newtons as text (``"4.987"``), when its input is connected. A scalar has no OpenIGTLink type
  that Slicer shows as a number: TRANSFORM and POSITION are poses in millimetres, which Slicer
  would draw as a point in space, and OpenIGTLinkIF has no SENSOR converter. PlusServer itself
  sends a tracked frame's scalar fields as STRING messages, which OpenIGTLinkIF turns into a
  Text node (shown in the Data module, readable by any module or script).

The probe pose of a frame is the one at the frame's time, interpolated between the pose samples
that the publisher takes at ``pose_period_s`` from ``probe.pose`` (X_WP) as the Recorder does,
so the matrix places the frame where the recording and the compounding place it.

**Time stamps.** ``time_stamps: host_clock`` (the default) stamps messages, as PlusServer does,
with the host's UTC time of the frame: ``time.time() - (t_loop - image_time)``;
``loop_clock`` stamps them with the frame's time on the diagram's clock (a client stepped with
this diagram, the tests).

**Server.** :class:`IgtlServer` listens on ``host:port`` (127.0.0.1 by default: this computer
only) in a thread started by ``Simulator.Initialize()`` (which waits up to ``wait_for_client_s``
for a first client); any number of clients connect and leave at any time. Each client has its
own sending thread and a queue of at most ``max_queued_frames`` frames: a client that cannot
keep up loses the oldest frames (counted), one that stops reading for ``send_timeout_s`` or
closes its end is disconnected (counted); the diagram's loop only appends to the queues and never
waits for the network. Each frame's messages are packed once, in a sending thread. Incoming
messages (Slicer's queries) are read and ignored. :meth:`IgtlPublisher.close` stops it.
"""

from __future__ import annotations

import collections
import errno
import logging
import math
import select
import socket
import threading
import time
import weakref
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import EventStatus, LeafSystem

from rsv_drake.errors import DefinitionError, RsvError
from rsv_drake.hardware.igtl_images import (
    PLUS_IMAGE_DEVICE,
    PROBE_TRANSFORM_DEVICE,
    TIME_STAMPS,
    check_host_port,
    pyigtl_messages,
)
from rsv_drake.state_values import SharedOnCopy

logger = logging.getLogger(__name__)

DEFAULT_PUBLISHER_PORT = 18945  # PlusServer's 18944 + 1: both can run on one computer


@dataclass
class IgtlPublisherConfig:
    """The scenario's ``igtl``: an OpenIGTLink server that streams the live scan (see the
    module docstring); null: none."""

    # The interface to listen on: 127.0.0.1 accepts clients on this computer only.
    host: str = "127.0.0.1"
    port: int = DEFAULT_PUBLISHER_PORT  # 0: any free port (IgtlPublisher.port says which)
    image_device: str = PLUS_IMAGE_DEVICE  # the B-mode frame with its ImageToReference
    transform_device: str = PROBE_TRANSFORM_DEVICE  # the probe pose X_NP; "": not sent
    mask_device: str = "Mask_Reference"  # the thyroid mask; "": not sent
    force_device: str = "ContactForce"  # the contact force (N) as text; "": not sent
    # host_clock: the host's UTC time of each frame, as PlusServer stamps; loop_clock: the
    # frame's time on the diagram's clock.
    time_stamps: str = "host_clock"
    # Simulator.Initialize() waits this long for a first client (s); 0: start at once.
    wait_for_client_s: float = 0.0
    max_queued_frames: int = 30  # per client; a slower client loses the oldest frames
    send_timeout_s: float = 5.0  # a client that takes nothing for this long is disconnected

    def validate(self) -> None:
        check_host_port(self.host, self.port, "igtl", allow_zero=True)
        for name in ("image_device", "transform_device", "mask_device", "force_device"):
            if len(getattr(self, name).encode()) > 20:
                raise DefinitionError(
                    f"igtl.{name} {getattr(self, name)!r} is longer than OpenIGTLink's 20-byte "
                    "device name"
                )
        if not self.image_device:
            raise DefinitionError("igtl.image_device is empty: name the IMAGE device")
        if self.time_stamps not in TIME_STAMPS:
            raise DefinitionError(
                f"igtl.time_stamps must be one of {list(TIME_STAMPS)}, got {self.time_stamps!r}"
            )
        if not (math.isfinite(self.wait_for_client_s) and self.wait_for_client_s >= 0):
            raise DefinitionError("igtl.wait_for_client_s must be >= 0 s")
        if not (isinstance(self.max_queued_frames, int) and self.max_queued_frames >= 1):
            raise DefinitionError("igtl.max_queued_frames must be a whole number >= 1")
        if not self.send_timeout_s > 0:
            raise DefinitionError("igtl.send_timeout_s must be > 0 s")


# -- messages -----------------------------------------------------------------------------------


def image_message(image: np.ndarray, ijk_to_ras_mm: np.ndarray, *, device: str, stamp_s: float):
    """A pyigtl IMAGE message of one 8-bit frame (rows, cols) as PLUS sends it: i = column,
    j = row, k = the one slice; header version 2 (PlusServer's)."""
    messages = pyigtl_messages()
    frame = np.ascontiguousarray(image, dtype=np.uint8)[np.newaxis]  # (k, j, i)
    message = messages.ImageMessage(
        frame,
        ijk_to_world_matrix=ijk_to_ras_mm,
        world_coordinate_system="ras",  # Slicer takes the matrix as is
        timestamp=stamp_s,
        device_name=device,
    )
    message.header_version = 2
    return message


def transform_message(matrix_mm: np.ndarray, *, device: str, stamp_s: float):
    """A pyigtl TRANSFORM message (4x4, mm) with PLUS's ``TransformStatus: OK`` metadata."""
    messages = pyigtl_messages()
    message = messages.TransformMessage(matrix_mm, timestamp=stamp_s, device_name=device)
    message.header_version = 2
    message.metadata = {"TransformStatus": "OK"}
    return message


def string_message(text: str, *, device: str, stamp_s: float):
    """A pyigtl STRING message."""
    messages = pyigtl_messages()
    message = messages.StringMessage(text, timestamp=stamp_s, device_name=device)
    message.header_version = 2
    return message


class _Bundle:
    """The messages of one frame, packed once (by the first sending thread that needs them)."""

    __slots__ = ("_messages", "_packed", "_lock")

    def __init__(self, messages: list):
        self._messages = messages
        self._packed: bytes | None = None
        self._lock = threading.Lock()

    def packed(self) -> bytes:
        with self._lock:
            if self._packed is None:
                self._packed = b"".join(m.pack() for m in self._messages)
                self._messages = None
            return self._packed


# -- the server ---------------------------------------------------------------------------------


class _Client:
    def __init__(self, sock: socket.socket, address, max_frames: int):
        self.sock, self.address = sock, address
        self.queue: collections.deque[_Bundle] = collections.deque()
        self.max_frames = max_frames
        self.ready = threading.Condition()
        self.sending = False  # a frame popped from the queue is being sent
        self.thread: threading.Thread | None = None


class IgtlServer:
    """An OpenIGTLink server for many clients (see the module docstring): ``submit`` a frame's
    messages and each connected client gets them in its own thread.

    Counters (read any time): ``clients_total``, ``disconnects``, ``frames_submitted``,
    ``frames_sent`` (summed over clients), ``frames_dropped`` (a slow client's queue overflowed).
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = DEFAULT_PUBLISHER_PORT,
        *,
        max_queued_frames: int = 30,
        send_timeout_s: float = 5.0,
    ):
        self.host, self._requested_port = host, int(port)
        self._max_frames = int(max_queued_frames)
        self._send_timeout = float(send_timeout_s)
        self._lock = threading.Lock()
        self._clients: list[_Client] = []
        self._listener: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._accepting = False
        self._client_joined = threading.Condition()
        self.clients_total = self.disconnects = 0
        self.frames_submitted = self.frames_sent = self.frames_dropped = 0

    @property
    def started(self) -> bool:
        return self._listener is not None

    @property
    def port(self) -> int:
        """The port listened on (the requested one, or the free port chosen for 0)."""
        if self._listener is None:
            return self._requested_port
        return self._listener.getsockname()[1]

    @property
    def clients(self) -> int:
        with self._lock:
            return len(self._clients)

    def start(self) -> None:
        """Listen (idempotent).

        Raises:
            RsvError: the port is taken or the address is not this computer's.
        """
        if self._listener is not None:
            return
        listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            listener.bind((self.host, self._requested_port))
        except OSError as exc:
            listener.close()
            why = "in use" if exc.errno == errno.EADDRINUSE else exc.strerror
            raise RsvError(
                f"cannot serve OpenIGTLink on {self.host}:{self._requested_port} ({why}): "
                "choose another port (--igtl-port, igtl.port) or stop the program holding it"
            ) from None
        listener.listen(8)
        listener.settimeout(0.1)
        self._stop.clear()
        self._accepting = True
        self._listener = listener
        self._thread = threading.Thread(
            target=self._accept, name=f"rsv-igtl-server-{self.port}", daemon=True
        )
        self._thread.start()

    def wait_for_client(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` for a connected client; whether one is."""
        deadline = time.monotonic() + timeout_s
        with self._client_joined:
            while self.clients == 0:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._client_joined.wait(left)
        return True

    def submit(self, messages: list) -> None:
        """Queue one frame's pyigtl messages to every connected client (never blocks)."""
        with self._lock:
            self.frames_submitted += 1
            clients = list(self._clients)
        if not clients:
            return
        bundle = _Bundle(messages)
        for client in clients:
            with client.ready:
                if len(client.queue) >= client.max_frames:
                    client.queue.popleft()
                    self._count("frames_dropped")
                client.queue.append(bundle)
                client.ready.notify()

    def close(self, timeout_s: float = 2.0) -> None:
        """Stop listening, send what is queued (for up to ``timeout_s``), disconnect every
        client and join the threads (idempotent)."""
        self._accepting = False
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None
        if self._listener is not None:
            self._listener.close()
            self._listener = None
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and self._queued():
            time.sleep(0.005)
        self._stop.set()
        with self._lock:
            clients = list(self._clients)
        for client in clients:
            try:
                client.sock.shutdown(socket.SHUT_RDWR)  # ends a send in progress
            except OSError:
                pass
            with client.ready:
                client.ready.notify()
            if client.thread is not None:
                client.thread.join(timeout_s)

    def _queued(self) -> bool:
        """Whether a connected client has frames not yet sent (or one in the sending)."""
        with self._lock:
            return any(c.queue or c.sending for c in self._clients)

    def _count(self, name: str, n: int = 1) -> None:
        with self._lock:
            setattr(self, name, getattr(self, name) + n)

    def _accept(self) -> None:
        while self._accepting:
            try:
                sock, address = self._listener.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            sock.settimeout(self._send_timeout)
            client = _Client(sock, address, self._max_frames)
            client.thread = threading.Thread(
                target=self._serve,
                args=(client,),
                name=f"rsv-igtl-client-{address[0]}:{address[1]}",
                daemon=True,
            )
            with self._lock:
                self._clients.append(client)
                self.clients_total += 1
            client.thread.start()
            with self._client_joined:
                self._client_joined.notify_all()
            logger.info("OpenIGTLink client %s:%d connected", *address[:2])

    def _serve(self, client: _Client) -> None:
        sock = client.sock
        try:
            while not self._stop.is_set():
                with client.ready:
                    if not client.queue:
                        client.ready.wait(0.05)
                    bundle = client.queue.popleft() if client.queue else None
                    client.sending = bundle is not None
                readable, _, _ = select.select([sock], [], [], 0)
                if readable and not sock.recv(65536):
                    raise ConnectionResetError("the client closed the connection")
                if bundle is not None:
                    sock.sendall(bundle.packed())
                    client.sending = False
                    self._count("frames_sent")
        except OSError as exc:  # closed, reset, or no progress for send_timeout_s
            if not self._stop.is_set():
                self._count("disconnects")
                logger.info("OpenIGTLink client %s:%d left: %s", *client.address[:2], exc)
        finally:
            with self._lock:
                if client in self._clients:
                    self._clients.remove(client)
            sock.close()


# -- the system ---------------------------------------------------------------------------------


class _Stream(SharedOnCopy):
    """A Context's stream in progress: the recent pose samples and what was sent. Changed by
    the publish handlers (as a sink's record of what it wrote), shared by Drake's copies."""

    __slots__ = ("times", "poses", "count", "last_image_time", "frames")

    HISTORY = 512  # pose samples kept: 2.5 s at 200 Hz, more than any frame's latency

    def __init__(self):
        self.times = np.full(self.HISTORY, -np.inf)
        self.poses = np.tile(np.eye(4), (self.HISTORY, 1, 1))
        self.count = 0
        self.last_image_time = -np.inf
        self.frames = 0

    def add_pose(self, t: float, X: np.ndarray) -> None:
        i = self.count % self.HISTORY
        if self.count and t <= self.times[(self.count - 1) % self.HISTORY]:
            return  # a forced publish at the time of a periodic one
        self.times[i], self.poses[i] = t, X
        self.count += 1

    def pose_at(self, t: float) -> np.ndarray | None:
        """X_WP at ``t`` between the samples around it (the nearest end outside them)."""
        from rsv_drake.reconstruction.interpolation import interpolate_pose

        n = min(self.count, self.HISTORY)
        if n == 0:
            return None
        order = [(self.count - n + k) % self.HISTORY for k in range(n)]
        times = self.times[order]
        if t <= times[0]:
            return self.poses[order[0]].copy()
        if t >= times[-1]:
            return self.poses[order[-1]].copy()
        k = int(np.searchsorted(times, t, side="right")) - 1
        a, b = order[k], order[k + 1]
        return interpolate_pose(self.times[a], self.poses[a], self.times[b], self.poses[b], t)


class IgtlPublisher(LeafSystem):
    """Streams each new frame, its pose, mask and the contact force over OpenIGTLink (see the
    module docstring).

    .. pydrake_system::

        name: IgtlPublisher
        input_ports:
        - us.image
        - us.image_time
        - probe.pose
        - thyroid_mask (optional)
        - probe.contact_force (optional)

    ``us.image`` and ``thyroid_mask`` are numpy uint8 (rows, cols) arrays; ``us.image_time``
    (s) and ``probe.contact_force`` (N, along the probe axis) 1-vectors; ``probe.pose`` a
    RigidTransform X_WP. Poses are sampled by a periodic publish event (``pose_period_s``,
    offset 0) and a forced one, frames polled by a periodic publish event (``frame_period_s``,
    ``frame_offset_s``): a frame is sent when its time is newer than the last one sent (a
    negative time, the stations' mark of no frame yet, is never sent).

    Args:
        config: server and device names (:class:`IgtlPublisherConfig`).
        image_to_probe_mm: (4, 4) Image-to-Probe calibration, pixel (u, v, 0, 1) -> P (mm).
        X_WN: the phantom frame N (the reference) in the world.
        frame_period_s, frame_offset_s: the frame polling (the Recorder's, in a scan).
        pose_period_s: the pose sampling period (s).
    """

    def __init__(
        self,
        config: IgtlPublisherConfig,
        *,
        image_to_probe_mm: np.ndarray,
        X_WN: RigidTransform,
        frame_period_s: float,
        frame_offset_s: float,
        pose_period_s: float,
    ):
        super().__init__()
        config.validate()
        self._config = config
        self._calib = np.array(image_to_probe_mm, dtype=float)
        if self._calib.shape != (4, 4):
            raise RsvError("IgtlPublisher image_to_probe_mm must be a 4x4 matrix (mm)")
        self._X_NW_mm = X_WN.inverse().GetAsMatrix4()
        self._X_NW_mm[:3, 3] *= 1e3
        self._server = IgtlServer(
            config.host,
            config.port,
            max_queued_frames=config.max_queued_frames,
            send_timeout_s=config.send_timeout_s,
        )
        weakref.finalize(self, self._server.close, 0.0)
        empty = np.zeros((1, 1), np.uint8)
        self._image = self.DeclareAbstractInputPort("us.image", AbstractValue.Make(empty))
        self._image_time = self.DeclareVectorInputPort("us.image_time", 1)
        self._pose = self.DeclareAbstractInputPort(
            "probe.pose", AbstractValue.Make(RigidTransform())
        )
        self._mask = self.DeclareAbstractInputPort("thyroid_mask", AbstractValue.Make(empty))
        self._force = self.DeclareVectorInputPort("probe.contact_force", 1)
        self._stream = self.DeclareAbstractState(AbstractValue.Make(_Stream()))
        self.DeclareInitializationUnrestrictedUpdateEvent(self._initialize)
        self.DeclarePeriodicPublishEvent(pose_period_s, 0.0, self._take_pose)
        self.DeclareForcedPublishEvent(self._take_pose)
        self.DeclarePeriodicPublishEvent(frame_period_s, frame_offset_s, self._send_frame)

    @property
    def server(self) -> IgtlServer:
        """The server (its threads and sockets are shared by every Context of this system)."""
        return self._server

    @property
    def port(self) -> int:
        return self._server.port

    def close(self) -> None:
        """Stop the server: disconnect the clients, close the socket, join the threads."""
        self._server.close()

    def frames_published(self, context) -> int:
        """Frames this Context's stream has handed to the server."""
        self.ValidateContext(context)
        return context.get_abstract_state(self._stream).get_value().frames

    def _initialize(self, context, state) -> EventStatus:
        c = self._config
        self._server.start()
        if c.wait_for_client_s > 0 and not self._server.wait_for_client(c.wait_for_client_s):
            logger.warning(
                "no OpenIGTLink client on %s:%d after %.1f s; streaming anyway",
                c.host,
                self._server.port,
                c.wait_for_client_s,
            )
        state.get_mutable_abstract_state(self._stream).set_value(_Stream())
        return EventStatus.Succeeded()

    def _get(self, context) -> _Stream:
        return context.get_abstract_state(self._stream).get_value()

    def _take_pose(self, context) -> EventStatus:
        self._get(context).add_pose(context.get_time(), self._pose.Eval(context).GetAsMatrix4())
        return EventStatus.Succeeded()

    def _send_frame(self, context) -> EventStatus:
        stream = self._get(context)
        t_image = float(self._image_time.Eval(context)[0])
        if not (t_image >= 0.0 and t_image > stream.last_image_time):  # -1: no frame yet
            return EventStatus.DidNothing()
        image = self._image.Eval(context)
        X_WP = stream.pose_at(t_image)
        if image.size <= 1 or X_WP is None:
            return EventStatus.DidNothing()
        c = self._config
        stamp = t_image
        if c.time_stamps == "host_clock":
            stamp = time.time() - (context.get_time() - t_image)
        X_NP = self._X_NW_mm @ _mm(X_WP)
        image_to_reference = X_NP @ self._calib
        messages = [image_message(image, image_to_reference, device=c.image_device, stamp_s=stamp)]
        if c.transform_device:
            messages.append(transform_message(X_NP, device=c.transform_device, stamp_s=stamp))
        if c.mask_device and self._mask.HasValue(context):
            mask = self._mask.Eval(context)
            if mask.shape == image.shape:
                messages.append(
                    image_message(
                        np.asarray(mask, np.uint8),
                        image_to_reference,
                        device=c.mask_device,
                        stamp_s=stamp,
                    )
                )
        if c.force_device and self._force.HasValue(context):
            force = float(self._force.Eval(context)[0])
            messages.append(string_message(f"{force:.3f}", device=c.force_device, stamp_s=stamp))
        self._server.submit(messages)
        stream.last_image_time = t_image
        stream.frames += 1
        return EventStatus.Succeeded()


def _mm(X: np.ndarray) -> np.ndarray:
    out = np.array(X, dtype=float)
    out[:3, 3] *= 1e3
    return out


def AddIgtlPublisher(  # noqa: N802 - Drake's naming for functions that add systems
    builder,
    config: IgtlPublisherConfig,
    *,
    image,
    image_time,
    pose,
    image_to_probe_mm: np.ndarray,
    X_WN: RigidTransform,
    frame_period_s: float,
    frame_offset_s: float,
    pose_period_s: float,
    mask=None,
    force=None,
) -> IgtlPublisher:
    """Add an :class:`IgtlPublisher` named ``igtl_publisher`` to ``builder`` and connect it to
    the given output ports (``mask`` and ``force`` optional). Close it after the run
    (:meth:`IgtlPublisher.close`)."""
    pub = builder.AddNamedSystem(
        "igtl_publisher",
        IgtlPublisher(
            config,
            image_to_probe_mm=image_to_probe_mm,
            X_WN=X_WN,
            frame_period_s=frame_period_s,
            frame_offset_s=frame_offset_s,
            pose_period_s=pose_period_s,
        ),
    )
    for name, port in (("us.image", image), ("us.image_time", image_time), ("probe.pose", pose)):
        builder.Connect(port, pub.GetInputPort(name))
    if mask is not None:
        builder.Connect(mask, pub.GetInputPort("thyroid_mask"))
    if force is not None:
        builder.Connect(force, pub.GetInputPort("probe.contact_force"))
    return pub
