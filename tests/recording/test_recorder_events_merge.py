"""The recorder merges the guidance's and the safety supervisor's events in time order."""

import numpy as np
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from rsv_drake.events import Event
from rsv_drake.recording.recorder import Recorder
from rsv_drake.recording.sweep_log import SweepLogWriter, read_sweep_log


def SafetyEvent(t, kind, cause, action):  # noqa: N802 - an event as the supervisor makes one
    return Event(t, kind, -1, {"action": action, "causes": [cause]})


def test_guidance_and_safety_events_are_merged_in_time_order(tmp_path):
    writer = SweepLogWriter(tmp_path / "scan")
    rec = Recorder(writer)
    builder = DiagramBuilder()
    builder.AddSystem(rec)
    sim = Simulator(builder.Build())
    ctx = rec.GetMyContextFromRoot(sim.get_mutable_context())
    rec.GetInputPort("us.image").FixValue(ctx, np.zeros((1, 1), np.uint8))
    rec.GetInputPort("us.image_time").FixValue(ctx, [-1.0])
    rec.GetInputPort("probe.pose").FixValue(ctx, RigidTransform())
    rec.GetInputPort("iiwa.position_measured").FixValue(ctx, np.zeros(7))
    rec.GetInputPort("probe.wrench").FixValue(ctx, np.zeros(6))
    rec.GetInputPort("lobe").FixValue(ctx, [0.0])
    rec.GetInputPort("recording").FixValue(ctx, [1.0])
    guidance = [Event(0.0, "recording_start", 0)]
    safety = []
    rec.GetInputPort("events").FixValue(ctx, list(guidance))
    rec.GetInputPort("safety.events").FixValue(ctx, list(safety))
    sim.AdvanceTo(0.1)
    # Within one write period both lists grow, the safety trip first.
    safety.append(SafetyEvent(0.101, "safety_hold", "robot status late by 20 ms", "HOLD"))
    guidance.append(Event(0.103, "paused", 0, {"safety": "HOLD"}))
    rec.GetInputPort("events").FixValue(ctx, list(guidance))
    rec.GetInputPort("safety.events").FixValue(ctx, list(safety))
    sim.AdvanceTo(0.2)
    safety.append(SafetyEvent(0.25, "safety_stop", "no robot status for 100 ms", "STOP"))
    rec.GetInputPort("safety.events").FixValue(ctx, list(safety))
    sim.AdvanceTo(0.3)
    writer.close()
    log = read_sweep_log(tmp_path / "scan")
    assert [(e["kind"], e["lobe"]) for e in log.events] == [
        ("recording_start", 0),
        ("safety_hold", -1),
        ("paused", 0),
        ("safety_stop", -1),
    ]
    assert np.allclose([e["t"] for e in log.events], [0.0, 0.101, 0.103, 0.25])
    # Typed fields, as the supervisor and the guidance gave them.
    assert log.events[3]["causes"] == ["no robot status for 100 ms"]
    assert log.events[3]["action"] == "STOP" and log.events[2]["safety"] == "HOLD"


def test_unconnected_event_inputs_record_no_events(tmp_path):
    writer = SweepLogWriter(tmp_path / "scan")
    rec = Recorder(writer)
    builder = DiagramBuilder()
    builder.AddSystem(rec)
    sim = Simulator(builder.Build())
    ctx = rec.GetMyContextFromRoot(sim.get_mutable_context())
    rec.GetInputPort("probe.pose").FixValue(ctx, RigidTransform())
    rec.GetInputPort("iiwa.position_measured").FixValue(ctx, np.zeros(7))
    rec.GetInputPort("probe.wrench").FixValue(ctx, np.zeros(6))
    rec.GetInputPort("lobe").FixValue(ctx, [0.0])
    rec.GetInputPort("recording").FixValue(ctx, [0.0])
    sim.AdvanceTo(0.05)
    writer.close()
    log = read_sweep_log(tmp_path / "scan")
    assert log.events == [] and len(log.pose_times) >= 10
