"""A hardware client whose clock is the robot's: the diagram advances with IIWA_STATUS.

Drake's C++ ``LcmDrivenLoop`` (not bound in pydrake) slaves a diagram's time to a driving
message; :class:`StatusDrivenLoop` does that for the iiwa's status. For each status it takes the
newest one waiting (older ones are counted as skipped: a client that fell behind answers the
robot's present, never a backlog), sets the diagram's time to the robot's stamp (plus a fixed
``lead_s``, so that the controller's update at the status instant has run), and publishes the
command at once (the hardware station's command publisher has only a forced trigger). So the
command for status k leaves as soon as it is computed, before status k+1 is due, and it never
waits for the client's own wall-clock pacing.

drake-iiwa-driver's rules the loop keeps:

- start guard: no command within ``start_guard_s`` of the first status this client saw (the
  driver aborts on a command within its 0.25 s ``--start_command_guard`` of its first status;
  whatever the start order, the robot's first status is no later than ours);
- command expiry: a command every controller period (5 ms), measured and reported against the
  driver's 50 ms ``--command_expire``;
- status at 1 kHz (``--time_step=0.001``) or 5 ms: the controller still updates every control
  period on the robot's time; the statuses between are read (the latest only).

Only the command's own work lies between a status and its command: right after publishing, the
loop advances the diagram to just before the next controller update, so the events between two
updates (the guidance, the recorder's and the compounder's frames, the segmenter's polls) run
while the client waits for the next status, and see the status just answered, as they see the
plant's state of that instant in simulation.

A client that fell behind (another process took its core) skips to the newest status's
instant: the controller, guidance and recorder events in between are not computed late, as
the robot's time has passed (counted as ``jumps``, ``jumped_s``).

When no status comes for ``free_run_after_s`` of wall time the diagram runs on the wall clock
(stamps unchanged), so the safety supervisor sees the robot's silence and holds, then stops;
when statuses come back, those older than the client's time are taken without advancing (no
command answers them) until the robot's time passes the client's, so the two clocks agree again
(the largest lead is reported).

On an in-memory queue (``memq://``, the lockstep tests) nothing waits on the wall clock: a
missing status advances the diagram by one ``status_period_s`` at once.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from pydrake.systems.analysis import InitializeParams, Simulator

from rsv_drake.errors import RsvError
from rsv_drake.hardware.priority import current_policy, set_realtime_priority

DRIVER_START_GUARD_S = 0.25  # drake-iiwa-driver --start_command_guard
DRIVER_COMMAND_EXPIRE_S = 0.05  # drake-iiwa-driver --command_expire
SLOW_STEP_S = 0.01  # an advance longer than this (wall clock) is noted in irregular_advances
PRE_UPDATE_S = 1e-6  # the work after a command stops this long before the next update
SETTLED_GAPS = 8  # status gaps after which their median, not their longest, sets the silence


def silence_threshold(arrivals_s, free_run_after_s: float) -> float:
    """Wall-clock silence (s) after which the robot counts as silent: three of its status
    intervals as they arrive (a robot-sim slower than real time), at least ``free_run_after_s``.

    The interval is the median of the gaps between the arrivals (wall times, s) once
    ``SETTLED_GAPS`` are seen, the longest gap before: the first statuses are read in bursts
    (queued while the client warmed up, or stamped late by a client still slow on its first
    evaluations), and a short first gap would put a robot paced slower than real time on the
    wall clock at every status, each one a late-status hold."""
    gaps = np.diff(np.asarray(arrivals_s, dtype=float))
    if gaps.size == 0:
        raise RsvError("the silence needs two status arrivals")
    typical = float(np.max(gaps)) if gaps.size < SETTLED_GAPS else float(np.median(gaps))
    return max(float(free_run_after_s), 3.0 * typical)


@dataclass
class LoopStats:
    """What the loop measured, per command and per status (wall-clock times: ``perf_counter``)."""

    statuses: int = 0  # statuses that drove an advance
    skipped: int = 0  # statuses superseded by a newer one before they were read
    free_runs: int = 0  # advances on the wall clock (no status)
    behind: int = 0  # statuses older than the client's time (after a wall-clock run)
    between_updates: int = 0  # statuses between two controller updates, not advanced on
    lead_max_s: float = 0.0  # the client's largest lead over a status it took (s)
    jumps: int = 0  # times the client had fallen behind and skipped to the robot's present
    jumped_s: float = 0.0  # robot time skipped so (s)
    # (client time before, client time after, "jump" | "free run" | "slow: N ms"), the first 100
    irregular: list = field(default_factory=list)
    commands: int = 0
    guard_s: float = 0.0
    first_status_wall: float | None = None
    warm_up_s: float = 0.0  # wall time from the first status to the end of the warm-up
    robot_time_at_start_s: float | None = None  # the robot's stamp of the client's time 0 (s)
    first_command_robot_s: float | None = (
        None  # robot time of the first command, since first status
    )
    # per command: wall time of the status it answers (its arrival), wall time after publishing
    arrival: list = field(default_factory=list)
    publish: list = field(default_factory=list)
    lead: list = field(default_factory=list)  # client clock minus robot clock at each command (s)
    after: list = field(default_factory=list)  # wall time of the work after each command (s)
    # the loop thread's CPU time in each command's advance and in the work after it (s)
    command_cpu: list = field(default_factory=list)
    after_cpu: list = field(default_factory=list)
    cpu_s: float = 0.0  # process CPU time spent in the loop (s)
    scheduler: str = "default"  # the loop thread's policy ("SCHED_FIFO 20": realtime_priority)

    def summary(self, *, status_period_s: float | None = None) -> dict:
        """Latency (status arrival to command publish), command periods and the client's lead
        over the robot's clock, in milliseconds where said (JSON-ready)."""
        arrival, publish = np.asarray(self.arrival), np.asarray(self.publish)
        latency = (publish - arrival) * 1e3
        periods = np.diff(publish) * 1e3
        return {
            "robot_time_at_start_s": self.robot_time_at_start_s,
            "statuses": self.statuses,
            "statuses_skipped": self.skipped,
            "statuses_between_updates": self.between_updates,
            "status_period_ms": None if status_period_s is None else 1e3 * status_period_s,
            "free_runs": self.free_runs,
            "jumps": self.jumps,
            "jumped_s": self.jumped_s,
            "commands": self.commands,
            "start_guard_s": self.guard_s,
            "warm_up_s": self.warm_up_s,
            "first_command_after_first_status_s": self.first_command_robot_s,
            "command_latency_ms": _quantiles(latency),
            "command_period_ms": _quantiles(periods),
            "command_periods_over_10ms": int(np.count_nonzero(periods > 10.0)),
            "command_periods_over_expiry": int(
                np.count_nonzero(periods > 1e3 * DRIVER_COMMAND_EXPIRE_S)
            ),
            "clock_lead_ms": _quantiles(1e3 * np.asarray(self.lead)),
            # the events up to the next controller update, run after each command
            "work_after_command_ms": _quantiles(1e3 * np.asarray(self.after)),
            # the loop thread's CPU in them: the rest of their wall time it waited (for the
            # interpreter's lock a worker thread held, or for a core)
            "command_cpu_ms": _quantiles(1e3 * np.asarray(self.command_cpu)),
            "work_after_command_cpu_ms": _quantiles(1e3 * np.asarray(self.after_cpu)),
            # statuses the client was ahead of (it had run on the wall clock), and by how much
            "statuses_behind": self.behind,
            "lead_over_any_status_max_ms": 1e3 * self.lead_max_s,
            "cpu_s": self.cpu_s,
            "scheduler": self.scheduler,
            "irregular_advances": self.irregular,
        }


