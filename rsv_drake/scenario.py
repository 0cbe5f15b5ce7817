"""The scenario: the one typed description of a run, loaded from YAML with Drake's typed loader.

A scenario is made of Drake's own config structs (``MultibodyPlantConfig``, ``SimulatorConfig``,
``IiwaDriver``, ``VisualizationConfig``, ``schema.Transform``) and the config dataclasses each of
our components owns next to its code. Tagged unions choose implementations:

- ``robot: !SimIiwa {}`` simulates the arm; ``robot: !LcmIiwa {...}`` talks to the real one (or
  to ``rsv robot-sim``) over LCM (:mod:`rsv_drake.station`);
- ``ultrasound``, the image source: ``!SimUltrasound {...}`` (the simulated scanner; an untagged
  mapping means this one), ``!LcmImages {...}`` (frames over LCM: robot-sim or a scanner
  bridge), ``!FrameGrabber {...}`` (an OpenCV capture), ``!IgtlImages {...}`` (frames and
  tracked poses over OpenIGTLink: PlusServer, or ``rsv robot-sim --igtl``), or ``null`` (no
  images: contact runs). Each carries its own Image-to-Probe calibration and pixel spacing (its
  ``geometry()``);
- ``segmenter: !QuickNat {weights, threads, ...}`` or ``!Oracle {}`` (simulation only);
- ``corrections``: a list of rules, ``[!ShadowPrevention {...}, !LobeCentering {...}]`` (the
  paper's both, the default), each with its parameters (:mod:`rsv_drake.guidance.rules`);
- ``safety``, ``recorder``, ``compounder``, ``dose`` and ``igtl`` (the live scan served over
  OpenIGTLink to 3D Slicer): a mapping, or ``null`` for none.

Named scenarios live in ``rsv_drake/scenarios.yaml``; every one starts from its ``Defaults``
entry (YAML merge keys ``<<: *defaults``). :func:`load_scenario` takes a file, a name and YAML
text applied on top (``--scenario``, ``--scenario-name``, ``--scenario-text``), and
:func:`dump_scenario` writes the scenario actually run into its report. :func:`as_hardware` and
:func:`as_simulation` are the two twins of a scenario: the same run on the robot's LCM interface,
and what ``rsv robot-sim`` simulates for it; both return a new scenario.
"""

# No "from __future__ import annotations": Drake's typed YAML loader reads the field types.
import copy
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np
from pydrake.common.yaml import yaml_dump_typed, yaml_load_typed
from pydrake.math import RigidTransform
from pydrake.multibody.plant import MultibodyPlantConfig
from pydrake.systems.analysis import SimulatorConfig
from pydrake.visualization import VisualizationConfig

from rsv_drake.errors import DefinitionError
from rsv_drake.guidance.lobe_centering import LobeCentering
from rsv_drake.guidance.placement import ScanPlan
from rsv_drake.guidance.scan_logic import GuidanceParams
from rsv_drake.guidance.shadow_prevention import ShadowPrevention
from rsv_drake.hardware.igtl_images import IgtlImages
from rsv_drake.hardware.igtl_publisher import IgtlPublisherConfig
from rsv_drake.hardware.lcm_images import LcmImages
from rsv_drake.imaging.frame_grabber import FrameGrabber
from rsv_drake.imaging.synthesizer_system import SimUltrasound
from rsv_drake.phantom.neck import NeckGeometry
from rsv_drake.reconstruction.compounder import CompounderConfig
from rsv_drake.reconstruction.dose import DoseConfig
from rsv_drake.recording.recorder import RecorderConfig
from rsv_drake.robot.impedance import ControllerParams
from rsv_drake.robot.placement import PlacementConfig
from rsv_drake.robot.probe_geometry import ProbeGeometry
from rsv_drake.robot.safety_supervisor import SafetyConfig
from rsv_drake.segmentation.system import ORACLE_ON_HARDWARE, Oracle, QuickNat
from rsv_drake.station import LcmIiwa, NeckConfig, SimIiwa, check_backend

SCENARIOS_YAML = Path(__file__).resolve().parent / "scenarios.yaml"

__all__ = [
    "Scenario",
    "load_scenario",
    "dump_scenario",
    "scenario_names",
    "as_hardware",
    "as_simulation",
    "SimIiwa",
    "LcmIiwa",
    "SimUltrasound",
    "LcmImages",
    "FrameGrabber",
    "IgtlImages",
    "IgtlPublisherConfig",
    "QuickNat",
    "Oracle",
    "NeckConfig",
]


