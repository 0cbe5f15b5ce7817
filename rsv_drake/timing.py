"""CPU time per component, for the real-time report: what each part of a diagram costs per
second of simulated (or robot) time.

:func:`timed` wraps a LeafSystem's event handler or calc function; each call adds the calling
thread's CPU time (``time.thread_time``) to the component's account in this process's
:data:`CPU` registry. Work handed to a :class:`~rsv_drake.worker.Worker` is counted by the
worker (its own thread) under the component's name with `` (worker)``. The cost of a call is
about a microsecond, so the accounts are always on.
"""

from __future__ import annotations

import functools
import time
from collections import defaultdict


class CpuAccounts:
    """Thread CPU seconds and calls per component name."""

    def __init__(self):
        self.cpu_s: dict[str, float] = defaultdict(float)
        self.calls: dict[str, int] = defaultdict(int)

    def add(self, name: str, seconds: float) -> None:
        self.cpu_s[name] += seconds
        self.calls[name] += 1

    def reset(self) -> None:
        self.cpu_s.clear()
        self.calls.clear()

    def per_second(self, duration_s: float) -> dict:
        """``{component: {"cpu_s_per_s": ..., "calls": ...}}`` over ``duration_s`` of simulated
        time, costliest first (JSON-ready)."""
        d = max(float(duration_s), 1e-9)
        rows = sorted(self.cpu_s.items(), key=lambda kv: -kv[1])
        return {
            name: {"cpu_s_per_s": cpu / d, "cpu_s": cpu, "calls": self.calls[name]}
            for name, cpu in rows
        }

    def report(self, sim_time_s: float, process_cpu_s: float) -> dict:
        """CPU per simulated second: the process's (``process_cpu_s``, every thread), each
        component's, and the rest: the plant, Drake's own systems, the loop, torch's own
        threads (JSON-ready)."""
        d = max(float(sim_time_s), 1e-9)
        parts = self.per_second(d)
        counted = sum(v["cpu_s"] for v in parts.values())
        return {
            "process_cpu_s_per_s": process_cpu_s / d,
            "components": parts,
            "rest_cpu_s_per_s": max(0.0, process_cpu_s - counted) / d,
        }


CPU = CpuAccounts()


def timed(name: str):
    """Decorator: count the wrapped function's thread CPU time under ``name`` in :data:`CPU`."""

    def wrap(fn):
        @functools.wraps(fn)
        def inner(*args, **kwargs):
            t0 = time.thread_time()
            try:
                return fn(*args, **kwargs)
            finally:
                CPU.add(name, time.thread_time() - t0)

        return inner

    return wrap
