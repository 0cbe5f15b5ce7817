"""The scenario: every setting of one run, loaded from YAML with Drake's typed loader.

A scenario is made of Drake's own config structs (``MultibodyPlantConfig``, ``SimulatorConfig``,
``IiwaDriver``, ``VisualizationConfig``, ``schema.Transform``) and ours for the rest. The robot
backend is a tagged union: ``robot: !SimIiwa {}`` simulates the arm; ``robot: !LcmIiwa {...}``
talks to the real one (or to ``rsv robot-sim``) over LCM. Named scenarios live in
``rsv_drake/scenarios.yaml``; every one of them starts from the ``Defaults`` entry (YAML merge
keys ``<<: *defaults``).
"""

# No "from __future__ import annotations": Drake's typed YAML loader reads the field types.
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.common.schema import Rotation, Transform
from pydrake.common.yaml import yaml_load_typed
from pydrake.manipulation import IiwaDriver
from pydrake.multibody.plant import MultibodyPlantConfig
from pydrake.systems.analysis import SimulatorConfig
from pydrake.visualization import VisualizationConfig

from rsv_drake.errors import DefinitionError
from rsv_drake.imaging.frame_grabber import FrameGrabberConfig
from rsv_drake.phantom.neck import NeckGeometry
from rsv_drake.robot.probe_geometry import ProbeGeometry

SCENARIOS_YAML = Path(__file__).resolve().parent / "scenarios.yaml"


def _default_plant_config() -> MultibodyPlantConfig:
    return MultibodyPlantConfig(
        time_step=0.002,
        discrete_contact_approximation="sap",  # drake 1.51 defaults to lagged
        contact_model="hydroelastic_with_fallback",  # arm links against the neck use points
        contact_surface_representation="polygon",
    )


def _default_driver() -> IiwaDriver:
    # In the torque modes Drake's simulated driver, like the robot, adds gravity compensation.
    return IiwaDriver(control_mode="torque_only", ext_joint_filter_tau=0.01)


def _default_X_WN() -> Transform:
    # The neck lies on a table in front of the robot, its axis along world y (the sweep
    # direction), anterior skin up: N's z is world-up.
    X = Transform()
    X.translation = np.array([0.60, 0.0, 0.20])
    X.rotation = Rotation.Rpy(deg=[0.0, 0.0, 90.0])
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
    # ttl=0: never leaves the host; a 2 MB receive buffer holds several ultrasound frames.
    lcm_url: str = "udpm://239.241.129.92:20185?ttl=0&recv_buf_size=2097152"
    # Where frames come from: "lcm" (channel US_IMAGE, lcmt_image: rsv robot-sim or a scanner
    # bridge) or "frame_grabber" (an OpenCV capture configured by frame_grabber).
    images: str = "lcm"
    # Frames have their own bus, so that 200-300 kB images never queue in front of the status.
    image_lcm_url: str = "udpm://239.241.129.92:20186?ttl=0&recv_buf_size=4194304"
    frame_grabber: FrameGrabberConfig = field(default_factory=FrameGrabberConfig)
    # Simulator.Initialize() waits this long (wall clock, s) for the first IIWA_STATUS.
    status_timeout_s: float = 10.0


@dataclass
class NeckConfig:
    """The compliant neck: geometry (as NeckGeometry), contact parameters and placement."""

    semi_axis_y_m: float = 0.060  # half the left-right width
    semi_axis_z_m: float = 0.050  # half the anterior-posterior depth
    length_m: float = 0.16  # along the neck axis (N's x)
    mesh_segments: int = 64  # segments of the cross-section (5 mm facets; more cost more in SAP)
    hydroelastic_modulus: float = 2.0e5  # Pa; gives about 4 mm indentation at 5 N
    hunt_crossley_dissipation: float = 5.0  # s/m
    mu: float = 0.2  # gel-lubricated skin (static = dynamic)
    X_WN: Transform = field(default_factory=_default_X_WN)  # neck frame N in the world
    table_height_m: float = 0.15  # table top (visual only) under the neck

    def geometry(self) -> NeckGeometry:
        """The neck's outer geometry (raises DefinitionError for impossible sizes)."""
        return NeckGeometry(
            semi_axis_y_m=self.semi_axis_y_m,
            semi_axis_z_m=self.semi_axis_z_m,
            length_m=self.length_m,
        )


