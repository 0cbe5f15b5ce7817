"""The station: the robot, probe, neck and scanner, simulated or real, behind one set of ports.

``MakeStation(scenario)`` returns a Diagram named ``station`` with the same ports on both
backends (STATION_INPUTS, STATION_OUTPUTS), so everything above it is written once:

- input ``iiwa.torque`` (7, N m): joint torques added to the driver's own gravity compensation;
- outputs ``iiwa.position_measured`` (7, rad), ``iiwa.velocity_estimated`` (7, rad/s),
  ``iiwa.torque_external`` (7, N m: external joint torques as the robot estimates them),
  ``iiwa.torque_commanded`` (7, N m), ``iiwa.status_time`` (1, s: the robot's stamp of its last
  status; in simulation the driver's status time, sampled at the status period);
- with an image source (the scenario's ``ultrasound``): ``us.image`` (numpy uint8, rows =
  depth), ``us.image_time`` (1, s; -1 before the first frame), ``us.frames_received`` and
  ``us.dropped_frames`` (1: the image link's counters; a simulated scanner drops none); on
  hardware also whatever further ``us.*`` ports the source's ``add_to`` returns (``!IgtlImages``:
  ``us.tracked_pose``, an external tracker's probe pose, and its time).

The simulation backend (``robot: !SimIiwa``) is a MultibodyPlant (iiwa14 + probe + compliant
neck) with SceneGraph, hydroelastic contact under SAP, Drake's SimIiwaDriver in torque mode and,
with ``ultrasound: !SimUltrasound``, the simulated scanner
(:class:`rsv_drake.imaging.synthesizer_system.UltrasoundImageSynthesizer`). It also has the
simulation-only ground truth ("cheat" ports, SIM_ONLY_OUTPUTS; never used by control):
``probe.pose_true`` (RigidTransform X_WP), ``contact_results`` (Drake ContactResults),
``us.label_truth`` (tissue ids per pixel) and ``us.coupling`` (per element). The plant and scene
graph are reachable with ``GetSubsystemByName("plant")`` / ``("scene_graph")``.

The hardware backend (``robot: !LcmIiwa``) talks to a real iiwa behind drake-iiwa-driver (or
``rsv robot-sim``) over LCM, and takes frames from its image source (``!LcmImages``,
``!FrameGrabber``), each of which adds its own systems (``add_to``).

The neck's geometry and contact properties come from the scenario's phantom definition.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from pydrake.common.schema import Rotation, Transform
from pydrake.common.value import AbstractValue
from pydrake.geometry import Box, Meshcat
from pydrake.manipulation import IiwaDriver, SimIiwaDriver
from pydrake.math import RigidTransform
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlant
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import SharedPointerSystem

from rsv_drake.errors import DefinitionError, RsvError
from rsv_drake.hardware.lcm_bus import DEFAULT_LCM_URL
from rsv_drake.phantom.contact import register_neck
from rsv_drake.phantom.neck import NeckGeometry, extruded_ellipse_mesh, write_obj
from rsv_drake.robot.models import add_iiwa_with_probe, make_controller_plant, probe_face_frame

if TYPE_CHECKING:
    from rsv_drake.scenario import Scenario


def _default_driver() -> IiwaDriver:
    # In the torque modes Drake's simulated driver, like the robot, adds gravity compensation.
    return IiwaDriver(control_mode="torque_only", ext_joint_filter_tau=0.01)


def _default_X_WN() -> Transform:
    # The neck lies on a table in front of the robot, anterior skin up (N's z is world-up), its
    # axis radial from the base (the sweep direction, world -x: caudal toward the robot). A neck
    # across the robot's front (axis along world y, at 0.60 m) put the rocking corrections
    # toward and away from the base; with the skin's own slope over the lobes they drove joint 6
    # to its 120 degree limit on the left lobe (safety stops). Radial, every placement, +-30 deg
    # correction and lift-off over both lobes keeps 33 degrees from every joint limit (IK study
    # over lobe ends, corrections and lift-off; joint 4 is the nearest).
    X = Transform()
    X.translation = np.array([0.62, 0.0, 0.20])
    X.rotation = Rotation.Rpy(deg=[0.0, 0.0, 180.0])
    return X


@dataclass
class SimIiwa:
    """Simulation backend: the plant stands in for the arm, Drake's SimIiwaDriver for its box."""

    driver: IiwaDriver = field(default_factory=_default_driver)
    # Drake's simulated driver reports the true contact torques as torque_external. The real
    # robot estimates them from its load data; True adds that estimate's error, the gravity
    # torque of (true - modelled) probe mass, as a real iiwa would report it.
    model_error_in_torque_external: bool = False


