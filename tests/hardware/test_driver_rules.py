"""drake-iiwa-driver's rules in ``rsv robot-sim --driver-rules``: the rule machine on its own,
then robot-sim in one process with fake clients on an in-memory LCM queue (no wall clock),
each breaking one rule (or none), judged from what the client itself received."""

import json

import numpy as np
import pytest
from drake import lcmt_iiwa_command, lcmt_iiwa_status
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.analysis import Simulator

from rsv_drake.apps.lockstep import run_contact_lockstep
from rsv_drake.apps.robot_sim import build_robot_sim, driver_summary, place_arm
from rsv_drake.cli import main
from rsv_drake.errors import RsvError
from rsv_drake.hardware.driver_rules import (
    GUARD_ABORT_REASON,
    HOLD_KD,
    HOLD_KP,
    DriverRules,
    DriverState,
    driver_cycle,
)
from rsv_drake.hardware.lcm_bus import COMMAND_CHANNEL, STATUS_CHANNEL, get_lcm
from rsv_drake.robot.models import make_controller_plant, probe_face_frame
from rsv_drake.scenario import load_scenario
from rsv_drake.station import station_plant

DT = 0.001
Q0 = np.array([0.1, 0.5, -0.2, -1.2, 0.3, 0.8, 0.0])
ZERO = np.zeros(7)


# --- the rule machine --------------------------------------------------------------------------


def _run(rules, steps, state=None):
    """Cycles at k * DT; ``steps(k)`` -> (arrivals, q, v, tau_ext). Returns the states."""
    state = DriverState() if state is None else state
    states = []
    for k, (arrivals, q, v, tau_ext) in steps:  # arrivals: the messages' torques, oldest first
        state = driver_cycle(
            rules,
            state,
            t=k * DT,
            arrived=len(arrivals),
            command=arrivals[-1] if arrivals else None,
            q=q,
            v=v,
            torque_external=tau_ext,
        )
        states.append(state)
    return states


def test_defaults_are_the_drivers_and_the_models_limits():
    rules = DriverRules()
    rules.validate()
    assert rules.status_period_s == 0.001 and rules.start_command_guard_s == 0.25
    assert rules.command_expire_s == 0.05
    assert np.allclose(rules.external_torque_limits(), [60, 60, 60, 30, 12, 12, 6])
    kp, kd = rules.hold_gains()
    assert np.allclose(kp, [1000, 1000, 1000, 500, 500, 500, 500])
    assert np.allclose(kd, [50, 50, 50, 50, 35, 35, 35])
    plant = make_controller_plant()
    upper = plant.GetPositionUpperLimits()
    assert np.allclose(plant.GetPositionLowerLimits(), -upper)
    assert np.allclose(rules.joint_stop_limits_rad(), upper - np.radians(1.0))
    per_joint = DriverRules(joint_ext_trq_limit_nm=[100, 100, 53.7, 30, 30, 28.5, 10])
    assert np.allclose(per_joint.external_torque_limits(), [100, 100, 53.7, 30, 30, 28.5, 10])
    assert DriverRules(ext_trq_limit_nm=None).external_torque_limits() is None


@pytest.mark.parametrize(
    "change, words",
    [
        ({"status_period_s": 0.0}, "status period"),
        ({"status_period_s": float("nan")}, "status period"),
        ({"start_command_guard_s": -0.1}, "start command guard"),
        ({"command_expire_s": 0.0}, "command expiry"),
        ({"torque_only_kp_scale": -1.0}, "torque_only_kp_scale"),
        ({"ext_trq_limit_nm": 0.0}, "external torque limit"),
        ({"joint_ext_trq_limit_nm": (1.0,) * 6}, "7 values"),
        ({"joint_ext_trq_limit_nm": (1.0,) * 6 + (-1.0,)}, "7 values"),
        ({"joint_limits_deg": (170.0,) * 7 + (1.0,)}, "joint limits"),
        ({"joint_limit_margin_deg": 120.0}, "joint limit margin"),
        ({"joint_limits_deg": 170.0}, "7 numbers"),
    ],
)
def test_bad_rules_are_one_line_errors(change, words):
    with pytest.raises(RsvError, match=words) as err:
        DriverRules(**change).validate()
    assert "\n" not in str(err.value)


