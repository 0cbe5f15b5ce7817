"""OpenIGTLink test helpers: a free loopback port, pyigtl's server as a PlusServer stand-in (its
signal handlers restored at once), a pyigtl client that keeps every message, a synthetic
tracked sweep, and the threads our links leave."""

from __future__ import annotations

import contextlib
import signal
import socket
import threading
import time

import numpy as np

LOOPBACK = "127.0.0.1"


def free_port() -> int:
    """A TCP port free on the loopback interface now."""
    with socket.socket() as s:
        s.bind((LOOPBACK, 0))
        return s.getsockname()[1]


def signal_handlers() -> dict:
    return {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}


@contextlib.contextmanager
def pyigtl_server(port: int):
    """pyigtl's OpenIGTLinkServer on 127.0.0.1:``port``. Its constructor installs SIGINT and
    SIGTERM handlers and never restores them; they are restored here at once."""
    import pyigtl

    before = signal_handlers()
    server = pyigtl.OpenIGTLinkServer(port=port, local_server=True)
    for sig, handler in before.items():
        signal.signal(sig, handler)
    try:
        yield server
    finally:
        server.stop()


def wait_until(predicate, timeout_s: float = 5.0, step_s: float = 0.005) -> bool:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(step_s)
    return True


class _Everything(dict):
    """pyigtl's client keeps the latest message per device in a dict: this one also logs all."""

    def __init__(self):
        super().__init__()
        self.log: list = []

    def __setitem__(self, key, value):
        self.log.append(value)
        super().__setitem__(key, value)


@contextlib.contextmanager
def pyigtl_client(port: int):
    """A pyigtl OpenIGTLinkClient of 127.0.0.1:``port`` that keeps every message it receives
    (``client.incoming_messages.log``), stopped at exit."""
    import pyigtl

    client = pyigtl.OpenIGTLinkClient(host=LOOPBACK, port=port, start_now=False)
    client.incoming_messages = _Everything()
    client.start()
    try:
        yield client
    finally:
        client.stop()


def messages_of(client, device: str) -> list:
    with client.lock_incoming_messages:
        return [m for m in client.incoming_messages.log if m.device_name == device]


def synthetic_sweep(n_frames: int, shape=(40, 30), spacing_mm=(0.2, 0.1), seed: int = 0):
    """A tracked freehand sweep with known geometry (rsv_drake.reconstruction.synthetic): 8-bit
    frames through an ellipsoid, their ImageToReference and the probe's ProbeToReference for
    the centred Image-to-Probe calibration of ``spacing_mm``.

    Returns:
        images (N, rows, cols) uint8, image_to_reference (N, 4, 4) mm, probe_to_reference
        (N, 4, 4) mm, image_to_probe (4, 4) mm.
    """
    from rsv_drake.imaging.calibration import centred_image_to_probe_mm
    from rsv_drake.reconstruction.synthetic import ellipsoid_fn, linear_sweep, slice_labels

    rows, cols = shape
    du, dv = spacing_mm
    image_to_reference = linear_sweep(
        n_frames, 0.5, (du, dv), start_mm=(-5.0, -3.0, 2.0), wobble_deg=8.0, width_px=cols
    )
    labels = slice_labels(
        ellipsoid_fn((0.0, 0.0, 4.0), (6.0, 3.0, 2.0)), image_to_reference, rows, cols
    )
    rng = np.random.default_rng(seed)
    images = np.clip(40 + 150 * labels + rng.integers(0, 40, labels.shape), 0, 255).astype(np.uint8)
    image_to_probe = centred_image_to_probe_mm(spacing_mm, cols * du)
    probe_to_reference = image_to_reference @ np.linalg.inv(image_to_probe)
    return images, image_to_reference, probe_to_reference, image_to_probe


def our_threads() -> list[str]:
    """Names of the live threads that rsv_drake's OpenIGTLink links started."""
    return [t.name for t in threading.enumerate() if t.name.startswith("rsv-igtl")]