@dataclass
class LcmIiwa:
    """Hardware backend: a real iiwa (drake-iiwa-driver over FRI) or ``rsv robot-sim`` on LCM."""

    driver: IiwaDriver = field(default_factory=_default_driver)
    # ttl=0: never leaves the host.
    lcm_url: str = DEFAULT_LCM_URL
    # Simulator.Initialize() waits this long (wall clock, s) for the first IIWA_STATUS.
    status_timeout_s: float = 10.0
    # No command within this long (robot time, s) of the first status the client sees:
    # drake-iiwa-driver aborts on a command within its 0.25 s --start_command_guard.
    start_guard_s: float = 0.3
    # SCHED_FIFO priority (1-99) of the thread that keeps the robot's time (the status loop;
    # rsv_drake/hardware/priority.py); 0: the default scheduler. Its workers stay on the default.
    realtime_priority: int = 0


@dataclass
class NeckConfig:
    """Where the phantom's neck lies and how finely its contact mesh is cut.

    Its geometry (``NeckGeometry``) and contact properties (hydroelastic modulus, dissipation,
    friction) come from the phantom definition (the scenario's ``phantom``).
    """

    mesh_segments: int = 64  # segments of the cross-section (5 mm facets; more cost more in SAP)
    X_WN: Transform = field(default_factory=_default_X_WN)  # neck frame N in the world
    table_height_m: float = 0.15  # table top (visual only) under the neck


def check_backend(robot, ultrasound) -> None:
    """Raise DefinitionError unless the robot backend and the image source go together: a
    simulated arm images with the simulated scanner (or none); a real one with a real source."""
    from rsv_drake.imaging.synthesizer_system import SimUltrasound

    mode = robot.driver.control_mode
    if mode != "torque_only":
        raise DefinitionError(
            "robot.driver.control_mode must be torque_only (the impedance controller commands "
            f"torques only), got {mode!r}"
        )
    if isinstance(robot, SimIiwa) and not (
        ultrasound is None or isinstance(ultrasound, SimUltrasound)
    ):
        raise DefinitionError(
            f"ultrasound !{type(ultrasound).__name__} needs a real robot (robot: !LcmIiwa); the "
            "simulated arm images with ultrasound: !SimUltrasound"
        )
    if isinstance(robot, LcmIiwa):
        if isinstance(ultrasound, SimUltrasound):
            raise DefinitionError(
                "robot: !LcmIiwa takes frames from a real image source (ultrasound: !LcmImages "
                "or !FrameGrabber), not the simulated scanner (!SimUltrasound); rsv robot-sim "
                "serves simulated frames over !LcmImages"
            )
        if not robot.status_timeout_s > 0:
            raise DefinitionError("robot.status_timeout_s must be > 0 s")
        from rsv_drake.hardware.priority import check_priority

        try:
            check_priority(robot.realtime_priority, "robot.realtime_priority")
        except RsvError as exc:
            raise DefinitionError(str(exc)) from None
        from rsv_drake.hardware.lcm_bus import check_lcm_url

        check_lcm_url(robot.lcm_url)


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


def add_neck(
    plant: MultibodyPlant,
    phantom,
    neck: NeckConfig,
    X_WN: RigidTransform,
    *,
    cache_dir: Path = CACHE_DIR,
) -> None:
    """Register the phantom's compliant-hydroelastic neck (a Convex elliptic cylinder, or an
    imported phantom's tetrahedral mesh) at ``X_WN`` and a table.

    Geometry and contact properties come from the phantom definition; the mesh resolution and
    the table from ``neck``.
    """
    contact_mesh = getattr(phantom, "contact_mesh_path", None)
    if contact_mesh is not None:  # an imported neck: its own tetrahedral mesh
        register_neck(
            plant,
            phantom,
            contact_mesh,
            X_WN,
            name=NECK_GEOMETRY_NAME,
            visual_path=phantom.visual_mesh_path,
        )
    else:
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


STATION_INPUTS = ("iiwa.torque",)
STATION_OUTPUTS = (
    "iiwa.position_measured",
    "iiwa.velocity_estimated",
    "iiwa.torque_external",
    "iiwa.torque_commanded",
    "iiwa.status_time",
)
IMAGE_OUTPUTS = ("us.image", "us.image_time", "us.frames_received", "us.dropped_frames")
SIM_ONLY_OUTPUTS = ("probe.pose_true", "contact_results", "us.label_truth", "us.coupling")


