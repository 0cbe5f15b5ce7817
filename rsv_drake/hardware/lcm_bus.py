"""LCM buses and channel names shared by the hardware station and ``rsv robot-sim``.

Everything we ship defaults to ``?ttl=0`` (multicast never leaves the host; DESIGN.md networking
rule). ``memq://`` URLs are in-process queues. One :class:`DrakeLcm` per URL is shared through
:func:`get_lcm`: a robot-sim diagram and a hardware station built in the same process (the
in-process tests) talk over the same queue, and the status-driven loop reads the station's
socket.
"""

from __future__ import annotations

from pydrake.lcm import DrakeLcm

from rsv_drake.errors import RsvError

STATUS_CHANNEL = "IIWA_STATUS"
COMMAND_CHANNEL = "IIWA_COMMAND"
IMAGE_CHANNEL = "US_IMAGE"
DEFAULT_LCM_URL = "udpm://239.241.129.92:20185?ttl=0&recv_buf_size=2097152"
# Frames travel on their own bus: 200-300 kB images must never queue in front of the status.
DEFAULT_IMAGE_LCM_URL = "udpm://239.241.129.92:20186?ttl=0&recv_buf_size=4194304"

_BUSES: dict[str, DrakeLcm] = {}


def check_lcm_url(url: str) -> None:
    """Refuse a UDP multicast URL whose TTL is not 0 (it would leave the host)."""
    if url.startswith("udpm://"):
        query = url.partition("?")[2]
        params = dict(p.partition("=")[::2] for p in query.split("&") if p)
        if params.get("ttl", "0") != "0":
            raise RsvError(
                f"LCM URL {url} has ttl={params['ttl']}: use ?ttl=0 (never leave the host) "
                "unless you know the robot's network needs more"
            )
    elif not url.startswith("memq://"):
        raise RsvError(f"LCM URL {url!r} is neither udpm://...?ttl=0 nor memq://")


def get_lcm(url: str = DEFAULT_LCM_URL, *, allow_ttl: bool = False) -> DrakeLcm:
    """The DrakeLcm of ``url``, one per URL in this process: the station's subscribers and the
    status-driven loop (:mod:`rsv_drake.hardware.status_loop`) must read the same socket, and
    a robot-sim and a client in one process (``memq://``) the same queue.

    Args:
        url: the LCM URL (``udpm://...?ttl=0`` or ``memq://[name]``).
        allow_ttl: accept a UDP TTL other than 0 (a real robot on its own network).
    """
    if not allow_ttl:
        check_lcm_url(url)
    if url not in _BUSES:
        _BUSES[url] = DrakeLcm(url)
    return _BUSES[url]


def add_lcm_bus(builder, url: str) -> DrakeLcm:
    """The DrakeLcm of ``url`` (:func:`get_lcm`), serviced by one LcmInterfaceSystem in
    ``builder`` however many systems use the bus (the robot and the frames may share one)."""
    from pydrake.systems.lcm import LcmInterfaceSystem

    lcm = get_lcm(url)
    name = f"lcm({url})"
    if not builder.HasSubsystemNamed(name):
        builder.AddNamedSystem(name, LcmInterfaceSystem(lcm))
    return lcm
