"""The compiled impedance law against the law written out in numpy, term by term."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rsv_drake.robot.impedance_law import damping_matrix, impedance_torque


def _reference(J, R, M, v, q, q0, e_R_W, e_p_W, V_d, A_d, force_on, f_d, err, integral, g):
    V_W = J @ v
    w_P, v_P = R.T @ V_W[:3], R.T @ V_W[3:]
    e_R, e_p = R.T @ e_R_W, R.T @ e_p_W
    V_err = np.concatenate([w_P, v_P])
    if V_d is not None:
        V_err[:3] -= R.T @ V_d[:3]
        v_dP = R.T @ V_d[3:]
        V_err[3:6] -= v_dP if not force_on else np.array([v_dP[0], v_dP[1], 0.0])
    Rb = np.zeros((6, 6))
    Rb[:3, :3] = Rb[3:, 3:] = R
    J_P = Rb.T @ J
    Lambda_inv = J_P @ np.linalg.solve(M, J_P.T)
    Lambda_inv = 0.5 * (Lambda_inv + Lambda_inv.T)
    Lambda = np.linalg.inv(Lambda_inv + 1e-6 * np.eye(6))
    Lambda = 0.5 * (Lambda + Lambda.T)
    K, zeta = g["K"].copy(), g["zeta"].copy()
    if not force_on:
        K[5], zeta[5] = g["free_k"], g["free_zeta"]
    w, U = np.linalg.eigh(Lambda)
    L = (U * np.sqrt(np.clip(w, 0.0, None))) @ U.T
    k, Z = np.sqrt(K), np.sqrt(zeta)
    D = Z[:, None] * (L * k[None, :] + k[:, None] * L) * Z[None, :]
    W_P = K * np.concatenate([e_R, e_p]) - D @ V_err
    if A_d is not None:
        A_dP = np.concatenate([R.T @ A_d[:3], R.T @ A_d[3:]])
        if force_on:
            A_dP[5] = 0.0
        W_P += Lambda @ A_dP
    if force_on:
        W_P[5] = f_d + g["kp"] * err + integral - g["kd"] * v_P[2]
        W_P[5] -= (Lambda_inv[5, :5] @ W_P[:5]) / Lambda_inv[5, 5]
    W = np.concatenate([R @ W_P[:3], R @ W_P[3:]])
    tau = J.T @ W
    N = np.eye(7) - J.T @ np.linalg.solve(J @ J.T + 1e-6 * np.eye(6), J)
    tau += N @ (g["kq"] * (q0 - q) - g["dq"] * v)
    tau -= g["d"] * v
    return np.clip(tau, -g["tau_max"], g["tau_max"])


@pytest.mark.parametrize("seed", range(6))
def test_compiled_law_equals_the_numpy_law(seed):
    rng = np.random.default_rng(seed)
    J = rng.normal(size=(6, 7))
    A = rng.normal(size=(7, 7))
    M = A @ A.T + 7 * np.eye(7)  # symmetric positive definite, like a mass matrix
    R = Rotation.random(random_state=seed).as_matrix()
    v, q, q0 = rng.normal(size=7) * 0.1, rng.normal(size=7), rng.normal(size=7)
    e_R_W, e_p_W = rng.normal(size=3) * 0.02, rng.normal(size=3) * 0.003
    V_d, A_d = rng.normal(size=6) * 0.01, rng.normal(size=6) * 0.05
    g = {
        "K": np.array([30.0, 30.0, 30.0, 800.0, 800.0, 0.0]),
        "zeta": np.full(6, 0.9),
        "free_k": 600.0,
        "free_zeta": 1.0,
        "kp": 0.5,
        "kd": 20.0,
        "kq": 5.0,
        "dq": 1.0,
        "d": 0.2,
        "tau_max": np.full(7, 50.0 if seed % 2 else 0.5),  # odd seeds: clipping
    }
    force_on = seed % 3 != 0
    use_V, use_A = seed != 4, seed != 5
    f_d, err, integral = 5.0, 0.3, 0.1
    got = impedance_torque(
        J, R, M, v, q, q0, e_R_W, e_p_W, V_d, A_d, use_V, use_A, force_on, f_d, err, integral,
        g["K"], g["zeta"],
        np.array([g["free_k"], g["free_zeta"], g["kp"], g["kd"], g["kq"], g["dq"], g["d"]]),
        g["tau_max"],
    )  # fmt: skip
    expected = _reference(
        J, R, M, v, q, q0, e_R_W, e_p_W, V_d if use_V else None, A_d if use_A else None,
        force_on, f_d, err, integral, g,
    )  # fmt: skip
    assert np.allclose(got, expected, rtol=1e-10, atol=1e-12)


def test_damping_matrix_of_decoupled_axes_is_two_zeta_sqrt_k_lambda():
    Lambda = np.diag([0.1, 0.2, 0.3, 2.0, 3.0, 4.0])
    K = np.array([10.0, 20.0, 30.0, 400.0, 500.0, 600.0])
    zeta = np.array([0.5, 0.7, 0.9, 1.0, 0.8, 0.6])
    D = damping_matrix(Lambda, K, zeta)
    assert np.allclose(D, np.diag(2 * zeta * np.sqrt(K * np.diag(Lambda))))
