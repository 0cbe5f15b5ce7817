"""``rsv robot-sim --igtl`` serves its frames as a PlusServer would, and the hardware scan with
``ultrasound: !IgtlImages`` scans against it (in lockstep, one process: the robot on memq://,
the frames over OpenIGTLink on 127.0.0.1)."""

import numpy as np
import pytest
from igtl_helpers import free_port, our_threads, wait_until

from rsv_drake.cli import main

pytest.importorskip("pyigtl")


def tiny_weights(path):
    """An untrained small QuickNAT: the hardware path needs a network, not a good one."""
    import torch

    from rsv_drake.segmentation.quicknat import QuickNAT
    from rsv_drake.segmentation.weights import save_weights

    torch.manual_seed(0)
    return save_weights(path, QuickNAT(filters=4, kernel=3).eval(), (32, 16))


def test_robot_sim_igtl_flags_are_checked(capsys):
    assert main(["robot-sim", "--igtl-port", "18999", "--lcm-url", "memq://igtl_cli"]) == 2
    assert "--igtl-port and --igtl-host go with --igtl" in capsys.readouterr().err
    assert main(["robot-sim", "--igtl", "--image-rate", "0", "--lcm-url", "memq://igtl_cli"]) == 2
    assert "--igtl serves frames" in capsys.readouterr().err
    assert main(["robot-sim", "--igtl", "--igtl-port", "70000", "--lcm-url", "memq://c"]) == 2
    assert "igtl.port must be a TCP port" in capsys.readouterr().err


@pytest.mark.slow
def test_hardware_scan_takes_robot_sims_frames_and_poses_over_openigtlink(tmp_path):
    from rsv_drake.apps.lockstep import advance_lockstep, robot_sim_igtl, start_lockstep
    from rsv_drake.apps.robot_sim import build_robot_sim
    from rsv_drake.apps.scan.diagram import build_scan
    from rsv_drake.guidance.scan_logic import Mode
    from rsv_drake.hardware.lcm_bus import get_lcm
    from rsv_drake.scenario import load_scenario

    port, url = free_port(), "memq://igtl_lockstep"
    weights = tiny_weights(tmp_path / "w.pt")
    scenario = load_scenario(
        data=f"""
random_seed: 2
robot: !LcmIiwa {{lcm_url: '{url}', status_timeout_s: 0.5}}
ultrasound: !IgtlImages {{port: {port}, time_stamps: loop_clock}}
segmenter: !QuickNat {{weights: '{weights}'}}
recorder: {{directory: '{tmp_path}/recording'}}
"""
    )
    rs = build_robot_sim(
        scenario,
        lcm=get_lcm(url),
        image_rate_hz=10.0,
        X_WP_init=scenario.initial_placements()[0],
        igtl=robot_sim_igtl(scenario.ultrasound),
    )
    assert rs.image_source == "station (OpenIGTLink)"
    scan = build_scan(scenario)
    try:
        sim_rs, sim_c = start_lockstep(rs, scan.diagram, scenario)
        advance_lockstep(sim_rs, sim_c, 1.45)  # between robot-sim's frames at 1.4 and 1.5 s
        rs_ctx = rs.igtl.GetMyContextFromRoot(sim_rs.get_context())
        made = rs.igtl.frames_published(rs_ctx)
        station = scan.station
        receiver = station.GetSubsystemByName("us.igtl_receiver")
        server = rs.igtl.server
        # robot-sim's frames appear 20 ms after their instants (made in a worker thread): the
        # frame at t = 0 may have gone out before the scan connected
        assert wait_until(lambda: server.frames_sent >= server.frames_submitted - 1)
        assert wait_until(lambda: receiver.link.frames_in == server.frames_sent)
        sent = server.frames_sent
        assert wait_until(lambda: receiver.link.frames_in == sent), (made, sent)
        advance_lockstep(sim_rs, sim_c, 1.455)  # the poll that takes the last one
        ctx = sim_c.get_context()
        st_ctx = station.GetMyContextFromRoot(ctx)

        def out(name):
            return station.GetOutputPort(name).Eval(st_ctx)

        # robot-sim's last frame and its true pose X_NP, as the client has them
        rs_station = rs.station.GetMyContextFromRoot(sim_rs.get_context())
        t_last = float(rs.station.GetOutputPort("us.image_time").Eval(rs_station)[0])
        image_last = rs.station.GetOutputPort("us.image").Eval(rs_station)
        g = scan.guidance
        mode = g.GetOutputPort("state").Eval(g.GetMyContextFromRoot(ctx)).mode
        sup = scan.safety.supervisor
        events = sup.events(sup.GetMyContextFromRoot(ctx))
    finally:
        scan.close()
        rs.close()
    assert not our_threads()
    assert made == 15 and sent in (14, 15)  # 10 Hz: frames at 0, 0.1, ..., 1.4 s
    assert out("us.frames_received")[0] == sent and out("us.dropped_frames")[0] == 0
    assert out("us.image_device_time")[0] == pytest.approx(t_last, abs=1e-6)
    # loop_clock stamps, but robot-sim runs a period ahead: a frame stamped after the update
    # that takes it gets that update's time
    assert t_last - 0.0051 <= out("us.image_time")[0] <= t_last
    assert np.array_equal(out("us.image"), image_last)
    X_NP = out("us.tracked_pose")
    # robot-sim's ProbeToReference is the true probe pose in N at the frame's time: the face on
    # the skin over the right lobe, within a few mm of the scan's first placement
    X_NP_start = scenario.X_WN().inverse() @ scenario.initial_placements()[0]
    assert np.linalg.norm(X_NP.translation() - X_NP_start.translation()) < 0.02
    assert t_last - 0.0051 <= out("us.tracked_pose_time")[0] <= t_last
    assert mode in (Mode.SETTLE, Mode.SEEK_FIRST_END)  # the scan runs on those frames
    assert not events  # robot and frames on time: no safety trip
