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

import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix

from rsv_drake.errors import DefinitionError
from rsv_drake.phantom.neck import NeckGeometry

SIDES = ("right", "left")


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


@dataclass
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


@dataclass
class ScanPlan:
    """Which lobes a scan covers, where the operator places the probe, and how long it may take.

    Each lobe's placement is drawn from the scenario's ``random_seed`` by ``operator`` (null:
    exactly over each lobe centre, :func:`nominal_placement`); both lobes are always drawn, in a
    fixed order, so a lobe's placement is the same whichever lobes are scanned.
    """

    lobes: list[str] = field(default_factory=lambda: list(SIDES))  # in scan order
    operator: OperatorModel | None = field(default_factory=OperatorModel)
    max_sim_time_s: float = 240.0  # give up after this much simulated time
    stop_grace_s: float = 1.0  # after a safety stop: time for the retract before the end (s)

    def validate(self) -> None:
        lobes = tuple(self.lobes)
        if not lobes or len(set(lobes)) != len(lobes) or not set(lobes) <= set(SIDES):
            raise DefinitionError(
                f"scan.lobes must be distinct sides among {', '.join(SIDES)}, got {list(lobes)}"
            )
        for name in ("max_sim_time_s", "stop_grace_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise DefinitionError(f"scan.{name} must be positive, got {value}")


def initial_placements(phantom, X_WN: RigidTransform, plan: ScanPlan, seed: int) -> list:
    """The operator's initial probe pose X_WP per scanned lobe (``plan.lobes`` order), drawn
    from ``seed`` (see :class:`ScanPlan`)."""
    rng = np.random.default_rng(seed)
    by_side = {}
    for side in SIDES:  # always draw both, in a fixed order
        centre = phantom.lobe_centre_N(side)
        if plan.operator is not None:
            X_NP = plan.operator.sample(phantom.neck, centre, rng)
        else:
            X_NP = nominal_placement(phantom.neck, centre[0], centre[1])
        by_side[side] = X_WN @ X_NP
    return [by_side[side] for side in plan.lobes]
