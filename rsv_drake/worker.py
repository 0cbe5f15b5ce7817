"""One background thread for the slow work of a LeafSystem (perception, image synthesis,
compounding), so that the loop that owns the robot's 200 Hz never waits for it.

A :class:`Worker` runs one job at a time, in submission order. ``submit`` never blocks;
``result`` returns the finished job's value (or None while it runs) and re-raises its error in
the caller's thread. Torch, OpenCV and our ``nogil`` numba kernels release the GIL, so on two
cores the job really runs beside the loop; :func:`short_switch_interval` bounds how long the
loop waits for the GIL while the job runs Python code.

Each job's CPU time (``time.thread_time``: only this thread's, torch's own pool aside) and its
latency from submission to completion are kept, for the real-time report.

A process with one core of its own (a study's pool worker, one scan per core) gains nothing from
the threads: :func:`run_jobs_inline` makes the workers created after it run each job in the
caller's thread at its submission. Where the result is taken at a modelled latency (simulation)
the diagram computes the same, only nothing overlaps.
"""

from __future__ import annotations

import os
import queue
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from rsv_drake.hardware.priority import default_scheduler_here
from rsv_drake.timing import CPU

# CPython's default 5 ms switch interval would let a job's Python code keep a 5 ms control
# period waiting for the GIL.
SWITCH_INTERVAL_S = 0.0005
# Workers run at a lower priority (niceness +10) than the thread that keeps the robot's time:
# when the cores are short, the OS gives them what the control loop leaves.
WORKER_NICE = 10
_INLINE = False  # run_jobs_inline's setting


def run_jobs_inline(inline: bool = True) -> None:
    """Workers created from now on in this process run each job in the caller's thread, at its
    submission (see the module docstring); ``inline=False`` restores threads."""
    global _INLINE
    _INLINE = bool(inline)


def short_switch_interval(interval_s: float = SWITCH_INTERVAL_S) -> None:
    """Let threads take the GIL from each other every ``interval_s`` (process-wide)."""
    if sys.getswitchinterval() > interval_s:
        sys.setswitchinterval(interval_s)


@dataclass
class WorkStats:
    """Jobs done, their CPU time and their latency (submission to completion)."""

    jobs: int = 0
    cpu_s: float = 0.0
    latency_s: list = field(default_factory=list)

    def summary(self) -> dict:
        lat = np.asarray(self.latency_s) * 1e3

        def q(p):
            return float(np.percentile(lat, p)) if lat.size else None

        return {
            "jobs": self.jobs,
            "cpu_s": self.cpu_s,
            "latency_ms": {"p50": q(50), "p99": q(99), "max": q(100)},
        }


class LatencyModel:
    """When a submitted job's result is taken: as soon as it is done (``latency_s`` None, on
    hardware) or ``latency_s`` after its submission, waited for if need be (deterministic: the
    in-memory lockstep runs). One job at a time."""

    def __init__(self, worker: Worker, latency_s: float | None):
        from rsv_drake.errors import RsvError

        if latency_s is not None and not latency_s >= 0:
            raise RsvError(f"modelled latency must be >= 0 s, got {latency_s}")
        self._worker = worker
        self._latency = latency_s
        self._due = np.inf

    def submitted(self, now_s: float) -> None:
        """A job was submitted at ``now_s`` (the diagram's time)."""
        if self._latency is not None:
            self._due = now_s + self._latency

    def take(self, now_s: float):
        """The finished job's ``(value,)`` at the diagram's time ``now_s``, or None."""
        if self._latency is None:
            return self._worker.result()
        if self._worker.busy and now_s >= self._due - 1e-9:
            return self._worker.result(wait=True)
        return None


class Worker:
    """A daemon thread that runs submitted jobs one at a time (see the module docstring).

    Args:
        name: the thread's name, and its account in :data:`rsv_drake.timing.CPU`.
        nice: the thread's niceness (Linux; 0: the process's): a worker yields the cores to
            the control loop.
    """

    def __init__(self, name: str, *, nice: int = WORKER_NICE):
        self.name = name
        self.stats = WorkStats()
        self._jobs: queue.SimpleQueue = queue.SimpleQueue()
        self._done: queue.SimpleQueue = queue.SimpleQueue()
        self._busy = 0  # jobs submitted and not yet taken back
        self._nice = int(nice)
        self.inline = _INLINE
        self._thread = None
        if not self.inline:
            self._thread = threading.Thread(target=self._run, name=name, daemon=True)
            self._thread.start()
            short_switch_interval()

    @property
    def busy(self) -> bool:
        """A job was submitted whose result has not been taken."""
        return self._busy > 0

    def submit(self, fn: Callable, *args) -> None:
        """Queue ``fn(*args)``; never blocks (inline: runs it now)."""
        self._busy += 1
        if self.inline:
            self._do(fn, args, time.perf_counter())
        else:
            self._jobs.put((fn, args, time.perf_counter()))

    def result(self, *, wait: bool = False):
        """The next finished job's ``(value,)``, or None when none is finished (``wait``: block
        until one is). A job's exception is raised here."""
        try:
            value, error = self._done.get(block=wait)
        except queue.Empty:
            return None
        self._busy -= 1
        if error is not None:
            raise error
        return (value,)

    def submit_in_order(self, fn: Callable, *args) -> None:
        """Queue a job whose value nobody waits for (a write, a vote): the finished ones are
        taken back first, so that an earlier job's error is raised here, in the caller's
        thread."""
        while self.result() is not None:
            pass
        self.submit(fn, *args)

    def drain(self) -> list:
        """Wait for every submitted job; their values in submission order."""
        out = []
        while self._busy:
            out.append(self.result(wait=True)[0])
        return out

    def close(self) -> None:
        """Stop the thread after the jobs queued (idempotent)."""
        if self._thread is not None and self._thread.is_alive():
            self._jobs.put(None)
            self._thread.join(timeout=10.0)

    def _run(self) -> None:
        default_scheduler_here()  # a real-time control thread's policy is not the workers'
        if self._nice:
            try:  # Linux: a thread's own niceness (its native id is a process id to the call)
                os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), self._nice)
            except (AttributeError, OSError):  # not Linux, or not allowed: the default priority
                pass
        while True:
            job = self._jobs.get()
            if job is None:
                return
            self._do(*job)

    def _do(self, fn: Callable, args: tuple, t_submit: float) -> None:
        """Run one job in this thread; its value or its error goes to the finished queue."""
        cpu0 = time.thread_time()
        try:
            value, error = fn(*args), None
        except BaseException as exc:  # handed to the caller's thread
            if self.inline and not isinstance(exc, Exception):
                raise  # Ctrl-C in the caller's own thread: not held for later
            value, error = None, exc
        cpu = time.thread_time() - cpu0
        self.stats.cpu_s += cpu
        CPU.add(self.name, cpu)
        self.stats.jobs += 1
        self.stats.latency_s.append(time.perf_counter() - t_submit)
        self._done.put((value, error))
