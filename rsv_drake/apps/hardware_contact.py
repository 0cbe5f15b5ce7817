"""The contact application on the hardware station: place-and-settle over LCM, supervised.

``run_hardware_contact(scenario)`` builds the same closed loop as ``rsv simulate``
(:func:`rsv_drake.apps.contact_loop.AddContactLoop`) on the ``!LcmIiwa`` station with the
:class:`~rsv_drake.robot.safety_supervisor.SafetySupervisor` in the loop, runs it at real time
against whatever answers on the bus (a real iiwa behind drake-iiwa-driver, or ``rsv robot-sim``),
optionally records frames, poses and safety events into a crash-safe scan directory, and
summarizes the measured force (the estimator's, from ``torque_external``: on hardware there is no
ground truth), torques and joint margins, and every safety event. The run ends at its duration, or
shortly (``stop_grace_s``) after the supervisor latches a STOP.

This is the hardware half of what ``rsv scan --hardware`` runs; the scan adds its guidance in
place of the fixed desired pose.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import ConstantValueSource, ConstantVectorSource, VectorLogSink

from rsv_drake.apps.contact_loop import AddContactLoop, ContactLoop
from rsv_drake.errors import RsvError
from rsv_drake.hardware.status_loop import status_driven_loop
from rsv_drake.progress import ProgressLine
from rsv_drake.recording.recorder import Recorder
from rsv_drake.recording.sweep_log import SweepLogWriter
from rsv_drake.robot.safety_rules import Action, SafetyLimits
from rsv_drake.robot.safety_supervisor import stale_status_latencies
from rsv_drake.scenario import Scenario


def force_statistics(
    t: np.ndarray, f: np.ndarray, *, after_s: float, setpoint: float, until_s: float = np.inf
) -> dict:
    """Mean, rms error and max |error| of a force (N) over [after_s, until_s), and its max
    over the whole run (first contact included)."""
    w = (t >= after_s) & (t < until_s)
    if not np.any(w):
        return {
            "setpoint": setpoint,
            "mean": None,
            "rms_error": None,
            "max_abs_error": None,
            "max": float(np.max(f)) if f.size else None,
        }
    err = f[w] - setpoint
    return {
        "setpoint": setpoint,
        "mean": float(np.mean(f[w])),
        "rms_error": float(np.sqrt(np.mean(err**2))),
        "max_abs_error": float(np.max(np.abs(err))),
        "max": float(np.max(f)),
    }


@dataclass
class HardwareContact:
    """The supervised contact loop with its loggers and (optional) recorder."""

    diagram: Diagram
    loop: ContactLoop
    limits: SafetyLimits
    logs: dict  # port name -> VectorLogSink
    writer: SweepLogWriter | None


def build_hardware_contact(scenario: Scenario, *, record_dir=None) -> HardwareContact:
    """The contact loop on the scenario's station (``!LcmIiwa``: hardware) with the safety
    supervisor, loggers at the control period and, with ``record_dir``, a Recorder."""
    builder = DiagramBuilder()
    loop = AddContactLoop(builder, scenario, safety=True)
    period = scenario.controller.control_period_s
    ports = {
        "probe.contact_force": loop.estimator.GetOutputPort("probe.contact_force"),
        "iiwa.torque": loop.controller.GetOutputPort("iiwa.torque"),
        "iiwa.position_measured": loop.station.GetOutputPort("iiwa.position_measured"),
        "safety.action": loop.safety.supervisor.GetOutputPort("action"),
    }
    logs = {}
    for name, port in ports.items():
        logs[name] = builder.AddSystem(VectorLogSink(port.size(), period))
        builder.Connect(port, logs[name].get_input_port())
    writer = None
    if record_dir is not None:
        writer = SweepLogWriter(record_dir)
        rec = builder.AddSystem(Recorder(writer, record_all_frames=True, pose_period_s=period))
        for name in ("probe.pose", "probe.wrench"):
            builder.Connect(loop.estimator.GetOutputPort(name), rec.GetInputPort(name))
        builder.Connect(
            loop.station.GetOutputPort("iiwa.position_measured"),
            rec.GetInputPort("iiwa.position_measured"),
        )
        builder.Connect(loop.safety.supervisor.GetOutputPort("events"), rec.GetInputPort("events"))
        one = builder.AddSystem(ConstantVectorSource([1.0]))
        lobe = builder.AddSystem(ConstantVectorSource([0.0]))
        builder.Connect(one.get_output_port(), rec.GetInputPort("recording"))
        builder.Connect(lobe.get_output_port(), rec.GetInputPort("lobe"))
        if scenario.ultrasound is not None:
            for name in ("us.image", "us.image_time"):
                builder.Connect(loop.station.GetOutputPort(name), rec.GetInputPort(name))
        else:  # a station without frames: record poses only
            t0 = builder.AddSystem(ConstantVectorSource([-1.0]))
            builder.Connect(t0.get_output_port(), rec.GetInputPort("us.image_time"))
            blank = builder.AddSystem(
                ConstantValueSource(AbstractValue.Make(np.zeros((1, 1), np.uint8)))
            )
            builder.Connect(blank.get_output_port(), rec.GetInputPort("us.image"))
    return HardwareContact(builder.Build(), loop, loop.safety.limits, logs, writer)


def summarize_hardware_contact(
    hc: HardwareContact, context, *, settle_s: float, setpoint_n: float, until_s: float = np.inf
) -> dict:
    """Force statistics (measured), torque and joint margins, safety events and, when the
    robot went silent, the stale-status trip latencies (``context``: root context)."""
    data = {k: v.FindLog(context) for k, v in hc.logs.items()}
    t_f = data["probe.contact_force"].sample_times()
    f = data["probe.contact_force"].data()[0]
    tau = data["iiwa.torque"].data()
    q = data["iiwa.position_measured"].data()
    plant = hc.loop.controller_plant
    tau_lim = plant.GetEffortUpperLimits()
    q_lo, q_hi = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    supervisor = hc.loop.safety.supervisor
    sup_ctx = supervisor.GetMyContextFromRoot(context)
    events = supervisor.events(sup_ctx)
    summary = {
        "duration_s": float(context.get_time()),
        "force_measured_n": force_statistics(
            t_f, f, after_s=settle_s, setpoint=setpoint_n, until_s=until_s
        ),
        "torque_max_fraction_of_limit": float(np.max(np.abs(tau) / tau_lim[:, None])),
        "joint_min_margin_rad": float(np.min(np.minimum(q - q_lo[:, None], q_hi[:, None] - q))),
        "safety_events": [e.to_record() for e in events],
    }
    stale = stale_status_latencies(events, supervisor.last_status_arrival(sup_ctx), hc.limits)
    if stale is not None:  # the robot went silent: how soon after their limits did rules trip?
        summary["stale_status"] = stale
    return summary


def run_hardware_contact(
    scenario: Scenario,
    *,
    settle_s: float = 1.5,
    hold_s: float = 1.0,
    record_dir=None,
    stop_grace_s: float = 0.2,
    progress: bool = False,
) -> dict:
    """Run the supervised contact loop on the hardware station (see the module docstring).

    Args:
        scenario: a ``!LcmIiwa`` scenario.
        settle_s: time after which the force statistics start (s).
        hold_s: time after ``settle_s`` until the end (s).
        record_dir: a new directory for the recording (frames, poses, events), or None.
        stop_grace_s: time the loop keeps running after a latched STOP (s).
        progress: print a progress line on stderr.

    Returns:
        The summary (JSON-ready).
    """
    if not scenario.hardware:
        raise RsvError(
            "run_hardware_contact needs robot: !LcmIiwa (rsv_drake.scenario.as_hardware)"
        )
    if settle_s <= 0 or hold_s < 0:
        raise RsvError("settle time must be > 0 s and hold time >= 0 s")
    t_end = settle_s + hold_s
    hc = build_hardware_contact(scenario, record_dir=record_dir)
    simulator = Simulator(hc.diagram)
    ApplySimulatorConfig(scenario.simulator_config, simulator)
    context = simulator.get_mutable_context()
    wall_wait = time.perf_counter()
    try:
        loop = status_driven_loop(simulator, hc.loop.station, scenario)
    except RsvError:
        if hc.writer is not None:
            hc.writer.close()
        raise
    wait_s = time.perf_counter() - wall_wait
    supervisor = hc.loop.safety.supervisor
    sup_ctx = supervisor.GetMyContextFromRoot(context)
    wall0 = time.perf_counter()
    t_stop = None
    line = ProgressLine(enabled=progress)
    try:
        while context.get_time() < t_end - 1e-9:
            loop.advance_to(min(t_end, context.get_time() + 0.05))
            action = Action(int(supervisor.GetOutputPort("action").Eval(sup_ctx)[0]))
            if t_stop is None and action == Action.STOP:
                t_stop = context.get_time()
            if t_stop is not None and context.get_time() >= t_stop + stop_grace_s:
                break
            if progress:
                est = hc.loop.estimator
                f = est.GetOutputPort("probe.contact_force").Eval(
                    est.GetMyContextFromRoot(context)
                )[0]
                line.show(
                    f"hardware-contact: t = {context.get_time():5.2f} / {t_end:.2f} s  "
                    f"force {f:5.2f} N  safety {action.name}"
                )
    finally:
        if hc.writer is not None:
            hc.writer.close()
    line.close()
    wall = time.perf_counter() - wall0
    summary = {
        "lcm_url": scenario.robot.lcm_url,
        "wall_s": wall,
        "realtime_rate": float(context.get_time() / wall) if wall > 0 else None,
        "status_wait_s": wait_s,
        "status_loop": loop.summary(),
        "stopped_at_s": t_stop,
    }
    summary.update(
        summarize_hardware_contact(
            hc, context, settle_s=settle_s, setpoint_n=scenario.controller.force_setpoint_n
        )
    )
    station = hc.loop.station
    st_ctx = station.GetMyContextFromRoot(context)
    if scenario.ultrasound is not None:
        summary["images"] = {
            "received": int(station.GetOutputPort("us.frames_received").Eval(st_ctx)[0]),
            "dropped": int(station.GetOutputPort("us.dropped_frames").Eval(st_ctx)[0]),
        }
    if hc.writer is not None:
        summary["recording"] = {
            "directory": str(record_dir),
            "frames_written": hc.writer.frames_written,
        }
    return summary
