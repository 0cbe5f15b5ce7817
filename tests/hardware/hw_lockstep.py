"""Robot-sim and a hardware-mode client in one process on an in-memory LCM queue, stepped in
lockstep (deterministic, no wall clock): the hardware path without processes or UDP."""

from __future__ import annotations

import numpy as np
from pydrake.systems.analysis import Simulator

from rsv_drake.hardware.contact_run import build_hardware_contact, summarize_hardware_contact
from rsv_drake.hardware.lcm_bus import get_lcm
from rsv_drake.hardware.robot_sim import build_robot_sim, place_arm
from rsv_drake.scenario import load_scenario

PERIOD = 0.005


def hardware_scenario(url: str, **extra):
    text = f"robot: !LcmIiwa {{lcm_url: '{url}', image_lcm_url: '{url}', status_timeout_s: 0.5}}"
    return load_scenario(data=text)


def run_lockstep(
    url: str,
    *,
    t_end: float,
    robot_stops_at: float = np.inf,
    settle_s: float = 1.5,
    image_rate_hz: float = 10.0,
    record_dir=None,
) -> dict:
    """Both diagrams advance period by period; robot-sim stops (is "killed") at robot_stops_at.

    Returns the client's summary (force statistics over [settle_s, robot_stops_at)) with the
    client's time series of the supervisor's action under ``action``.
    """
    hw = hardware_scenario(url)
    lcm = get_lcm(url)
    rs = build_robot_sim(hw, lcm=lcm, image_rate_hz=image_rate_hz)
    hc = build_hardware_contact(hw, record_dir=record_dir)
    sim_rs = Simulator(rs.diagram)
    place_arm(rs, sim_rs.get_mutable_context())
    sim_rs.Initialize()
    sim_rs.AdvanceTo(PERIOD)  # the robot's first status is on the queue
    sim_c = Simulator(hc.diagram)
    sim_c.Initialize()
    k = 0
    try:
        while k * PERIOD < t_end - 1e-9:
            k += 1
            t = k * PERIOD
            if t <= robot_stops_at + 1e-9:
                sim_rs.AdvanceTo(t + PERIOD)
            sim_c.AdvanceTo(t)
    finally:
        if hc.writer is not None:
            hc.writer.close()
    ctx = sim_c.get_context()
    out = summarize_hardware_contact(
        hc,
        ctx,
        settle_s=settle_s,
        setpoint_n=hw.controller.force_setpoint_n,
        until_s=robot_stops_at,
    )
    log = hc.logs["safety.action"].FindLog(ctx)
    out["action_t"], out["action"] = log.sample_times(), log.data()[0]
    station = hc.cd.station
    st_ctx = station.GetMyContextFromRoot(ctx)
    out["frames_received"] = int(station.GetOutputPort("us.frames_received").Eval(st_ctx)[0])
    out["frames_dropped"] = int(station.GetOutputPort("us.dropped_frames").Eval(st_ctx)[0])
    out["image_source"] = rs.image_source
    return out
