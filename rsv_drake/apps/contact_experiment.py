"""Contact experiment behind ``rsv simulate``: place, settle, optionally tilt or slide, measure.

The probe is placed over the scenario's lobe (face centre on the undeformed skin, probe z along
the inward skin normal), the force setpoint ramps up and the contact settles for ``settle_s``.
Then the desired pose optionally tilts about the probe x (at ``tilt_rate_deg_s``) or slides along
the probe x, the neck axis (at ``slide_speed_m_s``), and is held for ``hold_s``. Force statistics
cover everything after the settling time; the maximum covers the whole run, first contact
included; the contact area and face fraction are those at the end.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import VectorLogSink

from rsv_drake.apps.contact_loop import AddContactLoop
from rsv_drake.errors import RsvError
from rsv_drake.progress import ProgressLine
from rsv_drake.robot.contact_analysis import (
    ContactPatch,
    face_pressure_profile,
    patch_from_contact_results,
)
from rsv_drake.robot.models import probe_face_geometry_id
from rsv_drake.scenario import Scenario
from rsv_drake.station import station_plant

SPEED_RAMP_S = 0.5  # speed ramps at the ends of each motion (the cruise speed is the nominal)


@dataclass
class ContactRun:
    """Time series and summary of one contact experiment."""

    summary: dict  # the JSON report (see module docstring)
    t_force: np.ndarray  # (n,) s
    force_true: np.ndarray  # (n,) N, ground truth along -P z
    force_measured: np.ndarray  # (n,) N, the estimator's (from torque_external)
    t_face: np.ndarray  # (m,) s
    face: np.ndarray  # (5, m) area m^2, fraction, face force N, centroid x, y in P (m)
    profile_pa: np.ndarray  # (128,) face pressure per element along P's y at the end (Pa)
    patch: ContactPatch | None = None  # the hydroelastic contact surface at the end (in W)
    X_WP_end: RigidTransform | None = None  # the true probe pose at the end


def motion_schedule(
    X_WP0: RigidTransform,
    *,
    settle_s: float,
    tilt_deg: float = 0.0,
    tilt_rate_deg_s: float = 10.0,
    slide_m: float = 0.0,
    slide_speed_m_s: float = 0.0075,
) -> tuple[list[float], list[RigidTransform], float]:
    """Desired-pose knots: hold X_WP0 until ``settle_s``, then tilt about P's x and/or slide
    along P's x, each at its nominal rate between speed ramps of SPEED_RAMP_S. Returns (times,
    poses, end time of the motion)."""
    times, poses = [0.0, settle_s], [X_WP0, X_WP0]
    t = settle_s
    X = X_WP0
    if tilt_deg != 0.0:
        if tilt_rate_deg_s <= 0:
            raise RsvError("tilt rate must be > 0 deg/s")
        t += abs(tilt_deg) / tilt_rate_deg_s + SPEED_RAMP_S
        X = X @ RigidTransform(RotationMatrix.MakeXRotation(np.radians(tilt_deg)), np.zeros(3))
        times.append(t)
        poses.append(X)
    if slide_m != 0.0:
        if slide_speed_m_s <= 0:
            raise RsvError("slide speed must be > 0 m/s")
        t += abs(slide_m) / slide_speed_m_s + SPEED_RAMP_S
        X = X @ RigidTransform([slide_m, 0.0, 0.0])
        times.append(t)
        poses.append(X)
    return times, poses, t


def run_contact_experiment(
    scenario: Scenario,
    *,
    settle_s: float = 1.5,
    hold_s: float = 2.0,
    tilt_deg: float = 0.0,
    tilt_rate_deg_s: float = 10.0,
    slide_m: float = 0.0,
    slide_speed_m_s: float = 0.0075,
    progress: bool = False,
) -> ContactRun:
    """Run the experiment described in the module docstring and summarize it.

    Args:
        scenario: the scenario (placement, controller, neck, plant step).
        settle_s: time from placement to the start of the motion (s).
        hold_s: time the final pose is held after the motion (s).
        tilt_deg: tilt about the probe x (deg); 0 for none.
        tilt_rate_deg_s: tilt rate (deg/s).
        slide_m: slide along the probe x (m); 0 for none.
        slide_speed_m_s: slide speed (m/s).
        progress: print a progress line on stderr.
    """
    if settle_s <= scenario.controller.force_ramp_s or hold_s < 0:
        raise RsvError("settle time must exceed the force ramp time and hold time be >= 0")
    X_WP0 = scenario.skin_target_pose()
    times, poses, t_motion = motion_schedule(
        X_WP0,
        settle_s=settle_s,
        tilt_deg=tilt_deg,
        tilt_rate_deg_s=tilt_rate_deg_s,
        slide_m=slide_m,
        slide_speed_m_s=slide_speed_m_s,
    )
    t_end = t_motion + hold_s
    builder = DiagramBuilder()
    loop = AddContactLoop(
        builder, scenario, pose_times=times, pose_knots=poses, pose_ramp_s=SPEED_RAMP_S
    )
    if loop.metrics is None:
        raise RsvError("the contact experiment measures the true contact: use robot: !SimIiwa")
    h = scenario.plant_config.time_step
    # Forces at the control period (the force dynamics are tens of ms), the face at 50 Hz.
    period = max(h, scenario.controller.control_period_s)
    log_f = builder.AddSystem(VectorLogSink(1, period))
    log_m = builder.AddSystem(VectorLogSink(1, period))
    log_face = builder.AddSystem(VectorLogSink(5, 0.02))
    builder.Connect(loop.metrics.GetOutputPort("force"), log_f.get_input_port())
    builder.Connect(loop.estimator.GetOutputPort("probe.contact_force"), log_m.get_input_port())
    builder.Connect(loop.metrics.GetOutputPort("face"), log_face.get_input_port())
    diagram = builder.Build()

    simulator = Simulator(diagram)
    ApplySimulatorConfig(scenario.simulator_config, simulator)
    context = simulator.get_mutable_context()
    loop.place_arm(context)
    simulator.Initialize()
    wall0, cpu0 = time.perf_counter(), time.process_time()
    n_chunks = max(1, int(np.ceil(t_end / 0.5)))
    line = ProgressLine(enabled=progress)
    for k in range(1, n_chunks + 1):
        simulator.AdvanceTo(min(t_end, k * t_end / n_chunks))
        line.show(f"simulate: t = {context.get_time():5.2f} / {t_end:.2f} s")
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    line.close()

    station = loop.station
    st_ctx = station.GetMyContextFromRoot(context)
    X_WP_end = station.GetOutputPort("probe.pose_true").Eval(st_ctx)
    # The probe's true motion in the frame of the placement pose P0.
    X_P0P = X_WP0.inverse() @ X_WP_end
    R = X_P0P.rotation().matrix()
    patch = patch_from_contact_results(
        station.GetOutputPort("contact_results").Eval(st_ctx),
        probe_face_geometry_id(station_plant(station)),
    )
    profile = face_pressure_profile(
        patch,
        X_WP_end,
        face_width_m=scenario.probe.face_width_m,
        face_thickness_m=scenario.probe.face_thickness_m,
        n_elements=128,
    )
    lf = log_f.FindLog(context)
    lm = log_m.FindLog(context)
    lface = log_face.FindLog(context)
    t_f, f_true = lf.sample_times(), lf.data()[0]
    f_meas = lm.data()[0]
    window = t_f >= settle_s
    setpoint = scenario.controller.force_setpoint_n
    err = f_true[window] - setpoint
    face = lface.data()
    last = face[:, -1]
    summary = {
        "scenario": {
            "time_step_s": h,
            "probe_model_mass_scale": scenario.probe_model_mass_scale,
            "lobe": scenario.placement.lobe,
        },
        "motion": {
            "settle_s": settle_s,
            "tilt_deg": tilt_deg,
            "slide_mm": slide_m * 1000.0,
            "slide_speed_mm_s": slide_speed_m_s * 1000.0 if slide_m else 0.0,
            "hold_s": hold_s,
            "duration_s": t_end,
        },
        "force_n": {
            "setpoint": setpoint,
            "mean": float(np.mean(f_true[window])),
            "rms_error": float(np.sqrt(np.mean(err**2))),
            "max": float(np.max(f_true)),
            "max_abs_error": float(np.max(np.abs(err))),
            "measured_rms_error": float(np.sqrt(np.mean((f_meas[window] - setpoint) ** 2))),
        },
        "contact": {
            "area_mm2": float(last[0] * 1e6),
            "face_fraction": float(last[1]),
            "face_force_n": float(last[2]),
            "centroid_y_mm": float(last[4] * 1000.0) if np.isfinite(last[4]) else None,
        },
        "probe_motion_true": {
            "travel_x_mm": float(X_P0P.translation()[0] * 1000.0),
            "travel_y_mm": float(X_P0P.translation()[1] * 1000.0),
            "sink_z_mm": float(X_P0P.translation()[2] * 1000.0),  # indentation
            "tilt_x_deg": float(np.degrees(np.arctan2(R[2, 1], R[1, 1]))),
        },
        "real_time_factor": float(t_end / wall),
        # Simulated time over this process's CPU time: robust to other load on the machine.
        "cpu_real_time_factor": float(t_end / cpu),
    }
    summary["contact"]["coupled_elements"] = int(np.count_nonzero(profile > 0))
    return ContactRun(
        summary, t_f, f_true, f_meas, lface.sample_times(), face, profile, patch, X_WP_end
    )
