"""The status-driven client: the robot's clock, the newest status only, the start guard, and
a client that fell behind skipping to the robot's present (in-memory lockstep: no wall clock).
"""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from rsv_drake.apps.hardware_contact import build_hardware_contact
from rsv_drake.apps.lockstep import PERIOD_S, advance_lockstep, lockstep_scenario
from rsv_drake.apps.robot_sim import build_robot_sim, place_arm
from rsv_drake.errors import RsvError
from rsv_drake.hardware.driver_rules import DriverRules
from rsv_drake.hardware.lcm_bus import get_lcm
from rsv_drake.hardware.status_loop import (
    SETTLED_GAPS,
    StatusDrivenLoop,
    silence_threshold,
    status_driven_loop,
)


def _contact(url: str, *, driver_rules=None, robot_ahead_s: float = PERIOD_S):
    """Robot-sim and the hardware contact client on ``url``; robot-sim publishes
    ``robot_ahead_s`` of statuses before the client starts."""
    hw = lockstep_scenario(url)
    hw.ultrasound = None
    rs = build_robot_sim(hw, lcm=get_lcm(url), image_rate_hz=0, driver_rules=driver_rules)
    hc = build_hardware_contact(hw)
    sim_rs = Simulator(rs.diagram)
    place_arm(rs, sim_rs.get_mutable_context())
    sim_rs.Initialize()
    sim_rs.AdvanceTo(robot_ahead_s + 1e-7)
    client = status_driven_loop(Simulator(hc.diagram), hc.diagram.GetSubsystemByName("station"), hw)
    return rs, hc, sim_rs, client


def _supervisor_events(hc, client):
    sup = hc.loop.safety.supervisor
    return sup.events(sup.GetMyContextFromRoot(client.get_context()))


def _status_time(hc, client) -> float:
    st = hc.loop.station
    return float(
        st.GetOutputPort("iiwa.status_time").Eval(st.GetMyContextFromRoot(client.get_context()))[0]
    )


def test_the_client_runs_on_the_robots_clock_and_commands_after_each_controller_update():
    rs, hc, sim_rs, client = _contact("memq://loop_clock")
    advance_lockstep(sim_rs, client, 1.0)
    s = client.summary()
    # the client's time at each command is the robot's, its stamps less the first one the
    # client saw, plus the 0.1 ms lead that lets the controller's update at the status instant
    # run first; after the command it runs the events up to just before the next update
    t_robot = _status_time(hc, client) - client._utime0 * 1e-6
    assert client.get_context().get_time() == pytest.approx(t_robot + PERIOD_S - 1e-6, abs=1e-9)
    assert s["clock_lead_ms"]["max"] == pytest.approx(0.1, abs=1e-6)
    assert s["clock_lead_ms"]["p50"] == pytest.approx(0.1, abs=1e-6)
    assert s["work_after_command_ms"]["p50"] is not None
    # one command per 5 ms controller update from the end of the start guard (0.3 s) on
    assert s["first_command_after_first_status_s"] == pytest.approx(0.3, abs=1e-9)
    assert s["commands"] == round((1.0 - 0.3) / PERIOD_S) + 1
    assert s["statuses_skipped"] == 0 and s["free_runs"] == 0 and s["jumps"] == 0
    assert not _supervisor_events(hc, client)


def test_at_1_khz_the_client_reads_the_newest_status_and_the_driver_never_expires():
    # robot-sim as kuka_driver --torque_only --time_step=0.001 (its guard, expiry and limits)
    rs, hc, sim_rs, client = _contact("memq://loop_1khz", driver_rules=DriverRules())
    advance_lockstep(sim_rs, client, 0.8)
    s = client.summary()
    # five statuses per 5 ms period, the newest taken: four of five skipped
    assert s["statuses_skipped"] == 4 * s["statuses"]
    from rsv_drake.apps.robot_sim import driver_summary

    drv = driver_summary(rs, sim_rs.get_context())
    assert drv["stop"] is None and drv["expiry_holds"]["count"] == 0
    assert drv["first_command_after_first_status_s"] >= 0.25  # the guard kept
    assert s["commands"] - 1 <= drv["commands"] <= s["commands"]