@dataclass
class PlacementConfig:
    """Initial probe placement, as the operator does it: a skin point and an orientation."""

    lobe: str = "right"  # "right" (patient right, -y in N) or "left"
    lobe_offset_y_m: float = 0.022  # |y| of the lobe centre in N
    x_m: float = 0.0  # position along the neck axis (N's x)
    tilt_deg: float = 0.0  # initial rotation about probe x, away from the skin normal
    q_nominal: list[float] = field(
        default_factory=lambda: [0.0, 0.6, 0.0, -1.4, 0.0, 1.1, 0.0]
    )  # IK seed and null-space posture (rad)


@dataclass
class ControllerParams:
    """Gains of the Cartesian impedance / force controller (SI units)."""

    control_period_s: float = 0.005  # update period: the LCM iiwa status period (FRI: 1-5 ms)
    force_setpoint_n: float = 5.0  # contact force along probe z
    force_ramp_s: float = 0.5  # the setpoint ramps up from 0 over this time
    # Per-axis stiffness in P: rotations about x, y, z (N m/rad) then translations x, y, z (N/m);
    # translation z is force-controlled, so its stiffness is unused.
    stiffness: list[float] = field(default_factory=lambda: [80.0, 80.0, 40.0, 1500.0, 1500.0, 0.0])
    # Per-axis damping ratios (as KUKA's Cartesian impedance, 0.1-1): D = 2 zeta sqrt(K Lambda)
    # with Lambda the Cartesian inertia at P (reflected rotor inertia included); z unused.
    damping_ratio: list[float] = field(default_factory=lambda: [0.8, 0.8, 0.8, 0.8, 0.8, 0.0])
    force_axis_damping: float = 400.0  # N s/m along P's z (free-space approach: f_d / D_z)
    force_kp: float = 2.0  # proportional gain on the force error (N/N)
    force_ki: float = 15.0  # integral gain on the force error (1/s)
    integral_limit_n: float = 4.0  # anti-windup bound on the integral term
    posture_stiffness: float = 4.0  # null-space pull to q_nominal (N m/rad)
    posture_damping: float = 6.0  # null-space damping (N m s/rad)
    joint_damping: float = 0.3  # joint-space damping on all joints (N m s/rad)
    torque_limit_fraction: float = 0.8  # of the joint torque limits in the facts table
    free_z_stiffness: float = 1500.0  # N/m along P's z when force control is off (lift-off)
    free_z_damping_ratio: float = 0.8