class _StatusClock(LeafSystem):
    """The simulated driver's status time: this diagram's time, sampled every status period (the
    robot's stamp of its last status, as the hardware station's ``iiwa.status_time``)."""

    def __init__(self, period_s: float):
        super().__init__()
        self._t = self.DeclareDiscreteState(1)
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._sample)
        self.DeclareStateOutputPort("time", self._t)

    def _sample(self, context, state) -> None:
        state.get_mutable_vector(self._t).SetAtIndex(0, context.get_time())


class _FrameCounter(LeafSystem):
    """The simulated scanner's link counters: frames delivered (distinct image times) and
    dropped (none), polled every ``period_s``."""

    def __init__(self, period_s: float):
        super().__init__()
        self._time = self.DeclareVectorInputPort("us.image_time", 1)
        self._count = self.DeclareDiscreteState(np.array([-1.0, 0.0]))  # last time, frames
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._poll)
        self.DeclareVectorOutputPort(
            "us.frames_received",
            1,
            lambda c, out: out.SetAtIndex(0, c.get_discrete_state(self._count).value()[1]),
            prerequisites_of_calc={self.discrete_state_ticket(self._count)},
        )
        self.DeclareVectorOutputPort("us.dropped_frames", 1, lambda c, out: out.SetAtIndex(0, 0.0))

    def _poll(self, context, state) -> None:
        t = float(self._time.Eval(context)[0])
        last, n = context.get_discrete_state(self._count).value()
        if t >= 0 and t != last:
            state.get_mutable_vector(self._count).SetFromVector([t, n + 1])


def MakeStation(  # noqa: N802
    scenario: Scenario,
    meshcat: Meshcat | None = None,
    *,
    background_imaging: bool = False,
    modelled_imaging_latency: bool = False,
) -> Diagram:
    """Build the station diagram for ``scenario``: simulation, or hardware for ``!LcmIiwa``.

    Args:
        scenario: a validated Scenario.
        meshcat: when given, the simulated plant is drawn there (``scenario.visualization``).
        background_imaging: simulation: the synthesizer makes its frames in a worker thread
            (``rsv robot-sim``: the robot's status never waits for a frame).
        modelled_imaging_latency: with ``background_imaging``, each frame appears the scanner's
            ``latency_s`` after its instant (deterministic: the simulated scan, the lockstep
            runs); False: as soon as it is made.

    Returns:
        A Diagram named ``station`` with the ports listed in the module docstring.

    Raises:
        DefinitionError: an impossible scenario.
    """
    scenario.validate()
    if isinstance(scenario.robot, LcmIiwa):
        return _make_hardware_station(scenario)
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(scenario.plant_config, builder)
    iiwa, _ = add_iiwa_with_probe(plant, probe=scenario.probe)
    phantom = scenario.load_phantom()
    X_WN = scenario.X_WN()
    add_neck(plant, phantom, scenario.neck, X_WN)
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
    clock = builder.AddNamedSystem(
        "iiwa.status_clock", _StatusClock(scenario.controller.control_period_s)
    )
    builder.ExportOutput(clock.get_output_port(), "iiwa.status_time")

    pose = builder.AddNamedSystem("probe_pose_true", _FramePose(plant, probe_face_frame(plant)))
    builder.Connect(plant.get_body_poses_output_port(), pose.get_input_port())
    builder.ExportOutput(pose.get_output_port(), "probe.pose_true")
    builder.ExportOutput(plant.get_contact_results_output_port(), "contact_results")
    if scenario.ultrasound is not None:
        from rsv_drake.imaging.synthesizer_system import make_synthesizer
        from rsv_drake.robot.models import probe_face_geometry_id

        synth = builder.AddNamedSystem(
            "ultrasound",
            make_synthesizer(
                scenario.ultrasound,
                phantom=phantom,
                X_WN=X_WN,
                probe_geometry_id=probe_face_geometry_id(plant),
                face_thickness_m=scenario.probe.face_thickness_m,
                random_seed=scenario.random_seed,
                background=background_imaging,
                modelled_latency_s=scenario.ultrasound.latency_s
                if modelled_imaging_latency
                else None,
            ),
        )
        builder.Connect(pose.get_output_port(), synth.GetInputPort("probe.pose_true"))
        builder.Connect(
            plant.get_contact_results_output_port(), synth.GetInputPort("contact_results")
        )
        for name in ("us.image", "us.image_time", "us.label_truth", "us.coupling"):
            builder.ExportOutput(synth.GetOutputPort(name), name)
        counter = builder.AddNamedSystem(
            "us.link", _FrameCounter(scenario.controller.control_period_s)
        )
        builder.Connect(synth.GetOutputPort("us.image_time"), counter.get_input_port())
        for name in ("us.frames_received", "us.dropped_frames"):
            builder.ExportOutput(counter.GetOutputPort(name), name)

    if meshcat is not None:
        from pydrake.visualization import ApplyVisualizationConfig

        ApplyVisualizationConfig(scenario.visualization, builder, meshcat=meshcat)

    diagram = builder.Build()
    diagram.set_name("station")
    return diagram


