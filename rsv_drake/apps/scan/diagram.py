"""The scan diagram: one DiagramBuilder, every component added by its own ``Add...`` function.

    station (sim or hardware: same ports)
      -> ProbeStateEstimator -> CartesianImpedanceController -> station.iiwa.torque
      us.image / us.label_truth -> segmenter (the scenario's QuickNat or Oracle, in a worker
          thread; its latency modelled in simulation) -> mask and the frame it belongs to
          (segmented.image, _time)
      segmented frame, mask, force -> ScanGuidance -> SafetySupervisor + SafetyOverride
          -> controller
      frames, masks, poses, events -> Recorder (crash-safe files)      [scenario.recorder]
      frames, masks, poses -> Compounder (lobe volumes as they grow)   [scenario.compounder]
      frames, masks, poses, force -> IgtlPublisher (3D Slicer)          [scenario.igtl]

Nothing here asks which station it has: the station has the same ports on both backends. Only
the scenario says whether ground truth exists (``robot: !SimIiwa``): then the sim-only
``ContactMetrics`` reads the true contact force for the report. With safety (the default) the
supervisor's ``action`` drives the guidance (PAUSE / HOLD stop its motion clock, RETRACT / STOP
end the scan) and its events go to the recorder beside the guidance's.

Some systems own threads and sockets (the OpenIGTLink publisher and receiver) or open files (the
recorder): :meth:`ScanDiagram.close` releases them all after the run.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.math import RigidTransform
from pydrake.systems.framework import Context, Diagram, DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, SharedPointerSystem, VectorLogSink

from rsv_drake.errors import DefinitionError
from rsv_drake.guidance.scan_guidance import AddScanGuidance, ScanGuidance
from rsv_drake.hardware.igtl_publisher import AddIgtlPublisher, IgtlPublisher
from rsv_drake.imaging.calibration import ImageGeometry
from rsv_drake.reconstruction.compounder import AddCompounder, Compounder
from rsv_drake.recording.recorder import AddRecorder, Recorder
from rsv_drake.robot.estimator import AddProbeStateEstimator
from rsv_drake.robot.impedance import AddImpedanceController
from rsv_drake.robot.models import make_controller_plant
from rsv_drake.robot.placement import solve_placement_ik
from rsv_drake.robot.safety_override import AddSafety, SafetyLayer
from rsv_drake.scenario import Scenario
from rsv_drake.station import MakeStation, set_arm_at_rest

FRAME_PERIOD_S = 1.0 / 30.0
# Event offsets within a frame period: the image is produced at 0, then segmented, then guidance
# reads image and mask, then the recorder and the compounder take them (each sees the previous
# one's result).
SEGMENT_OFFSET_S = 0.002
GUIDANCE_OFFSET_S = 0.004
RECORD_OFFSET_S = 0.006


@dataclass
class ScanDiagram:
    """The scan's diagram and its named parts."""

    diagram: Diagram
    station: Diagram
    scenario: Scenario
    geometry: ImageGeometry  # of the image source's frames (calibration, size)
    placements_W: list[RigidTransform]  # initial X_WP per lobe, in scan order
    q_init: np.ndarray  # joint angles (rad) of the first placement
    estimator: object
    controller: object
    segmenter: object
    guidance: ScanGuidance
    safety: SafetyLayer | None
    recorder: Recorder | None
    compounder: Compounder
    logs: dict  # name -> VectorLogSink: "force" (true in simulation, else measured),
    # "force_estimated", "recording"
    ground_truth: bool  # the station is simulated: the force log is the true contact force
    igtl: IgtlPublisher | None = None  # the OpenIGTLink server of the live scan

    def close(self) -> None:
        """Release what the run holds: close the recording, and stop every system's threads and
        sockets (each system of the diagram, nested ones too, that has a ``close()``: the
        OpenIGTLink publisher, an ``!IgtlImages`` receiver). Idempotent."""
        close_systems(self.diagram)  # the recorder's worker finishes its writes first
        if self.recorder is not None:
            self.recorder.writer.close()

    def place_arm(self, context: Context) -> None:
        """Simulation: the arm at rest at the first placement (``context``: the root's). On
        hardware the operator has placed the probe: nothing to do."""
        if self.ground_truth:
            set_arm_at_rest(self.station, context, self.q_init)


