"""Plain kinematic helpers shared by the estimator and the controller (numpy, SI units)."""

from __future__ import annotations

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import Frame, JacobianWrtVariable

_EYE6 = np.eye(6)


def probe_pose_and_jacobian(
    plant: MultibodyPlant, context, frame_P: Frame, q: np.ndarray
) -> tuple[RigidTransform, np.ndarray]:
    """X_WP and the spatial-velocity Jacobian J_WP (6 x nv, rows [w; v] in W) at P's origin."""
    plant.SetPositions(context, q)
    X_WP = plant.CalcRelativeTransform(context, plant.world_frame(), frame_P)
    J = plant.CalcJacobianSpatialVelocity(
        context,
        JacobianWrtVariable.kV,
        frame_P,
        np.zeros(3),
        plant.world_frame(),
        plant.world_frame(),
    )
    return X_WP, J


def wrench_from_joint_torques(
    J: np.ndarray, tau: np.ndarray, *, damping: float = 1e-6
) -> np.ndarray:
    """Wrench W = [M; F] at P (in W) with J^T W = tau in the least-squares sense.

    Damped normal equations W = (J J^T + damping I)^-1 J tau: exact for a torque that a wrench at
    P can produce, bounded near singular configurations.
    """
    JJt = J @ J.T + damping * _EYE6
    return np.linalg.solve(JJt, J @ tau)


def task_null_space_projector(J: np.ndarray, *, damping: float = 1e-6) -> np.ndarray:
    """Projector (nv x nv) of joint torques onto those that produce no wrench at P.

    N = I - J^T (J J^T + damping I)^-1 J.
    """
    JJt = J @ J.T + damping * _EYE6
    return np.eye(J.shape[1]) - J.T @ np.linalg.solve(JJt, J)


def rotation_error(R_WPd: RotationMatrix, R_WP: RotationMatrix) -> np.ndarray:
    """Axis-angle vector (rad, in W) that rotates R_WP onto R_WPd."""
    aa = (R_WPd @ R_WP.inverse()).ToAngleAxis()
    return aa.axis() * aa.angle()
