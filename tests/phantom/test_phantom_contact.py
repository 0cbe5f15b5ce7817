"""The built neck mesh works as Drake compliant-hydroelastic contact geometry."""

import numpy as np
import pytest

from rsv_drake.phantom import build_phantom


def test_neck_mesh_gives_a_hydroelastic_contact_surface(tmp_path):
    pytest.importorskip("pydrake")
    from pydrake.geometry import (
        AddRigidHydroelasticProperties,
        Box,
        HydroelasticContactRepresentation,
        ProximityProperties,
    )
    from pydrake.math import RigidTransform
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
    from pydrake.multibody.tree import SpatialInertia
    from pydrake.systems.framework import DiagramBuilder

    from rsv_drake.phantom.contact import register_neck

    result = build_phantom("normal_small", voxel_mm=2.0, cache_dir=tmp_path)
    ph = result.phantom
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=0.001)
    register_neck(plant, ph, result.neck_mesh_path, RigidTransform())
    # A rigid probe-like box (38 x 10 mm face) pressed 2 mm into the anterior skin.
    body = plant.AddRigidBody("probe", SpatialInertia.SolidBoxWithMass(0.2, 0.01, 0.038, 0.02))
    props = ProximityProperties()
    AddRigidHydroelasticProperties(0.002, props)
    plant.RegisterCollisionGeometry(body, RigidTransform(), Box(0.01, 0.038, 0.02), "face", props)
    plant.Finalize()
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    top = ph.neck.semi_axis_z_m
    plant.SetFreeBodyPose(
        plant.GetMyMutableContextFromRoot(context),
        body,
        RigidTransform(np.array([0.0, 0.0, top + 0.01 - 0.002])),
    )
    query = scene_graph.get_query_output_port().Eval(scene_graph.GetMyContextFromRoot(context))
    surfaces = query.ComputeContactSurfaces(HydroelasticContactRepresentation.kPolygon)
    assert len(surfaces) == 1
    s = surfaces[0]
    assert 1e-5 < s.total_area() < 0.04 * 0.02  # a patch under the box face
    c = s.centroid()
    assert abs(c[0]) < 1e-3 and abs(c[1]) < 1e-3 and top - 0.003 < c[2] < top
