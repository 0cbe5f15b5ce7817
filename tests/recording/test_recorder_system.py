import numpy as np
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from rsv_drake.guidance.scan_logic import Event
from rsv_drake.recording.recorder import Recorder
from rsv_drake.recording.sweep_log import SweepLogWriter, read_sweep_log


def test_records_poses_always_and_frames_only_while_recording(tmp_path):
    writer = SweepLogWriter(tmp_path / "scan")
    rec = Recorder(writer)
    builder = DiagramBuilder()
    builder.AddSystem(rec)
    sim = Simulator(builder.Build())
    ctx = rec.GetMyContextFromRoot(sim.get_mutable_context())
    img = np.full((20, 30), 7, np.uint8)
    rec.GetInputPort("us.image").FixValue(ctx, img)
    rec.GetInputPort("thyroid_mask").FixValue(ctx, np.ones((20, 30), np.uint8))
    rec.GetInputPort("probe.pose").FixValue(ctx, RigidTransform([0.1, 0.2, 0.3]))
    rec.GetInputPort("iiwa.position_measured").FixValue(ctx, np.zeros(7))
    rec.GetInputPort("probe.wrench").FixValue(ctx, np.zeros(6))
    rec.GetInputPort("lobe").FixValue(ctx, [0.0])
    rec.GetInputPort("events").FixValue(ctx, [Event(0.0, "recording_start", 0)])
    rec.GetInputPort("recording").FixValue(ctx, [0.0])
    for k in range(10):  # frames arrive at 30 Hz; not recording yet
        rec.GetInputPort("us.image_time").FixValue(ctx, [k / 30])
        sim.AdvanceTo((k + 1) / 30)
    rec.GetInputPort("recording").FixValue(ctx, [1.0])
    for k in range(10, 20):
        rec.GetInputPort("us.image_time").FixValue(ctx, [k / 30])
        sim.AdvanceTo((k + 1) / 30)
    writer.close()
    log = read_sweep_log(tmp_path / "scan")
    assert len(log.images) == 10
    assert np.allclose(log.frame_times, np.arange(10, 20) / 30)
    assert len(log.pose_times) >= 20 / 30 / 0.005
    assert np.allclose(log.X_WP[-1][:3, 3], [0.1, 0.2, 0.3])
    assert log.pose_recording[-1] and not log.pose_recording[0]
    assert [e["kind"] for e in log.events] == ["recording_start"]
