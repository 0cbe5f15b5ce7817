"""Initial probe placements: where an operator puts the probe on the neck before the robot scans.

A nominal placement stands on the undeformed anterior skin above a lobe centre: probe z along the
inward skin normal, probe x along the neck axis (N x, the sweep direction), probe y across the
neck. An operator's placement deviates from it (paper: "the user places the US probe on each lobe
such that the thyroid lobe was visible and relatively centered"); :class:`OperatorModel` draws the
deviation:

- position offsets along the neck axis and across it (normal, SD ``offset_sd_mm`` each, clipped at
  ``offset_max_mm``; default SD 5 mm, clip 10 mm, so offsets are about 5-10 mm);
- a rotation about probe z (SD ``yaw_sd_deg``, default 5 deg, clip 10 deg), the probe not quite
  perpendicular to the neck axis;
- a tilt about probe x (SD ``tilt_sd_deg``, default 6 deg, clip 12 deg, so about 10 deg at the
  extremes), which leaves one side of the face lifted: the contact shadow the rotation correction
  removes.

Poses are expressed in the phantom frame N (X_NP); the station places N in the world.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix

from rsv_drake.phantom.neck import NeckGeometry


def nominal_placement(neck: NeckGeometry, x_m: float, y_m: float) -> RigidTransform:
    """X_NP on the undeformed skin above (x, y), probe z along the inward skin normal."""
    z = float(neck.skin_z(y_m))
    if not np.isfinite(z):
        raise ValueError(f"lateral position y={y_m} m lies outside the neck")
    ny, nz = neck.skin_normal(y_m)
    p_z = -np.array([0.0, ny, nz])  # into the tissue
    p_x = np.array([1.0, 0.0, 0.0])
    p_y = np.cross(p_z, p_x)
    R = RotationMatrix(np.column_stack([p_x, p_y, p_z]))
    return RigidTransform(R, [x_m, y_m, z])


@dataclass(frozen=True)
class OperatorModel:
    """How an operator places the probe; see the module docstring for the defaults' meaning."""

    offset_sd_mm: float = 5.0
    offset_max_mm: float = 10.0
    yaw_sd_deg: float = 5.0
    yaw_max_deg: float = 10.0
    tilt_sd_deg: float = 6.0
    tilt_max_deg: float = 12.0

    def sample(
        self, neck: NeckGeometry, lobe_centre_N: np.ndarray, rng: np.random.Generator
    ) -> RigidTransform:
        """One operator placement X_NP over a lobe centred at ``lobe_centre_N`` (metres)."""

        def draw(sd, limit):
            return float(np.clip(rng.normal(0.0, sd), -limit, limit))

        dx = draw(self.offset_sd_mm, self.offset_max_mm) * 1e-3
        dy = draw(self.offset_sd_mm, self.offset_max_mm) * 1e-3
        yaw = np.deg2rad(draw(self.yaw_sd_deg, self.yaw_max_deg))
        tilt = np.deg2rad(draw(self.tilt_sd_deg, self.tilt_max_deg))
        X = nominal_placement(neck, lobe_centre_N[0] + dx, lobe_centre_N[1] + dy)
        R = X.rotation() @ RotationMatrix.MakeZRotation(yaw) @ RotationMatrix.MakeXRotation(tilt)
        return RigidTransform(R, X.translation())
