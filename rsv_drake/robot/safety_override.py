"""``SafetyOverride``: applies the SafetySupervisor's action to a planner's desired-pose stream.

Between a planner (a :class:`~rsv_drake.robot.pose_source.DesiredPoseSource`, the scan's
guidance) and the :class:`~rsv_drake.robot.impedance.CartesianImpedanceController`:

- NONE: the planner's pose, velocity, acceleration and force-control flag pass unchanged;
- PAUSE, HOLD: the supervisor's ``hold_pose`` at rest, force control as the planner says (the
  probe keeps its contact); the planner should itself stop advancing while ``action`` >= PAUSE;
- RETRACT, or STOP for stale status (``retract`` = 1): ``hold_pose`` moved along its own -z by
  ``retract_m`` on a smooth (smoothstep) profile over ``retract_s``, force control off;
- STOP otherwise: ``hold_pose`` (the measured pose at the stop) at rest, force control off.

:func:`AddSafety` wires a supervisor and an override into a builder.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import DiagramBuilder, LeafSystem, OutputPort

from rsv_drake.errors import RsvError
from rsv_drake.robot.safety_rules import Action, SafetyLimits
from rsv_drake.robot.safety_supervisor import SafetyConfig, SafetySupervisor


def retract_profile(tau: float, distance_m: float, duration_s: float) -> tuple[float, float, float]:
    """Lift-off distance (m), its rate (m/s) and acceleration (m/s^2) at ``tau`` s into a
    smoothstep retract of ``distance_m`` over ``duration_s``."""
    if tau <= 0:
        return 0.0, 0.0, 0.0
    if tau >= duration_s:
        return distance_m, 0.0, 0.0
    u = tau / duration_s
    return (
        distance_m * u * u * (3 - 2 * u),
        distance_m * 6 * u * (1 - u) / duration_s,
        distance_m * (6 - 12 * u) / duration_s**2,
    )


class SafetyOverride(LeafSystem):
    """Desired pose, velocity, acceleration and force-control flag after the safety action.

    .. pydrake_system::

        name: SafetyOverride
        input_ports:
        - desired_pose
        - desired_velocity (optional)
        - desired_acceleration (optional)
        - force_control (optional)
        - action
        - retract
        - hold_pose
        - hold_since
        output_ports:
        - desired_pose
        - desired_velocity
        - desired_acceleration
        - force_control

    See the module docstring for the behaviour per action. Velocities and accelerations are
    [w; v] of P in W (rad/s, m/s; rad/s^2, m/s^2).

    Args:
        retract_m: lift-off distance along the probe's -z (m).
        retract_s: duration of the lift-off (s).
    """

    def __init__(self, *, retract_m: float = 0.03, retract_s: float = 0.6):
        super().__init__()
        if retract_m < 0 or retract_s <= 0:
            raise RsvError("retract distance must be >= 0 m and retract time > 0 s")
        self._d, self._T = float(retract_m), float(retract_s)
        rt = AbstractValue.Make(RigidTransform())
        self._X_d = self.DeclareAbstractInputPort("desired_pose", rt)
        self._V_d = self.DeclareVectorInputPort("desired_velocity", 6)
        self._A_d = self.DeclareVectorInputPort("desired_acceleration", 6)
        self._fc = self.DeclareVectorInputPort("force_control", 1)
        self._action = self.DeclareVectorInputPort("action", 1)
        self._retract = self.DeclareVectorInputPort("retract", 1)
        self._hold = self.DeclareAbstractInputPort("hold_pose", rt)
        self._since = self.DeclareVectorInputPort("hold_since", 1)
        self.DeclareAbstractOutputPort(
            "desired_pose", lambda: AbstractValue.Make(RigidTransform()), self._calc_pose
        )
        self.DeclareVectorOutputPort("desired_velocity", 6, lambda c, o: self._calc_rate(c, o, 1))
        self.DeclareVectorOutputPort(
            "desired_acceleration", 6, lambda c, o: self._calc_rate(c, o, 2)
        )
        self.DeclareVectorOutputPort("force_control", 1, self._calc_force_control)

    def _mode(self, context) -> str:
        action = Action(int(round(self._action.Eval(context)[0])))
        if action == Action.NONE:
            return "pass"
        if action <= Action.HOLD:
            return "hold"
        return "retract" if self._retract.Eval(context)[0] > 0.5 else "stop"

    def _lift(self, context) -> tuple[float, float, float]:
        tau = context.get_time() - float(self._since.Eval(context)[0])
        return retract_profile(tau, self._d, self._T)

    def _calc_pose(self, context, output) -> None:
        mode = self._mode(context)
        if mode == "pass":
            output.set_value(self._X_d.Eval(context))
            return
        X_WH = self._hold.Eval(context)
        if mode == "retract":
            X_WH = X_WH @ RigidTransform([0.0, 0.0, -self._lift(context)[0]])
        output.set_value(X_WH)

    def _calc_rate(self, context, output, order: int) -> None:
        mode = self._mode(context)
        if mode == "pass":
            port = self._V_d if order == 1 else self._A_d
            output.SetFromVector(port.Eval(context) if port.HasValue(context) else np.zeros(6))
            return
        rate = np.zeros(6)
        if mode == "retract":
            z_W = self._hold.Eval(context).rotation().col(2)
            rate[3:] = -z_W * self._lift(context)[order]
        output.SetFromVector(rate)

    def _calc_force_control(self, context, output) -> None:
        mode = self._mode(context)
        if mode in ("pass", "hold"):
            on = float(self._fc.Eval(context)[0]) if self._fc.HasValue(context) else 1.0
        else:
            on = 0.0
        output.SetAtIndex(0, on)


@dataclass
class SafetyLayer:
    """A supervisor and its override, wired (see :func:`AddSafety`)."""

    supervisor: SafetySupervisor
    override: SafetyOverride
    limits: SafetyLimits


def AddSafety(  # noqa: N802 - Drake's naming for functions that add systems
    builder: DiagramBuilder,
    config: SafetyConfig,
    *,
    limits: SafetyLimits,
    station,
    estimator,
    controller,
    desired_pose: OutputPort,
    desired_velocity: OutputPort | None = None,
    desired_acceleration: OutputPort | None = None,
    force_control: OutputPort | None = None,
    image_time: OutputPort | None = None,
    period_s: float = 0.005,
) -> SafetyLayer:
    """Add a SafetySupervisor and a SafetyOverride between a planner and the controller.

    The supervisor reads the station (``iiwa.position_measured``, ``iiwa.velocity_estimated``,
    ``iiwa.status_time``), the frames' times (``image_time``, the station's ``us.image_time``
    where there is an image source) and the estimator (``probe.pose``,
    ``probe.contact_force``); the override feeds the controller's ``desired_pose``,
    ``desired_velocity``, ``desired_acceleration`` and ``force_control``. A planner signal left
    None leaves the override's port unconnected (zero rates, force control on). The
    supervisor's ``external_stop`` input is left for the caller (unconnected: no stop).

    Args:
        builder: the builder holding station, estimator and controller.
        config: the scenario's safety settings (retract motion).
        limits: the rules' limits (:meth:`SafetyConfig.limits`).
        station, estimator, controller: systems already in ``builder``.
        desired_pose ... image_time: the planner's signals and the frames' times.
        period_s: supervisor period (s): the robot's status period.

    Returns:
        SafetyLayer with both systems and the limits.
    """
    sup = builder.AddNamedSystem("safety_supervisor", SafetySupervisor(limits, period_s=period_s))
    ovr = builder.AddNamedSystem(
        "safety_override", SafetyOverride(retract_m=config.retract_m, retract_s=config.retract_s)
    )
    for name in ("iiwa.position_measured", "iiwa.velocity_estimated", "iiwa.status_time"):
        builder.Connect(station.GetOutputPort(name), sup.GetInputPort(name))
    if image_time is not None:
        builder.Connect(image_time, sup.GetInputPort("us.image_time"))
    for name in ("probe.pose", "probe.contact_force"):
        builder.Connect(estimator.GetOutputPort(name), sup.GetInputPort(name))
    for name in ("action", "retract", "hold_pose", "hold_since"):
        builder.Connect(sup.GetOutputPort(name), ovr.GetInputPort(name))
    builder.Connect(desired_pose, ovr.GetInputPort("desired_pose"))
    builder.Connect(desired_pose, sup.GetInputPort("desired_pose"))
    for source, name in (
        (desired_velocity, "desired_velocity"),
        (desired_acceleration, "desired_acceleration"),
        (force_control, "force_control"),
    ):
        if source is not None:
            builder.Connect(source, ovr.GetInputPort(name))
    for name in ("desired_pose", "desired_velocity", "desired_acceleration", "force_control"):
        builder.Connect(ovr.GetOutputPort(name), controller.GetInputPort(name))
    return SafetyLayer(sup, ovr, limits)