def test_a_command_within_the_guard_aborts_and_one_after_it_does_not():
    rules = DriverRules()
    still = (Q0, ZERO, ZERO)
    # The first status at t = 0.010; a command in the cycle of t = 0.259 is 249 ms after it.
    early = _run(rules, [(k, ([ZERO] if k == 259 else [], *still)) for k in range(10, 261)])
    stop = early[-1].stop
    assert stop.kind == "driver_abort" and stop.get("reason") == GUARD_ABORT_REASON
    assert stop.time == pytest.approx(0.259) and stop.get("since_first_status_s") == (
        pytest.approx(0.249)
    )
    assert early[-1].statuses == 250 and early[-1].commands == 0  # none after the stop
    on_time = _run(rules, [(k, ([ZERO] if k == 260 else [], *still)) for k in range(10, 262)])
    assert on_time[-1].serving and on_time[-1].commands == 1
    assert on_time[-1].t_first_command == pytest.approx(0.260)
    # No guard: a command in the very first cycle is taken.
    off = _run(DriverRules(start_command_guard_s=0.0), [(0, ([ZERO], *still))])
    assert off[-1].serving and off[-1].commands == 1


def test_expiry_engages_the_holding_controller_at_the_position_it_expired_and_releases():
    rules = DriverRules()
    command = np.arange(1.0, 8.0)
    rng = np.random.default_rng(3)
    qs = {k: Q0 + 0.01 * rng.standard_normal(7) for k in range(0, 700)}
    vs = {k: 0.1 * rng.standard_normal(7) for k in range(0, 700)}
    # Commands every 5 ms from 300 ms to 400 ms, none until 500 ms, then again every 5 ms.
    sent = {k for k in range(300, 700, 5) if not 400 < k < 500}
    states = _run(rules, [(k, ([command] if k in sent else [], qs[k], vs[k], ZERO)) for k in qs])
    kp, kd = np.asarray(HOLD_KP), np.asarray(HOLD_KD)

    # Before the first command: holding where the driver started.
    assert np.allclose(states[100].torque, -kp * (qs[100] - qs[0]) - kd * vs[100])
    # Commanded while fresh, also 50 ms after the last arrival (the expiry is "longer than").
    assert np.allclose(states[320].torque, command)
    assert np.allclose(states[450].torque, command) and not states[450].expired
    # 51 ms after the arrival at 400 ms: holding at the position of that cycle.
    hold = states[451]
    assert hold.expired and hold.holds == 1 and np.allclose(hold.q_hold, qs[451])
    assert np.allclose(hold.torque, -kp * (qs[451] - qs[451]) - kd * vs[451])
    assert np.allclose(states[480].torque, -kp * (qs[480] - qs[451]) - kd * vs[480])
    # The arrival at 500 ms resumes the commands.
    assert not states[500].expired and np.allclose(states[500].torque, command)
    last = states[-1]
    assert last.holds == 1 and last.hold_records == ((pytest.approx(0.451), pytest.approx(0.049)),)
    assert last.held_s == pytest.approx(0.049) and last.serving
    assert [e.kind for e in last.events] == ["driver_hold", "driver_resume"]
    assert last.commands == len(sent)
    # Without expiry the last command stays on.
    never = _run(
        DriverRules(command_expire_s=None),
        [(k, ([command] if k in sent else [], qs[k], vs[k], ZERO)) for k in qs],
    )
    assert np.allclose(never[451].torque, command) and never[-1].holds == 0