def _make_hardware_station(scenario: Scenario) -> Diagram:
    """The hardware backend: the iiwa over LCM (a real arm behind drake-iiwa-driver, or
    ``rsv robot-sim``) and the scenario's image source, behind the simulation station's ports.

    Status ``lcmt_iiwa_status`` arrives on ``IIWA_STATUS`` (Drake's IiwaStatusReceiver; the
    subscriber makes ``Simulator.Initialize()`` wait up to ``robot.status_timeout_s`` for the
    first message); commands ``lcmt_iiwa_command`` (IiwaCommandSender in torque mode) leave on
    ``IIWA_COMMAND`` only when forced: run the diagram with
    :class:`~rsv_drake.hardware.status_loop.StatusDrivenLoop`, which advances it on the robot's
    status stamps and publishes each command as soon as the controller has computed it.
    """
    from drake import lcmt_iiwa_command, lcmt_iiwa_status
    from pydrake.manipulation import (
        IiwaCommandSender,
        IiwaStatusReceiver,
        ParseIiwaControlMode,
        kIiwaLcmStatusPeriod,
    )
    from pydrake.systems.framework import TriggerType
    from pydrake.systems.lcm import LcmPublisherSystem, LcmSubscriberSystem

    from rsv_drake.hardware.lcm_bus import COMMAND_CHANNEL, STATUS_CHANNEL, add_lcm_bus

    robot = scenario.robot
    n = 7
    builder = DiagramBuilder()
    lcm = add_lcm_bus(builder, robot.lcm_url)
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
        "iiwa.command_sender",
        IiwaCommandSender(n, ParseIiwaControlMode(robot.driver.control_mode)),
    )
    builder.ExportInput(sender.GetInputPort("torque"), "iiwa.torque")
    builder.Connect(receiver.GetOutputPort("time_measured"), sender.GetInputPort("time"))
    command_pub = builder.AddNamedSystem(
        "iiwa.command_publisher",
        LcmPublisherSystem.Make(
            COMMAND_CHANNEL,
            lcmt_iiwa_command,
            lcm,
            use_cpp_serializer=True,
            publish_triggers={TriggerType.kForced},
        ),
    )
    builder.Connect(sender.get_output_port(), command_pub.get_input_port())

    if scenario.ultrasound is not None:
        ports = scenario.ultrasound.add_to(
            builder,
            poll_period_s=kIiwaLcmStatusPeriod,
            robot_time=receiver.GetOutputPort("time_measured"),
        )
        missing = [name for name in IMAGE_OUTPUTS if name not in ports]
        if missing:
            raise DefinitionError(
                f"ultrasound !{type(scenario.ultrasound).__name__}.add_to returned no {missing}"
            )
        # The four every source has first, then what this one adds (us.tracked_pose, ...).
        for name in IMAGE_OUTPUTS + tuple(n for n in ports if n not in IMAGE_OUTPUTS):
            builder.ExportOutput(ports[name], name)

    diagram = builder.Build()
    diagram.set_name("station")
    return diagram


def station_plant(station: Diagram) -> MultibodyPlant:
    """The station's MultibodyPlant (sim-only consumers: visualization, ultrasound, tests)."""
    return station.GetSubsystemByName("plant")


def set_arm_at_rest(station: Diagram, context, q) -> None:
    """Simulation: the arm at rest at joint angles ``q`` (rad) in ``context`` (the root's)."""
    plant = station_plant(station)
    plant_context = plant.GetMyMutableContextFromRoot(context)
    iiwa = plant.GetModelInstanceByName("iiwa")
    plant.SetPositions(plant_context, iiwa, q)
    plant.SetVelocities(plant_context, iiwa, np.zeros(len(q)))


def neck_geometry_id(station: Diagram):
    """GeometryId of the neck's collision geometry in the station's scene graph."""
    plant = station_plant(station)
    inspector = station.GetSubsystemByName("scene_graph").model_inspector()
    for gid in plant.GetCollisionGeometriesForBody(plant.world_body()):
        if inspector.GetName(gid) == NECK_GEOMETRY_NAME:
            return gid
    raise RuntimeError("the station has no neck geometry")