@dataclass
class Scenario:
    """One run: plant, simulator, robot backend, probe, neck, controller and placement."""

    random_seed: int = 0
    simulation_duration: float = 3.0  # s, for runs that have no schedule of their own
    plant_config: MultibodyPlantConfig = field(default_factory=_default_plant_config)
    simulator_config: SimulatorConfig = field(
        default_factory=lambda: SimulatorConfig(
            target_realtime_rate=0.0, publish_every_time_step=False
        )
    )
    robot: SimIiwa | LcmIiwa = field(default_factory=SimIiwa)
    probe: ProbeGeometry = field(default_factory=ProbeGeometry)
    # Probe mass in every model our software holds (controller plant, the robot's load data for
    # gravity compensation) relative to the true probe mass: 1.1 is a 10 % model error.
    probe_model_mass_scale: float = 1.0
    neck: NeckConfig = field(default_factory=NeckConfig)
    placement: PlacementConfig = field(default_factory=PlacementConfig)
    controller: ControllerParams = field(default_factory=ControllerParams)
    visualization: VisualizationConfig = field(default_factory=VisualizationConfig)

    def validate(self) -> None:
        """Raise DefinitionError naming the first impossible field."""
        self.probe.validate()
        self.neck.geometry()
        if self.plant_config.time_step <= 0:
            raise DefinitionError("plant_config.time_step must be > 0 (a discrete SAP plant)")
        if self.plant_config.discrete_contact_approximation != "sap":
            raise DefinitionError("plant_config.discrete_contact_approximation must be 'sap'")
        if self.placement.lobe not in ("right", "left"):
            raise DefinitionError(
                f"placement.lobe must be right or left, got {self.placement.lobe!r}"
            )
        if len(self.placement.q_nominal) != 7:
            raise DefinitionError("placement.q_nominal must list 7 joint angles (rad)")
        c = self.controller
        if len(c.stiffness) != 6 or len(c.damping_ratio) != 6:
            raise DefinitionError("controller.stiffness and controller.damping_ratio need 6 values")
        if min(c.stiffness) < 0 or min(c.damping_ratio) < 0 or c.force_axis_damping <= 0:
            raise DefinitionError(
                "controller.stiffness and damping_ratio must be >= 0, force_axis_damping > 0"
            )
        if c.control_period_s <= 0 or c.force_ramp_s < 0:
            raise DefinitionError("controller.control_period_s must be > 0, force_ramp_s >= 0")
        if not 0 < c.torque_limit_fraction <= 1:
            raise DefinitionError("controller.torque_limit_fraction must be in (0, 1]")
        if not 0.5 <= self.probe_model_mass_scale <= 2.0:
            raise DefinitionError("probe_model_mass_scale must be within [0.5, 2]")
        if isinstance(self.robot, LcmIiwa):
            if self.robot.images not in ("lcm", "frame_grabber"):
                raise DefinitionError(
                    f"robot.images must be lcm or frame_grabber, got {self.robot.images!r}"
                )
            if self.robot.status_timeout_s <= 0:
                raise DefinitionError("robot.status_timeout_s must be > 0 s")
        if self.simulation_duration <= 0:
            raise DefinitionError("simulation_duration must be > 0 s")


def load_scenario(
    *,
    filename: str | Path | None = None,
    data: str | None = None,
    scenario_name: str | None = None,
) -> Scenario:
    """Load a Scenario from a YAML file or string.

    Args:
        filename: a YAML file; defaults to the packaged ``scenarios.yaml`` when ``data`` is None.
        data: YAML text, applied after ``filename`` (overrides its values).
        scenario_name: the top-level key to read; without it the document itself is the scenario
            for ``data`` and ``Default`` for the packaged file.

    Raises:
        DefinitionError: a missing file or key, or a value of the wrong type or range.
    """
    if filename is None and data is None:
        filename = SCENARIOS_YAML
        scenario_name = scenario_name or "Default"
    result = Scenario()
    try:
        if filename is not None:
            path = Path(filename)
            if not path.is_file():
                raise DefinitionError(f"scenario file {path} does not exist; pass an existing YAML")
            if scenario_name is not None and scenario_name not in scenario_names(path):
                raise DefinitionError(
                    f"no scenario {scenario_name!r} in {path}; choose one of {scenario_names(path)}"
                )
            result = yaml_load_typed(
                schema=Scenario, filename=str(path), child_name=scenario_name, defaults=result
            )
        if data is not None:
            result = yaml_load_typed(
                schema=Scenario,
                data=data,
                child_name=scenario_name if filename is None else None,
                defaults=result,
            )
    except DefinitionError:
        raise
    except (RuntimeError, KeyError, TypeError, ValueError) as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise DefinitionError(f"bad scenario ({msg}); fix the YAML field named there") from None
    result.validate()
    return result


def scenario_names(filename: str | Path = SCENARIOS_YAML) -> list[str]:
    """Named scenarios in a scenarios file (all top-level keys except ``Defaults``)."""
    import re

    # Top-level keys only; a YAML parser would need Drake's tags (!SimIiwa) registered.
    keys = re.findall(r"^([A-Za-z_][A-Za-z0-9_]*):", Path(filename).read_text(), flags=re.M)
    return [k for k in keys if k != "Defaults"]
