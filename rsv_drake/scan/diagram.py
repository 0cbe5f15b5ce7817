"""The scan diagram: the contact application plus segmenter, guidance and recorder.

    station (sim or hardware) -> estimator -> controller -> station      (rsv_drake.application)
    us.image --> Segmenter (QuickNAT)  --+--> ScanGuidance --> desired pose, force_control
    us.label_truth --> OracleSegmenter --+        |                (to the controller)
                                                  +--> Recorder (frames, masks, poses, events)

Everything here reads station ports only (and, for the oracle, the sim-only ground truth), so the
same builder serves simulation and hardware.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.math import RigidTransform
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from rsv_drake.application import ContactDiagram, build_contact_diagram
from rsv_drake.errors import RsvError
from rsv_drake.guidance.scan_guidance import ScanGuidance
from rsv_drake.guidance.scan_logic import GuidanceParams
from rsv_drake.imaging.probe import ProbeConfig
from rsv_drake.recording.recorder import Recorder
from rsv_drake.recording.sweep_log import SweepLogWriter
from rsv_drake.scenario import Scenario

SEGMENTERS = ("quicknat", "oracle")
FRAME_PERIOD_S = 1.0 / 30.0
# Event offsets within a frame period: the image is produced at 0, then segmented, then guidance
# reads image and mask, then the recorder writes them (each sees the previous one's result).
SEGMENT_OFFSET_S = 0.002
GUIDANCE_OFFSET_S = 0.004
RECORD_OFFSET_S = 0.006


@dataclass
class ScanDiagram:
    diagram: Diagram
    contact: ContactDiagram
    guidance: ScanGuidance
    segmenter: object
    recorder: Recorder


def make_segmenter(kind: str, probe: ProbeConfig, *, weights=None, min_area_mm2: float = 3.0):
    """The online segmenter: ``quicknat`` (shipped weights) or ``oracle`` (ground truth)."""
    if kind not in SEGMENTERS:
        raise RsvError(f"segmenter must be one of {', '.join(SEGMENTERS)}, got '{kind}'")
    from rsv_drake.segmentation.system import OracleSegmenter, Segmenter

    min_area_px = max(1, int(round(min_area_mm2 / (probe.dy * probe.dz * 1e6))))
    common = dict(
        period_s=FRAME_PERIOD_S,
        offset_s=SEGMENT_OFFSET_S,
        min_area_px=min_area_px,
        image_shape=probe.shape,
    )
    if kind == "oracle":
        return OracleSegmenter(**common)
    return Segmenter(weights=weights, **common)


def build_scan_diagram(
    scenario: Scenario,
    *,
    placements_W: list[RigidTransform],
    guidance: GuidanceParams,
    probe: ProbeConfig,
    writer: SweepLogWriter,
    segmenter: str = "quicknat",
    weights=None,
    meshcat: Meshcat | None = None,
) -> ScanDiagram:
    """Build the whole scan: contact loop + segmenter + guidance + recorder.

    Args:
        placements_W: initial probe poses X_WP per lobe, in scan order (the first one is where
            the simulated arm starts).
        guidance: the guidance parameters (corrections, steps, speeds).
        probe: the ultrasound probe configuration (image geometry for the guidance).
        writer: where the recorder writes.
        segmenter: ``quicknat`` or ``oracle``.
    """
    builder = DiagramBuilder()
    cd = build_contact_diagram(
        scenario, meshcat=meshcat, export_desired_pose=True, X_WP_init=placements_W[0]
    )
    app = builder.AddNamedSystem("application", cd.diagram)
    for name in ("us.image", "us.image_time"):
        if not app.HasOutputPort(name):
            raise RsvError(
                f"the station has no '{name}' output: enable the ultrasound in the scenario"
            )
    seg = builder.AddNamedSystem("segmenter", make_segmenter(segmenter, probe, weights=weights))
    seg_input = "us.label_truth" if segmenter == "oracle" else "us.image"
    if not app.HasOutputPort(seg_input):
        raise RsvError(f"the oracle segmenter needs '{seg_input}', which only simulation has")
    builder.Connect(app.GetOutputPort(seg_input), seg.GetInputPort(seg_input))

    guidance.force_setpoint_n = scenario.controller.force_setpoint_n
    gsys = builder.AddNamedSystem(
        "guidance",
        ScanGuidance(
            params=guidance,
            placements=placements_W,
            lateral_spacing_m=probe.dy,
            period_s=FRAME_PERIOD_S,
            offset_s=GUIDANCE_OFFSET_S,
        ),
    )
    builder.Connect(app.GetOutputPort("us.image"), gsys.GetInputPort("us.image"))
    builder.Connect(app.GetOutputPort("us.image_time"), gsys.GetInputPort("us.image_time"))
    builder.Connect(seg.GetOutputPort("thyroid_mask"), gsys.GetInputPort("thyroid_mask"))
    builder.Connect(seg.GetOutputPort("thyroid_present"), gsys.GetInputPort("thyroid_present"))
    builder.Connect(
        app.GetOutputPort("probe.contact_force"), gsys.GetInputPort("probe.contact_force")
    )
    builder.Connect(gsys.GetOutputPort("probe.pose_desired"), app.GetInputPort("desired_pose"))
    builder.Connect(gsys.GetOutputPort("force_control"), app.GetInputPort("force_control"))
    zeros = builder.AddNamedSystem("zero_twist", ConstantVectorSource(np.zeros(6)))
    for name in ("desired_velocity", "desired_acceleration"):
        builder.Connect(zeros.get_output_port(), app.GetInputPort(name))
    setpoint = builder.AddNamedSystem(
        "force_setpoint", ConstantVectorSource([scenario.controller.force_setpoint_n])
    )
    builder.Connect(setpoint.get_output_port(), app.GetInputPort("force_setpoint"))

    rec = builder.AddNamedSystem(
        "recorder",
        Recorder(
            writer,
            frame_period_s=FRAME_PERIOD_S,
            frame_offset_s=RECORD_OFFSET_S,
            pose_period_s=scenario.controller.control_period_s,
        ),
    )
    for name in ("us.image", "us.image_time", "iiwa.position_measured"):
        builder.Connect(app.GetOutputPort(name), rec.GetInputPort(name))
    builder.Connect(seg.GetOutputPort("thyroid_mask"), rec.GetInputPort("thyroid_mask"))
    builder.Connect(app.GetOutputPort("probe.pose"), rec.GetInputPort("probe.pose"))
    builder.Connect(app.GetOutputPort("probe.wrench"), rec.GetInputPort("probe.wrench"))
    for name in ("recording", "lobe", "events"):
        builder.Connect(gsys.GetOutputPort(name), rec.GetInputPort(name))

    # Pass through what reports and notebooks read.
    for name in ("contact.force_true", "probe.pose_true", "us.coupling"):
        if app.HasOutputPort(name):
            builder.ExportOutput(app.GetOutputPort(name), name)
    builder.ExportOutput(app.GetOutputPort("probe.contact_force"), "probe.contact_force")
    builder.ExportOutput(gsys.GetOutputPort("recording"), "recording")
    builder.ExportOutput(gsys.GetOutputPort("mode"), "guidance.mode")
    diagram = builder.Build()
    diagram.set_name("rsv_scan")
    return ScanDiagram(diagram, cd, gsys, seg, rec)
