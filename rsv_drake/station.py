"""The station: the robot, probe and neck, simulated (or, later, real) behind fixed port names.

``MakeStation(scenario)`` returns a Diagram whose ports are what a real setup offers:

- input ``iiwa.torque`` (7, N m): joint torques added to the driver's own gravity compensation;
- outputs ``iiwa.position_measured`` (7, rad), ``iiwa.velocity_estimated`` (7, rad/s),
  ``iiwa.torque_external`` (7, N m: external joint torques as the robot estimates them),
  ``iiwa.torque_commanded`` (7, N m);
- simulation-only ground truth, never used by control: ``probe.pose_true`` (RigidTransform X_WP)
  and ``contact_results`` (Drake ContactResults);
- with ``ultrasound: !SimUltrasound {...}`` in the scenario, the simulated scanner
  (:class:`rsv_drake.imaging.synthesizer_system.UltrasoundImageSynthesizer`): ``us.image`` (numpy
  uint8, rows = depth) and ``us.image_time`` (1, s) as on hardware, and the sim-only ground
  truth ``us.label_truth`` (numpy uint8 tissue ids per pixel) and ``us.coupling`` (per element).

The neck's geometry and contact properties come from the scenario's phantom definition.

The simulation backend is a MultibodyPlant (iiwa14 + probe + compliant neck) with SceneGraph,
hydroelastic contact under SAP, and Drake's SimIiwaDriver in a torque mode. The plant and scene
graph are reachable with ``GetSubsystemByName("plant")`` / ``("scene_graph")`` for sim-only
consumers (visualization, the ultrasound synthesizer); the application never reads them.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import Box, Meshcat
from pydrake.manipulation import SimIiwaDriver
from pydrake.math import RigidTransform
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlant
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import SharedPointerSystem

from rsv_drake.errors import DefinitionError
from rsv_drake.phantom.contact import register_neck
from rsv_drake.phantom.neck import NeckGeometry, extruded_ellipse_mesh, write_obj
from rsv_drake.robot.models import add_iiwa_with_probe, make_controller_plant, probe_face_frame
from rsv_drake.scenario import LcmIiwa, Scenario

CACHE_DIR = Path(os.environ.get("RSV_CACHE_DIR", Path(__file__).resolve().parents[1] / ".cache"))
NECK_GEOMETRY_NAME = "neck"


def neck_mesh_path(neck: NeckGeometry, segments: int = 64, cache_dir: Path = CACHE_DIR) -> Path:
    """Write (once) the neck's OBJ for this geometry into ``cache_dir`` and return its path."""
    dims = f"{neck.semi_axis_y_m:.5f}_{neck.semi_axis_z_m:.5f}_{neck.length_m:.5f}"
    name = f"neck_{dims}_{segments}.obj"
    path = Path(cache_dir) / name
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError:  # a read-only install: use the temporary directory
        path = Path(tempfile.gettempdir()) / "rsv_drake_cache" / name
    if not path.is_file():
        write_obj(path, *extruded_ellipse_mesh(neck, segments=segments))  # atomic (write_obj)
    return path


def add_neck(plant: MultibodyPlant, scenario: Scenario, *, cache_dir: Path = CACHE_DIR) -> None:
    """Register the phantom's compliant-hydroelastic neck (a Convex elliptic cylinder) and a table.

    Geometry and contact properties come from the phantom definition (``scenario.phantom``); the
    pose and mesh resolution from ``scenario.neck``.
    """
    phantom = scenario.load_phantom()
    neck = scenario.neck
    X_WN = neck.X_WN.GetDeterministicValue()
    mesh_path = neck_mesh_path(phantom.neck, neck.mesh_segments, cache_dir)
    register_neck(plant, phantom, mesh_path, X_WN, name=NECK_GEOMETRY_NAME)
    # The table: visual only (the neck is welded, so the table carries no load).
    world = plant.world_body()
    top = neck.table_height_m
    X_WT = RigidTransform(np.array([*X_WN.translation()[:2], top - 0.02]))
    plant.RegisterVisualGeometry(
        world, X_WT, Box(0.5, 0.6, 0.04), "table_visual", np.array([0.55, 0.45, 0.35, 1])
    )


