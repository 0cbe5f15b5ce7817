"""DesiredPoseSource: a desired probe pose X_WP(t) from a piecewise-linear schedule."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem
from pydrake.trajectories import PiecewisePose

from rsv_drake.errors import RsvError


class DesiredPoseSource(LeafSystem):
    """Outputs X_WP(t), linear in position and slerp in rotation between knots, held outside.

    .. pydrake_system::

        name: DesiredPoseSource
        output_ports:
        - desired_pose

    Args:
        times: knot times (s), strictly increasing (one knot: a constant pose).
        poses: the poses at the knots.
    """

    def __init__(self, times: list[float], poses: list[RigidTransform]):
        super().__init__()
        if len(times) != len(poses) or not times:
            raise RsvError("DesiredPoseSource needs as many poses as times, at least one")
        if np.any(np.diff(times) <= 0):
            raise RsvError("DesiredPoseSource times must be strictly increasing")
        self._times = [float(t) for t in times]
        self._poses = list(poses)
        self._traj = PiecewisePose.MakeLinear(self._times, self._poses) if len(times) > 1 else None
        self.DeclareAbstractOutputPort(
            "desired_pose", lambda: AbstractValue.Make(RigidTransform()), self._calc
        )

    def pose_at(self, t: float) -> RigidTransform:
        """The scheduled pose at time t (s)."""
        if self._traj is None or t <= self._times[0]:
            return self._poses[0]
        if t >= self._times[-1]:
            return self._poses[-1]
        return self._traj.GetPose(t)

    def _calc(self, context, output) -> None:
        output.set_value(self.pose_at(context.get_time()))