def test_a_message_without_torques_is_no_torque_command():
    steps = [(0, ([], Q0, ZERO, ZERO)), (300, ([None], Q0, ZERO, ZERO))]
    states = _run(DriverRules(), [*steps, (301, ([], Q0 + 0.01, ZERO, ZERO))])
    assert states[-1].commands == 1 and states[-1].torque_command is None
    assert np.allclose(states[-1].torque, -np.asarray(HOLD_KP) * 0.01)


def test_a_cycle_takes_the_latest_of_the_messages_that_arrived():
    first, latest = np.full(7, 1.0), np.full(7, 2.0)
    states = _run(
        DriverRules(), [(0, ([], Q0, ZERO, ZERO)), (300, ([first, latest], Q0, ZERO, ZERO))]
    )
    assert states[-1].commands == 1 and states[-1].commands_superseded == 1
    assert np.allclose(states[-1].torque, latest)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_external_torque_over_its_limit_is_an_unsafe_state(sign):
    rules = DriverRules()
    below = sign * np.array([59.9, 59.9, 59.9, 29.9, 11.9, 11.9, 5.9])
    over = below.copy()
    over[5] = sign * 12.05
    states = _run(rules, [(0, ([], Q0, ZERO, below)), (1, ([], Q0, ZERO, over))])
    assert states[0].serving
    stop = states[1].stop
    assert stop.kind == "driver_unsafe_state" and stop.get("joint") == 6
    assert stop.get("torque_nm") == pytest.approx(sign * 12.05) and stop.get("limit_nm") == 12.0
    # Stopped: no more statuses, commands ignored, the arm held where it stopped.
    after = _run(rules, [(2, ([ZERO], Q0 + 0.01, ZERO, ZERO))], state=states[1])[0]
    assert after.statuses == 2 and after.commands == 0 and not after.serving
    assert np.allclose(after.torque, -np.asarray(HOLD_KP) * 0.01)
    off = _run(DriverRules(ext_trq_limit_nm=None), [(0, ([], Q0, ZERO, 10 * over))])
    assert off[0].serving


def test_a_joint_within_one_degree_of_its_limit_stops():
    rules = DriverRules()
    near, at = Q0.copy(), Q0.copy()
    near[6] = -np.radians(173.99)
    at[6] = -np.radians(174.01)
    states = _run(rules, [(0, ([], near, ZERO, ZERO)), (1, ([], at, ZERO, ZERO))])
    assert states[0].serving and states[1].stop.kind == "driver_joint_limit"
    assert states[1].stop.get("joint") == 7
    assert states[1].stop.get("position_deg") == pytest.approx(-174.01)
    assert _run(DriverRules(joint_limit_margin_deg=None), [(0, ([], at, ZERO, ZERO))])[0].serving


def test_the_rules_are_torque_only_modes():
    scenario = load_scenario()
    scenario.robot.driver.control_mode = "position_and_torque"
    with pytest.raises(RsvError, match="torque_only"):
        build_robot_sim(
            scenario, lcm=get_lcm("memq://rules_mode"), image_rate_hz=0, driver_rules=DriverRules()
        )


# --- robot-sim with fake clients -----------------------------------------------------------------


class _Client:
    """A fake controller on the in-memory bus: reads every status, sends what it is told."""

    def __init__(self, lcm):
        self.lcm = lcm
        self.statuses: list = []
        self.sent: list[float] = []  # robot-sim times of the sends (s)
        lcm.Subscribe(
            STATUS_CHANNEL, lambda data: self.statuses.append(lcmt_iiwa_status.decode(data))
        )

    def send(self, t, torque, utime=None):
        msg = lcmt_iiwa_command()
        msg.utime = self.statuses[-1].utime if utime is None else utime
        msg.num_joints = 0
        msg.num_torques = 7
        msg.joint_torque = list(np.asarray(torque, dtype=float))
        self.lcm.Publish(COMMAND_CHANNEL, msg.encode())
        self.sent.append(t)

    def q(self):
        return np.array(self.statuses[-1].joint_position_measured)