class _FramePose(LeafSystem):
    """Pose of a frame in the world from the plant's body poses (ground truth)."""

    def __init__(self, plant: MultibodyPlant, frame):
        super().__init__()
        self._body_index = frame.body().index()
        self._X_BF = frame.GetFixedPoseInBodyFrame()
        self._poses = self.DeclareAbstractInputPort(
            "body_poses", AbstractValue.Make([RigidTransform()])
        )
        # A function of the input alone: cached across time steps while the poses hold.
        self.DeclareAbstractOutputPort(
            "X_WF",
            lambda: AbstractValue.Make(RigidTransform()),
            self._calc,
            prerequisites_of_calc={self.all_input_ports_ticket()},
        )

    def _calc(self, context, output) -> None:
        X_WB = self._poses.Eval(context)[int(self._body_index)]
        output.set_value(X_WB @ self._X_BF)


class _LoadDataExternalTorque(LeafSystem):
    """External joint torques as a robot with (possibly wrong) load data estimates them.

    In statics the robot attributes to the environment whatever its model does not explain:
    tau_ext_robot = tau_contact + tau_g_true(q) - tau_g_model(q), with tau_g the generalized
    force of gravity (Drake's CalcGravityGeneralizedForces) of the true plant and of the model.
    """

    def __init__(self, plant: MultibodyPlant, iiwa, model_plant: MultibodyPlant):
        super().__init__()
        self._plant, self._iiwa, self._model = plant, iiwa, model_plant
        self._ctx = plant.CreateDefaultContext()
        self._model_ctx = model_plant.CreateDefaultContext()
        n = model_plant.num_positions()
        self._true = self.DeclareVectorInputPort("true", n)
        self._q = self.DeclareVectorInputPort("q", n)
        self.DeclareVectorOutputPort(
            "torque_external", n, self._calc, prerequisites_of_calc={self.all_input_ports_ticket()}
        )

    def _calc(self, context, output) -> None:
        q = self._q.Eval(context)
        self._plant.SetPositions(self._ctx, self._iiwa, q)
        g_true = self._plant.GetVelocitiesFromArray(
            self._iiwa, self._plant.CalcGravityGeneralizedForces(self._ctx)
        )
        self._model.SetPositions(self._model_ctx, q)
        g_model = self._model.CalcGravityGeneralizedForces(self._model_ctx)
        output.SetFromVector(self._true.Eval(context) + g_true - g_model)


def MakeStation(scenario: Scenario, meshcat: Meshcat | None = None) -> Diagram:  # noqa: N802
    """Build the station diagram for ``scenario``: simulation, or hardware for ``!LcmIiwa``.

    Args:
        scenario: a validated Scenario.
        meshcat: when given, the plant is drawn there (``scenario.visualization``).

    Returns:
        A Diagram named ``station`` with the ports listed in the module docstring.

    Raises:
        DefinitionError: an impossible scenario.
    """
    scenario.validate()
    if isinstance(scenario.robot, LcmIiwa):
        return _make_hardware_station(scenario)
    mode = scenario.robot.driver.control_mode
    if mode not in ("torque_only", "position_and_torque"):
        raise DefinitionError(
            "robot.driver.control_mode must be torque_only or position_and_torque "
            f"(the impedance controller commands torques), got {mode!r}"
        )
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(scenario.plant_config, builder)
    iiwa, _ = add_iiwa_with_probe(plant, probe=scenario.probe)
    add_neck(plant, scenario)
    plant.Finalize()

    # The robot's own model for its gravity compensation carries the load data the operator
    # entered: the probe mass as our software believes it.
    controller_plant = make_controller_plant(
        probe=scenario.probe, probe_mass_scale=scenario.probe_model_mass_scale
    )
    builder.AddNamedSystem("controller_plant_owner", SharedPointerSystem(controller_plant))
    driver = SimIiwaDriver.AddToBuilder(
        builder, plant, iiwa, scenario.robot.driver, controller_plant
    )
    driver.set_name("iiwa.driver")
    builder.ExportInput(driver.GetInputPort("torque"), "iiwa.torque")
    if driver.HasInputPort("position"):
        builder.ExportInput(driver.GetInputPort("position"), "iiwa.position")
    for name in ("position_measured", "velocity_estimated", "torque_commanded"):
        builder.ExportOutput(driver.GetOutputPort(name), f"iiwa.{name}")
    if scenario.robot.model_error_in_torque_external:
        biased = builder.AddNamedSystem(
            "load_data_torque_external", _LoadDataExternalTorque(plant, iiwa, controller_plant)
        )
        builder.Connect(driver.GetOutputPort("torque_external"), biased.GetInputPort("true"))
        builder.Connect(driver.GetOutputPort("position_measured"), biased.GetInputPort("q"))
        builder.ExportOutput(biased.get_output_port(), "iiwa.torque_external")
    else:
        builder.ExportOutput(driver.GetOutputPort("torque_external"), "iiwa.torque_external")

    pose = builder.AddNamedSystem("probe_pose_true", _FramePose(plant, probe_face_frame(plant)))
    builder.Connect(plant.get_body_poses_output_port(), pose.get_input_port())
    builder.ExportOutput(pose.get_output_port(), "probe.pose_true")
    builder.ExportOutput(plant.get_contact_results_output_port(), "contact_results")
    add_sim_ultrasound(
        builder,
        plant,
        scenario,
        pose.get_output_port(),
        plant.get_contact_results_output_port(),
    )

    if meshcat is not None:
        from pydrake.visualization import ApplyVisualizationConfig

        ApplyVisualizationConfig(scenario.visualization, builder, meshcat=meshcat)

    diagram = builder.Build()
    diagram.set_name("station")
    return diagram


