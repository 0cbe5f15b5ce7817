"""The neck's compliant-hydroelastic contact geometry for Drake.

The neck is a Convex elliptic cylinder (``neck.extruded_ellipse_mesh``; a build writes it as
``neck.obj``) in frame N with the phantom's contact properties, or, for an imported phantom, a
tetrahedral mesh of its extruded outline (``neck.vtk``,
:mod:`rsv_drake.phantom.outline_neck`). pydrake is imported here only.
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


def register_neck(
    plant,
    phantom,
    mesh_path: str | Path,
    X_WN,
    *,
    name: str = "neck",
    visual_path: str | Path | None = None,
):
    """Weld the neck (collision + visual) to the world of a MultibodyPlant at pose X_WN.

    ``mesh_path`` is an OBJ (a convex neck: ``Convex``) or a tetrahedral ``.vtk`` (any star-shaped
    neck, :mod:`rsv_drake.phantom.outline_neck`: ``Mesh``, whose compliant hydroelastic
    representation is that volume mesh); ``visual_path`` (default ``mesh_path``) is what is drawn.

    Returns the collision GeometryId.
    """
    from pydrake.geometry import Convex, Mesh

    if Path(mesh_path).suffix.lower() == ".vtk":
        collision = Mesh(str(mesh_path))
    else:
        collision = Convex(str(mesh_path))
    visual = collision if visual_path is None else Mesh(str(visual_path))
    world = plant.world_body()
    gid = plant.RegisterCollisionGeometry(
        world, X_WN, collision, name, neck_proximity_properties(phantom)
    )
    plant.RegisterVisualGeometry(
        world, X_WN, visual, f"{name}_visual", np.array([0.93, 0.76, 0.65, 1])
    )
    return gid