def _robot_sim(url, rules=None, scenario=None):
    rules = DriverRules() if rules is None else rules
    lcm = get_lcm(url)
    client = _Client(lcm)
    rs = build_robot_sim(
        load_scenario() if scenario is None else scenario,
        lcm=lcm,
        image_rate_hz=0,
        driver_rules=rules,
    )
    sim = Simulator(rs.diagram)
    place_arm(rs, sim.get_mutable_context())
    sim.Initialize()
    return rs, sim, client


def _lockstep(sim, client, t_end, policy):
    """Advance robot-sim 1 ms at a time; after each step the client reads the bus and
    ``policy(t, client)`` may send (it arrives in robot-sim's next cycle)."""
    k = round(sim.get_context().get_time() / DT)
    while k * DT < t_end - 1e-9:
        k += 1
        sim.AdvanceTo(k * DT)
        client.lcm.HandleSubscriptions(0)
        policy(k, client)


def _every_5_ms_from(k0, torque=ZERO):
    def policy(k, client):
        if k >= k0 and k % 5 == 0:
            client.send(k * DT, torque)

    return policy


def test_1_ms_status_period_gives_1000_statuses_a_second_and_a_1_ms_plant():
    rs, sim, client = _robot_sim("memq://rules_period")
    assert station_plant(rs.station).time_step() == pytest.approx(0.001)
    _lockstep(sim, client, 1.3, lambda k, c: None)
    utimes = np.array([s.utime for s in client.statuses])
    # (IiwaStatusSender truncates the time to whole microseconds: 1.024999... s is 1024999.)
    assert np.count_nonzero((utimes >= 199_500) & (utimes < 1_199_500)) == 1000
    assert np.all(np.abs(np.diff(utimes) - 1000) <= 1)
    # Drake's simulated driver alone: the 5 ms of kIiwaLcmStatusPeriod.
    lcm = get_lcm("memq://rules_period_plain")
    plain = _Client(lcm)
    rs5 = build_robot_sim(load_scenario(), lcm=lcm, image_rate_hz=0)
    sim5 = Simulator(rs5.diagram)
    place_arm(rs5, sim5.get_mutable_context())
    sim5.Initialize()
    _lockstep(sim5, plain, 1.3, lambda k, c: None)
    utimes5 = np.array([s.utime for s in plain.statuses])
    assert np.count_nonzero((utimes5 >= 199_500) & (utimes5 < 1_199_500)) == 200
    # 5 ms with the rules: the driver's default --time_step.
    rs_5, sim_5, c5 = _robot_sim("memq://rules_period_5", DriverRules(status_period_s=0.005))
    _lockstep(sim_5, c5, 1.3, lambda k, c: None)
    assert np.all(np.abs(np.diff([s.utime for s in c5.statuses]) - 5000) <= 1)
    assert station_plant(rs_5.station).time_step() == pytest.approx(0.005)


def test_a_well_behaved_client_fires_no_rule():
    rs, sim, client = _robot_sim("memq://rules_good")
    _lockstep(sim, client, 1.0, _every_5_ms_from(300))
    report = driver_summary(rs, sim.get_context())
    assert report["stop"] is None and report["serving"]
    assert report["expiry_holds"]["count"] == 0 and report["expiry_holds"]["holds"] == []
    # 300, 305, ..., 995 ms (the send at 1000 ms arrives after the run)
    assert report["commands"] == len(client.sent) - 1 == 140
    # Each send arrives in robot-sim's next cycle.
    assert report["t_first_command_s"] == pytest.approx(client.sent[0] + DT)
    assert report["t_first_status_s"] == 0.0 and client.statuses[0].utime == 0
    # Fresh is an arrival, whatever the utime: the same stale message every 5 ms keeps it fresh.
    rs2, sim2, client2 = _robot_sim("memq://rules_same_utime")

    def same_utime(k, c):
        if k >= 300 and k % 5 == 0:
            c.send(k * DT, ZERO, utime=123)

    _lockstep(sim2, client2, 1.0, same_utime)
    assert driver_summary(rs2, sim2.get_context())["expiry_holds"]["count"] == 0


