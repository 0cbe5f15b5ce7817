"""``SafetySupervisor``: the safety rules of :mod:`rsv_drake.robot.safety_rules` in the diagram.

Used in simulation and on hardware alike: it reads only what a real system measures (joints,
the probe pose and force from the estimator, the robot's status stamps, image times, an external
stop). Every ``period_s`` it evaluates the rules, latches RETRACT and STOP (they are never
cleared by the rules going quiet), freezes the pose to hold at the onset of each hold, and
appends an event at every rise of the action (and when a HOLD or PAUSE clears).

Staleness is measured on this diagram's clock: the supervisor notes when ``iiwa.status_time``
(the robot's stamp of its last status, on the robot's clock) or ``us.image_time`` last changed.
Arrival on our clock, not the robot's stamp, is what counts: a stall of this process must not
make the robot look stale once the messages waiting for it are read (mapping stamps through a
best-case clock offset would). Unconnected, both count as always fresh (a simulation without
images).

:class:`SafetyConfig` is the scenario's ``safety``: the rules' limits and the workspace box's
margins; :meth:`SafetyConfig.limits` turns it into the rules' :class:`SafetyLimits` (joint limits
from the model, a workspace box around the neck).
:class:`rsv_drake.robot.safety_override.SafetyOverride` applies the supervisor's action to a
desired-pose stream, and :func:`rsv_drake.robot.safety_override.AddSafety` wires both between a
planner and the controller. Events are :class:`rsv_drake.events.Event` records with the fields
``action`` (the :class:`Action` name after the event) and ``causes`` (most severe first).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import LeafSystem

from rsv_drake.errors import DefinitionError
from rsv_drake.events import Event
from rsv_drake.robot.safety_rules import (
    Action,
    SafetyInputs,
    SafetyLimits,
    SafetyVerdict,
    evaluate_safety,
)
from rsv_drake.state_values import SharedDict
from rsv_drake.timing import timed

STALE_STATUS_CAUSE = "no robot status"  # the causes that make a STOP retract as well


@dataclass
class SafetyConfig:
    """The scenario's ``safety``: limits of the rules (:mod:`rsv_drake.robot.safety_rules`; the
    defaults are those of ../shared/facts/clinical.md) and the workspace box's margins."""

    force_hold_n: float = 15.0  # hold the pose and retract above this probe force
    force_stop_n: float = 25.0  # stop above this force
    joint_margin_rad: float = 0.035  # stop within this of a joint limit (2 degrees)
    velocity_fraction: float = 0.9  # stop above this fraction of a joint's speed limit
    status_hold_periods: int = 3  # hold when the robot's status is this many periods late
    status_stop_s: float = 0.1  # stop (and retract) after this long without robot status
    image_pause_s: float = 0.5  # pause the sweep after this long without a new frame
    # The workspace box (see limits()): margins around the neck (m).
    lateral_margin_m: float = 0.08
    end_margin_m: float = 0.0
    above_m: float = 0.20
    retract_m: float = 0.03  # lift-off distance of a retract along the probe's -z
    retract_s: float = 0.6  # its duration

    def validate(self) -> None:
        if not 0 < self.force_hold_n < self.force_stop_n:
            raise DefinitionError(
                "safety: need 0 < force_hold_n < force_stop_n, got "
                f"{self.force_hold_n} and {self.force_stop_n}"
            )
        for name in ("status_stop_s", "image_pause_s", "retract_s", "above_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise DefinitionError(f"safety.{name} must be positive, got {value}")
        if self.status_hold_periods < 1 or not 0 < self.velocity_fraction <= 1:
            raise DefinitionError(
                "safety.status_hold_periods must be >= 1 and velocity_fraction in (0, 1]"
            )
        if min(self.joint_margin_rad, self.lateral_margin_m, self.end_margin_m, self.retract_m) < 0:
            raise DefinitionError("safety margins and retract_m must be >= 0")

    def limits(
        self,
        *,
        neck,
        X_WN: RigidTransform,
        controller_plant: MultibodyPlant,
        status_period_s: float,
    ) -> SafetyLimits:
        """The rules' limits: joint position and velocity limits from ``controller_plant`` and a
        workspace box over the neck (a :class:`~rsv_drake.phantom.neck.NeckGeometry` placed at
        ``X_WN``), which the probe origin (the centre of its face) must stay in.

        The box, in N: along the neck axis its length plus ``end_margin_m`` at each end;
        sideways its width plus ``lateral_margin_m`` on each side (centering may move the probe
        past the lobes); from the neck's mid-height (no scan pose puts the probe face below the
        widest part of the neck) up to ``above_m`` over its top. It is then bounded in W
        (axis-aligned). A probe that runs off an end of the neck, pressed along its axis with
        nothing under it, stops at the edge instead of sliding down past the end until something
        pushes back (a non-expert study placement did: 21.7 N, then 29.2 N, before the force
        rules stopped it).
        """
        g = neck
        lo_N = np.array(
            [-g.length_m / 2 - self.end_margin_m, -g.semi_axis_y_m - self.lateral_margin_m, 0.0]
        )
        hi_N = np.array(
            [g.length_m / 2 + self.end_margin_m, g.semi_axis_y_m + self.lateral_margin_m, 0.0]
        )
        hi_N[2] = g.semi_axis_z_m + self.above_m
        corners = np.array(
            [
                [x, y, z]
                for x in (lo_N[0], hi_N[0])
                for y in (lo_N[1], hi_N[1])
                for z in (0.0, hi_N[2])
            ]
        )
        p_W = (X_WN.rotation().matrix() @ corners.T).T + X_WN.translation()
        lo, hi = p_W.min(axis=0), p_W.max(axis=0)
        return SafetyLimits(
            force_hold_n=self.force_hold_n,
            force_stop_n=self.force_stop_n,
            workspace_min_m=lo.tolist(),
            workspace_max_m=hi.tolist(),
            joint_lower_rad=controller_plant.GetPositionLowerLimits().tolist(),
            joint_upper_rad=controller_plant.GetPositionUpperLimits().tolist(),
            joint_velocity_limit_rad_s=controller_plant.GetVelocityUpperLimits().tolist(),
            joint_margin_rad=self.joint_margin_rad,
            velocity_fraction=self.velocity_fraction,
            status_period_s=status_period_s,
            status_hold_periods=self.status_hold_periods,
            status_stop_s=self.status_stop_s,
            image_pause_s=self.image_pause_s,
        )


def is_stale_status_stop(event: Event) -> bool:
    """Whether a safety event is a STOP for lost robot status (a STOP that also retracts)."""
    return event.get("action") == Action.STOP.name and any(
        c.startswith(STALE_STATUS_CAUSE) for c in event.get("causes", ())
    )


def _mode(action: Action) -> str:
    if action >= Action.RETRACT:
        return "safe"
    if action >= Action.PAUSE:
        return "hold"
    return "pass"


class SafetySupervisor(LeafSystem):
    """Evaluates the safety rules periodically and latches what must stay latched.

    .. pydrake_system::

        name: SafetySupervisor
        input_ports:
        - iiwa.position_measured
        - iiwa.velocity_estimated
        - probe.pose
        - probe.contact_force
        - desired_pose (optional)
        - iiwa.status_time (optional)
        - us.image_time (optional)
        - external_stop (optional)
        output_ports:
        - action
        - retract
        - hold_pose
        - hold_since
        - events

    ``action`` (1) is the current :class:`Action` value: the most severe of the latched one and
    the rules' verdict now. ``retract`` (1) is 1 once the probe must lift off: a RETRACT, or a
    STOP for stale robot status. ``hold_pose`` is the pose frozen at the onset of the current
    hold (PAUSE or HOLD: ``desired_pose`` at that time, or the measured ``probe.pose`` when it
    is unconnected) or of the retract / stop (the measured ``probe.pose``); ``hold_since`` (1)
    that onset time (s). ``events`` is the list of :class:`~rsv_drake.events.Event` so far
    (fields ``action``, the Action's name, and ``causes``).
    ``external_stop`` (1): above 0.5 stops.

    Args:
        limits: the rules' limits (see :meth:`SafetyConfig.limits`).
        period_s: evaluation period (s); the robot status period is a good choice.
        num_joints: number of arm joints.
    """

    def __init__(self, limits: SafetyLimits, *, period_s: float = 0.005, num_joints: int = 7):
        super().__init__()
        self._limits = limits
        n = num_joints
        self._q = self.DeclareVectorInputPort("iiwa.position_measured", n)
        self._v = self.DeclareVectorInputPort("iiwa.velocity_estimated", n)
        self._X = self.DeclareAbstractInputPort("probe.pose", AbstractValue.Make(RigidTransform()))
        self._f = self.DeclareVectorInputPort("probe.contact_force", 1)
        self._X_d = self.DeclareAbstractInputPort(
            "desired_pose", AbstractValue.Make(RigidTransform())
        )
        self._status = self.DeclareVectorInputPort("iiwa.status_time", 1)
        self._image = self.DeclareVectorInputPort("us.image_time", 1)
        self._stop = self.DeclareVectorInputPort("external_stop", 1)
        self._state = self.DeclareAbstractState(AbstractValue.Make(self._initial_state()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_s, 0.0, self._update)
        ticket = {self.abstract_state_ticket(self._state)}
        self.DeclareVectorOutputPort(
            "action",
            1,
            lambda c, out: out.SetAtIndex(0, float(self._get(c)["action"])),
            prerequisites_of_calc=ticket,
        )
        self.DeclareVectorOutputPort(
            "retract",
            1,
            lambda c, out: out.SetAtIndex(0, float(self._get(c)["retract"])),
            prerequisites_of_calc=ticket,
        )
        self.DeclareAbstractOutputPort(
            "hold_pose",
            lambda: AbstractValue.Make(RigidTransform()),
            lambda c, out: out.set_value(self._get(c)["hold_pose"]),
            prerequisites_of_calc=ticket,
        )
        self.DeclareVectorOutputPort(
            "hold_since",
            1,
            lambda c, out: out.SetAtIndex(0, self._get(c)["hold_since"]),
            prerequisites_of_calc=ticket,
        )
        self.DeclareAbstractOutputPort(
            "events",
            lambda: AbstractValue.Make([]),
            lambda c, out: out.set_value(list(self._get(c)["events"])),
            prerequisites_of_calc=ticket,
        )

    @staticmethod
    def _initial_state() -> dict:
        return SharedDict(
            {
                "started": False,
                "action": Action.NONE,
                "latched": Action.NONE,
                "retract": False,
                "hold_pose": RigidTransform(),
                "hold_since": 0.0,
                "status_value": None,
                "status_arrival": 0.0,
                "image_value": None,
                "image_arrival": 0.0,
                "events": (),
                "verdict": SafetyVerdict(Action.NONE, ()),
            }
        )

    def _get(self, context) -> dict:
        return context.get_abstract_state(self._state).get_value()

    def events(self, context) -> list[Event]:
        """The events so far (``context``: this system's context)."""
        return list(self._get(context)["events"])

    def last_status_arrival(self, context) -> float:
        """This diagram's time (s) at which the last new robot status was seen."""
        return float(self._get(context)["status_arrival"])

    @timed("supervisor")
    def _update(self, context, state) -> None:
        t = context.get_time()
        s = dict(self._get(context))
        if not s["started"]:  # the clocks of staleness start at the first evaluation
            s.update(started=True, status_arrival=t, image_arrival=t)
        if self._status.HasValue(context):
            v = float(self._status.Eval(context)[0])
            if v != s["status_value"]:
                s["status_value"], s["status_arrival"] = v, t
            last_status = s["status_arrival"]
        else:
            last_status = t
        if self._image.HasValue(context):
            v = float(self._image.Eval(context)[0])
            if v >= 0 and v != s["image_value"]:
                s["image_value"], s["image_arrival"] = v, t
            last_image = s["image_arrival"]
        else:
            last_image = t
        X_WP = self._X.Eval(context)
        verdict = evaluate_safety(
            SafetyInputs(
                time_s=t,
                force_n=float(self._f.Eval(context)[0]),
                p_WP=X_WP.translation(),
                q=self._q.Eval(context),
                v=self._v.Eval(context),
                last_status_time_s=last_status,
                last_image_time_s=last_image,
                external_stop=self._stop.HasValue(context) and self._stop.Eval(context)[0] > 0.5,
            ),
            self._limits,
        )
        if verdict.action >= Action.RETRACT:
            s["latched"] = max(s["latched"], verdict.action)
        if verdict.action == Action.RETRACT or (
            verdict.action == Action.STOP
            and any(c.startswith(STALE_STATUS_CAUSE) for c in verdict.causes)
        ):
            s["retract"] = True
        previous = s["action"]
        action = Action(max(s["latched"], verdict.action))
        if _mode(action) != _mode(previous) and _mode(action) != "pass":
            if _mode(action) == "hold":
                held = self._X_d.Eval(context) if self._X_d.HasValue(context) else X_WP
            else:
                held = X_WP  # where the probe is, not where it was asked to go
            s["hold_pose"], s["hold_since"] = RigidTransform(held), t
        events = list(s["events"])
        if action > previous:
            causes = list(verdict.causes) or ["latched"]
            kind = f"safety_{action.name.lower()}"
            events.append(Event(t, kind, -1, {"action": action.name, "causes": causes}))
        elif action == Action.NONE and previous != Action.NONE:
            causes = ["all rules quiet"]
            events.append(Event(t, "safety_clear", -1, {"action": "NONE", "causes": causes}))
        s.update(action=action, events=tuple(events), verdict=verdict)
        state.get_mutable_abstract_state(self._state).set_value(SharedDict(s))


def stale_status_latencies(events: list[Event], last_status_arrival_s: float, limits: SafetyLimits):
    """When a STOP for stale robot status is among the supervisor's ``events``: the time (s) of
    the last status seen, the hold and stop limits (s) and how long after each limit the HOLD
    and the STOP tripped (s); otherwise None."""
    stops = [e for e in events if is_stale_status_stop(e)]
    if not stops:
        return None
    last = last_status_arrival_s
    hold_limit = limits.status_hold_periods * limits.status_period_s
    first_hold = next(
        (e for e in events if e.time > last and Action[e.get("action", "NONE")] >= Action.HOLD),
        None,
    )
    return {
        "last_status_arrival_s": last,
        "hold_limit_s": hold_limit,
        "stop_limit_s": limits.status_stop_s,
        "hold_trip_latency_s": None if first_hold is None else first_hold.time - last - hold_limit,
        "stop_trip_latency_s": stops[0].time - last - limits.status_stop_s,
    }
