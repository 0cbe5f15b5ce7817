"""The guidance obeys the safety supervisor: PAUSE / HOLD freeze the motion clock (no pose jump
when it clears), RETRACT / STOP end the scan with an event and no further motion."""

import numpy as np
import pytest
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from rsv_drake.guidance.scan_guidance import ScanGuidance
from rsv_drake.guidance.scan_logic import GuidanceParams, Mode, Observation, ScanLogic
from rsv_drake.robot.safety_rules import Action

DT = 1 / 30
X0 = RigidTransform([0.5, -0.02, 0.1])


def _obs(t, action=Action.NONE, present=True, force=5.0):
    mask = np.zeros((50, 250), np.uint8)
    if present:
        mask[10:30, 80:170] = 1
    return Observation(
        t, np.full((50, 250), 128, np.uint8), t, mask, present, force, 1.5e-4, int(action)
    )


def _drive(logic, s, t0, t1, action=Action.NONE, present=True):
    """Update every frame period in [t0, t1); returns the state and the desired x per update."""
    xs = []
    t = t0
    while t < t1 - 1e-9:
        s = logic.update(s, _obs(t, action, present))
        xs.append(logic.desired_pose(s, t).translation()[0])
        t += DT
    return s, np.array(xs), t


def test_hold_freezes_the_sweep_and_it_resumes_without_a_jump():
    logic = ScanLogic(GuidanceParams(), [X0])
    s = logic.initial_state()
    s, _, t = _drive(logic, s, 0.0, 2.0)  # settle 1 s, then seek along -x
    assert s.mode is Mode.SEEK_FIRST_END
    s, xs_before, t = _drive(logic, s, t, 2.5)
    x_held = xs_before[-1]
    s, xs_hold, t = _drive(logic, s, t, 4.0, Action.HOLD)
    assert s.paused and np.allclose(xs_hold, x_held, atol=1e-12)  # stood still for 1.5 s
    s, xs_after, t = _drive(logic, s, t, 4.5)
    assert not s.paused
    # The first pose after the hold clears is one frame of motion from the held one, not 1.5 s.
    assert abs(xs_after[0] - x_held) <= GuidanceParams().speed_m_per_s * DT + 1e-9
    steps = np.abs(np.diff(np.concatenate([[x_held], xs_after])))
    assert steps.max() <= GuidanceParams().speed_m_per_s * DT + 1e-9
    assert s.paused_s == pytest.approx(1.5, abs=DT + 1e-9)
    kinds = [(e.kind, e.fields) for e in s.events]
    assert ("paused", {"safety": "HOLD"}) in kinds and ("resumed", {"safety": ""}) in kinds


def test_pause_during_settle_extends_the_settling():
    logic = ScanLogic(GuidanceParams(settle_s=1.0), [X0])
    s = logic.initial_state()
    s, _, t = _drive(logic, s, 0.0, 0.5)
    s, _, t = _drive(logic, s, t, 2.5, Action.PAUSE)  # no image for a while
    assert s.mode is Mode.SETTLE
    s, _, t = _drive(logic, s, t, 2.9)
    assert s.mode is Mode.SETTLE  # 0.5 + 0.4 s settled so far
    s, _, t = _drive(logic, s, t, 3.2)
    assert s.mode is Mode.SEEK_FIRST_END


@pytest.mark.parametrize("action", [Action.RETRACT, Action.STOP])
def test_retract_or_stop_ends_the_scan_while_recording(action):
    logic = ScanLogic(GuidanceParams(), [X0, RigidTransform([0.5, 0.02, 0.1])])
    s = logic.initial_state()
    s, _, t = _drive(logic, s, 0.0, 2.5)  # seek with thyroid present: armed
    s, _, t = _drive(logic, s, t, 3.5, present=False)  # first end (checks every 1 s): record
    assert s.mode is Mode.RECORD and s.recording
    s, xs, t = _drive(logic, s, t, 4.0)
    s = logic.update(s, _obs(t, action))
    assert s.mode is Mode.ABORTED and not s.recording and not s.force_control
    X_abort = logic.desired_pose(s, t)
    kinds = [e.kind for e in s.events]
    assert kinds[-2:] == ["recording_stop", "aborted"]
    assert s.events[-1].fields == {"safety": action.name, "mode": "record"}
    # No further motion, whatever comes next (even the action clearing).
    s, xs, _ = _drive(logic, s, t + DT, t + 3.0)
    assert np.allclose(xs, X_abort.translation()[0]) and s.mode is Mode.ABORTED
    assert [e.kind for e in s.events] == kinds


def test_system_reads_safety_action_and_stops_advancing():
    g = ScanGuidance(params=GuidanceParams(), placements=[X0], lateral_spacing_m=1.5e-4)
    builder = DiagramBuilder()
    builder.AddSystem(g)
    sim = Simulator(builder.Build())
    ctx = g.GetMyContextFromRoot(sim.get_mutable_context())
    mask = np.zeros((50, 250), np.uint8)
    mask[10:30, 80:170] = 1
    g.GetInputPort("us.image").FixValue(ctx, np.full((50, 250), 128, np.uint8))
    g.GetInputPort("us.image_time").FixValue(ctx, [0.0])
    g.GetInputPort("thyroid_mask").FixValue(ctx, mask)
    g.GetInputPort("thyroid_present").FixValue(ctx, [1.0])
    g.GetInputPort("probe.contact_force").FixValue(ctx, [5.0])
    sim.AdvanceTo(1.5)  # unconnected safety.action: NONE; seeking
    g.GetInputPort("safety.action").FixValue(ctx, [float(Action.HOLD)])
    sim.AdvanceTo(1.55)
    x_hold = g.GetOutputPort("probe.pose_desired").Eval(ctx).translation()[0]
    sim.AdvanceTo(2.5)
    assert g.GetOutputPort("probe.pose_desired").Eval(ctx).translation()[0] == x_hold
    g.GetInputPort("safety.action").FixValue(ctx, [float(Action.STOP)])
    sim.AdvanceTo(2.6)
    assert g.is_done(ctx)
    assert g.GetOutputPort("mode").Eval(ctx)[0] == list(Mode).index(Mode.ABORTED)
    assert g.GetOutputPort("force_control").Eval(ctx)[0] == 0.0