def test_a_first_command_at_once_aborts_and_the_status_stops():
    rs, sim, client = _robot_sim("memq://rules_abort")

    def at_once(k, c):
        if len(c.sent) < 3:
            c.send(k * DT, ZERO)

    _lockstep(sim, client, 0.3, at_once)
    stop = driver_summary(rs, sim.get_context())["stop"]
    assert stop["kind"] == "driver_abort" and stop["reason"] == GUARD_ABORT_REASON
    # The first send after the status of 1 ms arrives in the cycle of 2 ms.
    assert stop["t_s"] == pytest.approx(client.sent[0] + DT)
    assert stop["since_first_status_s"] == pytest.approx(0.002)
    # The last status the client got is the abort cycle's, then silence.
    assert abs(client.statuses[-1].utime - stop["t_s"] * 1e6) <= 1
    assert len(client.statuses) == 3


def _swing_client(gap_ms, speed=0.1):
    """A client's policy: from 300 ms, every 5 ms, a joint PD (200 N m/rad, 20 N m s/rad) that
    swings joint 1 at ``speed`` rad/s from where it started; no sends inside ``gap_ms``."""
    law = {}

    def policy(k, c):
        if "q0" not in law:
            law["q0"] = c.q()
        if k >= 300 and k % 5 == 0 and not gap_ms[0] < k < gap_ms[1]:
            status = c.statuses[-1]
            q_des = law["q0"].copy()
            q_des[0] += speed * (k * DT - 0.3)
            v = np.array(status.joint_velocity_estimated)
            c.send(k * DT, 200.0 * (q_des - c.q()) - 20.0 * v)

    return policy


def _by_ms(client, field="joint_position_measured"):
    return {round(s.utime / 1000): np.array(getattr(s, field)) for s in client.statuses}


def test_a_gap_in_the_commands_holds_the_arm_then_releases():
    gap = (600, 900)  # ms: no sends in between
    rs, sim, client = _robot_sim("memq://rules_gap")
    _lockstep(sim, client, 1.1, _swing_client(gap))
    report = driver_summary(rs, sim.get_context())
    holds = report["expiry_holds"]
    assert report["stop"] is None and holds["count"] == 1 and not holds["holding_now"]
    # The last send before the gap (600 ms) arrives at 601 ms; 51 ms later the hold engages; the
    # first send after it (900 ms) arrives at 901 ms and releases.
    (hold,) = holds["holds"]
    assert hold["t_s"] == pytest.approx(0.652) and hold["duration_s"] == pytest.approx(0.249)
    assert holds["total_s"] == pytest.approx(0.249) and holds["longest_s"] == pytest.approx(0.249)
    q, v = _by_ms(client), _by_ms(client, "joint_velocity_estimated")
    q_hold = q[652]  # the status of the engaging cycle shows the position it holds
    error = np.array([np.abs(q[k] - q_hold).max() for k in range(652, 901)])
    # The swing (0.1 rad/s) stops under Kp 1000, Kd 50 as a damped joint 1 would: the peak of
    # v0 / wd exp(-zeta wn t) sin(wd t) with the joint's inertia M[0, 0] at q_hold.
    plant = make_controller_plant()
    pc = plant.CreateDefaultContext()
    plant.SetPositions(pc, q_hold)
    inertia = plant.CalcMassMatrix(pc)[0, 0]
    wn = np.sqrt(HOLD_KP[0] / inertia)
    zeta = HOLD_KD[0] / (2 * np.sqrt(HOLD_KP[0] * inertia))
    wd = wn * np.sqrt(1 - zeta**2)
    t_peak = np.arctan2(np.sqrt(1 - zeta**2), zeta) / wd
    peak = v[652][0] / wd * np.exp(-zeta * wn * t_peak) * np.sin(wd * t_peak)
    assert error.max() == pytest.approx(peak, rel=0.1)
    assert np.argmax(error) * DT == pytest.approx(t_peak, abs=0.01)
    assert error[-1] < 1.5e-3  # rad: back at the hold position by the end of the gap
    # Released: the swing goes on after the gap.
    assert q[1100][0] - q[900][0] > 0.01

    # Without the rule the last command (the PD torque of 600 ms) stays on through the gap.
    rs_n, sim_n, client_n = _robot_sim("memq://rules_gap_none", DriverRules(command_expire_s=None))
    _lockstep(sim_n, client_n, 1.1, _swing_client(gap))
    assert driver_summary(rs_n, sim_n.get_context())["expiry_holds"]["count"] == 0
    q_n = _by_ms(client_n)
    assert np.abs(q_n[900] - q_n[652]).max() > 10 * error[-1]


