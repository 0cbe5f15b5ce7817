"""Closed-loop contact: settle at 5 N, tilt, slide, model error (simulations shared per module)."""

import json

import numpy as np
import pytest

from rsv_drake.apps.contact_experiment import run_contact_experiment
from rsv_drake.cli import main
from rsv_drake.scenario import load_scenario

pytestmark = pytest.mark.slow
FORCE_LIMIT_N = 15.0


@pytest.fixture(scope="module")
def settled():
    return run_contact_experiment(load_scenario(), settle_s=1.5, hold_s=2.0)


@pytest.fixture(scope="module")
def mass_error():
    return run_contact_experiment(
        load_scenario(scenario_name="ProbeMassError"), settle_s=1.5, hold_s=2.0
    )


@pytest.fixture(scope="module")
def tilted():
    return run_contact_experiment(load_scenario(), settle_s=1.5, tilt_deg=20.0, hold_s=1.5)


@pytest.fixture(scope="module")
def slid():
    # Held 0.8 s: 0.3 s after the motion left the probe 1.1 mm short over the cirs074 lobe centre
    # (y = -21 mm; 0.9 mm short at the former hand-set -22 mm), still closing in on the target.
    return run_contact_experiment(
        load_scenario(), settle_s=1.5, slide_m=0.05, slide_speed_m_s=0.01, hold_s=0.8
    )


@pytest.mark.parametrize("run", ["settled", "mass_error"])
def test_settled_force_rms_within_0p3_n(run, request):
    s = request.getfixturevalue(run).summary
    assert s["motion"]["duration_s"] - s["motion"]["settle_s"] == pytest.approx(2.0)
    assert s["force_n"]["rms_error"] <= 0.3
    assert abs(s["force_n"]["mean"] - 5.0) <= 0.1
    assert s["force_n"]["max"] < FORCE_LIMIT_N


def test_mass_error_is_a_real_model_change(mass_error):
    assert mass_error.summary["scenario"]["probe_model_mass_scale"] == pytest.approx(1.1)


def test_estimator_force_matches_ground_truth(settled):
    late = settled.t_force > 1.5
    assert np.max(np.abs(settled.force_measured[late] - settled.force_true[late])) < 0.1


def test_flat_contact_covers_the_face(settled):
    c = settled.summary["contact"]
    assert c["face_fraction"] >= 0.95
    assert 0.95 * 380.0 <= c["area_mm2"] <= 380.0 + 1e-6
    assert abs(c["centroid_y_mm"]) < 2.0
    assert np.all(settled.profile_pa > 0)  # every element coupled
    assert c["coupled_elements"] == 128
    assert 2.0 < settled.summary["probe_motion_true"]["sink_z_mm"] < 8.0  # a few mm at 5 N


def test_tilt_makes_contact_one_sided(tilted, settled):
    c = tilted.summary["contact"]
    assert tilted.summary["probe_motion_true"]["tilt_x_deg"] == pytest.approx(20.0, abs=1.0)
    assert c["face_fraction"] < 0.8
    # The pressure centroid moves well off the face centre along P's y.
    assert abs(c["centroid_y_mm"]) > 5.0 + abs(settled.summary["contact"]["centroid_y_mm"])
    assert tilted.summary["force_n"]["max"] < FORCE_LIMIT_N
    assert tilted.summary["force_n"]["max_abs_error"] <= 1.0  # the force axis is decoupled
    # Elements at the lifted edge see no pressure; the loaded edge is on the centroid's side.
    prof = tilted.profile_pa
    lifted_edge, loaded_edge = (
        (prof[:16], prof[-16:]) if c["centroid_y_mm"] > 0 else (prof[-16:], prof[:16])
    )
    assert np.all(lifted_edge == 0) and np.all(loaded_edge > 0)
    assert c["coupled_elements"] < 0.8 * 128


def test_slide_keeps_force_within_1_n(slid):
    s = slid.summary
    assert s["motion"]["slide_mm"] == pytest.approx(50.0)
    assert s["probe_motion_true"]["travel_x_mm"] == pytest.approx(50.0, abs=1.0)
    assert s["force_n"]["max_abs_error"] <= 1.0
    assert s["force_n"]["max"] < FORCE_LIMIT_N
    assert s["contact"]["face_fraction"] >= 0.95


def test_first_contact_never_exceeds_limit(settled):
    first = settled.t_force < 1.5
    assert np.max(settled.force_true[first]) < FORCE_LIMIT_N
    assert np.max(settled.force_true[first]) < 1.2 * 5.0  # smooth ramp: little overshoot


def test_cli_writes_json(tmp_path, capsys):
    out = tmp_path / "sim.json"
    assert main(["simulate", "--settle", "0.6", "--duration", "0.1", "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert set(report["force_n"]) >= {"setpoint", "mean", "rms_error", "max"}
    assert set(report["contact"]) >= {"area_mm2", "face_fraction"}
    assert report["real_time_factor"] > 0
    assert "real-time factor" in capsys.readouterr().out


def test_cli_bad_scenario_exits_2(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("phantom: no_such_phantom\n")
    assert main(["simulate", "--scenario", str(bad)]) == 2
    assert "no_such_phantom" in capsys.readouterr().err


def test_load_data_error_biases_the_robots_force_estimate():
    # A real iiwa estimates torque_external from its load data: a 10 % heavier probe model makes
    # the estimate see the missing weight as contact, and the true force falls short by
    # 0.1 m g along the probe axis (the controller holds the estimate at the setpoint).
    s = load_scenario(scenario_name="ProbeMassErrorRobotEstimate")
    run = run_contact_experiment(s, settle_s=1.5, hold_s=0.5)
    late = run.t_force > 1.5
    n = s.neck_geometry().skin_normal(s.load_phantom().lobe_centre_N("right")[1])
    expected = 0.1 * s.probe.mass_kg * 9.81 * n[1]  # n[1]: the normal's vertical component
    shortfall = np.mean(run.force_measured[late] - run.force_true[late])
    assert shortfall == pytest.approx(expected, rel=0.05)
    assert abs(np.mean(run.force_measured[late]) - 5.0) < 0.02


def test_default_plant_step_gives_the_forces_of_a_1ms_step(tilted):
    """The 5 ms default step (the robot's control period) is a speed choice: a 20 degree tilt
    at 1 ms gives the same force trace statistics and the same indentation."""
    fine = load_scenario(scenario_name="FineStep")
    assert fine.plant_config.time_step == pytest.approx(0.001)
    assert load_scenario().plant_config.time_step > 2 * fine.plant_config.time_step
    ref = run_contact_experiment(fine, settle_s=1.5, tilt_deg=20.0, hold_s=1.5).summary
    got = tilted.summary
    for key in ("mean", "rms_error", "max"):
        assert got["force_n"][key] == pytest.approx(ref["force_n"][key], abs=0.05), key
    sink = got["probe_motion_true"]["sink_z_mm"]
    assert sink == pytest.approx(ref["probe_motion_true"]["sink_z_mm"], abs=0.1)
