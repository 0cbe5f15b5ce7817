"""Robot-sim and the hardware-mode contact loop in one process, stepped in lockstep.

:func:`run_contact_lockstep` is ``rsv robot-sim`` and the hardware station's supervised contact
loop (:func:`~rsv_drake.apps.hardware_contact.build_hardware_contact`) on one in-memory LCM queue
(``memq://``: no UDP, no processes, no wall clock): robot-sim advances one control period ahead of
the client, so every status the client reads was published in time; "killing" robot-sim is no
longer advancing it. The result is deterministic: the hardware path for notebooks and tests.
"""

from __future__ import annotations

import copy
import math

import numpy as np
from pydrake.systems.analysis import Simulator

from rsv_drake.apps.hardware_contact import build_hardware_contact, summarize_hardware_contact
from rsv_drake.apps.robot_sim import build_robot_sim, driver_summary, place_arm
from rsv_drake.errors import RsvError
from rsv_drake.hardware.igtl_images import IgtlImages
from rsv_drake.hardware.igtl_publisher import IgtlPublisherConfig
from rsv_drake.hardware.lcm_bus import get_lcm
from rsv_drake.hardware.status_loop import StatusDrivenLoop, status_driven_loop
from rsv_drake.scenario import SimUltrasound, as_hardware, load_scenario

PERIOD_S = 0.005  # the iiwa's status period


def lockstep_scenario(url: str, *, status_timeout_s: float = 0.5, base=None):
    """``base`` (default: the packaged default scenario) on the ``!LcmIiwa`` station, robot and
    frames on ``url`` (:func:`rsv_drake.scenario.as_hardware`; a simulated scanner becomes
    ``!LcmImages`` with its calibration)."""
    if not url.startswith("memq://"):
        raise RsvError(f"lockstep runs on an in-memory LCM queue (memq://NAME), got '{url}'")
    scenario = load_scenario() if base is None else base
    if scenario.ultrasound is None:
        scenario = copy.deepcopy(scenario)
        scenario.ultrasound = SimUltrasound()
    return as_hardware(scenario, lcm_url=url, image_lcm_url=url, status_timeout_s=status_timeout_s)


def start_lockstep(rs, client_diagram, scenario) -> tuple[Simulator, StatusDrivenLoop]:
    """The Simulator of robot-sim (arm placed, its first statuses published) and the client's
    :class:`~rsv_drake.hardware.status_loop.StatusDrivenLoop` (``scenario``: the client's, a
    ``robot: !LcmIiwa`` on ``memq://``), initialized on robot-sim's latest status."""
    sim_rs = Simulator(rs.diagram)
    place_arm(rs, sim_rs.get_mutable_context())
    sim_rs.Initialize()
    sim_rs.AdvanceTo(PERIOD_S)  # the robot's first status is on the queue
    sim_c = Simulator(client_diagram)
    client = status_driven_loop(sim_c, client_diagram.GetSubsystemByName("station"), scenario)
    return sim_rs, client


def advance_lockstep(
    sim_rs: Simulator, client: StatusDrivenLoop, t_end_s: float, robot_stops_at_s: float = np.inf
) -> None:
    """Advance both period by period to ``t_end_s``: robot-sim publishes the status of each
    period, then the client answers it (the client's clock is robot-sim's, one period behind
    from its start); robot-sim is silent (no longer advanced) after ``robot_stops_at_s``."""
    # the period the client last answered: its time is a hair past that status's instant, or
    # a hair before the next one (the work after its command)
    k = math.floor(client.get_context().get_time() / PERIOD_S + 1e-6)
    while k * PERIOD_S < t_end_s - 1e-9:
        k += 1
        t = k * PERIOD_S
        if t <= robot_stops_at_s + 1e-9:
            # a hair past the status instant: k x period in floating point may land just after
            # t + PERIOD_S, and that status must be out before the client answers it
            sim_rs.AdvanceTo(t + PERIOD_S + 1e-7)
        client.advance_to(t)