def _push_client():
    """A client's policy: from 300 ms, every 5 ms, a force along the probe axis into the skin
    ramped 0 to 200 N in 1 s (J^T F) on a joint PD (300 N m/rad, 30 N m s/rad) to where it
    started, which keeps the probe from sliding off the neck."""
    plant = make_controller_plant()
    pc = plant.CreateDefaultContext()
    face = probe_face_frame(plant)
    law = {}

    def policy(k, c):
        if "q0" not in law:
            law["q0"] = c.q()
        if k >= 300 and k % 5 == 0:
            q, v = c.q(), np.array(c.statuses[-1].joint_velocity_estimated)
            plant.SetPositions(pc, q)
            J = plant.CalcJacobianSpatialVelocity(
                pc,
                JacobianWrtVariable.kQDot,
                face,
                [0, 0, 0],
                plant.world_frame(),
                plant.world_frame(),
            )
            axis = face.CalcPoseInWorld(pc).rotation().matrix()[:, 2]
            force = 200.0 * min(1.0, k * DT - 0.3) * axis
            c.send(k * DT, 300.0 * (law["q0"] - q) - 30.0 * v + J[3:].T @ force)

    return policy


def test_pushing_the_probe_into_the_neck_past_the_torque_limits_is_an_unsafe_state():
    rs, sim, client = _robot_sim("memq://rules_push")
    _lockstep(sim, client, 1.5, _push_client())
    stop = driver_summary(rs, sim.get_context())["stop"]
    assert stop is not None and stop["kind"] == "driver_unsafe_state"
    assert stop["reason"] == "Robot0 is in an unsafe state."
    limits = DriverRules().external_torque_limits()
    tau = np.array([s.joint_torque_external for s in client.statuses])
    over = np.abs(tau) > limits
    # The last status (that of the stopping cycle) is the first over a limit, none after it.
    first = int(np.flatnonzero(over.any(axis=1))[0])
    assert first == len(client.statuses) - 1
    assert abs(client.statuses[first].utime - stop["t_s"] * 1e6) <= 1
    j = int(np.flatnonzero(over[first])[0])
    assert stop["joint"] == j + 1 and stop["torque_nm"] == pytest.approx(tau[first, j])
    assert stop["limit_nm"] == limits[j] < abs(stop["torque_nm"])
    # A steady push that crossed the limit, not an impact.
    assert abs(tau[first, j]) < 1.1 * limits[j] and 0.3 < stop["t_s"] < 1.3

    # Without the limits the same push goes on past them, and robot-sim keeps serving.
    rules = DriverRules(ext_trq_limit_nm=None)
    rs_n, sim_n, client_n = _robot_sim("memq://rules_push_none", rules)
    _lockstep(sim_n, client_n, 1.5, _push_client())
    assert driver_summary(rs_n, sim_n.get_context())["stop"] is None
    tau_n = np.array([s.joint_torque_external for s in client_n.statuses])
    assert len(client_n.statuses) == 1501 and (np.abs(tau_n) > limits).any()