def _resolve_field_types(schema, seen: set | None = None) -> None:
    """Give every dataclass reachable from ``schema`` real field types in place of the strings
    that ``from __future__ import annotations`` leaves (Drake's typed YAML loader reads
    ``dataclasses.fields(...).type``), so components may define their configs as they like."""
    import dataclasses
    import typing

    seen = set() if seen is None else seen
    if schema in seen:
        return
    seen.add(schema)
    if dataclasses.is_dataclass(schema) and isinstance(schema, type):
        hints = typing.get_type_hints(schema)
        for f in dataclasses.fields(schema):
            f.type = hints[f.name]
            _resolve_field_types(f.type, seen)
        return
    for arg in typing.get_args(schema):
        _resolve_field_types(arg, seen)


def _default_plant_config() -> MultibodyPlantConfig:
    return MultibodyPlantConfig(
        time_step=0.005,  # the robot's control period (why: scenarios.yaml Defaults)
        discrete_contact_approximation="sap",  # drake 1.51 defaults to lagged
        contact_model="hydroelastic_with_fallback",  # arm links against the neck use points
        contact_surface_representation="polygon",
    )


def _paper_corrections() -> list:
    return [ShadowPrevention(), LobeCentering()]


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
    """One run: every setting of the station, the application on it and its outputs."""

    # Seeds everything random: the operator's placements and the simulated speckle.
    random_seed: int = 0
    plant_config: MultibodyPlantConfig = field(default_factory=_default_plant_config)
    # target_realtime_rate: 0 runs as fast as it can (simulation); a hardware run paces at 1.
    simulator_config: SimulatorConfig = field(
        default_factory=lambda: SimulatorConfig(
            target_realtime_rate=0.0, publish_every_time_step=False
        )
    )
    robot: SimIiwa | LcmIiwa = field(default_factory=SimIiwa)  # the station's backend
    probe: ProbeGeometry = field(default_factory=ProbeGeometry)  # the probe's body (contact)
    # Probe mass in every model our software holds (controller plant, the robot's load data for
    # gravity compensation) relative to the true probe mass: 1.1 is a 10 % model error.
    probe_model_mass_scale: float = 1.0
    phantom: str = "cirs074"  # phantom definition: a name in phantom/ or a YAML path
    neck: NeckConfig = field(default_factory=NeckConfig)
    # The image source; null: no images (pure-contact runs).
    ultrasound: SimUltrasound | LcmImages | FrameGrabber | IgtlImages | None = None
    placement: PlacementConfig = field(default_factory=PlacementConfig)  # contact runs' pose
    controller: ControllerParams = field(default_factory=ControllerParams)
    safety: SafetyConfig | None = field(default_factory=SafetyConfig)  # null: no supervisor
    segmenter: QuickNat | Oracle = field(default_factory=QuickNat)
    guidance: GuidanceParams = field(default_factory=GuidanceParams)
    corrections: list[ShadowPrevention | LobeCentering] = field(default_factory=_paper_corrections)
    scan: ScanPlan = field(default_factory=ScanPlan)  # lobes, operator placement, time limit
    recorder: RecorderConfig | None = field(default_factory=RecorderConfig)  # null: no recording
    compounder: CompounderConfig = field(default_factory=CompounderConfig)
    dose: DoseConfig | None = None  # the radioiodine prescription; null: no activity
    # The live scan served over OpenIGTLink (3D Slicer's OpenIGTLinkIF); null: not served.
    igtl: IgtlPublisherConfig | None = None
    visualization: VisualizationConfig = field(default_factory=VisualizationConfig)

    def load_phantom(self):
        """The phantom named by ``phantom`` (validated, cached: :func:`load_scenario_phantom`)."""
        return load_scenario_phantom(self.phantom)

    def neck_geometry(self) -> NeckGeometry:
        """The neck's outer geometry, from the phantom definition."""
        return self.load_phantom().neck

    def X_WN(self) -> RigidTransform:  # noqa: N802 - monogram notation
        """The phantom frame N in the world."""
        return self.neck.X_WN.GetDeterministicValue()

    def skin_target_pose(self, *, tilt_deg: float | None = None) -> RigidTransform:
        """X_WP of ``placement``: the face on the undeformed skin over its lobe
        (:func:`rsv_drake.robot.placement.skin_target_pose`)."""
        from rsv_drake.robot.placement import skin_target_pose

        return skin_target_pose(self.load_phantom(), self.placement, self.X_WN(), tilt_deg=tilt_deg)

    def initial_placements(self) -> list[RigidTransform]:
        """The operator's placement X_WP of each lobe the scan covers, in scan order, drawn from
        ``random_seed`` (:func:`rsv_drake.guidance.placement.initial_placements`)."""
        from rsv_drake.guidance.placement import initial_placements

        return initial_placements(self.load_phantom(), self.X_WN(), self.scan, self.random_seed)

    @property
    def hardware(self) -> bool:
        """Whether the station talks to a robot (``robot: !LcmIiwa``)."""
        return isinstance(self.robot, LcmIiwa)

    def validate(self) -> None:
        """Raise DefinitionError naming the first impossible field."""
        if not 0 <= int(self.random_seed) <= 2**32 - 1:
            raise DefinitionError(f"random_seed must lie in [0, 2**32 - 1], got {self.random_seed}")
        self.probe.validate()
        self.load_phantom()
        if self.neck.mesh_segments < 8:
            raise DefinitionError(
                f"neck.mesh_segments must be at least 8, got {self.neck.mesh_segments}"
            )
        check_backend(self.robot, self.ultrasound)
        if self.ultrasound is not None:
            self.ultrasound.validate()
        if self.plant_config.time_step <= 0:
            raise DefinitionError("plant_config.time_step must be > 0 (a discrete SAP plant)")
        if self.plant_config.discrete_contact_approximation != "sap":
            raise DefinitionError("plant_config.discrete_contact_approximation must be 'sap'")
        if not self.simulator_config.target_realtime_rate >= 0:
            raise DefinitionError("simulator_config.target_realtime_rate must be >= 0")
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
        if c.control_period_s <= 0 or c.force_ramp_s < 0 or not c.force_setpoint_n > 0:
            raise DefinitionError(
                "controller.control_period_s and force_setpoint_n must be > 0, force_ramp_s >= 0"
            )
        if not 0 < c.torque_limit_fraction <= 1:
            raise DefinitionError("controller.torque_limit_fraction must be in (0, 1]")
        if not 0.5 <= self.probe_model_mass_scale <= 2.0:
            raise DefinitionError("probe_model_mass_scale must be within [0.5, 2]")
        for part in (self.safety, self.segmenter, self.guidance, self.scan, self.recorder):
            if part is not None:
                part.validate()
        for rule in self.corrections:
            rule.validate()
        self.compounder.validate()
        if self.dose is not None:
            self.dose.validate()
        if self.igtl is not None:
            self.igtl.validate()
        if self.hardware and getattr(self.segmenter, "needs_ground_truth", False):
            raise DefinitionError(ORACLE_ON_HARDWARE)
        us = self.ultrasound
        if isinstance(us, SimUltrasound) and us.image_columns == "consumed":
            if not isinstance(self.segmenter, Oracle) or self.compounder.bmode or self.recorder:
                raise DefinitionError(
                    "ultrasound.image_columns: consumed leaves out image columns that QuickNAT, "
                    "the B-mode compounding and the recording need: use it only with segmenter "
                    "!Oracle, compounder.bmode false and recorder null, or use all"
                )


