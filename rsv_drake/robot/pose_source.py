"""DesiredPoseSource: a desired probe pose X_WP(t) from a piecewise-linear schedule."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem
from pydrake.trajectories import PiecewisePose

from rsv_drake.errors import RsvError


def trapezoid_progress(tau: float, duration: float, ramp: float) -> tuple[float, float, float]:
    """Progress u in [0, 1], its rate (1/s) and acceleration (1/s^2) at time tau into a segment
    of ``duration`` (s) with linear speed ramps of ``ramp`` (s) at both ends."""
    ramp = min(ramp, duration / 2)
    if ramp <= 0:
        return min(max(tau / duration, 0.0), 1.0), 1.0 / duration, 0.0
    v = 1.0 / (duration - ramp)
    if tau <= 0:
        return 0.0, 0.0, 0.0
    if tau >= duration:
        return 1.0, 0.0, 0.0
    if tau < ramp:
        return 0.5 * v * tau * tau / ramp, v * tau / ramp, v / ramp
    if tau > duration - ramp:
        r = duration - tau
        return 1.0 - 0.5 * v * r * r / ramp, v * r / ramp, -v / ramp
    return v * (tau - 0.5 * ramp), v, 0.0


class DesiredPoseSource(LeafSystem):
    """Outputs X_WP(t) along a path through knot poses and its spatial velocity.

    Between knots the pose moves linearly in position and by slerp in rotation, with a
    trapezoidal speed profile (linear ramps of ``ramp_s`` at both ends of each segment, so the
    velocity is continuous); before the first and after the last knot it is held.

    .. pydrake_system::

        name: DesiredPoseSource
        output_ports:
        - desired_pose
        - desired_velocity
        - desired_acceleration

    ``desired_velocity`` is [w; v] of P in W (rad/s, m/s); ``desired_acceleration`` its rate
    (rad/s^2, m/s^2; each segment moves along a straight line at a constant rotation axis).

    Args:
        times: knot times (s), strictly increasing (one knot: a constant pose).
        poses: the poses at the knots.
        ramp_s: speed ramp time at each end of a segment (s).
    """

    def __init__(self, times: list[float], poses: list[RigidTransform], *, ramp_s: float = 0.25):
        super().__init__()
        if len(times) != len(poses) or not times:
            raise RsvError("DesiredPoseSource needs as many poses as times, at least one")
        if np.any(np.diff(times) <= 0):
            raise RsvError("DesiredPoseSource times must be strictly increasing")
        if ramp_s < 0:
            raise RsvError("DesiredPoseSource ramp_s must be >= 0")
        self._times = [float(t) for t in times]
        self._poses = list(poses)
        self._ramp = float(ramp_s)
        self._traj = PiecewisePose.MakeLinear(self._times, self._poses) if len(times) > 1 else None
        self.DeclareAbstractOutputPort(
            "desired_pose", lambda: AbstractValue.Make(RigidTransform()), self._calc
        )
        self.DeclareVectorOutputPort("desired_velocity", 6, self._calc_velocity)
        self.DeclareVectorOutputPort("desired_acceleration", 6, self._calc_acceleration)

    def _warp(self, t: float) -> tuple[float, float, float]:
        """Time on the linear trajectory and its first and second derivatives."""
        k = int(np.searchsorted(self._times, t, side="right")) - 1
        t0, t1 = self._times[k], self._times[k + 1]
        u, du, ddu = trapezoid_progress(t - t0, t1 - t0, self._ramp)
        return t0 + u * (t1 - t0), du * (t1 - t0), ddu * (t1 - t0)

    def pose_at(self, t: float) -> RigidTransform:
        """The scheduled pose at time t (s)."""
        if self._traj is None or t <= self._times[0]:
            return self._poses[0]
        if t >= self._times[-1]:
            return self._poses[-1]
        return self._traj.GetPose(self._warp(t)[0])

    def velocity_at(self, t: float) -> np.ndarray:
        """The scheduled spatial velocity [w; v] (rad/s, m/s, in W) at time t (s)."""
        if self._traj is None or t <= self._times[0] or t >= self._times[-1]:
            return np.zeros(6)
        tw, rate, _ = self._warp(t)
        return np.asarray(self._traj.GetVelocity(tw)).ravel() * rate

    def acceleration_at(self, t: float) -> np.ndarray:
        """The scheduled spatial acceleration (rad/s^2, m/s^2, in W) at time t (s)."""
        if self._traj is None or t <= self._times[0] or t >= self._times[-1]:
            return np.zeros(6)
        tw, _, acc = self._warp(t)
        return np.asarray(self._traj.GetVelocity(tw)).ravel() * acc

    def _calc_acceleration(self, context, output) -> None:
        output.SetFromVector(self.acceleration_at(context.get_time()))

    def _calc_velocity(self, context, output) -> None:
        output.SetFromVector(self.velocity_at(context.get_time()))

    def _calc(self, context, output) -> None:
        output.set_value(self.pose_at(context.get_time()))