def test_spinning_the_probe_to_joint_7s_limit_stops_1_degree_before_it():
    rs, sim, client = _robot_sim("memq://rules_joint_limit")
    law = {}

    def spin(k, c):  # a joint PD holding the arm while it turns joint 7 towards 3.1 rad
        if "q0" not in law:
            law["q0"] = c.q()
        if k >= 300 and k % 5 == 0:
            q_des = law["q0"].copy()
            q_des[6] = 3.1
            kp = np.array([300, 300, 300, 300, 100, 100, 5.0])
            kd = np.array([30, 30, 30, 30, 10, 10, 1.0])
            c.send(
                k * DT,
                kp * (q_des - c.q()) - kd * np.array(c.statuses[-1].joint_velocity_estimated),
            )

    _lockstep(sim, client, 2.0, spin)
    stop = driver_summary(rs, sim.get_context())["stop"]
    assert stop is not None and stop["kind"] == "driver_joint_limit" and stop["joint"] == 7
    q7 = np.degrees([s.joint_position_measured[6] for s in client.statuses])
    # The last status is the first at 174 deg or beyond (175 less 1), none after it.
    beyond = np.flatnonzero(np.abs(q7) >= 174.0)
    assert beyond.size and beyond[0] == len(q7) - 1 and q7[0] < 20.0
    assert stop["position_deg"] == pytest.approx(q7[-1]) and stop["limit_deg"] == 175.0
    assert abs(client.statuses[-1].utime - stop["t_s"] * 1e6) <= 1


def test_robot_sim_command_line_reports_an_abort_in_one_line_and_exits_1(tmp_path, capsys):
    url = "memq://rules_cli"
    lcm = get_lcm(url)
    sent = []

    def answer_at_once(data):  # a client that commands on the first status it sees
        if not sent:
            msg = lcmt_iiwa_command()
            msg.num_torques = 7
            msg.joint_torque = [0.0] * 7
            lcm.Publish(COMMAND_CHANNEL, msg.encode())
            sent.append(lcmt_iiwa_status.decode(data).utime)

    lcm.Subscribe(STATUS_CHANNEL, answer_at_once)
    out = tmp_path / "rs.json"
    args = ["robot-sim", "--driver-rules", "--lcm-url", url, "--image-rate", "0"]
    assert main([*args, "--duration", "2", "--realtime-rate", "20", "--json", str(out)]) == 1
    err = capsys.readouterr().err
    last = err.strip().splitlines()[-1]
    assert last.startswith("rsv robot-sim: the driver stopped at t = ")
    assert GUARD_ABORT_REASON in last and "Traceback" not in err
    assert "driver: First command received within guard time" in err  # the line as it fired
    assert "driver rules: status every 1 ms (the plant steps 1 ms)" in err
    summary = json.loads(out.read_text())
    assert summary["driver"]["stop"]["kind"] == "driver_abort"
    assert summary["status_period_s"] == summary["plant_time_step_s"] == 0.001
    assert summary["sim_time_s"] < 0.5 and sent == [0]


def test_robot_sim_command_line_reports_an_expiry_hold_as_it_fires(tmp_path, capsys):
    url = "memq://rules_cli_hold"
    lcm = get_lcm(url)

    def command_with_a_gap(data):  # every 5th status from 300 ms, none from 500 to 700 ms
        utime = lcmt_iiwa_status.decode(data).utime
        ms = round(utime / 1000)
        if ms >= 300 and ms % 5 == 0 and not 500 < ms < 700:
            msg = lcmt_iiwa_command()
            msg.utime = utime
            msg.num_torques = 7
            msg.joint_torque = [0.0] * 7
            lcm.Publish(COMMAND_CHANNEL, msg.encode())

    lcm.Subscribe(STATUS_CHANNEL, command_with_a_gap)
    out = tmp_path / "rs.json"
    args = ["robot-sim", "--driver-rules", "--lcm-url", url, "--image-rate", "0"]
    assert main([*args, "--duration", "1", "--realtime-rate", "20", "--json", str(out)]) == 0
    captured = capsys.readouterr()
    holds = json.loads(out.read_text())["driver"]["expiry_holds"]
    assert holds["count"] == 1 and not holds["holding_now"]
    (hold,) = holds["holds"]
    # The send on the status of 500 ms arrives in a cycle a ms or two later, and the hold engages
    # 51 ms after it; the send on the status of 700 ms arrives as much later and releases it.
    assert 0.552 <= hold["t_s"] <= 0.553 and hold["duration_s"] == pytest.approx(0.149)
    lines = [line for line in captured.err.splitlines() if "driver:" in line]
    assert len(lines) == 2
    assert "command expired" in lines[0] and "engaging the holding controller" in lines[0]
    assert f"(held {hold['duration_s'] * 1e3:.0f} ms)" in lines[1]
    assert "1 expiry holds" in captured.out


