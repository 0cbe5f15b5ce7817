import numpy as np
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from rsv_drake.guidance.scan_guidance import ScanGuidance
from rsv_drake.guidance.scan_logic import GuidanceParams, Mode


def test_system_settles_then_seeks_along_minus_x():
    X0 = RigidTransform([0.5, -0.02, 0.1])
    g = ScanGuidance(params=GuidanceParams(), placements=[X0], lateral_spacing_m=1.5e-4)
    builder = DiagramBuilder()
    builder.AddSystem(g)
    diagram = builder.Build()
    sim = Simulator(diagram)
    ctx = g.GetMyContextFromRoot(sim.get_mutable_context())
    mask = np.zeros((50, 250), np.uint8)
    mask[10:30, 80:170] = 1
    g.GetInputPort("us.image").FixValue(ctx, np.full((50, 250), 128, np.uint8))
    g.GetInputPort("us.image_time").FixValue(ctx, [0.0])
    g.GetInputPort("thyroid_mask").FixValue(ctx, mask)
    g.GetInputPort("thyroid_present").FixValue(ctx, [1.0])
    g.GetInputPort("probe.contact_force").FixValue(ctx, [5.0])
    sim.AdvanceTo(0.5)
    assert g.GetOutputPort("mode").Eval(ctx)[0] == list(Mode).index(Mode.SETTLE)
    assert np.allclose(
        g.GetOutputPort("probe.pose_desired").Eval(ctx).translation(), [0.5, -0.02, 0.1]
    )
    sim.AdvanceTo(2.0)
    assert g.GetOutputPort("mode").Eval(ctx)[0] == list(Mode).index(Mode.SEEK_FIRST_END)
    x = g.GetOutputPort("probe.pose_desired").Eval(ctx).translation()[0]
    assert x < 0.5 - 0.004  # moved about 5 mm/s for ~1 s along -x
    assert g.GetOutputPort("force_control").Eval(ctx)[0] == 1.0
    assert g.GetOutputPort("recording").Eval(ctx)[0] == 0.0
