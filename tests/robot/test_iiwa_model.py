"""Our SDFormat iiwa14 + probe: geometry, mass and limits against the facts table."""

import re

import numpy as np
import pytest
from pydrake.geometry import Box
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.systems.framework import DiagramBuilder

from rsv_drake.robot.models import add_iiwa_with_probe, flange_frame, probe_face_frame
from rsv_drake.robot.probe_geometry import ProbeGeometry
from rsv_drake.robot.sdf_models import (
    IIWA_SDF,
    MODELS_DIR,
    PROBE_SDF,
    iiwa14_sdf,
    probe_sdf,
)


@pytest.fixture(scope="module")
def plant_and_context():
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    iiwa, probe = add_iiwa_with_probe(plant)
    plant.Finalize()
    plant.scene_graph_for_test = scene_graph
    return plant, plant.CreateDefaultContext(), iiwa, probe


def _facts_limits(text: str) -> dict[str, list[float]]:
    rows = {}
    for line in text.splitlines():
        m = re.match(
            r"\|\s*(position \(deg, \+/-\)|max torque \(N m\)|max velocity \(deg/s\)|"
            r"gear ratio \(estimated\)|rotor inertia \(kg m\^2\))\s*\|(.*)\|\s*$",
            line,
        )
        if m:
            rows[m.group(1)] = [float(v) for v in m.group(2).split("|")]
    return rows


def test_flange_height_at_zero_configuration(plant_and_context):
    plant, context, _, _ = plant_and_context
    X_WF = plant.CalcRelativeTransform(context, plant.world_frame(), flange_frame(plant))
    assert X_WF.translation() == pytest.approx([0.0, 0.0, 1.306], abs=1e-3)


def test_arm_mass(plant_and_context):
    plant, context, iiwa, probe = plant_and_context
    assert plant.CalcTotalMass(context, [iiwa]) == pytest.approx(30.61, abs=1e-9)
    assert plant.CalcTotalMass(context, [probe]) == pytest.approx(ProbeGeometry().mass_kg)


def test_limits_equal_facts_table(plant_and_context, shared_dir):
    plant, _, _, _ = plant_and_context
    facts = _facts_limits((shared_dir / "facts" / "iiwa14.md").read_text())
    assert len(facts) == 5
    actuators = [plant.get_joint_actuator(i) for i in plant.GetJointActuatorIndices()]
    assert len(actuators) == 7
    pos = np.radians(facts["position (deg, +/-)"])
    vel = np.radians(facts["max velocity (deg/s)"])
    for k, act in enumerate(actuators):
        joint = act.joint()
        assert joint.name() == f"iiwa_joint_{k + 1}"
        assert joint.position_upper_limits()[0] == pytest.approx(pos[k], rel=1e-12)
        assert joint.position_lower_limits()[0] == pytest.approx(-pos[k], rel=1e-12)
        assert joint.velocity_upper_limits()[0] == pytest.approx(vel[k], rel=1e-9)
        assert act.effort_limit() == facts["max torque (N m)"][k]
        assert act.default_gear_ratio() == facts["gear ratio (estimated)"][k]
        assert act.default_rotor_inertia() == pytest.approx(facts["rotor inertia (kg m^2)"][k])


def test_probe_frame_on_face_centre(plant_and_context):
    plant, context, _, _ = plant_and_context
    g = ProbeGeometry()
    X_FP = plant.CalcRelativeTransform(context, flange_frame(plant), probe_face_frame(plant))
    assert X_FP.translation() == pytest.approx([0, 0, g.flange_to_face_m], abs=1e-12)
    assert np.allclose(X_FP.rotation().matrix(), np.eye(3))
    # The face collision box: 10 mm along P's x, 38 mm along y, its bottom on z_P = 0.
    (gid,) = plant.GetCollisionGeometriesForBody(plant.GetBodyByName("probe_body"))
    inspector = plant.scene_graph_for_test.model_inspector()
    box = inspector.GetShape(gid)
    assert isinstance(box, Box)
    assert (box.width(), box.depth()) == pytest.approx((0.010, 0.038))
    z_bottom = inspector.GetPoseInFrame(gid).translation()[2] + box.height() / 2
    assert z_bottom == pytest.approx(g.flange_to_face_m, abs=1e-12)
    props = inspector.GetProximityProperties(gid)
    assert props.HasProperty("hydroelastic", "compliance_type")


def test_committed_models_match_generator():
    assert IIWA_SDF.read_text() == iiwa14_sdf()
    assert PROBE_SDF.read_text() == probe_sdf()
    for path in MODELS_DIR.iterdir():
        assert "package://" not in path.read_text()


def test_probe_mass_override_and_bad_geometry():
    assert "<mass>0.385</mass>" in probe_sdf(mass_kg=0.385)
    with pytest.raises(ValueError, match="face_width_m"):
        ProbeGeometry(face_width_m=0.0)
    g = ProbeGeometry()
    y = g.element_positions_y(128)
    assert y.shape == (128,) and y[0] == pytest.approx(-0.019 + 0.019 / 128)
    assert np.allclose(np.diff(y), 0.038 / 128)