def _quantiles(a: np.ndarray) -> dict:
    """p50, p99 and max of ``a`` (None each when it is empty)."""
    keys = ("p50", "p99", "max")
    if not a.size:
        return dict.fromkeys(keys)
    return {k: float(v) for k, v in zip(keys, np.percentile(a, (50, 99, 100)), strict=True)}


class StatusDrivenLoop:
    """Advance a hardware diagram on the robot's status stamps (see the module docstring).

    Args:
        simulator: the client diagram's Simulator (no real-time pacing: the robot paces it).
        station: the hardware station (it has ``iiwa.status_subscriber`` and a forced-only
            ``iiwa.command_publisher``), a subsystem of the simulator's diagram.
        lcm: the robot's DrakeLcm (the station's bus).
        status_channel: the status channel (``IIWA_STATUS``).
        control_period_s: the controller's update period: a command leaves after each update.
        status_timeout_s: wait for the first status (s, wall clock).
        start_guard_s: no command before this long after the first status (robot time, s).
        lead_s: the diagram's time ahead of the status stamp it answers (s; < the status period).
        free_run_after_s: wall-clock silence after which the diagram runs on the wall clock.
        max_step_s: a newest status further ahead than this (robot time) means the client fell
            behind: it skips to the status's instant instead of computing the time between.
        in_memory: the bus is a ``memq://`` queue (lockstep: never wait on the wall clock).
        url: the bus's URL (for messages).
        warm_up: before taking the robot's clock, run the first control period once (default:
            on a real bus, not in memory).
    """

    def __init__(
        self,
        simulator: Simulator,
        station,
        lcm,
        *,
        status_channel: str,
        control_period_s: float,
        status_timeout_s: float,
        start_guard_s: float = DRIVER_START_GUARD_S + 0.05,
        lead_s: float = 1e-4,
        free_run_after_s: float = 0.012,
        max_step_s: float = 0.015,
        in_memory: bool = False,
        url: str = "",
        warm_up: bool | None = None,
    ):
        if not 0 < lead_s < 5e-4:
            raise RsvError(f"lead_s must be in (0, 0.5 ms), got {lead_s}")
        self._sim = simulator
        # The robot paces the diagram: the simulator's own real-time pacing would only add
        # sleeps to the command path.
        simulator.set_target_realtime_rate(0.0)
        self._lcm = lcm
        self._period = float(control_period_s)
        self._timeout = float(status_timeout_s)
        self._lead = float(lead_s)
        self._free_run_after = float(free_run_after_s)
        self._max_step_s = float(max_step_s)
        self._in_memory = bool(in_memory)
        self._url = url
        # warm up on a real bus (a real robot's time does not wait); not in lockstep, whose
        # robot waits and whose runs must be deterministic
        self.warm_up = (not in_memory) if warm_up is None else bool(warm_up)
        self._station = station
        self._pub = station.GetSubsystemByName("iiwa.command_publisher")
        self.stats = LoopStats(guard_s=float(start_guard_s))
        self._latest: tuple[int, float] | None = None  # (utime, arrival wall time)
        self._received = 0
        self._taken = 0
        self._utime0: int | None = None
        self._last_utimes: deque[int] = deque(maxlen=50)
        self._arrivals: deque[float] = deque(maxlen=50)  # wall times of the statuses taken
        # _silence_s's value: refreshed at every status until the gaps settle, then every 16
        self._silence: float | None = None
        self._last_advance_wall = 0.0
        self._answered_robot_s = -math.inf  # robot time of the status last advanced on (s)
        self._sub = lcm.Subscribe(status_channel, self._on_status)

    def _on_status(self, data: bytes) -> None:
        from drake import lcmt_iiwa_status

        msg = lcmt_iiwa_status.decode(data)
        self._received += 1
        self._latest = (int(msg.utime), time.perf_counter())

    @property
    def status_period_s(self) -> float | None:
        """The robot's status period (s), from the stamps seen (None before two)."""
        u = self._last_utimes
        if len(u) < 2:
            return None
        return float(np.median(np.diff(u))) * 1e-6

    def initialize(self) -> None:
        """``Initialize()`` the simulator: its status subscriber waits up to ``status_timeout_s``
        for the first IIWA_STATUS; the robot's clock starts there."""
        try:
            self._sim.Initialize()
        except RuntimeError as exc:
            if "Timed out" in str(exc):
                raise RsvError(self._no_status()) from None
            raise
        if self._latest is None:
            # the station's subscriber had its first status before this loop subscribed (a
            # robot-sim in this process handled the bus): the robot's clock starts there
            st_ctx = self._station.GetMyContextFromRoot(self._sim.get_context())
            t_status = float(self._station.GetOutputPort("iiwa.status_time").Eval(st_ctx)[0])
            self._latest = (int(round(t_status * 1e6)), time.perf_counter())
        self.stats.first_status_wall = self._latest[1]
        if self.warm_up:
            # The first evaluation of every system (numba's cached kernels, torch's first
            # inference, the first files) takes most of a second: spend it before the robot's
            # clock is taken, on every event of the first control period but its last instant.
            self._sim.AdvanceTo(self._period - self._lead)
            # LCM kept the statuses of the warm-up's start (its queue was full) and dropped the
            # later ones: read those, then wait for a fresh one
            while self._lcm.HandleSubscriptions(0) > 0:
                pass
            self._taken = self._received
            if not self._wait_for_status(self._timeout):
                raise RsvError(self._no_status())
            self.stats.warm_up_s = time.perf_counter() - self.stats.first_status_wall
        # The robot's clock starts so that its newest status is the end of the first period.
        utime, arrival = self._latest
        self._utime0 = utime - int(round(self._period * 1e6)) if self.warm_up else utime
        self.stats.robot_time_at_start_s = self._utime0 * 1e-6
        self._taken = self._received
        self._last_utimes = deque([utime], maxlen=50)
        self._arrivals = deque([arrival], maxlen=50)
        self._last_advance_wall = time.perf_counter()

    def _no_status(self) -> str:
        return (
            f"no IIWA_STATUS on {self._url} within {self._timeout} s: start rsv robot-sim (or "
            "the robot's driver) on the same LCM URL"
        )

    def _wait_for_status(self, timeout_s: float) -> bool:
        """Read the bus until a status newer than the last taken one is there, for at most
        ``timeout_s`` of wall time; then drain what else is waiting (the newest wins)."""
        deadline = time.perf_counter() + timeout_s
        while self._received == self._taken:
            if self._in_memory:
                if self._lcm.HandleSubscriptions(0) == 0:
                    return False
                continue
            left = deadline - time.perf_counter()
            if left <= 0:
                return False
            self._lcm.HandleSubscriptions(max(1, int(left * 1e3)))
        while self._lcm.HandleSubscriptions(0) > 0:
            pass
        return True

    def advance_to(self, t_end: float) -> None:
        """Follow the robot's statuses until the diagram's time reaches ``t_end`` (s)."""
        cpu0 = time.process_time()
        try:
            while self._sim.get_context().get_time() < t_end - 1e-9:
                self._step()
        finally:
            self.stats.cpu_s += time.process_time() - cpu0

    def _step(self) -> None:
        context = self._sim.get_context()
        t_now = context.get_time()
        got = self._wait_for_status(self._silence_s())
        if got:
            utime, arrival = self._latest
            self.stats.skipped += self._received - self._taken - 1
            self._taken = self._received
            self.stats.statuses += 1
            self._last_utimes.append(utime)
            self._arrivals.append(arrival)
            if self.stats.statuses % 16 == 0 or len(self._arrivals) <= SETTLED_GAPS + 1:
                self._silence = None
            t_robot = (utime - self._utime0) * 1e-6
            target = t_robot + self._lead
            if target <= t_now + 1e-9:
                if t_robot > self._answered_robot_s:
                    # a 1 kHz status before the next controller update, the work up to which
                    # ran after the last command: nothing to compute from it
                    self.stats.between_updates += 1
                    return
                # the robot's clock is behind ours (we ran on the wall clock through a silence,
                # or a stamp repeated): take the status in a step too short to reach a
                # controller update, and wait for the robot's time to pass ours
                self._sim.AdvanceTo(t_now + 1e-6)
                self.stats.behind += 1
                self.stats.lead_max_s = max(self.stats.lead_max_s, t_now - t_robot)
                return
            elif target - t_now > self._max_step_s:
                # fallen behind (a stall of this process): answer the robot's present, not
                # the backlog; the periodic events in between are skipped, not computed late
                t_jump = target - self._lead - 2e-4
                self.stats.jumps += 1
                self.stats.jumped_s += t_jump - t_now
                context.SetTime(t_jump)
                self._sim.Initialize(InitializeParams(suppress_initialization_events=True))
                # The status subscriber takes the new status now, before the periodic events
                # at the status instant read it (Initialize may leave that update pending until
                # the first step's event times are computed, which then ties it with them).
                self._sim.AdvanceTo(t_jump + 1e-6)
                st_ctx = self._station.GetMyContextFromRoot(context)
                seen = float(self._station.GetOutputPort("iiwa.status_time").Eval(st_ctx)[0])
                self._note(t_now, t_jump, f"jump (station status {seen - utime * 1e-6:+.4f} s)")
                t_now = t_jump + 1e-6
            elif not self._ticks(t_now, target):
                # a 1 kHz status between two controller updates: nothing would be computed from
                # it, so the diagram waits for the status of the next update (the subscriber
                # takes that one, the newest then)
                self.stats.between_updates += 1
                return
        else:
            self.stats.free_runs += 1
            t_robot, arrival = None, None
            step = self.status_period_s or self._period
            if self._in_memory:
                target = t_now + step
            else:
                target = t_now + max(step, time.perf_counter() - self._last_advance_wall)
            self._note(t_now, target, "free run")
        w0 = time.perf_counter()
        c0 = time.thread_time()
        self._sim.AdvanceTo(target)
        self._last_advance_wall = time.perf_counter()
        cmd_cpu = time.thread_time() - c0
        if self._last_advance_wall - w0 > SLOW_STEP_S:
            self._note(t_now, target, f"slow: {1e3 * (self._last_advance_wall - w0):.0f} ms")
        if not (got and self._ticks(t_now, target)):
            return
        if t_robot >= self.stats.guard_s:
            self._pub.ForcedPublish(self._pub.GetMyContextFromRoot(context))
            s = self.stats
            if s.first_command_robot_s is None:
                s.first_command_robot_s = t_robot
            s.commands += 1
            s.arrival.append(arrival)
            s.publish.append(time.perf_counter())
            s.lead.append(target - t_robot)
            s.command_cpu.append(cmd_cpu)
        self._answered_robot_s = t_robot
        # the events before the next controller update, off the command's path
        w0 = time.perf_counter()
        c0 = time.thread_time()
        t_next = (self._update_index(target) + 1) * self._period
        self._sim.AdvanceTo(t_next - PRE_UPDATE_S)
        self._last_advance_wall = time.perf_counter()
        self.stats.after.append(self._last_advance_wall - w0)
        self.stats.after_cpu.append(time.thread_time() - c0)

    def _update_index(self, t: float) -> int:
        """The index of the last controller update at or before ``t``."""
        return math.floor((t + 1e-9) / self._period)

    def _ticks(self, t0: float, t1: float) -> bool:
        """Whether a controller update falls in (t0, t1]."""
        return self._update_index(t1) > self._update_index(t0)

    def _silence_s(self) -> float:
        """:func:`silence_threshold` of the statuses taken (the wait for the first status
        before the second)."""
        w = self._arrivals
        if len(w) < 2:  # the second status: wait for it as long as for the first
            return self._timeout
        if self._silence is None:
            self._silence = silence_threshold(w, self._free_run_after)
        return self._silence

    def _note(self, t0: float, t1: float, kind: str) -> None:
        if len(self.stats.irregular) < 100:
            self.stats.irregular.append((round(t0, 6), round(t1, 6), kind))

    def get_context(self):
        """The diagram's context (the simulator's)."""
        return self._sim.get_context()

    def summary(self) -> dict:
        return self.stats.summary(status_period_s=self.status_period_s)


def status_driven_loop(simulator: Simulator, station, scenario) -> StatusDrivenLoop:
    """The :class:`StatusDrivenLoop` of a ``robot: !LcmIiwa`` scenario's diagram (its bus, its
    controller period, its wait for the first status and start guard), initialized: the first
    status has arrived."""
    from rsv_drake.hardware.lcm_bus import STATUS_CHANNEL, get_lcm

    robot = scenario.robot
    loop = StatusDrivenLoop(
        simulator,
        station,
        get_lcm(robot.lcm_url),
        status_channel=STATUS_CHANNEL,
        control_period_s=scenario.controller.control_period_s,
        status_timeout_s=robot.status_timeout_s,
        start_guard_s=robot.start_guard_s,
        in_memory=robot.lcm_url.startswith("memq://"),
        url=robot.lcm_url,
    )
    loop.initialize()
    # after the warm-up: the threads the first evaluations start keep the default scheduler
    if set_realtime_priority(robot.realtime_priority, what="robot.realtime_priority"):
        loop.stats.scheduler = current_policy()
    return loop
