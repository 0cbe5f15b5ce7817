"""Our supervisor stops a scan well before drake-iiwa-driver's external-torque limits would
(issue 26 item 2): at the supervisor's stop force, pushed back along the probe axis and with a
fifth of it sideways, the joint torques J^T F at every operator placement stay far below the
driver's limits, so the driver's "unsafe state" is never the first stop."""

import numpy as np
import pytest

from rsv_drake.hardware.driver_rules import DriverRules
from rsv_drake.robot.kinematics import probe_pose_and_jacobian
from rsv_drake.robot.models import make_controller_plant, probe_face_frame
from rsv_drake.robot.placement import solve_placement_ik
from rsv_drake.scenario import load_scenario


@pytest.mark.parametrize("phantom", ["cirs074", "goitre", "substernal"])
def test_the_supervisors_stop_force_is_far_below_the_drivers_torque_limits(phantom):
    limits = DriverRules().external_torque_limits()
    worst = 0.0
    for seed in range(3):
        sc = load_scenario(data=f"random_seed: {seed}\nphantom: {phantom}")
        f_stop = sc.safety.force_stop_n
        plant = make_controller_plant(probe=sc.probe, probe_mass_scale=sc.probe_model_mass_scale)
        ctx = plant.CreateDefaultContext()
        P = probe_face_frame(plant)
        q0 = np.asarray(sc.placement.q_nominal, float)
        for X_WP_start in sc.initial_placements():
            q = solve_placement_ik(plant, X_WP_start, q0)
            X_WP, J = probe_pose_and_jacobian(plant, ctx, P, q)
            R = X_WP.rotation().matrix()
            for F_P in ([0, 0, -1.0], [0.2, 0, -1.0], [0, 0.2, -1.0]):
                tau = J[3:].T @ (R @ (f_stop * np.asarray(F_P)))
                worst = max(worst, float(np.max(np.abs(tau) / limits)))
    # measured 0.30 at most over these placements: the driver would need 3x our stop force
    assert worst < 0.5, worst
