"""ProbeStateEstimator, CartesianImpedanceController and DesiredPoseSource with fixed inputs."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RotationMatrix

from rsv_drake.errors import DefinitionError, RsvError
from rsv_drake.robot.estimator import ProbeStateEstimator
from rsv_drake.robot.impedance import CartesianImpedanceController
from rsv_drake.robot.kinematics import probe_pose_and_jacobian, task_null_space_projector
from rsv_drake.robot.models import make_controller_plant, probe_face_frame
from rsv_drake.robot.pose_source import DesiredPoseSource, trapezoid_progress
from rsv_drake.scenario import ControllerParams

Q = np.array([0.1, 0.8, -0.2, -1.2, 0.2, 1.3, 1.0])


@pytest.fixture(scope="module")
def plant():
    return make_controller_plant()


def _kin(plant, q=Q):
    return probe_pose_and_jacobian(plant, plant.CreateDefaultContext(), probe_face_frame(plant), q)


def test_estimator_recovers_wrench_and_contact_force(plant):
    X_WP, J = _kin(plant)
    # The tissue pushes the probe back along -z_P with 4 N and a small moment about x_P.
    F_W = X_WP.rotation() @ np.array([0.0, 0.0, -4.0])
    M_W = X_WP.rotation() @ np.array([0.05, 0.0, 0.0])
    tau_ext = J.T @ np.concatenate([M_W, F_W])
    est = ProbeStateEstimator(plant)
    ctx = est.CreateDefaultContext()
    v = np.linspace(-0.1, 0.1, 7)
    est.GetInputPort("iiwa.position_measured").FixValue(ctx, Q)
    est.GetInputPort("iiwa.velocity_estimated").FixValue(ctx, v)
    est.GetInputPort("iiwa.torque_external").FixValue(ctx, tau_ext)
    assert est.GetOutputPort("probe.contact_force").Eval(ctx)[0] == pytest.approx(4.0, abs=1e-4)
    assert np.allclose(est.GetOutputPort("probe.wrench").Eval(ctx), np.r_[M_W, F_W], atol=1e-4)
    X = est.GetOutputPort("probe.pose").Eval(ctx)
    assert np.allclose(X.GetAsMatrix4(), X_WP.GetAsMatrix4())
    assert np.allclose(est.GetOutputPort("probe.velocity").Eval(ctx), J @ v)


def _controller(plant, params=None, **kw):
    params = params or ControllerParams()
    ctrl = CartesianImpedanceController(plant, params, q_nominal=Q, **kw)
    ctx = ctrl.CreateDefaultContext()
    ctrl.GetInputPort("iiwa.position_measured").FixValue(ctx, Q)
    ctrl.GetInputPort("iiwa.velocity_estimated").FixValue(ctx, np.zeros(7))
    return ctrl, ctx


def _step(ctrl, ctx, t):
    ctx.SetTime(t)
    ctx.SetDiscreteState(ctrl.EvalUniquePeriodicDiscreteUpdate(ctx).get_vector(0).value())
    return ctrl.GetOutputPort("iiwa.torque").Eval(ctx)


def test_controller_at_rest_on_target_pushes_setpoint_along_probe_z(plant):
    X_WP, J = _kin(plant)
    ctrl, ctx = _controller(plant)
    ctrl.GetInputPort("desired_pose").FixValue(ctx, X_WP)
    ctrl.GetInputPort("probe.contact_force").FixValue(ctx, [5.0])
    tau = _step(ctrl, ctx, 10.0)  # long after the ramp; measured force = setpoint
    W = np.linalg.lstsq(J.T, tau, rcond=None)[0]
    assert np.allclose(W[:3], 0.0, atol=1e-6)
    assert np.allclose(W[3:], X_WP.rotation() @ [0, 0, 5.0], atol=1e-6)
    assert ctrl.GetOutputPort("force_setpoint_applied").Eval(ctx)[0] == 5.0


def test_controller_ramp_integral_and_stiffness(plant):
    X_WP, J = _kin(plant)
    ctrl, ctx = _controller(plant)
    # Ramp: zero force command at t = 0 and half way through at ramp / 2 (smoothstep).
    ctrl.GetInputPort("probe.contact_force").FixValue(ctx, [0.0])
    ctrl.GetInputPort("desired_pose").FixValue(ctx, X_WP)
    assert ctrl.GetOutputPort("force_setpoint_applied").Eval(ctx)[0] == 0.0
    ctx.SetTime(0.25)
    assert ctrl.GetOutputPort("force_setpoint_applied").Eval(ctx)[0] == pytest.approx(2.5)
    # A lateral offset of 2 mm along P's y gives K_y * 2 mm of restoring force.
    X_d = X_WP @ RigidTransform([0.0, 0.002, 0.0])
    ctrl.GetInputPort("desired_pose").FixValue(ctx, X_d)
    ctrl.GetInputPort("probe.contact_force").FixValue(ctx, [5.0])
    tau = _step(ctrl, ctx, 10.0)
    F_P = X_WP.rotation().inverse() @ np.linalg.lstsq(J.T, tau, rcond=None)[0][3:]
    assert F_P[1] == pytest.approx(1500.0 * 0.002, rel=1e-3)
    # Integral: a persistent 1 N shortfall accumulates k_i * 1 N * period per update.
    ctrl.GetInputPort("probe.contact_force").FixValue(ctx, [4.0])
    x = ctx.get_discrete_state_vector().value().copy()
    x[0] = 0.0  # reset the integral only
    ctx.SetDiscreteState(x)
    for k in range(3):
        _step(ctrl, ctx, 10.0 + k * 0.005)
    p = ControllerParams()
    assert ctx.get_discrete_state_vector().value()[0] == pytest.approx(
        3 * p.force_ki * p.control_period_s
    )


def test_controller_torque_limits_and_bad_posture(plant):
    X_WP, _ = _kin(plant)
    ctrl, ctx = _controller(plant)
    ctrl.GetInputPort("desired_pose").FixValue(ctx, X_WP @ RigidTransform([0.5, 0.5, 0.0]))
    ctrl.GetInputPort("probe.contact_force").FixValue(ctx, [0.0])
    tau = _step(ctrl, ctx, 10.0)
    limits = 0.8 * np.array([320, 320, 176, 176, 110, 40, 40])
    assert np.all(np.abs(tau) <= limits + 1e-9) and np.any(np.isclose(np.abs(tau), limits))
    with pytest.raises(DefinitionError, match="q_nominal"):
        CartesianImpedanceController(plant, ControllerParams(), q_nominal=np.zeros(6))


def test_null_space_projector_produces_no_wrench(plant):
    _, J = _kin(plant)
    N = task_null_space_projector(J)
    # Torques in the null space: the wrench W with J^T W = tau is zero.
    W = np.linalg.solve(J @ J.T, J @ (N @ np.ones(7)))
    assert np.allclose(W, 0.0, atol=1e-3)
    assert np.linalg.matrix_rank(N, tol=1e-3) == 1


def test_trapezoid_and_pose_source():
    u, du, _ = trapezoid_progress(0.0, 2.0, 0.5)
    assert (u, du) == (0.0, 0.0)
    # Cruise speed 1 / (T - ramp); progress reaches 1 at T; the rate is continuous at the ramps.
    assert trapezoid_progress(1.0, 2.0, 0.5)[1] == pytest.approx(1 / 1.5)
    assert trapezoid_progress(2.0, 2.0, 0.5)[0] == 1.0
    a, b = trapezoid_progress(0.5 - 1e-9, 2.0, 0.5), trapezoid_progress(0.5 + 1e-9, 2.0, 0.5)
    assert a[1] == pytest.approx(b[1]) and a[0] == pytest.approx(b[0])
    X0 = RigidTransform([0.5, 0.0, 0.3])
    X1 = RigidTransform(RotationMatrix.MakeXRotation(0.3), [0.5, 0.05, 0.3])
    src = DesiredPoseSource([1.0, 3.0], [X0, X1], ramp_s=0.5)
    assert np.allclose(src.pose_at(0.0).GetAsMatrix4(), X0.GetAsMatrix4())
    assert np.allclose(src.pose_at(5.0).GetAsMatrix4(), X1.GetAsMatrix4())
    ts = np.linspace(1.0, 3.0, 2001)
    vy = np.array([src.velocity_at(t)[4] for t in ts])
    assert np.trapezoid(vy, ts) == pytest.approx(0.05, rel=1e-3)  # velocity integrates to path
    assert src.velocity_at(2.0)[4] == pytest.approx(0.05 / 1.5)
    with pytest.raises(RsvError, match="increasing"):
        DesiredPoseSource([1.0, 1.0], [X0, X1])


def test_force_control_off_tracks_z_and_switching_back_ramps_from_measured_force(plant):
    X_WP, J = _kin(plant)
    ctrl, ctx = _controller(plant)
    p = ControllerParams()
    # Force control off: a 2 mm desired offset along P's z gives K_z * 2 mm along z.
    ctrl.GetInputPort("force_control").FixValue(ctx, [0.0])
    ctrl.GetInputPort("probe.contact_force").FixValue(ctx, [3.0])
    ctrl.GetInputPort("desired_pose").FixValue(ctx, X_WP @ RigidTransform([0.0, 0.0, -0.002]))
    tau = _step(ctrl, ctx, 10.0)
    F_P = X_WP.rotation().inverse() @ np.linalg.lstsq(J.T, tau, rcond=None)[0][3:]
    assert F_P[2] == pytest.approx(-p.free_z_stiffness * 0.002, rel=1e-3)
    assert ctx.get_discrete_state_vector().value()[0] == 0.0  # integral held at zero
    # Back on at t = 10.005 with 3 N measured: the setpoint ramps from 3 N to 5 N.
    ctrl.GetInputPort("force_control").FixValue(ctx, [1.0])
    _step(ctrl, ctx, 10.005)
    ctx.SetTime(10.005)
    assert ctrl.GetOutputPort("force_setpoint_applied").Eval(ctx)[0] == pytest.approx(3.0)
    ctx.SetTime(10.005 + p.force_ramp_s / 2)
    assert ctrl.GetOutputPort("force_setpoint_applied").Eval(ctx)[0] == pytest.approx(4.0)
    ctx.SetTime(10.005 + p.force_ramp_s)
    assert ctrl.GetOutputPort("force_setpoint_applied").Eval(ctx)[0] == pytest.approx(5.0)
