"""One B-mode frame through the real contact: the closed loop settles the probe, then images.

:func:`run_contact_imaging` builds the contact loop of
:func:`rsv_drake.apps.contact_loop.AddContactLoop` over a scenario with the simulated scanner on,
places the probe over the scenario's lobe, lets the
force ramp to its setpoint and settle for ``settle_s``, optionally tilts about the probe x (as
``rsv simulate --tilt-deg``), holds for ``hold_s`` and returns the station's last frame and what
made it. Behind ``rsv image --contact`` and the station imaging tests.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from pydrake.math import RigidTransform
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator

from rsv_drake.errors import RsvError
from rsv_drake.scenario import Scenario, SimUltrasound


@dataclass
class ContactImagingRun:
    """The station's last frame at the end of a contact run, and its inputs."""

    image: np.ndarray  # us.image, (rows, cols) uint8
    label_truth: np.ndarray  # us.label_truth, (rows, cols) uint8
    coupling: np.ndarray  # us.coupling, (n_elements,)
    image_time_s: float  # us.image_time
    X_WP: RigidTransform  # true probe pose at the end
    X_NP: np.ndarray  # (4, 4) the same in the phantom frame
    contact_results: object  # the plant's ContactResults at the end (a copy)
    force_n: float  # true contact force along -P z at the end
    sim_time_s: float
    wall_s: float
    cpu_s: float
    synthesizer: object  # the station's UltrasoundImageSynthesizer (for re-imaging)


def run_contact_imaging(
    scenario: Scenario,
    *,
    settle_s: float = 1.5,
    tilt_deg: float = 0.0,
    tilt_rate_deg_s: float = 10.0,
    hold_s: float = 0.5,
) -> ContactImagingRun:
    """Settle the probe over the scenario's lobe, tilt, hold, and return the last frame.

    Args:
        scenario: its ``ultrasound`` may be null, then a default :class:`SimUltrasound` is used
            (the scenario itself is not modified).
        settle_s: time from placement to the start of the tilt (s); must exceed the force ramp.
        tilt_deg: tilt about the probe x after settling (deg).
        tilt_rate_deg_s: tilt rate (deg/s).
        hold_s: time the final pose is held (s).
    """
    import copy

    from pydrake.systems.framework import DiagramBuilder

    from rsv_drake.apps.contact_experiment import SPEED_RAMP_S, motion_schedule
    from rsv_drake.apps.contact_loop import AddContactLoop

    if settle_s <= scenario.controller.force_ramp_s or hold_s < 0:
        raise RsvError("settle time must exceed the force ramp time and hold time be >= 0")
    if scenario.ultrasound is None:
        scenario = copy.deepcopy(scenario)
        scenario.ultrasound = SimUltrasound()
    X_WP0 = scenario.skin_target_pose()
    times, poses, t_motion = motion_schedule(
        X_WP0, settle_s=settle_s, tilt_deg=tilt_deg, tilt_rate_deg_s=tilt_rate_deg_s
    )
    builder = DiagramBuilder()
    loop = AddContactLoop(
        builder, scenario, pose_times=times, pose_knots=poses, pose_ramp_s=SPEED_RAMP_S
    )
    diagram = builder.Build()
    simulator = Simulator(diagram)
    ApplySimulatorConfig(scenario.simulator_config, simulator)
    context = simulator.get_mutable_context()
    loop.place_arm(context)
    simulator.Initialize()
    t_end = t_motion + hold_s
    wall0, cpu0 = time.perf_counter(), time.process_time()
    simulator.AdvanceTo(t_end)
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0

    station = loop.station
    sctx = station.GetMyContextFromRoot(context)
    synth = station.GetSubsystemByName("ultrasound")
    X_WP = station.GetOutputPort("probe.pose_true").Eval(sctx)
    X_WN = scenario.X_WN()
    return ContactImagingRun(
        image=np.array(station.GetOutputPort("us.image").Eval(sctx)),
        label_truth=np.array(station.GetOutputPort("us.label_truth").Eval(sctx)),
        coupling=np.array(station.GetOutputPort("us.coupling").Eval(sctx)),
        image_time_s=float(station.GetOutputPort("us.image_time").Eval(sctx)[0]),
        X_WP=X_WP,
        X_NP=(X_WN.inverse() @ X_WP).GetAsMatrix4(),
        contact_results=copy.copy(station.GetOutputPort("contact_results").Eval(sctx)),
        force_n=float(
            loop.metrics.GetOutputPort("force").Eval(loop.metrics.GetMyContextFromRoot(context))[0]
        ),
        sim_time_s=t_end,
        wall_s=wall,
        cpu_s=cpu,
        synthesizer=synth,
    )