def build_scan(scenario: Scenario, *, meshcat: Meshcat | None = None) -> ScanDiagram:
    """The whole scan of ``scenario`` in one diagram (see the module docstring).

    Raises:
        DefinitionError: an impossible scenario (no image source, a bad field).
        RsvError: a setup problem (missing weights, a placement out of reach).
    """
    scenario.validate()
    if scenario.ultrasound is None:
        raise DefinitionError(
            "a scan needs an image source: set the scenario's ultrasound (!SimUltrasound, "
            "!LcmImages or !FrameGrabber)"
        )
    builder = DiagramBuilder()
    # Perception runs beside the control loop, in worker threads, in simulation as on
    # hardware: the simulated scanner makes each frame in its worker, appearing its modelled
    # latency after its instant (the segmenter's worker below likewise); both wait for late
    # work, so a seed gives the same scan on any machine, while the two cores overlap them.
    simulated = not scenario.hardware
    station = builder.AddNamedSystem(
        "station",
        MakeStation(
            scenario,
            meshcat,
            background_imaging=simulated,
            modelled_imaging_latency=simulated,
        ),
    )
    controller_plant = make_controller_plant(
        probe=scenario.probe, probe_mass_scale=scenario.probe_model_mass_scale
    )
    builder.AddNamedSystem("controller_plant_owner", SharedPointerSystem(controller_plant))
    placements = scenario.initial_placements()
    q_nominal = np.asarray(scenario.placement.q_nominal, dtype=float)
    q_init = solve_placement_ik(controller_plant, placements[0], q_nominal)
    period = scenario.controller.control_period_s

    estimator = AddProbeStateEstimator(builder, station, controller_plant)
    controller = AddImpedanceController(
        builder,
        scenario.controller,
        station=station,
        estimator=estimator,
        controller_plant=controller_plant,
        q_nominal=q_init,
    )
    setpoint = builder.AddNamedSystem(
        "force_setpoint", ConstantVectorSource([scenario.controller.force_setpoint_n])
    )
    builder.Connect(setpoint.get_output_port(), controller.GetInputPort("force_setpoint"))

    geometry = scenario.ultrasound.geometry()
    # The network runs in a worker thread: the robot's control loop never waits for it. On a
    # real bus each mask is taken as soon as it is done; in simulation and on an in-memory bus
    # (the lockstep runs) its latency is modelled, deterministically.
    segmenter = scenario.segmenter.add_to(
        builder,
        station,
        geometry=geometry,
        period_s=FRAME_PERIOD_S,
        offset_s=SEGMENT_OFFSET_S,
        background=True,
        deterministic=simulated or scenario.robot.lcm_url.startswith("memq://"),
    )
    guidance = AddScanGuidance(
        builder,
        scenario.guidance,
        rules=scenario.corrections,
        placements=placements,
        force_setpoint_n=scenario.controller.force_setpoint_n,
        lateral_spacing_m=geometry.lateral_spacing_m,
        station=station,
        segmenter=segmenter,
        estimator=estimator,
        period_s=FRAME_PERIOD_S,
        offset_s=GUIDANCE_OFFSET_S,
    )
    zeros = builder.AddNamedSystem("zero_twist", ConstantVectorSource(np.zeros(6)))
    safety = None
    if scenario.safety is not None:
        limits = scenario.safety.limits(
            neck=scenario.neck_geometry(),
            X_WN=scenario.X_WN(),
            controller_plant=controller_plant,
            status_period_s=period,
        )
        safety = AddSafety(
            builder,
            scenario.safety,
            limits=limits,
            station=station,
            estimator=estimator,
            controller=controller,
            desired_pose=guidance.GetOutputPort("probe.pose_desired"),
            desired_velocity=zeros.get_output_port(),
            desired_acceleration=zeros.get_output_port(),
            force_control=guidance.GetOutputPort("force_control"),
            image_time=station.GetOutputPort("us.image_time"),
            period_s=period,
        )
        builder.Connect(
            safety.supervisor.GetOutputPort("action"), guidance.GetInputPort("safety.action")
        )
    else:
        builder.Connect(
            guidance.GetOutputPort("probe.pose_desired"), controller.GetInputPort("desired_pose")
        )
        builder.Connect(
            guidance.GetOutputPort("force_control"), controller.GetInputPort("force_control")
        )
        for name in ("desired_velocity", "desired_acceleration"):
            builder.Connect(zeros.get_output_port(), controller.GetInputPort(name))

    recorder = None
    if scenario.recorder is not None:
        recorder = AddRecorder(
            builder,
            scenario.recorder,
            station=station,
            segmenter=segmenter,
            estimator=estimator,
            guidance=guidance,
            safety_events=None if safety is None else safety.supervisor.GetOutputPort("events"),
            frame_period_s=FRAME_PERIOD_S,
            frame_offset_s=RECORD_OFFSET_S,
            pose_period_s=period,
            # disk writes in a worker thread: off the robot's control loop on hardware, and on
            # the other core in simulation (what is written, in its order, is the same)
            background=True,
        )
    compounder = _add_compounder(
        builder, scenario, geometry, station, segmenter, estimator, guidance
    )

    igtl = None
    if scenario.igtl is not None:
        igtl = AddIgtlPublisher(
            builder,
            scenario.igtl,
            image=segmenter.GetOutputPort("segmented.image"),
            image_time=segmenter.GetOutputPort("segmented.image_time"),
            pose=estimator.GetOutputPort("probe.pose"),
            mask=segmenter.GetOutputPort("thyroid_mask"),
            force=estimator.GetOutputPort("probe.contact_force"),
            image_to_probe_mm=geometry.image_to_probe_mm,
            X_WN=scenario.X_WN(),
            frame_period_s=FRAME_PERIOD_S,
            frame_offset_s=RECORD_OFFSET_S,  # the frames and poses the recorder takes
            pose_period_s=period,
        )

    ground_truth = not scenario.hardware
    logs = {}
    if ground_truth:
        from rsv_drake.robot.contact_metrics import AddContactMetrics

        metrics = AddContactMetrics(builder, station, scenario.probe)
        force = metrics.GetOutputPort("force")
    else:
        force = estimator.GetOutputPort("probe.contact_force")
    for name, port in (
        ("force", force),
        ("force_estimated", estimator.GetOutputPort("probe.contact_force")),
        ("recording", guidance.GetOutputPort("recording")),
    ):
        logs[name] = builder.AddNamedSystem(f"log.{name}", VectorLogSink(1, period))
        builder.Connect(port, logs[name].get_input_port())
    diagram = builder.Build()
    diagram.set_name("rsv_scan")
    return ScanDiagram(
        diagram=diagram,
        station=station,
        scenario=scenario,
        geometry=geometry,
        placements_W=placements,
        q_init=q_init,
        estimator=estimator,
        controller=controller,
        segmenter=segmenter,
        guidance=guidance,
        safety=safety,
        recorder=recorder,
        compounder=compounder,
        logs=logs,
        ground_truth=ground_truth,
        igtl=igtl,
    )