def load_scenario(
    *,
    filename: str | Path | None = None,
    data: str | None = None,
    scenario_name: str | None = None,
    defaults: Scenario | None = None,
) -> Scenario:
    """Load a Scenario from a YAML file and/or YAML text, validated.

    Args:
        filename: a YAML file of one scenario, or of named scenarios (with ``scenario_name``);
            defaults to the packaged ``scenarios.yaml`` when a ``scenario_name`` is given or
            ``data`` and ``defaults`` are None.
        data: YAML text applied after ``filename`` (overrides its values; ``--scenario-text``).
        scenario_name: the top-level key of ``filename`` to read; for the packaged file
            ``Default`` when not given.
        defaults: the scenario that ``filename`` and ``data`` override (default: the dataclass
            defaults).

    Raises:
        DefinitionError: a missing file or key, or a value of the wrong type or range.
    """
    if filename is None and (scenario_name is not None or (data is None and defaults is None)):
        filename = SCENARIOS_YAML
    result = copy.deepcopy(defaults) if defaults is not None else Scenario()
    try:
        if filename is not None:
            path = Path(filename)
            if not path.is_file():
                raise DefinitionError(f"scenario file {path} does not exist; pass an existing YAML")
            names = scenario_names(path)
            if scenario_name is None and _has_defaults(path):  # a file of named scenarios
                if "Default" not in names:
                    raise DefinitionError(
                        f"{path} holds named scenarios {names}; choose one with --scenario-name"
                    )
                scenario_name = "Default"
            if scenario_name is not None and scenario_name not in names:
                raise DefinitionError(
                    f"no scenario {scenario_name!r} in {path}; choose one of {names}"
                )
            result = yaml_load_typed(
                schema=Scenario, filename=str(path), child_name=scenario_name, defaults=result
            )
        if data is not None:
            result = yaml_load_typed(schema=Scenario, data=data, defaults=result)
    except DefinitionError:
        raise
    except (RuntimeError, KeyError, TypeError, ValueError, AttributeError) as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise DefinitionError(f"bad scenario ({msg}); fix the YAML field named there") from None
    result.validate()
    return result


