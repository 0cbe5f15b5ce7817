"""Real-time pacing that slips instead of catching up, as a real robot's clock does.

Drake's Simulator paces ``sim time = rate x wall time`` since ``ResetStatistics()``: after a stall
(another process took the CPU) it runs faster than real time until it has caught up. For a process
that talks to another over LCM that is wrong: a robot-sim that catches up applies one held
command over many fast steps. :class:`SlippingPacer` (``rsv robot-sim``) advances in ``step_s``
chunks and re-anchors the pacing whenever the simulation has fallen more than ``max_lag_s``
behind, so time is never compressed; the lag dropped is counted. (The hardware client is not
paced: it follows the robot's statuses, :mod:`rsv_drake.hardware.status_loop`.)
"""

from __future__ import annotations

import time

from pydrake.systems.analysis import Simulator


class SlippingPacer:
    """Advances a Simulator paced at its target real-time rate, slipping after stalls.

    Args:
        simulator: a Simulator with ``set_target_realtime_rate(rate)`` already set (> 0).
        step_s: chunk of simulated time per ``AdvanceTo`` (s).
        max_lag_s: lag behind the wall clock (s) after which the pacing re-anchors.
    """

    def __init__(self, simulator: Simulator, *, step_s: float = 0.005, max_lag_s: float = 0.01):
        self._sim = simulator
        self._step = step_s
        self._max_lag = max_lag_s
        self._rate = simulator.get_target_realtime_rate()
        self.slipped_s = 0.0  # total lag dropped (s of wall time)
        self.slips = 0
        self.reset()

    def reset(self) -> None:
        """Anchor the pacing at the current simulated and wall time."""
        self._sim.ResetStatistics()
        self._t0 = self._sim.get_context().get_time()
        self._w0 = time.perf_counter()

    def advance_to(self, t_target: float) -> None:
        """Advance to ``t_target`` (s), slipping whenever the lag exceeds ``max_lag_s``."""
        ctx = self._sim.get_context()
        while ctx.get_time() < t_target:
            t_next = ctx.get_time() + self._step
            # The last step lands on t_target exactly: a time left a rounding error short of it
            # would make a caller's `while t < t_end: advance_to(t_end)` loop forever.
            self._sim.AdvanceTo(t_target if t_next > t_target - 1e-9 else t_next)
            if self._rate > 0:
                lag = (time.perf_counter() - self._w0) - (ctx.get_time() - self._t0) / self._rate
                if lag > self._max_lag:
                    self.slipped_s += lag
                    self.slips += 1
                    self.reset()