def test_a_client_that_fell_behind_skips_to_the_robots_present():
    rs, hc, sim_rs, client = _contact("memq://loop_jump")
    advance_lockstep(sim_rs, client, 0.5)
    n_commands = client.stats.commands
    # the client's process stalls while the robot runs on for 200 ms
    sim_rs.AdvanceTo(sim_rs.get_context().get_time() + 0.2)
    for _ in range(60):  # then both go on, period by period
        sim_rs.AdvanceTo(sim_rs.get_context().get_time() + PERIOD_S)
        client.advance_to(client.get_context().get_time() + PERIOD_S - 1e-6)
    s = client.summary()
    # one jump, from just before 0.505 s (after the command at 0.5 s, the events up to the next
    # update) to 0.2 ms before the newest status (0.2 s + the first period of the 60 later), so
    # that the status is taken first
    after_command = 0.5 + PERIOD_S - 1e-6
    assert s["jumps"] == 1
    assert s["jumped_s"] == pytest.approx(0.5 + 0.205 - 2e-4 - after_command, abs=1e-6)
    # it answers the robot's newest status, not the 40 it missed, and the supervisor saw no
    # stale status: after the jump the status is fresh
    t_robot = _status_time(hc, client) - client._utime0 * 1e-6
    assert client.get_context().get_time() == pytest.approx(t_robot + PERIOD_S - 1e-6, abs=1e-9)
    assert not _supervisor_events(hc, client)
    # a command every 5 ms again after the jump: one per period of the 60
    assert client.stats.commands - n_commands == pytest.approx(60, abs=1)


def test_a_silent_robot_is_followed_on_the_wall_clock_until_the_supervisor_stops():
    rs, hc, sim_rs, client = _contact("memq://loop_silent")
    advance_lockstep(sim_rs, client, 1.0, robot_stops_at_s=0.6)
    s = client.summary()
    assert s["free_runs"] == pytest.approx((1.0 - 0.6) / PERIOD_S, abs=1)
    kinds = [e.kind for e in _supervisor_events(hc, client)]
    assert "safety_hold" in kinds and "safety_stop" in kinds
    # no command answers a status that is not there
    assert s["commands"] == round((0.6 - 0.3) / PERIOD_S) + 1


def test_a_bad_lead_is_refused():
    hw = lockstep_scenario("memq://loop_bad")
    hc = build_hardware_contact(hw)
    with pytest.raises(Exception, match="lead_s"):
        StatusDrivenLoop(
            Simulator(hc.diagram),
            hc.diagram.GetSubsystemByName("station"),
            get_lcm("memq://loop_bad"),
            status_channel="IIWA_STATUS",
            control_period_s=0.005,
            status_timeout_s=0.1,
            lead_s=0.002,
        )
    assert np.isfinite(PERIOD_S)


def test_the_silence_is_three_status_intervals_and_a_start_up_burst_does_not_shorten_it():
    # robot-sim at 0.2 of real time: a status every 25 ms of wall time
    paced = np.arange(20) * 0.025
    assert silence_threshold(paced, 0.012) == pytest.approx(0.075)
    # a real robot at 5 ms: the floor, not 3 x 5 ms
    assert silence_threshold(np.arange(20) * 0.005, 0.02) == pytest.approx(0.02)
    # the first two statuses read 3 ms apart (the first one was read late, after a slow first
    # step): 3 x 3 ms would make each following 25 ms gap a silence, each one a hold
    burst = np.array([0.0, 0.003, 0.028, 0.053])
    assert silence_threshold(burst, 0.012) == pytest.approx(0.075)
    # once the gaps settle, one stall no longer stretches it: the median
    settled = np.concatenate([burst, 0.053 + 0.025 * np.arange(1, SETTLED_GAPS + 2)])
    settled[5:] += 0.2
    assert silence_threshold(settled, 0.012) == pytest.approx(0.075)
    with pytest.raises(RsvError, match="two status arrivals"):
        silence_threshold([0.0], 0.012)
