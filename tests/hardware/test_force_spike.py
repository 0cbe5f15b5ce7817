"""A scripted force spike in simulation: after settling at 5 N the desired pose is driven 4 cm
into the neck at 5 cm/s under impedance along the probe axis, as if the phantom rose toward the
probe. With the supervisor the force limit trips and the probe retracts before 25 N; without it
the force passes 25 N (so the test can fail)."""

import numpy as np
import pytest
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import TrajectorySource, VectorLogSink
from pydrake.trajectories import PiecewisePolynomial

from rsv_drake.apps.contact_loop import AddContactLoop
from rsv_drake.robot.safety_rules import Action
from rsv_drake.scenario import load_scenario

SETTLE, PRESS_M, PRESS_S, END = 1.0, 0.04, 0.8, 2.2


def run_spike(supervised: bool) -> dict:
    scenario = load_scenario()
    builder = DiagramBuilder()
    X0 = scenario.skin_target_pose()
    loop = AddContactLoop(
        builder,
        scenario,
        pose_times=[0.0, SETTLE, SETTLE + PRESS_S],
        pose_knots=[X0, X0, X0 @ RigidTransform([0.0, 0.0, PRESS_M])],
        pose_ramp_s=0.05,
        safety=supervised,
    )
    fc = builder.AddSystem(
        TrajectorySource(PiecewisePolynomial.ZeroOrderHold([0.0, SETTLE, END], [[1.0, 0.0, 0.0]]))
    )
    if supervised:
        builder.Connect(fc.get_output_port(), loop.safety.override.GetInputPort("force_control"))
    # (without the supervisor, force control is fixed on the controller below)
    logs = {}
    for name, port in (
        ("contact.force_true", loop.metrics.GetOutputPort("force")),
        ("probe.contact_force", loop.estimator.GetOutputPort("probe.contact_force")),
        ("iiwa.torque", loop.controller.GetOutputPort("iiwa.torque")),
        ("iiwa.position_measured", loop.station.GetOutputPort("iiwa.position_measured")),
    ):
        logs[name] = builder.AddSystem(VectorLogSink(port.size(), 0.002))
        builder.Connect(port, logs[name].get_input_port())
    if supervised:
        logs["safety.action"] = builder.AddSystem(VectorLogSink(1, 0.005))
        builder.Connect(
            loop.safety.supervisor.GetOutputPort("action"), logs["safety.action"].get_input_port()
        )
    diagram = builder.Build()
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    if not supervised:
        ctrl_ctx = loop.controller.GetMyContextFromRoot(ctx)
        loop.controller.GetInputPort("force_control").FixValue(ctrl_ctx, [1.0])
    loop.place_arm(ctx)
    sim.Initialize()
    if supervised:
        sim.AdvanceTo(END)
    else:
        sim.AdvanceTo(SETTLE)
        loop.controller.GetInputPort("force_control").FixValue(ctrl_ctx, [0.0])
        sim.AdvanceTo(END)
    out = {k: (v.FindLog(ctx).sample_times(), v.FindLog(ctx).data()) for k, v in logs.items()}
    if supervised:
        sup = loop.safety.supervisor
        out["events"] = sup.events(sup.GetMyContextFromRoot(ctx))
    out["tau_limit"] = loop.controller_plant.GetEffortUpperLimits()
    out["q_limits"] = (
        loop.controller_plant.GetPositionLowerLimits(),
        loop.controller_plant.GetPositionUpperLimits(),
    )
    return out


@pytest.fixture(scope="module")
def supervised():
    return run_spike(True)


@pytest.mark.slow
def test_force_spike_retracts_before_25_n(supervised):
    t, f = supervised["contact.force_true"]
    f = f[0]
    ev = supervised["events"]
    assert ev and ev[0].kind == "safety_retract" and "above hold limit" in ev[0].describe()
    t_trip = ev[0].time
    assert SETTLE < t_trip < SETTLE + PRESS_S
    assert f.max() < 25.0  # true contact force, first contact and spike included
    assert f.max() > 15.0  # the spike was real: it reached the hold limit
    assert all(Action[e.get("action")] < Action.STOP for e in ev)  # never reached the stop limit
    # after the retract (0.6 s) the probe is off the skin
    assert np.all(f[t > t_trip + 0.7] < 0.5)
    ta, a = supervised["safety.action"]
    assert np.all(a[0][ta > t_trip + 0.01] == Action.RETRACT)  # latched


@pytest.mark.slow
def test_spike_torques_and_joints_within_limits(supervised):
    _, tau = supervised["iiwa.torque"]
    assert np.all(np.abs(tau) <= supervised["tau_limit"][:, None] * 0.8 + 1e-9)
    _, q = supervised["iiwa.position_measured"]
    lo, hi = supervised["q_limits"]
    assert np.all(q > lo[:, None]) and np.all(q < hi[:, None])


@pytest.mark.slow
def test_without_supervisor_the_spike_passes_25_n():
    out = run_spike(False)
    _, f = out["contact.force_true"]
    assert f[0].max() > 25.0