def close_systems(diagram: Diagram) -> None:
    """Call ``close()`` on every system of ``diagram`` (recursively) that has one: the systems
    that own threads or sockets (context-independent resources) release them so."""
    for system in diagram.GetSystems():
        if isinstance(system, Diagram):
            close_systems(system)
        elif callable(getattr(system, "close", None)):
            system.close()


def _add_compounder(builder, scenario, geometry, station, segmenter, estimator, guidance):
    """The online Compounder, fed as the Recorder is (the same ports, periods and offsets)."""
    compounder = AddCompounder(
        builder,
        scenario.compounder,
        image_to_probe_mm=geometry.image_to_probe_mm,
        X_WN=scenario.X_WN(),
        frame_period_s=FRAME_PERIOD_S,
        frame_offset_s=RECORD_OFFSET_S,
        pose_period_s=scenario.controller.control_period_s,
        sides=list(scenario.scan.lobes),
        # the votes in a worker thread: the robot's control loop never waits for them, and a
        # simulation runs them on the other core (nothing in the loop reads them; the volumes,
        # taken after the worker is done, are the same)
        background=True,
    )
    for name in ("thyroid_mask", "segmented.image", "segmented.image_time"):
        builder.Connect(
            segmenter.GetOutputPort(name),
            compounder.GetInputPort(name.replace("segmented.", "us.")),
        )
    builder.Connect(estimator.GetOutputPort("probe.pose"), compounder.GetInputPort("probe.pose"))
    for name in ("recording", "lobe"):
        builder.Connect(guidance.GetOutputPort(name), compounder.GetInputPort(name))
    return compounder
