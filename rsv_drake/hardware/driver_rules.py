"""The rules of the real iiwa driver (RobotLocomotion/drake-iiwa-driver ``kuka_driver``), as a
plain state machine that ``rsv robot-sim --driver-rules`` plays.

The driver runs one cycle per FRI step (``--time_step``: 1 ms in ``--torque_only`` mode with the
Java application ``DrakeFRITorqueOnlyDriver``, else 5 ms): it handles the LCM commands that
arrived, reads the arm's state, checks it, computes the torque it sends and publishes one
``lcmt_iiwa_status``. Its rules, as :func:`driver_cycle` keeps them:

- **start guard** (``--start_command_guard``, 0.25 s): a command that arrives less than the
  guard after the first status (or before it) aborts the driver ("First command received
  within guard time. Aborting."): it guards against a controller left running from an earlier
  session;
- **command expiry** (``--command_expire``, 0.05 s; torque-only mode): freshness is the
  *arrival* of a command message (any message, whatever its ``utime``). When the last one
  arrived longer ago than the expiry, the driver engages its own joint holding controller,
  ``tau = -Kp (q - q_hold) - Kd v`` with Kp (1000, 1000, 1000, 500, 500, 500, 500) and Kd
  (50, 50, 50, 50, 35, 35, 35) (``--torque_only_kp_scale`` / ``_kd_scale``), holding the
  position measured when it engaged, until a fresh command arrives. Before the first command
  it holds the position it started at the same way;
- **external torque** (``--ext_trq_limit`` 60 N m times (1, 1, 1, 0.5, 0.2, 0.2, 0.1), or
  ``--joint_ext_trq_limit``): ``|torque_external_i|`` above its limit on any joint, checked
  every cycle, throws "Robot0 is in an unsafe state." and the driver process ends;
- **joint limits** (1 degree inside the iiwa's +-170, 120, 170, 120, 170, 120, 175 deg): the
  driver keeps its position commands that far inside the limits; in torque-only mode nothing
  clamps, and the controller's own axis limits stop the arm. Here a measured joint within the
  margin of its limit stops the driver as the unsafe state does.

After a stop (abort, unsafe state, joint limit) the driver publishes no more status and takes
no more commands; the arm holds where it stopped (the controller's brakes).

Time is the robot's time (s); nothing here reads a clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from rsv_drake.errors import RsvError
from rsv_drake.events import Event

N_JOINTS = 7
HOLD_KP = (1000.0, 1000.0, 1000.0, 500.0, 500.0, 500.0, 500.0)  # N m / rad (kTorqueOnlyKp)
HOLD_KD = (50.0, 50.0, 50.0, 50.0, 35.0, 35.0, 35.0)  # N m s / rad (kTorqueOnlyKd)
EXT_TORQUE_LIMIT_SCALE = (1.0, 1.0, 1.0, 0.5, 0.2, 0.2, 0.1)  # kJointTorqueSafetyMarginScale
# The iiwa14's joint limits (deg), the driver's table and models/iiwa14/iiwa14.sdf alike.
IIWA14_JOINT_LIMITS_DEG = (170.0, 120.0, 170.0, 120.0, 170.0, 120.0, 175.0)
GUARD_ABORT_REASON = "First command received within guard time. Aborting."
# Hold records kept one by one (counts and totals go on beyond).
MAX_HOLD_RECORDS = 100


@dataclass(frozen=True)
class DriverRules:
    """The real driver's rules, as its command-line flags set them (``rsv robot-sim
    --driver-rules``: all on, at the values of ``kuka_driver --torque_only --time_step=0.001``).
    """

    # Status period = the driver's cycle (s): --time_step; 0.001 for --torque_only, 0.005 else.
    status_period_s: float = 0.001
    # --start_command_guard (s): a command within this time of the first status aborts; 0: off.
    start_command_guard_s: float = 0.25
    # --command_expire (s): no command arrival for longer engages the holding controller;
    # None: commands never expire.
    command_expire_s: float | None = 0.05
    torque_only_kp_scale: float = 1.0  # --torque_only_kp_scale: of the holding controller's Kp
    torque_only_kd_scale: float = 1.0  # --torque_only_kd_scale: of its Kd
    # --ext_trq_limit (N m), scaled per joint by EXT_TORQUE_LIMIT_SCALE; None: no torque limit.
    ext_trq_limit_nm: float | None = 60.0
    # --joint_ext_trq_limit: 7 limits (N m) that override ext_trq_limit_nm.
    joint_ext_trq_limit_nm: tuple[float, ...] | None = None
    # Joint limits (deg, symmetric) and the margin inside them that stops the arm; None: off.
    joint_limits_deg: tuple[float, ...] = IIWA14_JOINT_LIMITS_DEG
    joint_limit_margin_deg: float | None = 1.0

    def __post_init__(self):
        # Tuples, whatever sequence was given: the rules are hashable (their derived arrays
        # are cached).
        for name in ("joint_ext_trq_limit_nm", "joint_limits_deg"):
            value = getattr(self, name)
            if value is not None:
                try:
                    object.__setattr__(self, name, tuple(float(x) for x in value))
                except (TypeError, ValueError):
                    raise RsvError(f"{name} must be 7 numbers, got {value!r}") from None

    def validate(self) -> None:
        """Raise RsvError (one line) naming the first impossible value."""
        if not (math.isfinite(self.status_period_s) and 0 < self.status_period_s <= 0.1):
            raise RsvError(f"status period must lie in (0, 0.1] s, got {self.status_period_s}")
        if not (math.isfinite(self.start_command_guard_s) and self.start_command_guard_s >= 0):
            raise RsvError(f"start command guard must be >= 0 s, got {self.start_command_guard_s}")
        if self.command_expire_s is not None and not (
            math.isfinite(self.command_expire_s) and self.command_expire_s > 0
        ):
            raise RsvError(f"command expiry must be > 0 s, got {self.command_expire_s}")
        for name in ("torque_only_kp_scale", "torque_only_kd_scale"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise RsvError(f"{name} must be >= 0, got {value}")
        if self.ext_trq_limit_nm is not None and not (
            math.isfinite(self.ext_trq_limit_nm) and self.ext_trq_limit_nm > 0
        ):
            raise RsvError(f"external torque limit must be > 0 N m, got {self.ext_trq_limit_nm}")
        if self.joint_ext_trq_limit_nm is not None:
            limits = tuple(self.joint_ext_trq_limit_nm)
            if len(limits) != N_JOINTS or not all(math.isfinite(x) and x > 0 for x in limits):
                raise RsvError(
                    f"per-joint external torque limits must be 7 values > 0 N m, got {limits}"
                )
            if self.ext_trq_limit_nm is None:
                raise RsvError("per-joint external torque limits need the torque limits on")
        limits = tuple(self.joint_limits_deg)
        if len(limits) != N_JOINTS or not all(0 < x <= 180 for x in limits):
            raise RsvError(f"joint limits must be 7 values in (0, 180] deg, got {limits}")
        margin = self.joint_limit_margin_deg
        if margin is not None and not (math.isfinite(margin) and 0 <= margin < min(limits)):
            raise RsvError(f"joint limit margin must lie in [0, {min(limits)}) deg, got {margin}")

    def external_torque_limits(self) -> np.ndarray | None:
        """The 7 external torque limits (N m), or None when off."""
        return _derived(self)[2]

    def hold_gains(self) -> tuple[np.ndarray, np.ndarray]:
        """The holding controller's Kp (N m / rad) and Kd (N m s / rad), scaled."""
        kp, kd = _derived(self)[:2]
        return kp, kd

    def joint_stop_limits_rad(self) -> np.ndarray | None:
        """|q_i| at or beyond which the arm stops (rad): the limits less the margin; None: off."""
        return _derived(self)[3]


