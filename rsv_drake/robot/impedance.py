"""CartesianImpedanceController: impedance in x, y and rotations, force control along probe z.

The control law (all at the probe face frame P, torque mode; the driver adds gravity)::

    [M_P; F_xy] = K e - D (V_P - V_dP) + Lambda A_dP     impedance on rotations and P's x, y
    F_z  = f_d + k_p (f_d - f) + I - D_z v_z             I' = k_i (f_d - f), |I| <= I_max
           - (Lambda^-1)_z,* [M_P; F_xy] / (Lambda^-1)_zz   (no z acceleration from the others)
    D    = Z^1/2 (L K^1/2 + K^1/2 L) Z^1/2               Z = diag(zeta), L = Lambda^1/2
    tau  = J^T [R_WP M_P; R_WP F_P]
           + (I - J^T (J J^T)^-1 J) (K_q (q_0 - q) - D_q v) - d_q v,   clipped to the limits

Lambda is the Cartesian inertia at P in P's axes (from our model, reflected rotor inertia
included); e the pose error in P's axes; V_dP, A_dP the desired velocity and acceleration.

f is the measured contact force along P's z (from ``torque_external`` through the Jacobian),
f_d the force setpoint, ramped from 0 over ``force_ramp_s`` after start so that the probe, placed
on the skin, settles without a force overshoot. The integral term removes the steady error that a
model error in the gravity compensation (the probe mass in the robot's load data) would leave; a
bias in the force estimate itself (torque_external from the same wrong load data) it cannot see.
Decoupling the force axis through Lambda^-1 keeps tilts and slides from pumping the contact.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import BasicVector, LeafSystem

from rsv_drake.errors import DefinitionError
from rsv_drake.robot.impedance_law import gains_of, impedance_torque
from rsv_drake.robot.kinematics import probe_pose_and_jacobian, rotation_error
from rsv_drake.robot.models import probe_face_frame
from rsv_drake.timing import timed

# Discrete state layout: [force integral, torque command (n), force control on (1/0),
# time of the last switch to force control, measured force at that switch].
_I = 0
_ZERO_6 = np.zeros(6)


@dataclass
class ControllerParams:
    """Gains of the Cartesian impedance / force controller (SI units)."""

    control_period_s: float = 0.005  # update period: the LCM iiwa status period (FRI: 1-5 ms)
    force_setpoint_n: float = 5.0  # contact force along probe z
    force_ramp_s: float = 0.5  # the setpoint ramps up from 0 over this time
    # Per-axis stiffness in P: rotations about x, y, z (N m/rad) then translations x, y, z (N/m);
    # translation z is force-controlled, so its stiffness is unused.
    stiffness: list[float] = field(default_factory=lambda: [80.0, 80.0, 40.0, 1500.0, 1500.0, 0.0])
    # Per-axis damping ratios (as KUKA's Cartesian impedance, 0.1-1): D = 2 zeta sqrt(K Lambda)
    # with Lambda the Cartesian inertia at P (reflected rotor inertia included); z unused.
    damping_ratio: list[float] = field(default_factory=lambda: [0.8, 0.8, 0.8, 0.8, 0.8, 0.0])
    force_axis_damping: float = 400.0  # N s/m along P's z (free-space approach: f_d / D_z)
    force_kp: float = 2.0  # proportional gain on the force error (N/N)
    force_ki: float = 15.0  # integral gain on the force error (1/s)
    integral_limit_n: float = 4.0  # anti-windup bound on the integral term
    posture_stiffness: float = 4.0  # null-space pull to q_nominal (N m/rad)
    posture_damping: float = 6.0  # null-space damping (N m s/rad)
    joint_damping: float = 0.3  # joint-space damping on all joints (N m s/rad)
    torque_limit_fraction: float = 0.8  # of the joint torque limits in the facts table
    free_z_stiffness: float = 1500.0  # N/m along P's z when force control is off (lift-off)
    free_z_damping_ratio: float = 0.8


class CartesianImpedanceController(LeafSystem):
    """Cartesian impedance with a force setpoint along the probe axis, in torque mode.

    .. pydrake_system::

        name: CartesianImpedanceController
        input_ports:
        - iiwa.position_measured
        - iiwa.velocity_estimated
        - probe.contact_force
        - desired_pose
        - desired_velocity (optional)
        - desired_acceleration (optional)
        - force_setpoint (optional)
        - force_control (optional)
        output_ports:
        - iiwa.torque
        - force_setpoint_applied

    ``desired_pose`` is the desired X_WP (RigidTransform); its z (along P's axis) is ignored,
    force control sets it. ``desired_velocity`` (6: [w; v] of P in W) is its rate, zero when
    unconnected; damping acts on the velocity error so a moving target is tracked without lag.
    ``desired_acceleration`` (6, in W) adds the inertial feed-forward Lambda A_d (rotations and
    P's x, y) so that starting and stopping a motion does not shake the contact.
    ``force_setpoint`` (N) overrides ``params.force_setpoint_n`` when
    connected. ``force_control`` (1 or 0, default 1) switches P's z between force control and
    impedance (stiffness ``params.free_z_stiffness``, for lift-off and moves through free space,
    where the desired pose's z is tracked); on each switch back to force control the integral
    restarts and the setpoint ramps from the measured force over ``force_ramp_s``.
    ``iiwa.torque`` (N m) is held between updates every ``params.control_period_s``
    (one period of delay, as over FRI). ``force_setpoint_applied`` is the ramped setpoint (N).

    Args:
        controller_plant: finalized plant with only the iiwa and the probe (our model).
        params: gains (see ControllerParams).
        q_nominal: null-space posture (7 rad).
        start_time: the force ramp starts here (s).
    """

    def __init__(
        self,
        controller_plant: MultibodyPlant,
        params: ControllerParams,
        *,
        q_nominal: np.ndarray,
        start_time: float = 0.0,
    ):
        super().__init__()
        n = controller_plant.num_positions()
        q_nominal = np.asarray(q_nominal, dtype=float)
        if q_nominal.shape != (n,):
            raise DefinitionError(f"q_nominal must have {n} values, got {q_nominal.shape}")
        self._plant = controller_plant
        self._context = controller_plant.CreateDefaultContext()
        self._frame_P = probe_face_frame(controller_plant)
        self._p = params
        self._q0 = q_nominal
        self._t0 = float(start_time)
        self._K = np.asarray(params.stiffness, dtype=float)
        self._zeta = np.asarray(params.damping_ratio, dtype=float)
        self._gains = gains_of(params)
        limits = np.array(
            [
                controller_plant.get_joint_actuator(i).effort_limit()
                for i in controller_plant.GetJointActuatorIndices()
            ]
        )
        self._tau_max = params.torque_limit_fraction * limits
        self._q = self.DeclareVectorInputPort("iiwa.position_measured", n)
        self._v = self.DeclareVectorInputPort("iiwa.velocity_estimated", n)
        self._f = self.DeclareVectorInputPort("probe.contact_force", 1)
        self._X_d = self.DeclareAbstractInputPort(
            "desired_pose", AbstractValue.Make(RigidTransform())
        )
        self._V_d = self.DeclareVectorInputPort("desired_velocity", 6)
        self._A_d = self.DeclareVectorInputPort("desired_acceleration", 6)
        self._f_set = self.DeclareVectorInputPort("force_setpoint", 1)
        self._fc = self.DeclareVectorInputPort("force_control", 1)
        self._n = n
        self._state = self.DeclareDiscreteState(
            np.concatenate([np.zeros(1 + n), [1.0, self._t0, 0.0]])
        )
        self.DeclarePeriodicDiscreteUpdateEvent(params.control_period_s, 0.0, self._update)
        self.DeclareVectorOutputPort(
            "iiwa.torque", n, self._calc_torque, prerequisites_of_calc={self.xd_ticket()}
        )
        self.DeclareVectorOutputPort("force_setpoint_applied", 1, self._calc_setpoint)

    def set_force_integral(self, context, integral_n: float) -> None:
        """Preset the integral term (N), e.g. to resume a scan without a new ramp."""
        context.get_mutable_discrete_state(self._state).SetAtIndex(_I, integral_n)

    def _setpoint(self, context, x: np.ndarray | None = None) -> float:
        f = (
            float(self._f_set.Eval(context)[0])
            if self._f_set.HasValue(context)
            else self._p.force_setpoint_n
        )
        if x is None:
            x = context.get_discrete_state(self._state).value()
        t_switch, f0 = x[2 + self._n], x[3 + self._n]
        t = context.get_time() - t_switch
        ramp = 1.0 if self._p.force_ramp_s <= 0 else min(max(t / self._p.force_ramp_s, 0.0), 1.0)
        # Smoothstep ramp: zero rate at both ends keeps the contact transient small.
        return f0 + (f - f0) * ramp * ramp * (3 - 2 * ramp)

    def _force_control(self, context) -> bool:
        return not self._fc.HasValue(context) or float(self._fc.Eval(context)[0]) > 0.5

    def _calc_setpoint(self, context, output: BasicVector) -> None:
        output.SetFromVector([self._setpoint(context)])

    def _calc_torque(self, context, output: BasicVector) -> None:
        output.SetFromVector(context.get_discrete_state(self._state).value()[1 : 1 + self._n])

    @timed("controller")
    def _update(self, context, discrete_state) -> None:
        p = self._p
        q = self._q.Eval(context)
        v = self._v.Eval(context)
        f_meas = float(self._f.Eval(context)[0])
        X_WPd = self._X_d.Eval(context)
        X_WP, J = probe_pose_and_jacobian(self._plant, self._context, self._frame_P, q)
        # The plant context holds q (set just above).
        M = self._plant.CalcMassMatrix(self._context)
        e_R_W = rotation_error(X_WPd.rotation(), X_WP.rotation())
        e_p_W = X_WPd.translation() - X_WP.translation()

        x = context.get_discrete_state(self._state).value().copy()
        force_on = self._force_control(context)
        if force_on and x[1 + self._n] < 0.5:  # back to force control: ramp from here
            x[_I] = 0.0
            x[2 + self._n] = context.get_time()
            x[3 + self._n] = max(0.0, f_meas)
        f_d = self._setpoint(context, x)
        err = f_d - f_meas if force_on else 0.0
        integral = min(
            max(float(x[_I] + p.force_ki * err * p.control_period_s), -p.integral_limit_n),
            p.integral_limit_n,
        )
        if not force_on:
            integral = 0.0
        use_V_d = self._V_d.HasValue(context)
        use_A_d = self._A_d.HasValue(context)
        tau = impedance_torque(
            J,
            X_WP.rotation().matrix(),
            M,
            v,
            q,
            self._q0,
            e_R_W,
            e_p_W,
            self._V_d.Eval(context) if use_V_d else _ZERO_6,
            self._A_d.Eval(context) if use_A_d else _ZERO_6,
            use_V_d,
            use_A_d,
            force_on,
            f_d,
            err,
            integral,
            self._K,
            self._zeta,
            self._gains,
            self._tau_max,
        )
        discrete_state.get_mutable_vector(self._state).SetFromVector(
            np.concatenate([[integral], tau, [float(force_on)], x[2 + self._n :]])
        )


def AddImpedanceController(  # noqa: N802 - Drake's naming for functions that add systems
    builder,
    params: ControllerParams,
    *,
    station,
    estimator,
    controller_plant: MultibodyPlant,
    q_nominal: np.ndarray,
) -> CartesianImpedanceController:
    """Add a :class:`CartesianImpedanceController` named ``controller`` between the station and
    its ``iiwa.torque`` input, with the estimator's contact force; the caller connects the
    desired pose, velocity, acceleration, ``force_control`` and ``force_setpoint``."""
    ctrl = builder.AddNamedSystem(
        "controller", CartesianImpedanceController(controller_plant, params, q_nominal=q_nominal)
    )
    for name in ("iiwa.position_measured", "iiwa.velocity_estimated"):
        builder.Connect(station.GetOutputPort(name), ctrl.GetInputPort(name))
    builder.Connect(
        estimator.GetOutputPort("probe.contact_force"), ctrl.GetInputPort("probe.contact_force")
    )
    builder.Connect(ctrl.GetOutputPort("iiwa.torque"), station.GetInputPort("iiwa.torque"))
    return ctrl