def test_rule_flags_make_the_driver_rules():
    from rsv_drake.apps.hardware_cli import driver_rules_from_args
    from rsv_drake.cli import build_parser

    def rules(*flags):
        return driver_rules_from_args(build_parser().parse_args(["robot-sim", *flags]))

    assert rules() is None
    assert rules("--driver-rules") == DriverRules()
    got = rules(
        "--driver-rules",
        "--status-period",
        "0.005",
        "--start-command-guard",
        "0",
        "--no-command-expire",
        "--torque-only-kp-scale",
        "0.5",
        "--joint-ext-trq-limit",
        "100,100,53.7,30,30,28.5,10",
        "--no-joint-limits",
    )
    assert got == DriverRules(
        status_period_s=0.005,
        start_command_guard_s=0.0,
        command_expire_s=None,
        torque_only_kp_scale=0.5,
        joint_ext_trq_limit_nm=(100, 100, 53.7, 30, 30, 28.5, 10),
        joint_limit_margin_deg=None,
    )
    assert rules("--driver-rules", "--no-torque-limits").external_torque_limits() is None
    assert rules("--driver-rules", "--ext-trq-limit", "30").external_torque_limits()[6] == 3.0


def test_rule_flags_need_driver_rules_and_good_values(capsys):
    base = ["robot-sim", "--lcm-url", "memq://rules_flags", "--duration", "0.01"]
    assert main([*base, "--command-expire", "0.1"]) == 2
    assert "--command-expire changes a driver rule" in capsys.readouterr().err
    assert main([*base, "--start-command-guard", "0"]) == 2
    assert "--start-command-guard" in capsys.readouterr().err
    assert main([*base, "--driver-rules", "--joint-ext-trq-limit", "1,2,3"]) == 2
    assert "7 comma-separated" in capsys.readouterr().err
    assert main([*base, "--driver-rules", "--status-period", "0"]) == 2
    assert "status period" in capsys.readouterr().err
    assert main([*base, "--driver-rules", "--no-torque-limits", "--ext-trq-limit", "50"]) == 2
    assert "contradicts" in capsys.readouterr().err


def test_the_hardware_contact_loop_keeps_the_drivers_rules_in_lockstep():
    # The driver's own defaults (1 ms status, 0.25 s start guard, 50 ms expiry, torque limits):
    # our client waits out the guard, then commands every 5 ms, and no rule fires.
    out = run_contact_lockstep(
        "memq://rules_contact_lockstep",
        t_end_s=0.6,
        settle_s=0.1,
        image_rate_hz=0,
        driver_rules=DriverRules(),
    )
    driver, client = out["driver"], out["status_loop"]
    assert driver["stop"] is None and driver["expiry_holds"]["count"] == 0
    # robot-sim runs one period ahead: cycles 0 to 605 ms
    assert driver["rules"]["status_period_s"] == 0.001 and driver["statuses"] == 606
    assert driver["first_command_after_first_status_s"] >= 0.25
    # Every command the client published reached the driver, but the last (robot-sim runs one
    # period ahead and had finished); the client's 5 ms periods from its first at 0.3 s.
    assert client["commands"] - 1 <= driver["commands"] <= client["commands"]
    assert client["commands"] == round((0.6 - 0.3) / 0.005) + 1
