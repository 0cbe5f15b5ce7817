"""Loading our iiwa14 + probe models into a MultibodyPlant.

The station's plant and the application's controller plant are built from the same SDF text, so
the controller's model differs from the simulated robot only where a scenario says so (a probe
mass error, ``probe_model_mass_scale``).
"""

from __future__ import annotations

from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import Frame, ModelInstanceIndex

from rsv_drake.robot.probe_geometry import ProbeGeometry
from rsv_drake.robot.sdf_models import (
    FLANGE_FRAME,
    IIWA_SDF,
    PROBE_FACE_FRAME,
    PROBE_MOUNT_FRAME,
    iiwa14_sdf,
    probe_sdf,
)


def add_iiwa_with_probe(
    plant: MultibodyPlant,
    *,
    probe: ProbeGeometry | None = None,
    probe_mass_kg: float | None = None,
    X_WB: RigidTransform | None = None,
    probe_mu: float = 0.2,
) -> tuple[ModelInstanceIndex, ModelInstanceIndex]:
    """Add the iiwa (base welded at ``X_WB``) and the probe welded to its flange.

    Args:
        plant: an unfinalized plant.
        probe: probe geometry; default ProbeGeometry().
        probe_mass_kg: the probe mass to model (kg); default ``probe.mass_kg``.
        X_WB: base pose in the world; default identity.
        probe_mu: friction coefficient of the probe face.

    Returns:
        (iiwa model instance, probe model instance).
    """
    parser = Parser(plant)
    if IIWA_SDF.is_file():
        (iiwa,) = parser.AddModels(str(IIWA_SDF))
    else:  # an installed package without the repository's models/ folder: same text
        (iiwa,) = parser.AddModelsFromString(iiwa14_sdf(), "sdf")
    (probe_instance,) = parser.AddModelsFromString(
        probe_sdf(probe, mass_kg=probe_mass_kg, mu=probe_mu), "sdf"
    )
    plant.WeldFrames(
        plant.world_frame(),
        plant.GetFrameByName("iiwa_link_0", iiwa),
        X_WB if X_WB is not None else RigidTransform(),
    )
    plant.WeldFrames(
        plant.GetFrameByName(FLANGE_FRAME, iiwa),
        plant.GetFrameByName(PROBE_MOUNT_FRAME, probe_instance),
    )
    return iiwa, probe_instance


def make_controller_plant(
    *,
    probe: ProbeGeometry | None = None,
    probe_mass_scale: float = 1.0,
    X_WB: RigidTransform | None = None,
    time_step: float = 0.0,
) -> MultibodyPlant:
    """A finalized plant with only the iiwa and the probe: the software's model of the robot.

    Args:
        probe: probe geometry (its ``mass_kg`` is the true mass).
        probe_mass_scale: modelled probe mass over the true one (1.1 = 10 % too heavy).
        X_WB: base pose in the world.
        time_step: plant time step (0: continuous; only kinematics and dynamics are used).
    """
    probe = probe or ProbeGeometry()
    plant = MultibodyPlant(time_step)
    add_iiwa_with_probe(
        plant, probe=probe, probe_mass_kg=probe.mass_kg * probe_mass_scale, X_WB=X_WB
    )
    plant.Finalize()
    return plant


def probe_face_frame(plant: MultibodyPlant) -> Frame:
    """The probe face frame P of a plant built with :func:`add_iiwa_with_probe`."""
    return plant.GetFrameByName(PROBE_FACE_FRAME)


def flange_frame(plant: MultibodyPlant) -> Frame:
    """The iiwa flange frame F."""
    return plant.GetFrameByName(FLANGE_FRAME)


def probe_face_geometry_id(plant: MultibodyPlant):
    """GeometryId of the probe face's (rigid hydroelastic) collision geometry."""
    (gid,) = plant.GetCollisionGeometriesForBody(plant.GetBodyByName("probe_body"))
    return gid