# Outputs only the hardware station has: diagnostics of the links to the robot and the scanner.
HARDWARE_ONLY_OUTPUTS = frozenset(
    {
        "iiwa.status_time",
        "us.image_device_time",
        "us.frames_received",
        "us.dropped_frames",
        "us.end_of_stream",
    }
)


def _make_hardware_station(scenario: Scenario) -> Diagram:
    """The hardware backend: the iiwa over LCM (a real arm behind drake-iiwa-driver, or
    ``rsv robot-sim``), frames over LCM or from a frame grabber, behind the simulation
    station's port names.

    Frames arrive on ``US_IMAGE`` over their own bus (``robot.image_lcm_url``). Status
    ``lcmt_iiwa_status`` arrives on ``IIWA_STATUS`` (Drake's IiwaStatusReceiver; the
    subscriber makes ``Simulator.Initialize()`` wait up to ``robot.status_timeout_s`` for the
    first message); commands ``lcmt_iiwa_command`` leave on ``IIWA_COMMAND`` every
    ``kIiwaLcmStatusPeriod`` (IiwaCommandSender in the scenario's torque mode), 0.5 ms after the
    controller's update so that each command carries the torque computed from the latest
    status. Hardware-only outputs (HARDWARE_ONLY_OUTPUTS): ``iiwa.status_time``, the robot's
    stamp of the last status (s), and the image link's counters. Run the diagram at real time
    (``Simulator.set_target_realtime_rate(1.0)``) and call ``ResetStatistics()`` after
    ``Initialize()``.
    """
    from drake import lcmt_iiwa_command, lcmt_iiwa_status, lcmt_image
    from pydrake.manipulation import (
        IiwaCommandSender,
        IiwaStatusReceiver,
        ParseIiwaControlMode,
        kIiwaLcmStatusPeriod,
    )
    from pydrake.systems.lcm import LcmInterfaceSystem, LcmPublisherSystem, LcmSubscriberSystem

    from rsv_drake.hardware.lcm_bus import COMMAND_CHANNEL, IMAGE_CHANNEL, STATUS_CHANNEL, get_lcm
    from rsv_drake.hardware.lcm_images import LcmImageDecoder
    from rsv_drake.imaging.frame_grabber import FrameGrabberSource

    robot = scenario.robot
    mode = robot.driver.control_mode
    if mode not in ("torque_only", "position_and_torque"):
        raise DefinitionError(
            "robot.driver.control_mode must be torque_only or position_and_torque "
            f"(the impedance controller commands torques), got {mode!r}"
        )
    n = 7
    builder = DiagramBuilder()
    lcm = get_lcm(robot.lcm_url)
    builder.AddNamedSystem("lcm", LcmInterfaceSystem(lcm))
    status_sub = builder.AddNamedSystem(
        "iiwa.status_subscriber",
        LcmSubscriberSystem.Make(
            STATUS_CHANNEL,
            lcmt_iiwa_status,
            lcm,
            use_cpp_serializer=True,
            wait_for_message_on_initialization_timeout=robot.status_timeout_s,
        ),
    )
    receiver = builder.AddNamedSystem("iiwa.status_receiver", IiwaStatusReceiver(n))
    builder.Connect(status_sub.get_output_port(), receiver.get_input_port())
    for name in ("position_measured", "velocity_estimated", "torque_external", "torque_commanded"):
        builder.ExportOutput(receiver.GetOutputPort(name), f"iiwa.{name}")
    builder.ExportOutput(receiver.GetOutputPort("time_measured"), "iiwa.status_time")

    sender = builder.AddNamedSystem(
        "iiwa.command_sender", IiwaCommandSender(n, ParseIiwaControlMode(mode))
    )
    builder.ExportInput(sender.GetInputPort("torque"), "iiwa.torque")
    if sender.HasInputPort("position"):
        builder.ExportInput(sender.GetInputPort("position"), "iiwa.position")
    builder.Connect(receiver.GetOutputPort("time_measured"), sender.GetInputPort("time"))
    command_pub = builder.AddNamedSystem(
        "iiwa.command_publisher",
        LcmPublisherSystem.Make(
            COMMAND_CHANNEL,
            lcmt_iiwa_command,
            lcm,
            publish_period=kIiwaLcmStatusPeriod,
            publish_offset=0.0005,
            use_cpp_serializer=True,
        ),
    )
    builder.Connect(sender.get_output_port(), command_pub.get_input_port())

    if robot.images == "lcm":
        image_lcm = get_lcm(robot.image_lcm_url)
        if image_lcm is not lcm:
            builder.AddNamedSystem("image_lcm", LcmInterfaceSystem(image_lcm))
        image_sub = builder.AddNamedSystem(
            "us.image_subscriber", LcmSubscriberSystem.Make(IMAGE_CHANNEL, lcmt_image, image_lcm)
        )
        images = builder.AddNamedSystem(
            "us.image_receiver",
            LcmImageDecoder(poll_period_s=kIiwaLcmStatusPeriod),
        )
        builder.Connect(image_sub.get_output_port(), images.get_input_port())
        names = (
            "us.image",
            "us.image_time",
            "us.image_device_time",
            "us.frames_received",
            "us.dropped_frames",
        )
    else:
        images = builder.AddNamedSystem(
            "us.frame_grabber", FrameGrabberSource(robot.frame_grabber, clock=None)
        )
        names = ("us.image", "us.image_time", "us.dropped_frames", "us.end_of_stream")
    for name in names:
        builder.ExportOutput(images.GetOutputPort(name), name)

    diagram = builder.Build()
    diagram.set_name("station")
    return diagram


