"""SafetySupervisor and SafetyOverride on fixed inputs: trips, latching, hold poses, events."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.analysis import Simulator

from rsv_drake.errors import RsvError
from rsv_drake.robot.models import make_controller_plant
from rsv_drake.robot.safety_override import SafetyOverride, retract_profile
from rsv_drake.robot.safety_rules import Action, SafetyLimits
from rsv_drake.robot.safety_supervisor import SafetySupervisor
from rsv_drake.scenario import load_scenario

LIM = SafetyLimits(
    workspace_min_m=[0.3, -0.2, 0.0],
    workspace_max_m=[0.8, 0.2, 0.5],
    joint_lower_rad=[-2.0] * 7,
    joint_upper_rad=[2.0] * 7,
    joint_velocity_limit_rad_s=[1.5] * 7,
)
DOWN = RotationMatrix.MakeXRotation(np.pi)  # probe z pointing down
X_MEAS = RigidTransform(DOWN, [0.6, 0.0, 0.25])
X_DES = RigidTransform(DOWN, [0.6, 0.01, 0.25])


class Rig:
    """A supervisor with fixed inputs; ``step(t)`` sets what is seen at t and runs its update."""

    def __init__(self, *, status=True, image=True):
        self.sup = SafetySupervisor(LIM, period_s=0.005)
        self.sim = Simulator(self.sup)
        self.ctx = self.sim.get_mutable_context()
        self.port("iiwa.position_measured").FixValue(self.ctx, np.zeros(7))
        self.port("iiwa.velocity_estimated").FixValue(self.ctx, np.zeros(7))
        self.port("probe.pose").FixValue(self.ctx, X_MEAS)
        self.port("desired_pose").FixValue(self.ctx, X_DES)
        self.port("probe.contact_force").FixValue(self.ctx, [5.0])
        self.status = 100.0 if status else None
        self.image = 0.0 if image else None
        self.sim.Initialize()

    def port(self, name):
        return self.sup.GetInputPort(name)

    def step(self, t, *, force=5.0, status=True, image=True, stop=0.0):
        self.port("probe.contact_force").FixValue(self.ctx, [force])
        self.port("external_stop").FixValue(self.ctx, [stop])
        if self.status is not None:
            if status:
                self.status = 100.0 + t  # the robot's clock has its own origin
            self.port("iiwa.status_time").FixValue(self.ctx, [self.status])
        if self.image is not None:
            if image and t - self.image >= 1 / 30 - 1e-9:
                self.image = t
            self.port("us.image_time").FixValue(self.ctx, [self.image])
        self.sim.AdvanceTo(t + 1e-4)  # the update at t has run
        return Action(int(self.sup.GetOutputPort("action").Eval(self.ctx)[0]))

    def out(self, name):
        return self.sup.GetOutputPort(name).Eval(self.ctx)

    def events(self):
        return self.sup.events(self.ctx)


def times(t0, t1):
    return np.round(np.arange(t0, t1 + 1e-9, 0.005), 6)


def test_nominal_inputs_never_trip():
    rig = Rig()
    assert all(rig.step(t) == Action.NONE for t in times(0.0, 1.0))
    assert rig.events() == []


def test_force_above_hold_limit_retracts_and_latches():
    rig = Rig()
    for t in times(0.0, 0.1):
        rig.step(t)
    assert rig.step(0.105, force=15.5) == Action.RETRACT
    assert rig.out("retract")[0] == 1.0
    assert rig.out("hold_since")[0] == pytest.approx(0.105)
    # the pose held is where the probe is (measured), not the desired one
    assert np.allclose(rig.out("hold_pose").translation(), X_MEAS.translation())
    for t in times(0.11, 0.3):
        assert rig.step(t, force=3.0) == Action.RETRACT  # latched: quiet rules do not clear it
    (ev,) = rig.events()
    assert ev.kind == "safety_retract" and ev.time == pytest.approx(0.105)
    assert "15.5 N above hold limit 15.0 N" in ev.get("causes")[0]
    assert rig.step(0.305, force=26.0) == Action.STOP
    assert [e.kind for e in rig.events()] == ["safety_retract", "safety_stop"]


def test_stale_status_holds_then_stops_and_retracts():
    rig = Rig()
    for t in times(0.0, 0.2):
        rig.step(t)
    actions = {t: rig.step(t, status=False) for t in times(0.205, 0.35)}
    # last status seen at 0.200: hold once 15 ms have passed, stop at 100 ms
    first_hold = min(t for t, a in actions.items() if a >= Action.HOLD)
    first_stop = min(t for t, a in actions.items() if a == Action.STOP)
    assert first_hold == pytest.approx(0.22)  # age 20 ms > 15 ms at the first check past it
    assert first_stop == pytest.approx(0.30)  # age 100 ms
    assert rig.out("retract")[0] == 1.0
    # the hold froze the desired pose; the stop re-froze at the measured pose
    kinds = [(e.kind, round(e.time, 3)) for e in rig.events()]
    assert kinds == [("safety_hold", 0.22), ("safety_stop", 0.3)]
    assert np.allclose(rig.out("hold_pose").translation(), X_MEAS.translation())
    assert rig.step(0.4) == Action.STOP  # status back: the stop stays latched


def test_late_status_hold_clears_when_status_returns():
    rig = Rig()
    for t in times(0.0, 0.1):
        rig.step(t)
    for t in times(0.105, 0.13):
        rig.step(t, status=False)
    assert rig.step(0.13, status=False) == Action.HOLD
    assert np.allclose(rig.out("hold_pose").translation(), X_DES.translation())
    assert rig.step(0.135) == Action.NONE
    assert [e.kind for e in rig.events()] == ["safety_hold", "safety_clear"]
    assert rig.out("retract")[0] == 0.0


def test_stale_images_pause_and_unconnected_clocks_are_fresh():
    rig = Rig()
    for t in times(0.0, 0.1):
        rig.step(t)
    last_frame = rig.image
    actions = [(t, rig.step(t, image=False)) for t in times(0.105, 0.7)]
    first = min(t for t, a in actions if a == Action.PAUSE)
    assert first == pytest.approx(last_frame + 0.5)  # 0.5 s without a new frame
    assert rig.step(0.705) == Action.NONE  # a new frame: the sweep may go on
    quiet = Rig(status=False, image=False)
    assert all(quiet.step(t) == Action.NONE for t in times(0.0, 0.8))


def test_external_stop_and_workspace():
    rig = Rig()
    rig.step(0.0)
    assert rig.step(0.005, stop=1.0) == Action.STOP
    assert rig.out("retract")[0] == 0.0  # a stop holds in place
    assert rig.events()[-1].get("causes") == ["external stop"]
    rig = Rig()
    rig.step(0.0)
    rig.port("probe.pose").FixValue(rig.ctx, RigidTransform(DOWN, [0.6, 0.0, 0.6]))
    assert rig.step(0.005) == Action.STOP
    assert "left the workspace box" in rig.events()[-1].describe()


def test_limits_from_the_scenario_hold_the_placement():
    scenario = load_scenario()
    plant = make_controller_plant(probe=scenario.probe)
    lim = scenario.safety.limits(
        neck=scenario.neck_geometry(),
        X_WN=scenario.X_WN(),
        controller_plant=plant,
        status_period_s=scenario.controller.control_period_s,
    )
    assert np.allclose(lim.joint_upper_rad[:2], np.radians([170, 120]))
    assert np.allclose(lim.joint_velocity_limit_rad_s[0], np.radians(85))
    p_neck = scenario.neck.X_WN.GetDeterministicValue().translation()
    lo, hi = np.array(lim.workspace_min_m), np.array(lim.workspace_max_m)
    assert np.all(lo <= p_neck) and np.all(p_neck < hi)
    g = scenario.neck_geometry()
    assert hi[2] == pytest.approx(p_neck[2] + g.semi_axis_z_m + 0.2)
    # over the neck: not past its ends (the neck axis is world x), not below its mid-height
    assert hi[0] - lo[0] == pytest.approx(g.length_m)
    assert lo[2] == pytest.approx(p_neck[2])
    assert hi[1] - lo[1] == pytest.approx(2 * (g.semi_axis_y_m + 0.08))


def test_retract_profile_is_smooth_and_reaches_distance():
    d, T = 0.03, 0.6
    tau = np.linspace(0, T, 61)
    z = np.array([retract_profile(t, d, T)[0] for t in tau])
    v = np.array([retract_profile(t, d, T)[1] for t in tau])
    assert z[0] == 0 and z[-1] == pytest.approx(d) and np.all(np.diff(z) >= 0)
    assert v[0] == pytest.approx(0) and v[-1] == pytest.approx(0)
    assert np.allclose(np.gradient(z, tau)[1:-1], v[1:-1], atol=2e-3)
    assert retract_profile(2 * T, d, T) == (d, 0.0, 0.0)


@pytest.mark.parametrize(
    "action, retract, mode",
    [
        (Action.NONE, 0, "pass"),
        (Action.HOLD, 0, "hold"),
        (Action.RETRACT, 1, "retract"),
        (Action.STOP, 0, "stop"),
    ],
)
def test_override_per_action(action, retract, mode):
    ovr = SafetyOverride(retract_m=0.03, retract_s=0.6)
    ctx = ovr.CreateDefaultContext()
    X_hold = RigidTransform(DOWN, [0.6, 0.0, 0.25])
    ovr.GetInputPort("desired_pose").FixValue(ctx, X_DES)
    ovr.GetInputPort("desired_velocity").FixValue(ctx, np.full(6, 0.1))
    ovr.GetInputPort("action").FixValue(ctx, [float(action)])
    ovr.GetInputPort("retract").FixValue(ctx, [float(retract)])
    ovr.GetInputPort("hold_pose").FixValue(ctx, X_hold)
    ovr.GetInputPort("hold_since").FixValue(ctx, [1.0])
    ctx.SetTime(1.3)  # halfway through the retract
    X = ovr.GetOutputPort("desired_pose").Eval(ctx)
    V = ovr.GetOutputPort("desired_velocity").Eval(ctx)
    fc = ovr.GetOutputPort("force_control").Eval(ctx)[0]
    if mode == "pass":
        assert np.allclose(X.translation(), X_DES.translation()) and np.allclose(V, 0.1)
        assert fc == 1.0
    elif mode == "hold":
        assert np.allclose(X.translation(), X_hold.translation()) and np.allclose(V, 0)
        assert fc == 1.0
    elif mode == "retract":
        # probe z points down: lifting off along -z moves up by half the distance at half time
        assert np.allclose(X.translation(), X_hold.translation() + [0, 0, 0.015])
        assert V[5] == pytest.approx(0.03 * 1.5 / 0.6) and fc == 0.0
    else:
        assert np.allclose(X.translation(), X_hold.translation()) and fc == 0.0
    with pytest.raises(RsvError):
        SafetyOverride(retract_s=0.0)
