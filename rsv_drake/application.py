"""The application above the station: estimator + controller, written once for sim and hardware.

``build_contact_diagram(scenario)`` builds station -> ProbeStateEstimator ->
CartesianImpedanceController -> station, with the desired probe pose from a
:class:`DesiredPoseSource` schedule (or an exported input for a caller's own planner, such as the
scan's guidance). The application reads only station ports and its own controller plant (built
from the same SDF); only the sim-only ``ContactMetrics`` reads ground truth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.math import RigidTransform
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import Context, Diagram, DiagramBuilder
from pydrake.systems.primitives import SharedPointerSystem

from rsv_drake.errors import DefinitionError
from rsv_drake.robot.contact_metrics import ContactMetrics
from rsv_drake.robot.estimator import ProbeStateEstimator
from rsv_drake.robot.impedance import CartesianImpedanceController
from rsv_drake.robot.models import make_controller_plant, probe_face_geometry_id
from rsv_drake.robot.placement import skin_target_pose, solve_placement_ik
from rsv_drake.robot.pose_source import DesiredPoseSource
from rsv_drake.robot.safety_override import SafetyLayer, add_safety_layer
from rsv_drake.robot.safety_rules import SafetyLimits
from rsv_drake.scenario import Scenario
from rsv_drake.station import MakeStation, station_plant


@dataclass
class ContactDiagram:
    """The closed loop and its named parts."""

    diagram: Diagram
    station: Diagram
    estimator: ProbeStateEstimator
    controller: CartesianImpedanceController
    pose_source: DesiredPoseSource | None  # None when desired_pose is an exported input
    metrics: ContactMetrics | None  # sim only
    controller_plant: MultibodyPlant
    q_init: np.ndarray  # joint angles (rad) of the initial placement
    X_WP_init: RigidTransform  # the placement pose (face on the undeformed skin)
    safety: SafetyLayer | None = None  # supervisor + override, with safety_limits


def build_contact_diagram(
    scenario: Scenario,
    *,
    meshcat: Meshcat | None = None,
    pose_times: list[float] | None = None,
    pose_knots: list[RigidTransform] | None = None,
    pose_ramp_s: float = 0.25,
    export_desired_pose: bool = False,
    X_WP_init: RigidTransform | None = None,
    safety_limits: SafetyLimits | None = None,
) -> ContactDiagram:
    """Station + estimator + controller with the probe placed over the scenario's lobe.

    Args:
        scenario: the run's scenario.
        meshcat: optional visualizer.
        pose_times, pose_knots: a desired-pose schedule; default: hold the placement pose.
        pose_ramp_s: speed ramp time at both ends of each schedule segment (s).
        export_desired_pose: leave the controller's ``desired_pose`` as the diagram input
            ``desired_pose`` instead of adding a DesiredPoseSource.
        X_WP_init: the initial placement (e.g. an operator's); default: the scenario's
            placement over its lobe, on the undeformed skin.
        safety_limits: when given, a SafetySupervisor and SafetyOverride
            (:func:`rsv_drake.robot.safety_override.add_safety_layer`) sit between the desired
            pose and the controller; the diagram gains the input ``external_stop`` and the
            outputs ``safety.action`` and ``safety.events``.

    Returns:
        ContactDiagram. Call :func:`initialize_placement` on a fresh context before simulating.
    """
    builder = DiagramBuilder()
    station = builder.AddNamedSystem("station", MakeStation(scenario, meshcat))
    if station.HasInputPort("iiwa.position"):
        raise DefinitionError(
            "the contact controller commands torques only; set robot.driver.control_mode: "
            "torque_only"
        )
    controller_plant = make_controller_plant(
        probe=scenario.probe, probe_mass_scale=scenario.probe_model_mass_scale
    )
    builder.AddNamedSystem("app_controller_plant_owner", SharedPointerSystem(controller_plant))

    if X_WP_init is None:
        X_WP_init = skin_target_pose(scenario)
    q_nominal = np.asarray(scenario.placement.q_nominal, dtype=float)
    q_init = solve_placement_ik(controller_plant, X_WP_init, q_nominal)

    est = builder.AddNamedSystem("estimator", ProbeStateEstimator(controller_plant))
    ctrl = builder.AddNamedSystem(
        "controller",
        CartesianImpedanceController(controller_plant, scenario.controller, q_nominal=q_init),
    )
    for name in ("iiwa.position_measured", "iiwa.velocity_estimated"):
        builder.Connect(station.GetOutputPort(name), est.GetInputPort(name))
        builder.Connect(station.GetOutputPort(name), ctrl.GetInputPort(name))
    builder.Connect(
        station.GetOutputPort("iiwa.torque_external"), est.GetInputPort("iiwa.torque_external")
    )
    builder.Connect(
        est.GetOutputPort("probe.contact_force"), ctrl.GetInputPort("probe.contact_force")
    )
    builder.Connect(ctrl.GetOutputPort("iiwa.torque"), station.GetInputPort("iiwa.torque"))

    source = None
    safety = None
    if safety_limits is not None:
        planner = {"force_control": "force_control"}  # the diagram's input, as without safety
        if export_desired_pose:
            for name in ("desired_pose", "desired_velocity", "desired_acceleration"):
                planner[name] = name
        else:
            times = pose_times if pose_times is not None else [0.0]
            knots = pose_knots if pose_knots is not None else [X_WP_init]
            source = builder.AddNamedSystem(
                "desired_pose", DesiredPoseSource(times, knots, ramp_s=pose_ramp_s)
            )
            for name in ("desired_pose", "desired_velocity", "desired_acceleration"):
                planner[name] = source.GetOutputPort(name)
        safety = add_safety_layer(
            builder,
            limits=safety_limits,
            station=station,
            estimator=est,
            controller=ctrl,
            external_stop="external_stop",
            period_s=scenario.controller.control_period_s,
            **planner,
        )
        builder.ExportOutput(safety.supervisor.GetOutputPort("action"), "safety.action")
        builder.ExportOutput(safety.supervisor.GetOutputPort("events"), "safety.events")
    elif export_desired_pose:
        builder.ExportInput(ctrl.GetInputPort("desired_pose"), "desired_pose")
        builder.ExportInput(ctrl.GetInputPort("desired_velocity"), "desired_velocity")
        builder.ExportInput(ctrl.GetInputPort("desired_acceleration"), "desired_acceleration")
    else:
        times = pose_times if pose_times is not None else [0.0]
        knots = pose_knots if pose_knots is not None else [X_WP_init]
        source = builder.AddNamedSystem(
            "desired_pose", DesiredPoseSource(times, knots, ramp_s=pose_ramp_s)
        )
        builder.Connect(source.GetOutputPort("desired_pose"), ctrl.GetInputPort("desired_pose"))
        for name in ("desired_velocity", "desired_acceleration"):
            builder.Connect(source.GetOutputPort(name), ctrl.GetInputPort(name))
    builder.ExportInput(ctrl.GetInputPort("force_setpoint"), "force_setpoint")
    if safety is None:  # with safety, the override feeds it (from the same diagram input)
        builder.ExportInput(ctrl.GetInputPort("force_control"), "force_control")

    for name in ("iiwa.position_measured", "iiwa.velocity_estimated", "iiwa.torque_external"):
        builder.ExportOutput(station.GetOutputPort(name), name)
    if station.HasOutputPort("iiwa.status_time"):  # hardware: the robot's status stamps
        builder.ExportOutput(station.GetOutputPort("iiwa.status_time"), "iiwa.status_time")

    metrics = None
    if station.HasOutputPort("contact_results"):  # sim-only ground truth
        plant = station_plant(station)
        probe_gid = probe_face_geometry_id(plant)
        metrics = builder.AddNamedSystem(
            "contact_metrics", ContactMetrics(scenario.probe, probe_gid)
        )
        for name in ("contact_results", "probe.pose_true"):
            builder.Connect(station.GetOutputPort(name), metrics.GetInputPort(name))
            builder.ExportOutput(station.GetOutputPort(name), name)
        builder.ExportOutput(metrics.GetOutputPort("force"), "contact.force_true")
        builder.ExportOutput(metrics.GetOutputPort("face"), "contact.face")

    # The ultrasound stream (us.image, us.image_time; sim-only us.label_truth, us.coupling).
    for i in range(station.num_output_ports()):
        name = station.get_output_port(i).get_name()
        if name.startswith("us."):
            builder.ExportOutput(station.get_output_port(i), name)

    for name in ("probe.pose", "probe.velocity", "probe.wrench", "probe.contact_force"):
        builder.ExportOutput(est.GetOutputPort(name), name)
    builder.ExportOutput(ctrl.GetOutputPort("iiwa.torque"), "iiwa.torque")
    builder.ExportOutput(ctrl.GetOutputPort("force_setpoint_applied"), "force_setpoint_applied")

    diagram = builder.Build()
    diagram.set_name("rsv_contact")
    return ContactDiagram(
        diagram, station, est, ctrl, source, metrics, controller_plant, q_init, X_WP_init, safety
    )


def initialize_placement(cd: ContactDiagram, context: Context) -> None:
    """Put the simulated arm at the placement configuration, at rest (simulation only).

    ``context`` is the root context of the diagram that holds ``cd.diagram`` (or of it).

    On hardware the operator has already placed the probe; the station's state is the robot's
    (this function then does nothing).
    """
    if not cd.station.HasOutputPort("contact_results"):  # hardware: nothing to place
        return
    plant = station_plant(cd.station)
    plant_context = plant.GetMyMutableContextFromRoot(context)
    iiwa = plant.GetModelInstanceByName("iiwa")
    plant.SetPositions(plant_context, iiwa, cd.q_init)
    plant.SetVelocities(plant_context, iiwa, np.zeros(len(cd.q_init)))
