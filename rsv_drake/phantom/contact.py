"""The neck's compliant-hydroelastic contact geometry for Drake.

The neck is a Convex elliptic cylinder (``neck.extruded_ellipse_mesh``; a build writes it as
``neck.obj``) in frame N with the phantom's contact properties. pydrake is imported here only.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

NECK_RESOLUTION_HINT_M = 0.01  # a compliant Convex ignores it; Drake's API still asks for it


def neck_proximity_properties(phantom):
    """Drake ``ProximityProperties``: compliant hydroelastic, Hunt-Crossley, Coulomb friction."""
    from pydrake.geometry import (
        AddCompliantHydroelasticProperties,
        AddContactMaterial,
        ProximityProperties,
    )
    from pydrake.multibody.plant import CoulombFriction

    c = phantom.contact
    props = ProximityProperties()
    AddCompliantHydroelasticProperties(
        resolution_hint=NECK_RESOLUTION_HINT_M,
        hydroelastic_modulus=c.hydroelastic_modulus_pa,
        properties=props,
    )
    AddContactMaterial(
        dissipation=c.hunt_crossley_dissipation_s_per_m,
        friction=CoulombFriction(c.mu_static, c.mu_dynamic),
        properties=props,
    )
    return props


def register_neck(plant, phantom, mesh_path: str | Path, X_WN, *, name: str = "neck"):
    """Weld the neck (collision + visual) to the world of a MultibodyPlant at pose X_WN.

    Returns the collision GeometryId.
    """
    from pydrake.geometry import Convex

    mesh = Convex(str(mesh_path))
    world = plant.world_body()
    gid = plant.RegisterCollisionGeometry(
        world, X_WN, mesh, name, neck_proximity_properties(phantom)
    )
    plant.RegisterVisualGeometry(
        world, X_WN, mesh, f"{name}_visual", np.array([0.93, 0.76, 0.65, 1])
    )
    return gid
