"""The scan diagram: the contact application plus segmenter, guidance and recorder.

    station (sim or hardware) -> estimator -> controller -> station      (rsv_drake.application)
                                     SafetySupervisor + SafetyOverride   (between guidance and
                                          |  action, events                the controller)
    us.image --> Segmenter (QuickNAT)  --+--> ScanGuidance --> desired pose, force_control
    us.label_truth --> OracleSegmenter --+        |
                                                  +--> Recorder (frames, masks, poses, guidance
                                                       and safety events)

Everything here reads station ports only (and, for the oracle, the sim-only ground truth), so the
same builder serves simulation and hardware. With safety (the default) the supervisor's
``safety.action`` drives the guidance (PAUSE / HOLD stop its motion clock, RETRACT / STOP end the
scan) and its ``safety.events`` go to the recorder next to the guidance's; the diagram has an
``external_stop`` input (unconnected: no stop) and the outputs ``safety.action`` and
``safety.events``.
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
from rsv_drake.robot.safety_rules import SafetyLimits
from rsv_drake.scenario import Scenario

SEGMENTERS = ("quicknat", "oracle")
ORACLE_ON_HARDWARE = (
    "the oracle segmenter reads the simulation's ground-truth labels (us.label_truth), which "
    "hardware has not: use --segmenter quicknat"
)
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
    safety_limits: SafetyLimits | None = None  # None: no safety layer


def make_segmenter(
    kind: str, probe: ProbeConfig, *, weights=None, network=None, min_area_mm2: float = 3.0
):
    """The online segmenter: ``quicknat`` (``network``, a ready
    :class:`~rsv_drake.segmentation.inference.ThyroidSegmenter`, or one loaded from ``weights``,
    default the shipped weights) or ``oracle`` (ground truth, simulation only)."""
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
    return Segmenter(network, weights=weights, **common)


def build_scan_diagram(
    scenario: Scenario,
    *,
    placements_W: list[RigidTransform],
    guidance: GuidanceParams,
    probe: ProbeConfig,
    writer: SweepLogWriter,
    segmenter: str = "quicknat",
    weights=None,
    network=None,
    meshcat: Meshcat | None = None,
    safety: bool = True,
    safety_limits: SafetyLimits | None = None,
) -> ScanDiagram:
    """Build the whole scan: contact loop + segmenter + guidance + recorder.

    Args:
        placements_W: initial probe poses X_WP per lobe, in scan order (the first one is where
            the simulated arm starts).
        guidance: the guidance parameters (corrections, steps, speeds).
        probe: the ultrasound probe configuration (image geometry for the guidance).
        writer: where the recorder writes.
        segmenter: ``quicknat`` or ``oracle`` (simulation only: it reads ``us.label_truth``).
        weights, network: the QuickNAT's weights file or a ready ThyroidSegmenter.
        safety: put the safety supervisor and override in the loop (see the module docstring).
        safety_limits: its limits; default
            :func:`~rsv_drake.robot.safety_supervisor.safety_limits_for` the scenario.
    """
    builder = DiagramBuilder()
    if safety and safety_limits is None:
        from rsv_drake.robot.models import make_controller_plant
        from rsv_drake.robot.safety_supervisor import safety_limits_for

        model = make_controller_plant(
            probe=scenario.probe, probe_mass_scale=scenario.probe_model_mass_scale
        )
        safety_limits = safety_limits_for(scenario, model)
    cd = build_contact_diagram(
        scenario,
        meshcat=meshcat,
        export_desired_pose=True,
        X_WP_init=placements_W[0],
        safety_limits=safety_limits if safety else None,
    )
    app = builder.AddNamedSystem("application", cd.diagram)
    for name in ("us.image", "us.image_time"):
        if not app.HasOutputPort(name):
            raise RsvError(
                f"the station has no '{name}' output: enable the ultrasound in the scenario"
            )
    seg_input = "us.label_truth" if segmenter == "oracle" else "us.image"
    if not app.HasOutputPort(seg_input):
        raise RsvError(ORACLE_ON_HARDWARE)
    seg = builder.AddNamedSystem(
        "segmenter", make_segmenter(segmenter, probe, weights=weights, network=network)
    )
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
    if app.HasOutputPort("safety.action"):
        builder.Connect(app.GetOutputPort("safety.action"), gsys.GetInputPort("safety.action"))
        builder.Connect(app.GetOutputPort("safety.events"), rec.GetInputPort("safety.events"))
        builder.ExportInput(app.GetInputPort("external_stop"), "external_stop")
        for name in ("safety.action", "safety.events"):
            builder.ExportOutput(app.GetOutputPort(name), name)

    # Pass through what reports and notebooks read.
    for name in ("contact.force_true", "probe.pose_true", "us.coupling", "iiwa.status_time"):
        if app.HasOutputPort(name):
            builder.ExportOutput(app.GetOutputPort(name), name)
    builder.ExportOutput(app.GetOutputPort("probe.contact_force"), "probe.contact_force")
    builder.ExportOutput(gsys.GetOutputPort("recording"), "recording")
    builder.ExportOutput(gsys.GetOutputPort("mode"), "guidance.mode")
    diagram = builder.Build()
    diagram.set_name("rsv_scan")
    return ScanDiagram(diagram, cd, gsys, seg, rec, safety_limits if safety else None)
