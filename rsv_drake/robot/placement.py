"""Initial placement, as the operator does it: the probe on a skin point, then inverse kinematics.

``skin_target_pose`` gives X_WP for a face centre on the undeformed skin over the phantom's lobe
centre (``Phantom.lobe_centre_N``), the probe z axis along the inward skin normal and x along the
neck axis (N's x), optionally tilted about the probe x. ``solve_placement_ik`` finds joint
angles that put the probe there.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.multibody.plant import MultibodyPlant
from pydrake.solvers import Solve

from rsv_drake.errors import RsvError
from rsv_drake.phantom.anatomy import Phantom
from rsv_drake.robot.models import probe_face_frame


@dataclass
class PlacementConfig:
    """Initial probe placement, as the operator does it: a skin point and an orientation.

    The skin point lies above the phantom's lobe centre (``Phantom.lobe_centre_N(lobe)``) shifted
    by ``x_m`` along the neck axis and ``y_offset_m`` across it.
    """

    lobe: str = "right"  # "right" (patient right, -y in N) or "left"
    y_offset_m: float = 0.0  # lateral shift from the lobe centre (N's y)
    x_m: float = 0.0  # shift from the lobe centre along the neck axis (N's x)
    tilt_deg: float = 0.0  # initial rotation about probe x, away from the skin normal
    q_nominal: list[float] = field(
        default_factory=lambda: [0.0, 0.6, 0.0, -1.4, 0.0, 1.1, 0.0]
    )  # IK seed and null-space posture (rad)


def skin_point_N(phantom: Phantom, placement: PlacementConfig) -> tuple[np.ndarray, np.ndarray]:
    """Skin point (3,) and outward unit normal (3,) in N above the placement's lobe centre.

    The point is on the undeformed skin at N's (x, y) of ``phantom.lobe_centre_N(lobe)`` shifted
    by ``placement.x_m`` along the neck axis and ``placement.y_offset_m`` across it.
    """
    g = phantom.neck
    centre = phantom.lobe_centre_N(placement.lobe)
    x = float(centre[0]) + placement.x_m
    y = float(centre[1]) + placement.y_offset_m
    if abs(y) >= g.semi_axis_y_m or abs(x) > g.length_m / 2:
        raise RsvError(
            f"placement (x={x:.4f}, y={y:.4f} m) lies off the neck; choose a point on the skin"
        )
    z = float(g.skin_z(y))
    ny, nz = g.skin_normal(y)
    return np.array([x, y, z]), np.array([0.0, float(ny), float(nz)])


def skin_target_pose(
    phantom: Phantom,
    placement: PlacementConfig,
    X_WN: RigidTransform,
    *,
    tilt_deg: float | None = None,
) -> RigidTransform:
    """X_WP with the face centre on the undeformed skin over the placement's lobe.

    Args:
        phantom: its neck geometry and lobe centre.
        placement: the lobe, offsets and tilt.
        X_WN: the phantom frame N in the world.
        tilt_deg: rotation about the probe x (deg); default ``placement.tilt_deg``.
    """
    p_N, n_N = skin_point_N(phantom, placement)
    z = -n_N
    x = np.array([1.0, 0.0, 0.0])
    y = np.cross(z, x)
    R_NP = RotationMatrix(np.column_stack([x, y, z]))
    tilt = placement.tilt_deg if tilt_deg is None else tilt_deg
    R_NP = R_NP @ RotationMatrix.MakeXRotation(np.radians(tilt))
    return X_WN @ RigidTransform(R_NP, p_N)


def solve_placement_ik(
    plant: MultibodyPlant,
    X_WP: RigidTransform,
    q_nominal: np.ndarray,
    *,
    position_tol_m: float = 1e-4,
    angle_tol_rad: float = 1e-3,
) -> np.ndarray:
    """Joint angles (7, rad) putting the probe face frame at X_WP, closest to ``q_nominal``.

    Raises:
        RsvError: when no solution within the joint limits exists (the pose is out of reach).
    """
    frame_P = probe_face_frame(plant)
    ik = InverseKinematics(plant, with_joint_limits=True)
    ik.AddPositionConstraint(
        frame_P,
        np.zeros(3),
        plant.world_frame(),
        X_WP.translation() - position_tol_m,
        X_WP.translation() + position_tol_m,
    )
    ik.AddOrientationConstraint(
        frame_P, RotationMatrix(), plant.world_frame(), X_WP.rotation(), angle_tol_rad
    )
    q = ik.q()
    q0 = np.asarray(q_nominal, dtype=float)
    ik.prog().AddQuadraticErrorCost(np.eye(len(q0)), q0, q)
    ik.prog().SetInitialGuess(q, q0)
    result = Solve(ik.prog())
    if not result.is_success():
        raise RsvError(
            "no joint configuration reaches the placement pose; move the neck (neck.X_WN) "
            "closer or change placement.q_nominal"
        )
    return result.GetSolution(q)
