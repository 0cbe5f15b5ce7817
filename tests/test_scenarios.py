"""Every named scenario builds its run and steps for a fraction of a second (after Drake's
hardware_sim test), OneOfEverything included; scenarios round-trip through YAML; command-line
flags override scenario fields."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from rsv_drake.errors import DefinitionError
from rsv_drake.scenario import (
    LcmIiwa,
    SimIiwa,
    dump_scenario,
    load_scenario,
    scenario_names,
)

CONTACT = [n for n in scenario_names() if load_scenario(scenario_name=n).ultrasound is None]
SCANS = [n for n in scenario_names() if n not in CONTACT and n != "OneOfEverything"]


def test_the_scenario_file_has_the_named_scenarios():
    assert {"Default", "Imaging", "OracleScan", "OneOfEverything"} <= set(scenario_names())
    assert "Defaults" not in scenario_names()


@pytest.mark.parametrize("name", CONTACT)
def test_every_contact_scenario_builds_and_steps(name):
    from rsv_drake.apps.contact_loop import AddContactLoop

    scenario = load_scenario(scenario_name=name)
    assert isinstance(scenario.robot, SimIiwa)
    builder = DiagramBuilder()
    loop = AddContactLoop(builder, scenario)
    sim = Simulator(builder.Build())
    loop.place_arm(sim.get_mutable_context())
    sim.AdvanceTo(0.02)
    ctrl = loop.controller
    tau = ctrl.GetOutputPort("iiwa.torque").Eval(ctrl.GetMyContextFromRoot(sim.get_context()))
    assert np.all(np.isfinite(tau))


@pytest.mark.parametrize("name", SCANS)
def test_every_scan_scenario_builds_and_steps(name, tmp_path):
    from rsv_drake.apps.scan.diagram import build_scan
    from rsv_drake.guidance.scan_logic import Mode

    scenario = load_scenario(
        scenario_name=name, data=f"recorder: {{directory: '{tmp_path}/recording'}}"
    )
    scan = build_scan(scenario)
    sim = Simulator(scan.diagram)
    scan.place_arm(sim.get_mutable_context())
    sim.AdvanceTo(0.2)
    g = scan.guidance
    state = g.GetOutputPort("state").Eval(g.GetMyContextFromRoot(sim.get_context()))
    assert state.mode is Mode.SETTLE
    scan.close()


@pytest.mark.slow
def test_one_of_everything_steps_against_robot_sim_in_lockstep(tmp_path):
    """LCM iiwa on memq:// answered by robot-sim in the same process, frames from a video file,
    QuickNAT, every correction rule with its options, safety, recorder, compounder, dose and the
    OpenIGTLink publisher."""
    import cv2

    from rsv_drake.apps.lockstep import advance_lockstep, start_lockstep
    from rsv_drake.apps.robot_sim import build_robot_sim
    from rsv_drake.apps.scan.diagram import build_scan
    from rsv_drake.hardware.lcm_bus import get_lcm
    from rsv_drake.recording.sweep_log import read_sweep_log
    from rsv_drake.segmentation.weights import DEFAULT_WEIGHTS

    if not DEFAULT_WEIGHTS.exists():
        pytest.skip("needs the shipped segmenter weights (rsv train-segmenter --install)")
    video = tmp_path / "sweep.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (254, 450))
    rng = np.random.default_rng(0)
    for _ in range(30):
        writer.write(np.repeat(rng.integers(0, 255, (450, 254, 1), np.uint8), 3, axis=2))
    writer.release()
    scenario = load_scenario(
        scenario_name="OneOfEverything",
        data=f"ultrasound: !FrameGrabber {{source: '{video}', crop: [0, 0, 254, 450]}}\n"
        f"recorder: {{directory: '{tmp_path}/recording'}}",
    )
    assert isinstance(scenario.robot, LcmIiwa) and len(scenario.corrections) == 2
    url = scenario.robot.lcm_url
    rs = build_robot_sim(
        scenario, lcm=get_lcm(url), image_rate_hz=0.0, X_WP_init=scenario.initial_placements()[0]
    )
    scan = build_scan(scenario)
    sim_rs, sim_c = start_lockstep(rs, scan.diagram, scenario)
    try:
        advance_lockstep(sim_rs, sim_c, 0.3)
    finally:
        scan.close()
    ctx = sim_c.get_context()
    assert scan.igtl.frames_published(scan.igtl.GetMyContextFromRoot(ctx)) >= 5
    st = scan.station
    st_ctx = st.GetMyContextFromRoot(ctx)
    assert st.GetOutputPort("us.frames_received").Eval(st_ctx)[0] >= 5  # from the file
    assert st.GetOutputPort("us.image").Eval(st_ctx).shape == (450, 254)
    assert np.all(np.isfinite(st.GetOutputPort("iiwa.position_measured").Eval(st_ctx)))
    sup = scan.safety.supervisor
    assert not sup.events(sup.GetMyContextFromRoot(ctx))  # robot and frames were on time
    log = read_sweep_log(tmp_path / "recording")
    assert log.pose_times.size >= 50 and log.ignored_bytes["poses"] == 0


@pytest.mark.parametrize("name", scenario_names())
def test_every_scenario_round_trips_through_yaml(name):
    scenario = load_scenario(scenario_name=name)
    text = dump_scenario(scenario)
    assert dump_scenario(load_scenario(data=text, defaults=None)) == text


def test_text_overrides_the_file_and_tags_choose_implementations():
    s = load_scenario(
        scenario_name="Imaging",
        data="segmenter: !Oracle {}\ncorrections: [!LobeCentering {largest_body: true}]",
    )
    assert type(s.segmenter).__name__ == "Oracle" and s.ultrasound.rate_hz == 30.0
    assert [type(r).__name__ for r in s.corrections] == ["LobeCentering"]
    assert s.corrections[0].largest_body
    with pytest.raises(DefinitionError, match="LobeCentering.min_response"):
        load_scenario(data="corrections: [!LobeCentering {min_response: 2.0}]")
    with pytest.raises(DefinitionError, match="bad scenario"):
        load_scenario(data="corrections: [!Sideways {}]")


def test_the_scan_command_maps_each_flag_to_its_field(tmp_path):
    import argparse

    from rsv_drake.apps.scan import cli

    parser = argparse.ArgumentParser()
    cli.register(parser.add_subparsers())
    args = parser.parse_args(
        ["scan", "--scenario-text", "scan: {max_sim_time_s: 99}", "--seed", "4"]
        + ["--segmenter", "oracle", "--corrections", "shadow", "--lobes", "left"]
        + ["--nominal-placement", "--spacing-mm", "0.5", "--no-safety", "--keep-all-components"]
        + ["--dose-gy", "150", "--uptake-percent", "50", "--teff-days", "5.5"]
        + ["--centering-largest-body", "--out", str(tmp_path / "o")]
    )
    s = cli.scenario_from_args(args)
    assert s.random_seed == 4 and type(s.segmenter).__name__ == "Oracle"
    assert [type(r).__name__ for r in s.corrections] == ["ShadowPrevention"]
    assert s.scan.lobes == ["left"] and s.scan.operator is None and s.scan.max_sim_time_s == 99
    assert s.compounder.spacing_mm == 0.5 and not s.compounder.keep_largest_component
    assert s.safety is None and s.dose.dose_gy == 150
    assert s.recorder.directory == str(tmp_path / "o" / "recording")
    assert type(s.ultrasound).__name__ == "SimUltrasound"  # a scan's default image source
    hw = cli.scenario_from_args(
        parser.parse_args(["scan", "--hardware", "--lcm-url", "memq://x", "--out", "o"])
    )
    assert hw.robot.lcm_url == "memq://x" and type(hw.ultrasound).__name__ == "LcmImages"
    # the hardware twin carries the simulated scanner's exact calibration
    sim = load_scenario(data="ultrasound: {}")
    assert np.array_equal(
        hw.ultrasound.geometry().image_to_probe_mm, sim.ultrasound.geometry().image_to_probe_mm
    )
    assert hw.simulator_config.target_realtime_rate == 1.0
