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

from rsv_drake.application import build_contact_diagram, initialize_placement
from rsv_drake.robot.models import make_controller_plant
from rsv_drake.robot.pose_source import DesiredPoseSource
from rsv_drake.robot.safety_rules import Action
from rsv_drake.robot.safety_supervisor import safety_limits_for
from rsv_drake.scenario import load_scenario

SETTLE, PRESS_M, PRESS_S, END = 1.0, 0.04, 0.8, 2.2


def run_spike(supervised: bool) -> dict:
    scenario = load_scenario()
    limits = safety_limits_for(scenario, make_controller_plant(probe=scenario.probe))
    cd = build_contact_diagram(
        scenario, export_desired_pose=True, safety_limits=limits if supervised else None
    )
    builder = DiagramBuilder()
    loop = builder.AddSystem(cd.diagram)
    X0 = cd.X_WP_init
    source = builder.AddSystem(
        DesiredPoseSource(
            [0.0, SETTLE, SETTLE + PRESS_S],
            [X0, X0, X0 @ RigidTransform([0.0, 0.0, PRESS_M])],
            ramp_s=0.05,
        )
    )
    for name in ("desired_pose", "desired_velocity", "desired_acceleration"):
        builder.Connect(source.GetOutputPort(name), loop.GetInputPort(name))
    fc = builder.AddSystem(
        TrajectorySource(PiecewisePolynomial.ZeroOrderHold([0.0, SETTLE, END], [[1.0, 0.0, 0.0]]))
    )
    if supervised:
        builder.Connect(fc.get_output_port(), loop.GetInputPort("force_control"))
    # (the unsupervised loop has no force_control input: it is fixed on the controller below)
    logs = {}
    for name, n in (
        ("contact.force_true", 1),
        ("probe.contact_force", 1),
        ("iiwa.torque", 7),
        ("iiwa.position_measured", 7),
    ):
        logs[name] = builder.AddSystem(VectorLogSink(n, 0.002))
        builder.Connect(loop.GetOutputPort(name), logs[name].get_input_port())
    if supervised:
        logs["safety.action"] = builder.AddSystem(VectorLogSink(1, 0.005))
        builder.Connect(loop.GetOutputPort("safety.action"), logs["safety.action"].get_input_port())
    diagram = builder.Build()
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    if not supervised:
        ctrl_ctx = cd.controller.GetMyContextFromRoot(ctx)
        cd.controller.GetInputPort("force_control").FixValue(ctrl_ctx, [1.0])
    initialize_placement(cd, ctx)
    sim.Initialize()
    if supervised:
        sim.AdvanceTo(END)
    else:
        sim.AdvanceTo(SETTLE)
        cd.controller.GetInputPort("force_control").FixValue(ctrl_ctx, [0.0])
        sim.AdvanceTo(END)
    out = {k: (v.FindLog(ctx).sample_times(), v.FindLog(ctx).data()) for k, v in logs.items()}
    if supervised:
        sup = cd.safety.supervisor
        out["events"] = sup.events(sup.GetMyContextFromRoot(ctx))
    out["tau_limit"] = cd.controller_plant.GetEffortUpperLimits()
    out["q_limits"] = (
        cd.controller_plant.GetPositionLowerLimits(),
        cd.controller_plant.GetPositionUpperLimits(),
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
    assert ev and ev[0].kind == "safety_retract" and "above hold limit" in ev[0].detail
    t_trip = ev[0].time
    assert SETTLE < t_trip < SETTLE + PRESS_S
    assert f.max() < 25.0  # true contact force, first contact and spike included
    assert f.max() > 15.0  # the spike was real: it reached the hold limit
    assert all(e.action < Action.STOP for e in ev)  # never reached the stop limit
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