def add_sim_ultrasound(
    builder: DiagramBuilder,
    plant: MultibodyPlant,
    scenario: Scenario,
    pose_true_port,
    contact_results_port,
) -> None:
    """Add the simulated scanner (``scenario.ultrasound: !SimUltrasound``) and export its ports.

    Exports ``us.image`` and ``us.image_time`` (as the hardware station's frame grabber) and the
    sim-only ground truth ``us.label_truth`` and ``us.coupling``. Does nothing when
    ``scenario.ultrasound`` is null.
    """
    if scenario.ultrasound is None:
        return
    from rsv_drake.imaging.synthesizer_system import make_synthesizer
    from rsv_drake.robot.models import probe_face_geometry_id

    synth = builder.AddNamedSystem(
        "ultrasound", make_synthesizer(scenario, probe_face_geometry_id(plant))
    )
    builder.Connect(pose_true_port, synth.GetInputPort("probe.pose_true"))
    builder.Connect(contact_results_port, synth.GetInputPort("contact_results"))
    for name in ("us.image", "us.image_time", "us.label_truth", "us.coupling"):
        builder.ExportOutput(synth.GetOutputPort(name), name)


def station_plant(station: Diagram) -> MultibodyPlant:
    """The station's MultibodyPlant (sim-only consumers: visualization, ultrasound, tests)."""
    return station.GetSubsystemByName("plant")


def neck_geometry_id(station: Diagram):
    """GeometryId of the neck's collision geometry in the station's scene graph."""
    plant = station_plant(station)
    inspector = station.GetSubsystemByName("scene_graph").model_inspector()
    for gid in plant.GetCollisionGeometriesForBody(plant.world_body()):
        if inspector.GetName(gid) == NECK_GEOMETRY_NAME:
            return gid
    raise RuntimeError("the station has no neck geometry")