def run_contact_lockstep(
    url: str = "memq://rsv_lockstep",
    *,
    t_end_s: float,
    robot_stops_at_s: float = np.inf,
    settle_s: float = 1.5,
    image_rate_hz: float = 10.0,
    record_dir=None,
    driver_rules=None,
) -> dict:
    """Run robot-sim and the hardware contact loop period by period until ``t_end_s``.

    Args:
        url: the in-memory LCM queue (one name per run: queues keep their messages).
        t_end_s: simulated time of the run (s).
        robot_stops_at_s: robot-sim stops publishing after this time (s): the safety supervisor
            must notice the stale status.
        settle_s: force statistics start here (s).
        image_rate_hz: robot-sim's frame rate (0: no frames).
        record_dir: the client records there (closed at the end, also on an error).
        driver_rules: robot-sim plays the real driver's rules
            (:class:`~rsv_drake.hardware.driver_rules.DriverRules`).

    Returns:
        :func:`~rsv_drake.apps.hardware_contact.summarize_hardware_contact`'s summary plus
        ``t`` and ``force_n`` (the measured force series, N), ``action_t`` and ``action`` (the
        supervisor's action series), ``frames_received``, ``frames_dropped``, ``image_source``,
        ``setpoint_n`` and ``driver`` (robot-sim's driver-rules report, None without them).
    """
    if not t_end_s > 0:
        raise RsvError(f"t_end_s must be > 0, got {t_end_s}")
    hw = lockstep_scenario(url)
    lcm = get_lcm(url)
    rs = build_robot_sim(hw, lcm=lcm, image_rate_hz=image_rate_hz, driver_rules=driver_rules)
    hc = build_hardware_contact(hw, record_dir=record_dir)
    try:
        sim_rs, sim_c = start_lockstep(rs, hc.diagram, hw)
        advance_lockstep(sim_rs, sim_c, t_end_s, robot_stops_at_s)
    finally:
        if hc.writer is not None:
            hc.writer.close()
    ctx = sim_c.get_context()
    setpoint = hw.controller.force_setpoint_n
    out = summarize_hardware_contact(
        hc, ctx, settle_s=settle_s, setpoint_n=setpoint, until_s=robot_stops_at_s
    )
    force = hc.logs["probe.contact_force"].FindLog(ctx)
    out["t"], out["force_n"] = force.sample_times(), force.data()[0]
    log = hc.logs["safety.action"].FindLog(ctx)
    out["action_t"], out["action"] = log.sample_times(), log.data()[0]
    station = hc.loop.station
    st_ctx = station.GetMyContextFromRoot(ctx)
    out["frames_received"] = int(station.GetOutputPort("us.frames_received").Eval(st_ctx)[0])
    out["frames_dropped"] = int(station.GetOutputPort("us.dropped_frames").Eval(st_ctx)[0])
    out["image_source"] = rs.image_source
    out["status_loop"] = sim_c.summary()
    out["setpoint_n"] = setpoint
    out["driver"] = driver_summary(rs, sim_rs.get_context())
    return out


def run_scan_lockstep(
    scenario,
    *,
    robot_stops_at_s: float = np.inf,
    image_rate_hz: float = 30.0,
    driver_rules=None,
):
    """A hardware scan (``scenario``: ``robot: !LcmIiwa`` on a ``memq://`` queue) against
    robot-sim in one process, period by period: what ``rsv scan --hardware`` computes, without
    processes, UDP or a wall clock. Robot-sim simulates the scenario's own simulated twin
    (:func:`rsv_drake.scenario.as_simulation`: the true probe geometry, whatever calibration
    the client's image source claims) and starts at the scan's first placement.

    With ``ultrasound: !IgtlImages`` robot-sim serves its frames over OpenIGTLink on that
    source's host and port (:func:`robot_sim_igtl`), as ``rsv robot-sim --igtl`` does. With
    ``driver_rules`` robot-sim plays the real driver's rules
    (:class:`~rsv_drake.hardware.driver_rules.DriverRules`).

    Returns:
        The :class:`~rsv_drake.apps.scan.run.ScanResult`; with ``driver_rules`` its ``link`` has
        robot-sim's driver report as ``robot_driver``.
    """
    import time

    from rsv_drake.apps.scan.diagram import build_scan
    from rsv_drake.apps.scan.run import collect, scan_finished

    if not (scenario.hardware and scenario.robot.lcm_url.startswith("memq://")):
        raise RsvError("a lockstep scan runs robot: !LcmIiwa on an in-memory queue (memq://)")
    wall0 = time.monotonic()
    rs = build_robot_sim(
        scenario,
        lcm=get_lcm(scenario.robot.lcm_url),
        image_lcm=get_lcm(getattr(scenario.ultrasound, "lcm_url", scenario.robot.lcm_url)),
        image_rate_hz=image_rate_hz,
        X_WP_init=scenario.initial_placements()[0],
        igtl=robot_sim_igtl(scenario.ultrasound),
        driver_rules=driver_rules,
    )
    scan = build_scan(scenario)
    try:
        sim_rs, sim_c = start_lockstep(rs, scan.diagram, scenario)
        t_abort = None
        plan = scenario.scan
        while sim_c.get_context().get_time() < plan.max_sim_time_s:
            t = sim_c.get_context().get_time()
            advance_lockstep(sim_rs, sim_c, t + 0.5, robot_stops_at_s)
            done, t_abort = scan_finished(scan, sim_c.get_context(), t_abort)
            if done:
                break
    finally:
        scan.close()
        rs.close()
    result = collect(scan, sim_c.get_context(), sim_c, wall0, t_abort)
    if driver_rules is not None:
        result.link = {
            **(result.link or {}),
            "robot_driver": driver_summary(rs, sim_rs.get_context()),
        }
    return result


def robot_sim_igtl(ultrasound) -> IgtlPublisherConfig | None:
    """The OpenIGTLink server robot-sim runs for a client's ``!IgtlImages`` source: its host,
    port, device names and time stamps (None for any other source)."""
    if not isinstance(ultrasound, IgtlImages):
        return None
    return IgtlPublisherConfig(
        host=ultrasound.host,
        port=ultrasound.port,
        image_device=ultrasound.image_device,
        transform_device=ultrasound.transform_device,
        time_stamps=ultrasound.time_stamps,
    )