def dump_scenario(scenario: Scenario) -> str:
    """The scenario as YAML text that :func:`load_scenario` reads back (``data=``) to the same
    scenario: what a report records as the scenario actually run."""
    return yaml_dump_typed(scenario)


def _has_defaults(path: Path) -> bool:
    return "Defaults" in scenario_names(path, include_defaults=True)


def scenario_names(filename: str | Path = SCENARIOS_YAML, *, include_defaults=False) -> list[str]:
    """Named scenarios in a scenarios file (its top-level keys, without ``Defaults``)."""
    import re

    # Top-level keys only; a YAML parser would need Drake's tags (!SimIiwa) registered.
    keys = re.findall(r"^([A-Za-z_][A-Za-z0-9_]*):", Path(filename).read_text(), flags=re.M)
    return [k for k in keys if include_defaults or k != "Defaults"]


def as_hardware(
    scenario: Scenario,
    *,
    lcm_url: str | None = None,
    image_lcm_url: str | None = None,
    status_timeout_s: float | None = None,
    realtime_rate: float = 1.0,
) -> Scenario:
    """The same run on the robot's LCM interface (``rsv scan --hardware``), as a new scenario.

    ``robot`` becomes ``!LcmIiwa`` with the same driver; a simulated scanner becomes
    ``!LcmImages`` carrying that scanner's exact calibration and image size and stamped on the
    robot's clock (what ``rsv robot-sim`` sends); a real image source is kept.
    ``realtime_rate`` is kept in the simulator configuration (the hardware client itself runs
    on the robot's statuses). Arguments left None keep the scenario's (or the defaults')
    values.
    """
    hw = copy.deepcopy(scenario)
    if not isinstance(hw.robot, LcmIiwa):
        hw.robot = LcmIiwa(driver=copy.deepcopy(scenario.robot.driver))
    if lcm_url is not None:
        hw.robot.lcm_url = lcm_url
    if status_timeout_s is not None:
        hw.robot.status_timeout_s = status_timeout_s
    if isinstance(hw.ultrasound, SimUltrasound) or hw.ultrasound is None:
        sim = hw.ultrasound or SimUltrasound()
        geometry = sim.geometry()
        hw.ultrasound = LcmImages(
            image_to_probe=[float(v) for v in np.asarray(geometry.image_to_probe_mm).ravel()],
            pixel_spacing_mm=list(geometry.pixel_spacing_mm),
            image_shape=list(geometry.shape),
            # robot-sim stamps its frames with its simulation time, the clock of its status
            time_stamps="robot_clock",
        )
    if image_lcm_url is not None and isinstance(hw.ultrasound, LcmImages):
        hw.ultrasound.lcm_url = image_lcm_url
    hw.simulator_config.target_realtime_rate = realtime_rate
    return hw


def as_simulation(scenario: Scenario, *, image_rate_hz: float = 30.0) -> Scenario:
    """What ``rsv robot-sim`` simulates for a (hardware) scenario, as a new scenario: the same
    plant with ``!SimIiwa`` and the driver's control mode; the simulated scanner of the
    scenario (at its rate), else one at ``image_rate_hz`` (0: no frames)."""
    sim = copy.deepcopy(scenario)
    if isinstance(sim.robot, LcmIiwa):
        sim.robot = SimIiwa(driver=copy.deepcopy(scenario.robot.driver))
    if not isinstance(sim.ultrasound, SimUltrasound):
        sim.ultrasound = SimUltrasound(rate_hz=image_rate_hz) if image_rate_hz > 0 else None
    return sim


_resolve_field_types(Scenario)