@lru_cache(maxsize=16)
def _derived(rules: DriverRules) -> tuple:
    """Kp, Kd, the external torque limits and the joint stop limits of ``rules`` (read-only
    arrays: every cycle uses them)."""
    kp = rules.torque_only_kp_scale * np.asarray(HOLD_KP)
    kd = rules.torque_only_kd_scale * np.asarray(HOLD_KD)
    if rules.ext_trq_limit_nm is None:
        limits = None
    elif rules.joint_ext_trq_limit_nm is not None:
        limits = np.asarray(rules.joint_ext_trq_limit_nm, dtype=float)
    else:
        limits = rules.ext_trq_limit_nm * np.asarray(EXT_TORQUE_LIMIT_SCALE)
    q_stop = None
    if rules.joint_limit_margin_deg is not None:
        q_stop = np.radians(np.asarray(rules.joint_limits_deg) - rules.joint_limit_margin_deg)
    for a in (kp, kd, limits, q_stop):
        if a is not None:
            a.flags.writeable = False
    return kp, kd, limits, q_stop


@dataclass
class DriverState:
    """The driver's state between cycles (what the real one keeps in its members)."""

    q_hold: np.ndarray | None = None  # the holding controller's setpoint (rad)
    torque: np.ndarray = field(default_factory=lambda: np.zeros(N_JOINTS))  # sent (N m)
    t_first_status: float | None = None  # time of the first status (s)
    t_last_status: float | None = None
    statuses: int = 0  # statuses published
    commands: int = 0  # command messages taken (one a cycle at most)
    # Messages superseded before a cycle took them (the driver's subscription queues one).
    commands_superseded: int = 0
    t_first_command: float | None = None
    t_last_command: float | None = None  # arrival of the latest command (s)
    torque_command: np.ndarray | None = None  # the latest command's torques (None: no valid one)
    expired: bool = False  # the holding controller holds after an expiry
    t_hold_start: float | None = None
    holds: int = 0  # expiry holds engaged
    held_s: float = 0.0  # total time in expiry holds, ended ones (s)
    longest_hold_s: float = 0.0
    hold_records: tuple = ()  # (t_engage, duration or None) of the first MAX_HOLD_RECORDS
    stop: Event | None = None  # the abort or stop, once it happened
    events: tuple = ()  # Event records: driver_hold, driver_resume, driver_<stop kind>

    def __deepcopy__(self, memo) -> DriverState:
        # Drake clones the abstract state every cycle. Nothing mutates a DriverState's values in
        # place (driver_cycle assigns new arrays and tuples; Events are frozen), so a shallow
        # copy is a deep one.
        return self.copy()

    def copy(self) -> DriverState:
        """A shallow copy (quicker than copy.copy's protocol: it runs every cycle)."""
        new = DriverState.__new__(DriverState)
        new.__dict__.update(self.__dict__)
        return new

    @property
    def serving(self) -> bool:
        """Whether the driver still publishes status and takes commands."""
        return self.stop is None


