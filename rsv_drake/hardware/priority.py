"""Real-time scheduling of the thread that keeps the robot's time.

On a loaded machine the status loop's p99 latency is its wait for a core: the OS shares the cores
between it, its own workers (QuickNAT, the compounder) and whatever else runs (on one PC:
``rsv robot-sim``). A robot client is run as Drake's and FRI's own clients are on Linux, its
control thread on ``SCHED_FIFO``: it takes a core the moment its status arrives and keeps it
until it blocks again on the next one (it computes a few ms of every 5 ms, and Linux keeps 5 % of
each second for the rest: ``sched_rt_runtime_us``). The workers stay on the default scheduler
(:func:`default_scheduler_here`, which each :class:`~rsv_drake.worker.Worker` thread calls
first, as threads inherit their creator's policy).
"""

from __future__ import annotations

import os

from rsv_drake.errors import RsvError

MAX_PRIORITY = 99


def check_priority(priority: int, what: str) -> int:
    """``priority`` as an int in [0, MAX_PRIORITY] (0: the default scheduler), else an RsvError
    naming ``what``."""
    if isinstance(priority, bool) or int(priority) != priority or not 0 <= priority <= MAX_PRIORITY:
        raise RsvError(f"{what} must be an integer in [0, {MAX_PRIORITY}], got {priority!r}")
    return int(priority)


def set_realtime_priority(priority: int, *, what: str = "realtime priority") -> bool:
    """Put the calling thread on ``SCHED_FIFO`` at ``priority`` (0: leave it as it is).

    Returns whether it was set. Raises RsvError with the fix when the OS refuses (no
    CAP_SYS_NICE, an ``rtprio`` limit of 0, not Linux)."""
    priority = check_priority(priority, what)
    if priority == 0:
        return False
    if not hasattr(os, "sched_setscheduler"):
        raise RsvError(f"{what} {priority}: this OS has no SCHED_FIFO; set it to 0")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        raise RsvError(
            f"{what} {priority}: the OS refused SCHED_FIFO (no permission): run as root, give "
            "the user an rtprio limit (/etc/security/limits.conf: USER - rtprio 99), or set it "
            "to 0"
        ) from None
    except OSError as exc:
        raise RsvError(f"{what} {priority}: SCHED_FIFO refused ({exc}); set it to 0") from None
    return True


def default_scheduler_here() -> None:
    """Put the calling thread back on the default scheduler if it inherited a real-time one."""
    if not hasattr(os, "sched_getscheduler"):
        return
    try:
        if os.sched_getscheduler(0) != os.SCHED_OTHER:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except OSError:  # nothing to undo, or not allowed: leave it
        pass


def current_policy() -> str:
    """The calling thread's scheduling policy and priority, e.g. ``SCHED_FIFO 20``."""
    if not hasattr(os, "sched_getscheduler"):
        return "unknown"
    policy = os.sched_getscheduler(0)
    names = {os.SCHED_OTHER: "SCHED_OTHER", os.SCHED_FIFO: "SCHED_FIFO", os.SCHED_RR: "SCHED_RR"}
    return f"{names.get(policy, str(policy))} {os.sched_getparam(0).sched_priority}"
