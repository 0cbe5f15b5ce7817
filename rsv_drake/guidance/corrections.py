"""The paper's pose corrections: shadow-driven rotation, clamped offsets, the probe pose formula.

Pose formula (paper, eqs. for R_corr, R_probe, t_probe):

    t_probe = t_init + R_init [s * n_steps, y_corr, 0]^T

For the rotation the paper writes R_probe = R_corr(alpha) R_init, a rotation about the *parent*
frame's x axis; its text describes a rotation about the principal movement axis, the probe's own x.
The two agree only when the initial probe x is the world x. We rotate about the initial probe x axis
(R_probe = R_init R_x(alpha)), which is what the text describes for any initial placement.

Rotation sign: a contact shadow on the image's left side (probe -y) means that edge of the face is
lifted off the skin; rotating by a negative angle about probe x pushes the -y edge into the tissue
(+z). So a left shadow steps alpha down, a right shadow steps it up.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix


@dataclass(frozen=True)
class RotationUpdate:
    alpha_rad: float  # new total correction angle
    changed: bool  # False when clamped at the limit or nothing to do
    both_sides: bool  # both sides in shadow: no rotation, warn the user


def shadow_rotation_update(
    alpha_rad: float,
    left_shadow: bool,
    right_shadow: bool,
    *,
    step_rad: float = np.deg2rad(5.0),
    max_rad: float = np.deg2rad(30.0),
) -> RotationUpdate:
    """One iteration of the paper's rotation loop (Algorithm 1, first while loop)."""
    if left_shadow and right_shadow:
        return RotationUpdate(alpha_rad, False, True)
    if not (left_shadow or right_shadow):
        return RotationUpdate(alpha_rad, False, False)
    step = -step_rad if left_shadow else step_rad
    new = clamp(alpha_rad + step, max_rad)
    return RotationUpdate(new, bool(new != alpha_rad), False)


def clamp(value: float, limit: float) -> float:
    """Clamp to [-limit, +limit] (Algorithm 1's min(max(...)))."""
    return float(min(max(value, -limit), limit))


def probe_target_pose(
    X_WPinit: RigidTransform,
    *,
    step_m: float,
    n_steps: float,
    y_corr_m: float,
    alpha_rad: float,
    z_offset_m: float = 0.0,
) -> RigidTransform:
    """Desired probe pose from the initial placement and the current corrections.

    Args:
        X_WPinit: the probe pose after the initial (operator) placement.
        step_m: step size s along the initial probe x (the paper: 0.5 cm).
        n_steps: step position (fractional during continuous motion).
        y_corr_m: lateral correction along the initial probe y.
        alpha_rad: rotation correction about the initial probe x.
        z_offset_m: offset along the initial probe z (negative lifts the probe off).
    """
    R_init = X_WPinit.rotation()
    p = X_WPinit.translation() + R_init.matrix() @ np.array(
        [step_m * n_steps, y_corr_m, z_offset_m]
    )
    return RigidTransform(R_init @ RotationMatrix.MakeXRotation(alpha_rad), p)