def _us(seconds: float) -> int:
    """Whole microseconds, as the driver compares its times (and no float rounding decides)."""
    return round(seconds * 1e6)


def _record_event(state: DriverState, event: Event) -> None:
    state.events = state.events + (event,)


def _stop(state: DriverState, t: float, q, v, kd, kind: str, reason: str, **fields) -> DriverState:
    """End the driver: record the stop, end a hold, and hold the arm where it stopped."""
    state.stop = Event(t, kind, -1, {"reason": reason, **fields})
    _record_event(state, state.stop)
    if state.expired and state.t_hold_start is not None:
        _end_hold(state, t)
    state.q_hold = q.copy()
    state.torque = -kd * v  # the holding controller's, at no position error yet
    return state


def _end_hold(state: DriverState, t: float) -> None:
    duration = t - state.t_hold_start
    state.held_s += duration
    state.longest_hold_s = max(state.longest_hold_s, duration)
    if state.hold_records and state.hold_records[-1][1] is None:  # this hold has a record
        state.hold_records = state.hold_records[:-1] + ((state.hold_records[-1][0], duration),)
    state.expired = False
    state.t_hold_start = None


def driver_cycle(
    rules: DriverRules,
    state: DriverState,
    *,
    t: float,
    arrived: int,
    command: np.ndarray | None,
    q: np.ndarray,
    v: np.ndarray,
    torque_external: np.ndarray,
) -> DriverState:
    """One cycle of the driver at time ``t``, as it runs after publishing the status of ``t``.

    Args:
        rules: the rules (validated).
        state: the state after the previous cycle (not modified).
        t: the cycle's time (s); the status of this cycle is counted as published.
        arrived: how many command messages arrived since the previous cycle; the driver takes
            the latest (its LCM subscription queues one) and the others are superseded.
        command: the latest message's 7 joint torques (N m), None for one without torques.
        q: measured joint positions (rad).
        v: estimated joint velocities (rad/s).
        torque_external: the robot's external joint torques (N m).

    Returns:
        The new state; its ``torque`` is what the driver sends (N m, added to the robot's
        gravity compensation), its ``stop`` the stop once one happened.
    """
    s = state.copy()
    q = np.asarray(q, dtype=float)
    v = np.asarray(v, dtype=float)
    kp, kd = rules.hold_gains()
    if s.q_hold is None:  # the position when the driver entered command state
        s.q_hold = q.copy()
    if not s.serving:  # the driver has ended: the arm holds where it stopped
        s.torque = -kp * (q - s.q_hold) - kd * v
        return s

    if s.t_first_status is None:
        s.t_first_status = t
    s.t_last_status = t
    s.statuses += 1

    # The commands first (the driver handles LCM before its FRI step).
    if arrived:
        since_first = t - s.t_first_status
        if _us(since_first) < _us(rules.start_command_guard_s):
            return _stop(
                s,
                t,
                q,
                v,
                kd,
                "driver_abort",
                GUARD_ABORT_REASON,
                since_first_status_s=since_first,
                guard_s=rules.start_command_guard_s,
            )
        if s.t_first_command is None:
            s.t_first_command = t
        s.commands += 1
        s.commands_superseded += arrived - 1
        s.t_last_command = t
        s.torque_command = None if command is None else np.asarray(command, dtype=float).copy()

    # The safety checks on the state of this cycle.
    limits = rules.external_torque_limits()
    if limits is not None:
        tau = np.asarray(torque_external, dtype=float)
        over = np.flatnonzero(np.abs(tau) > limits)
        if over.size:
            j = int(over[0])
            return _stop(
                s,
                t,
                q,
                v,
                kd,
                "driver_unsafe_state",
                "Robot0 is in an unsafe state.",
                joint=j + 1,
                torque_nm=float(tau[j]),
                limit_nm=float(limits[j]),
                joints_over=[int(i) + 1 for i in over],
            )
    q_stop = rules.joint_stop_limits_rad()
    if q_stop is not None:
        over = np.flatnonzero(np.abs(q) >= q_stop)
        if over.size:
            j = int(over[0])
            return _stop(
                s,
                t,
                q,
                v,
                kd,
                "driver_joint_limit",
                f"Joint {j + 1} within {rules.joint_limit_margin_deg:g} deg of its limit.",
                joint=j + 1,
                position_deg=float(np.degrees(q[j])),
                limit_deg=float(rules.joint_limits_deg[j]),
            )

    # The command, or the holding controller.
    valid = s.torque_command is not None
    expired = (
        valid
        and rules.command_expire_s is not None
        and _us(t - s.t_last_command) > _us(rules.command_expire_s)
    )
    if expired:
        valid = False
        if not s.expired:  # "Torque command expiration! Engaging holding controller."
            s.expired = True
            s.q_hold = q.copy()
            s.t_hold_start = t
            s.holds += 1
            if len(s.hold_records) < MAX_HOLD_RECORDS:
                s.hold_records = s.hold_records + ((t, None),)
            _record_event(
                s,
                Event(t, "driver_hold", -1, {"since_command_s": t - s.t_last_command}),
            )
    elif s.expired:  # "Received fresh command. Resuming nominal control."
        duration = t - s.t_hold_start
        _end_hold(s, t)
        _record_event(s, Event(t, "driver_resume", -1, {"held_s": duration}))
    if valid:
        s.torque = s.torque_command.copy()
    else:
        s.torque = -kp * (q - s.q_hold) - kd * v
    return s


