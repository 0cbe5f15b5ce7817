"""The impedance and force law of :class:`~rsv_drake.robot.impedance.CartesianImpedanceController`
as one compiled function (numba): the 200 Hz arithmetic without numpy's per-call overhead.

All quantities in SI units; see the controller's module docstring for the law.
"""

from __future__ import annotations

import numpy as np
from numba import njit

# ControllerParams fields packed into impedance_torque's ``gains`` (see gains_of)
GAIN_ORDER = (
    "free_z_stiffness",
    "free_z_damping_ratio",
    "force_kp",
    "force_axis_damping",
    "posture_stiffness",
    "posture_damping",
    "joint_damping",
)


def gains_of(params) -> np.ndarray:
    """The scalar gains of a ControllerParams, packed for :func:`impedance_torque`."""
    return np.array([float(getattr(params, name)) for name in GAIN_ORDER])


@njit(cache=True, nogil=True)
def damping_matrix(Lambda, K, zeta):
    """D = Z^1/2 (L K^1/2 + K^1/2 L) Z^1/2 with L = Lambda^1/2 (6 x 6, symmetric)."""
    w, U = np.linalg.eigh(Lambda)
    L = (U * np.sqrt(np.maximum(w, 0.0))) @ U.T
    k = np.sqrt(K)
    z = np.sqrt(zeta)
    D = np.empty((6, 6))
    for i in range(6):
        for j in range(6):
            D[i, j] = z[i] * (L[i, j] * k[j] + k[i] * L[i, j]) * z[j]
    return D


@njit(cache=True, nogil=True)
def impedance_torque(
    J,
    R,
    M,
    v,
    q,
    q0,
    e_R_W,
    e_p_W,
    V_d,
    A_d,
    use_V_d,
    use_A_d,
    force_on,
    f_d,
    err,
    integral,
    K_nominal,
    zeta_nominal,
    gains,
    tau_max,
):
    """Joint torques (7) of the law for one control period (see the controller docstring).

    ``J`` the (6, n) spatial-velocity Jacobian at P in W, ``R`` R_WP, ``M`` the mass matrix,
    ``e_R_W`` and ``e_p_W`` the rotation (axis-angle) and position errors in W, ``V_d`` and
    ``A_d`` the desired twist and acceleration in W (used when ``use_*``), ``f_d`` the ramped
    force setpoint, ``err`` its error and ``integral`` the force integral (N).
    ``gains`` packs the scalar gains, in ``GAIN_ORDER``'s order.
    """
    free_z_stiffness, free_z_damping_ratio, force_kp, force_axis_damping = gains[:4]
    posture_stiffness, posture_damping, joint_damping = gains[4:7]
    Rt = R.T
    V_W = J @ v
    V_err = np.empty(6)
    V_err[:3] = Rt @ V_W[:3]
    V_err[3:] = Rt @ V_W[3:]
    v_P_z = V_err[5]
    if use_V_d:
        V_err[:3] -= Rt @ V_d[:3]
        v_dP = Rt @ V_d[3:]
        V_err[3] -= v_dP[0]
        V_err[4] -= v_dP[1]
        if not force_on:  # along z the force loop sets the motion, unless z is under impedance
            V_err[5] -= v_dP[2]
    e = np.empty(6)
    e[:3] = Rt @ e_R_W
    e[3:] = Rt @ e_p_W
    # Cartesian inertia at P in P's axes, reflected rotor inertia included (in M).
    J_P = np.empty_like(J)
    J_P[:3] = Rt @ np.ascontiguousarray(J[:3])
    J_P[3:] = Rt @ np.ascontiguousarray(J[3:])
    Lambda_inv = J_P @ np.linalg.solve(M, np.ascontiguousarray(J_P.T))
    Lambda_inv = 0.5 * (Lambda_inv + Lambda_inv.T)
    Lambda = np.linalg.inv(Lambda_inv + 1e-6 * np.eye(6))
    Lambda = 0.5 * (Lambda + Lambda.T)
    K = K_nominal.copy()
    zeta = zeta_nominal.copy()
    if not force_on:
        K[5] = free_z_stiffness
        zeta[5] = free_z_damping_ratio
    W_P = K * e - damping_matrix(Lambda, K, zeta) @ V_err
    if use_A_d:
        A_dP = np.empty(6)
        A_dP[:3] = Rt @ A_d[:3]
        A_dP[3:] = Rt @ A_d[3:]
        if force_on:
            A_dP[5] = 0.0  # along z the force loop sets the motion
        W_P += Lambda @ A_dP
    if force_on:
        # Force axis, dynamically decoupled from the impedance wrench on the other axes.
        W_P[5] = f_d + force_kp * err + integral - force_axis_damping * v_P_z
        W_P[5] -= (Lambda_inv[5, :5] @ W_P[:5]) / Lambda_inv[5, 5]
    W = np.empty(6)
    W[:3] = R @ W_P[:3]
    W[3:] = R @ W_P[3:]
    tau = J.T @ W
    # Posture in the null space of the task (the 7th degree of freedom).
    JJt = J @ J.T + 1e-6 * np.eye(6)
    N = np.eye(J.shape[1]) - J.T @ np.linalg.solve(JJt, J)
    tau += N @ (posture_stiffness * (q0 - q) - posture_damping * v)
    tau -= joint_damping * v
    return np.minimum(np.maximum(tau, -tau_max), tau_max)
