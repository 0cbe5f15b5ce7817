"""The contact loop of the contact runs (``rsv simulate``, ``rsv image --contact``,
``rsv hardware-contact``): station -> estimator -> controller -> station in the caller's builder,
the desired pose from a schedule, optionally through the safety layer.

:func:`AddContactLoop` adds everything to one DiagramBuilder; the caller adds its loggers (or a
recorder) to the same builder and builds. Only the scenario says whether ground truth exists
(``robot: !SimIiwa``): then the sim-only ``ContactMetrics`` reads the true contact force.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.math import RigidTransform
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import Context, Diagram, DiagramBuilder
from pydrake.systems.primitives import SharedPointerSystem

from rsv_drake.robot.contact_metrics import AddContactMetrics, ContactMetrics
from rsv_drake.robot.estimator import AddProbeStateEstimator, ProbeStateEstimator
from rsv_drake.robot.impedance import AddImpedanceController, CartesianImpedanceController
from rsv_drake.robot.models import make_controller_plant
from rsv_drake.robot.placement import solve_placement_ik
from rsv_drake.robot.pose_source import DesiredPoseSource
from rsv_drake.robot.safety_override import AddSafety, SafetyLayer
from rsv_drake.scenario import Scenario
from rsv_drake.station import MakeStation, set_arm_at_rest


@dataclass
class ContactLoop:
    """The loop's named parts (all in the caller's builder)."""

    station: Diagram
    controller_plant: MultibodyPlant
    estimator: ProbeStateEstimator
    controller: CartesianImpedanceController
    pose_source: DesiredPoseSource
    metrics: ContactMetrics | None  # simulation only
    safety: SafetyLayer | None
    q_init: np.ndarray  # joint angles (rad) of the placement
    X_WP_init: RigidTransform  # the placement pose (face on the undeformed skin)
    ground_truth: bool  # the station is simulated

    def place_arm(self, context: Context) -> None:
        """Simulation: the arm at rest in the placement configuration (``context``: root). On
        hardware the operator has placed the probe: nothing to do."""
        if self.ground_truth:
            set_arm_at_rest(self.station, context, self.q_init)


def AddContactLoop(  # noqa: N802 - Drake's naming for functions that add systems
    builder: DiagramBuilder,
    scenario: Scenario,
    *,
    X_WP_init: RigidTransform | None = None,
    pose_times: list[float] | None = None,
    pose_knots: list[RigidTransform] | None = None,
    pose_ramp_s: float = 0.25,
    safety: bool = False,
    meshcat: Meshcat | None = None,
) -> ContactLoop:
    """Station, estimator and controller with the probe placed over the scenario's lobe, the
    desired pose from a schedule (default: hold the placement).

    Args:
        builder: the run's one builder.
        scenario: the run.
        X_WP_init: the placement (default: ``scenario.skin_target_pose()``).
        pose_times, pose_knots: the desired-pose schedule (:class:`DesiredPoseSource`).
        pose_ramp_s: speed ramp time at both ends of each schedule segment (s).
        safety: put the scenario's safety supervisor and override between the schedule and the
            controller (``scenario.safety`` must not be null).
        meshcat: draw the simulated station there.
    """
    station = builder.AddNamedSystem("station", MakeStation(scenario, meshcat))
    controller_plant = make_controller_plant(
        probe=scenario.probe, probe_mass_scale=scenario.probe_model_mass_scale
    )
    builder.AddNamedSystem("controller_plant_owner", SharedPointerSystem(controller_plant))
    if X_WP_init is None:
        X_WP_init = scenario.skin_target_pose()
    q_nominal = np.asarray(scenario.placement.q_nominal, dtype=float)
    q_init = solve_placement_ik(controller_plant, X_WP_init, q_nominal)
    estimator = AddProbeStateEstimator(builder, station, controller_plant)
    controller = AddImpedanceController(
        builder,
        scenario.controller,
        station=station,
        estimator=estimator,
        controller_plant=controller_plant,
        q_nominal=q_init,
    )
    source = builder.AddNamedSystem(
        "desired_pose",
        DesiredPoseSource(
            pose_times if pose_times is not None else [0.0],
            pose_knots if pose_knots is not None else [X_WP_init],
            ramp_s=pose_ramp_s,
        ),
    )
    layer = None
    if safety:
        if scenario.safety is None:
            from rsv_drake.errors import DefinitionError

            raise DefinitionError("this run needs the safety supervisor: set the scenario's safety")
        limits = scenario.safety.limits(
            neck=scenario.neck_geometry(),
            X_WN=scenario.X_WN(),
            controller_plant=controller_plant,
            status_period_s=scenario.controller.control_period_s,
        )
        layer = AddSafety(
            builder,
            scenario.safety,
            limits=limits,
            station=station,
            estimator=estimator,
            controller=controller,
            desired_pose=source.GetOutputPort("desired_pose"),
            desired_velocity=source.GetOutputPort("desired_velocity"),
            desired_acceleration=source.GetOutputPort("desired_acceleration"),
            image_time=station.GetOutputPort("us.image_time")
            if scenario.ultrasound is not None
            else None,
            period_s=scenario.controller.control_period_s,
        )
    else:
        for name in ("desired_pose", "desired_velocity", "desired_acceleration"):
            builder.Connect(source.GetOutputPort(name), controller.GetInputPort(name))
    ground_truth = not scenario.hardware
    metrics = AddContactMetrics(builder, station, scenario.probe) if ground_truth else None
    return ContactLoop(
        station=station,
        controller_plant=controller_plant,
        estimator=estimator,
        controller=controller,
        pose_source=source,
        metrics=metrics,
        safety=layer,
        q_init=q_init,
        X_WP_init=X_WP_init,
        ground_truth=ground_truth,
    )