def driver_report(rules: DriverRules, state: DriverState, *, t_now: float) -> dict:
    """What the driver did, JSON-able: the rules, the counts and first times, every hold (the
    first MAX_HOLD_RECORDS; one still holding lasts until ``t_now``), and the stop with its
    reason, or None. ``statuses`` counts the cycles run, one status each (at the end of a run
    the status of ``t_now`` may be out before its cycle)."""
    holds = [
        {"t_s": t, "duration_s": (t_now - t) if d is None else d, "ended": d is not None}
        for t, d in state.hold_records
    ]
    held_s = state.held_s
    longest = state.longest_hold_s
    if state.expired and state.t_hold_start is not None:
        held_s += t_now - state.t_hold_start
        longest = max(longest, t_now - state.t_hold_start)
    limits = rules.external_torque_limits()
    q_stop = rules.joint_stop_limits_rad()
    return {
        "rules": {
            "status_period_s": rules.status_period_s,
            "start_command_guard_s": rules.start_command_guard_s,
            "command_expire_s": rules.command_expire_s,
            "hold_kp": rules.hold_gains()[0].tolist(),
            "hold_kd": rules.hold_gains()[1].tolist(),
            "external_torque_limits_nm": None if limits is None else limits.tolist(),
            "joint_stop_limits_deg": None if q_stop is None else np.degrees(q_stop).tolist(),
        },
        "serving": state.serving,
        "statuses": state.statuses,
        "t_first_status_s": state.t_first_status,
        "commands": state.commands,
        "commands_superseded": state.commands_superseded,
        "t_first_command_s": state.t_first_command,
        "first_command_after_first_status_s": None
        if state.t_first_command is None
        else state.t_first_command - state.t_first_status,
        "expiry_holds": {
            "count": state.holds,
            "holding_now": state.expired,
            "total_s": held_s,
            "longest_s": longest,
            "holds": holds,
        },
        "stop": None
        if state.stop is None
        else {"kind": state.stop.kind, "t_s": state.stop.time, **state.stop.fields},
    }


