"""The scenario: every setting of one run, loaded from YAML with Drake's typed loader.

A scenario is made of Drake's own config structs (``MultibodyPlantConfig``, ``SimulatorConfig``,
``IiwaDriver``, ``VisualizationConfig``, ``schema.Transform``) and ours for the rest. The robot
backend is a tagged union: ``robot: !SimIiwa {}`` simulates the arm; ``robot: !LcmIiwa {...}`` talks
to the real one (or to ``rsv robot-sim``) over LCM. The simulated ultrasound scanner is optional:
``ultrasound: {...}`` (a SimUltrasound mapping; Drake's loader rejects a tag on an optional non-
union field, and an untagged mapping picks a union's first type, so it stays valid once
``!FrameGrabber`` joins) adds the image synthesizer to the sim station, ``ultrasound: null`` (the
default) leaves it out, so pure-contact runs cost nothing for imaging. Named scenarios live in
``rsv_drake/scenarios.yaml``; every one of them starts from the ``Defaults`` entry (YAML merge keys
``<<: *defaults``).

The neck's geometry and contact properties come from the phantom definition named by
``phantom`` (a name in ``phantom/`` or a YAML path; :mod:`rsv_drake.phantom`); the scenario's
``neck`` only places it (``X_WN``) and sets its contact mesh resolution.
"""

# No "from __future__ import annotations": Drake's typed YAML loader reads the field types.
from dataclasses import dataclass, field
from functools import lru_cache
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
        time_step=0.005,  # the robot's control period (why: scenarios.yaml Defaults)
        discrete_contact_approximation="sap",  # drake 1.51 defaults to lagged
        contact_model="hydroelastic_with_fallback",  # arm links against the neck use points
        contact_surface_representation="polygon",
    )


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
    """Where the phantom's neck lies and how finely its contact mesh is cut.

    Its geometry (``NeckGeometry``) and contact properties (hydroelastic modulus, dissipation,
    friction) come from the phantom definition (``Scenario.phantom``): see
    :meth:`Scenario.neck_geometry` and ``phantom.contact``.
    """

    mesh_segments: int = 64  # segments of the cross-section (5 mm facets; more cost more in SAP)
    X_WN: Transform = field(default_factory=_default_X_WN)  # neck frame N in the world
    table_height_m: float = 0.15  # table top (visual only) under the neck


@dataclass
class PlacementConfig:
    """Initial probe placement, as the operator does it: a skin point and an orientation.

    The skin point lies above the phantom's lobe centre (``Phantom.lobe_centre_N(lobe)``) shifted
    by ``x_m`` along the neck axis and ``y_offset_m`` across it.
    """

    lobe: str = "right"  # "right" (patient right, -y in N) or "left"
    y_offset_m: float = 0.0  # lateral shift from the lobe centre (N's y)
    x_m: float = 0.0  # shift from the lobe centre along the neck axis (N's x)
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
class SimUltrasound:
    """The simulated scanner: the UltrasoundImageSynthesizer inside the sim station.

    Frames come at ``rate_hz`` from the true probe pose and the contact surface
    (:mod:`rsv_drake.imaging.synthesizer_system`); labels are looked up in the phantom's cached
    label volume at ``voxel_mm``.
    """

    rate_hz: float = 30.0  # frame rate (the paper's scanner: 30 frames/s)
    seed: int | None = None  # speckle seed; None: the scenario's random_seed
    voxel_mm: float = 0.2  # label volume voxel size (rsv_drake.phantom.build_phantom)
    # Overrides of rsv_drake.imaging.probe.ProbeConfig fields by name, e.g. {gain_db: -20}.
    probe: dict[str, float] = field(default_factory=dict)
    # Coupling of an element from its mean face pressure p: a smoothstep from 0 at
    # coupling_threshold_pa to 1 at coupling_full_pa (the gel couples at light contact).
    coupling_threshold_pa: float = 250.0
    coupling_full_pa: float = 2000.0


@lru_cache(maxsize=8)
def _load_phantom_cached(path: str, mtime_ns: int):
    from rsv_drake.phantom import load_phantom

    return load_phantom(path)


def load_scenario_phantom(name_or_path: str):
    """The validated :class:`rsv_drake.phantom.Phantom` for a name or path, cached per file.

    Raises:
        DefinitionError: an unknown name, a missing file or an invalid definition.
    """
    from rsv_drake.phantom.definition import resolve_path

    path = resolve_path(name_or_path)
    return _load_phantom_cached(str(path), path.stat().st_mtime_ns)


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
    phantom: str = "cirs074"  # phantom definition: a name in phantom/ or a YAML path
    neck: NeckConfig = field(default_factory=NeckConfig)
    # The simulated scanner (sim station only); null: no imaging (pure-contact runs).
    ultrasound: SimUltrasound | None = None
    placement: PlacementConfig = field(default_factory=PlacementConfig)
    controller: ControllerParams = field(default_factory=ControllerParams)
    visualization: VisualizationConfig = field(default_factory=VisualizationConfig)

    def load_phantom(self):
        """The phantom named by ``phantom`` (validated, cached: :func:`load_scenario_phantom`)."""
        return load_scenario_phantom(self.phantom)

    def neck_geometry(self) -> NeckGeometry:
        """The neck's outer geometry, from the phantom definition."""
        return self.load_phantom().neck

    def validate(self) -> None:
        """Raise DefinitionError naming the first impossible field."""
        self.probe.validate()
        self.load_phantom()
        if self.neck.mesh_segments < 8:
            raise DefinitionError(
                f"neck.mesh_segments must be at least 8, got {self.neck.mesh_segments}"
            )
        us = self.ultrasound
        if us is not None:
            if not 0 < us.rate_hz <= 1000:
                raise DefinitionError(f"ultrasound.rate_hz must be in (0, 1000], got {us.rate_hz}")
            if not 0 < us.voxel_mm <= 5:
                raise DefinitionError(f"ultrasound.voxel_mm must be in (0, 5], got {us.voxel_mm}")
            if not 0 <= us.coupling_threshold_pa < us.coupling_full_pa:
                raise DefinitionError(
                    "ultrasound: need 0 <= coupling_threshold_pa < coupling_full_pa"
                )
            from rsv_drake.errors import RsvError
            from rsv_drake.imaging.probe import probe_config_from_overrides

            try:
                probe_config_from_overrides(us.probe)
            except RsvError as exc:
                raise DefinitionError(str(exc)) from None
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
