"""Scenario loading, station ports and the initial placement (no long simulation)."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from rsv_drake.apps.contact_loop import AddContactLoop
from rsv_drake.errors import DefinitionError, RsvError
from rsv_drake.robot.placement import skin_point_N
from rsv_drake.scenario import LcmIiwa, load_scenario
from rsv_drake.station import MakeStation, neck_geometry_id, neck_mesh_path


def test_station_ports():
    station = MakeStation(load_scenario())
    inputs = {station.get_input_port(i).get_name() for i in range(station.num_input_ports())}
    outputs = {station.get_output_port(i).get_name() for i in range(station.num_output_ports())}
    assert inputs == {"iiwa.torque"}
    assert {
        "iiwa.position_measured",
        "iiwa.velocity_estimated",
        "iiwa.torque_external",
        "probe.pose_true",
        "contact_results",
    } <= outputs
    assert (
        neck_geometry_id(station).is_valid()
        if hasattr(neck_geometry_id(station), "is_valid")
        else True
    )


def test_yaml_overrides_and_errors(tmp_path):
    s = load_scenario(data="robot: !LcmIiwa {}\nneck: {mesh_segments: 48}")
    assert isinstance(s.robot, LcmIiwa) and s.neck.mesh_segments == 48
    memq = "robot: !LcmIiwa {lcm_url: 'memq://'}\nultrasound: !LcmImages {lcm_url: 'memq://'}"
    assert MakeStation(load_scenario(data=memq)).HasOutputPort("iiwa.status_time")  # hardware
    with pytest.raises(DefinitionError, match="nek"):
        load_scenario(data="nek: {}")
    # The neck's geometry lives in the phantom definition, no longer in the scenario.
    with pytest.raises(DefinitionError, match="semi_axis_y_m"):
        load_scenario(data="neck: {semi_axis_y_m: 0.06}")
    with pytest.raises(DefinitionError, match="unknown phantom 'nosuch'"):
        load_scenario(data="phantom: nosuch")
    with pytest.raises(DefinitionError, match="mesh_segments"):
        load_scenario(data="neck: {mesh_segments: 4}")
    with pytest.raises(DefinitionError, match="sap"):
        load_scenario(data="plant_config: {discrete_contact_approximation: lagged}")
    with pytest.raises(DefinitionError, match="choose one of"):
        load_scenario(scenario_name="NoSuchScenario")
    with pytest.raises(DefinitionError, match="does not exist"):
        load_scenario(filename=tmp_path / "missing.yaml")
    for mode in ("position_only", "position_and_torque"):
        with pytest.raises(DefinitionError, match="control_mode must be torque_only"):
            load_scenario(data=f"robot: !SimIiwa {{driver: {{control_mode: {mode}}}}}")


def test_neck_from_phantom_and_contact_properties():
    s = load_scenario()
    phantom = s.load_phantom()
    assert s.phantom == "cirs074" and s.neck_geometry() == phantom.neck
    station = MakeStation(s)
    plant = station.GetSubsystemByName("plant")
    inspector = station.GetSubsystemByName("scene_graph").model_inspector()
    props = inspector.GetProximityProperties(neck_geometry_id(station))
    assert props.GetProperty("hydroelastic", "hydroelastic_modulus") == pytest.approx(
        phantom.contact.hydroelastic_modulus_pa
    )
    assert props.GetProperty("material", "coulomb_friction").static_friction() == pytest.approx(
        phantom.contact.mu_static
    )
    assert plant.num_positions() == 7


def test_neck_mesh_cached_and_placement_over_right_lobe(tmp_path):
    s = load_scenario()
    phantom = s.load_phantom()
    path = neck_mesh_path(phantom.neck, s.neck.mesh_segments, tmp_path)
    assert path.is_file() and path.read_text().startswith("v ")
    p_N, n_N = skin_point_N(phantom, s.placement)
    y_lobe = phantom.lobe_centre_N("right")[1]
    assert y_lobe < 0  # patient right is -y in N
    assert p_N[:2] == pytest.approx(phantom.lobe_centre_N("right")[:2])
    assert p_N[2] == pytest.approx(phantom.neck.skin_z(y_lobe))
    X_WP = s.skin_target_pose()
    R_WN = s.X_WN().rotation().matrix()
    assert R_WN[:, 2] == pytest.approx([0, 0, 1])  # N's z is world-up
    assert X_WP.rotation().matrix()[:, 2] == pytest.approx(-(R_WN @ n_N))  # probe z inward
    assert X_WP.rotation().matrix()[:, 0] == pytest.approx(R_WN[:, 0])  # probe x along the neck
    left = load_scenario(data="placement: {lobe: left, y_offset_m: 0.003}")
    y_left = phantom.lobe_centre_N("left")[1] + 0.003
    assert skin_point_N(phantom, left.placement)[0][1] == pytest.approx(y_left)
    with pytest.raises(RsvError, match="off the neck"):
        skin_point_N(phantom, load_scenario(data="placement: {x_m: 0.5}").placement)


def test_placement_ik_puts_probe_on_target():
    builder = DiagramBuilder()
    loop = AddContactLoop(builder, load_scenario())
    sim = Simulator(builder.Build())
    ctx = sim.get_mutable_context()
    loop.place_arm(ctx)
    st, est = loop.station, loop.estimator
    X_true = st.GetOutputPort("probe.pose_true").Eval(st.GetMyContextFromRoot(ctx))
    X_est = est.GetOutputPort("probe.pose").Eval(est.GetMyContextFromRoot(ctx))
    assert np.allclose(X_true.translation(), loop.X_WP_init.translation(), atol=2e-4)
    assert np.allclose(X_true.rotation().matrix(), loop.X_WP_init.rotation().matrix(), atol=2e-3)
    assert np.allclose(X_est.GetAsMatrix4(), X_true.GetAsMatrix4(), atol=1e-9)