def stop_event(report: dict) -> Event | None:
    """The stop of a :func:`driver_report` as its Event again (None: no stop)."""
    stop = report.get("stop")
    if stop is None:
        return None
    fields = {k: v for k, v in stop.items() if k not in ("kind", "t_s")}
    return Event(stop["t_s"], stop["kind"], -1, fields)


def describe_driver_event(event: Event) -> str:
    """One line for people (robot-sim's stderr) of a driver event."""
    f = event.fields
    if event.kind == "driver_hold":
        return (
            f"command expired ({f['since_command_s'] * 1e3:.0f} ms since the last): "
            "engaging the holding controller"
        )
    if event.kind == "driver_resume":
        return f"fresh command: resuming nominal control (held {f['held_s'] * 1e3:.0f} ms)"
    if event.kind == "driver_abort":
        return (
            f"{f['reason']} (a command {f['since_first_status_s'] * 1e3:.0f} ms after the "
            f"first status, guard {f['guard_s'] * 1e3:.0f} ms)"
        )
    if event.kind == "driver_unsafe_state":
        return (
            f"{f['reason']} External torque {f['torque_nm']:.1f} N m on joint {f['joint']} "
            f"(limit {f['limit_nm']:.1f} N m)"
        )
    if event.kind == "driver_joint_limit":
        return f"{f['reason']} (at {f['position_deg']:.2f} deg, limit {f['limit_deg']:g} deg)"
    return f"{event.kind} {f}"
