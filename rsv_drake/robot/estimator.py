"""ProbeStateEstimator: probe pose, twist and contact wrench from the measured joints."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import BasicVector, LeafSystem, ValueProducer

from rsv_drake.robot.kinematics import probe_pose_and_jacobian, wrench_from_joint_torques
from rsv_drake.robot.models import probe_face_frame
from rsv_drake.timing import timed


class ProbeStateEstimator(LeafSystem):
    """Forward kinematics of the measured joints on the controller's own model.

    .. pydrake_system::

        name: ProbeStateEstimator
        input_ports:
        - iiwa.position_measured
        - iiwa.velocity_estimated
        - iiwa.torque_external
        output_ports:
        - probe.pose
        - probe.velocity
        - probe.wrench
        - probe.contact_force

    ``probe.pose`` is X_WP (RigidTransform); ``probe.velocity`` the spatial velocity [w; v] of P
    in W (rad/s, m/s); ``probe.wrench`` the external wrench [M; F] on the probe at P, in W (N m,
    N), from ``torque_external`` through the Jacobian pseudo-inverse; ``probe.contact_force`` (N)
    the force with which the probe presses along its z axis into the tissue (positive in
    contact): minus the wrench's force along P's z.

    Args:
        controller_plant: a finalized plant holding only the iiwa and the probe.
    """

    def __init__(self, controller_plant: MultibodyPlant):
        super().__init__()
        self._plant = controller_plant
        self._frame_P = probe_face_frame(controller_plant)
        self._context = controller_plant.CreateDefaultContext()
        n = controller_plant.num_positions()
        self._q = self.DeclareVectorInputPort("iiwa.position_measured", n)
        self._v = self.DeclareVectorInputPort("iiwa.velocity_estimated", n)
        self._tau = self.DeclareVectorInputPort("iiwa.torque_external", n)
        # The last kinematics with the joint values they came from: Drake's cache recomputes them
        # also when the joints are the same bit for bit (about half the times in a scan), and
        # then they are reused. A pure function's memo, not state: the same joints give the same
        # kinematics.
        self._last_kin: tuple[bytes, tuple] | None = None
        self._kin_cache = self.DeclareCacheEntry(
            "kinematics",
            ValueProducer(
                allocate=lambda: AbstractValue.Make((RigidTransform(), np.zeros((6, n)))),
                calc=self._calc_kinematics,
            ),
            prerequisites_of_calc={self.input_port_ticket(self._q.get_index())},
        )
        # Outputs are functions of the inputs alone, not of time: declared so, a time step that
        # leaves the inputs as they were keeps them cached; the wrench is computed once for both
        # ports that use it.
        kin = self._kin_cache.ticket()
        tau = self.input_port_ticket(self._tau.get_index())
        self._wrench_cache = self.DeclareCacheEntry(
            "wrench",
            ValueProducer(
                allocate=lambda: AbstractValue.Make(np.zeros(6)),
                calc=lambda c, cache: cache.set_value(
                    wrench_from_joint_torques(self._kin(c)[1], self._tau.Eval(c))
                ),
            ),
            prerequisites_of_calc={kin, tau},
        )
        wrench = self._wrench_cache.ticket()
        self.DeclareAbstractOutputPort(
            "probe.pose",
            lambda: AbstractValue.Make(RigidTransform()),
            self._calc_pose,
            prerequisites_of_calc={kin},
        )
        self.DeclareVectorOutputPort(
            "probe.velocity",
            6,
            self._calc_velocity,
            prerequisites_of_calc={kin, self.input_port_ticket(self._v.get_index())},
        )
        self.DeclareVectorOutputPort(
            "probe.wrench", 6, self._calc_wrench, prerequisites_of_calc={wrench}
        )
        self.DeclareVectorOutputPort(
            "probe.contact_force", 1, self._calc_contact_force, prerequisites_of_calc={kin, wrench}
        )

    def _kin(self, context):
        return self._kin_cache.Eval(context)

    @timed("estimator")
    def _calc_kinematics(self, context, cache) -> None:
        q = self._q.Eval(context)
        key = q.tobytes()
        last = self._last_kin
        if last is None or last[0] != key:
            # The plant context is scratch space: every value it holds is set from inputs here.
            last = (key, probe_pose_and_jacobian(self._plant, self._context, self._frame_P, q))
            self._last_kin = last
        cache.set_value(last[1])

    def _calc_pose(self, context, output) -> None:
        output.set_value(self._kin(context)[0])

    def _calc_velocity(self, context, output: BasicVector) -> None:
        output.SetFromVector(self._kin(context)[1] @ self._v.Eval(context))

    def _wrench(self, context) -> np.ndarray:
        return self._wrench_cache.Eval(context)

    @timed("estimator")
    def _calc_wrench(self, context, output: BasicVector) -> None:
        output.SetFromVector(self._wrench(context))

    def _calc_contact_force(self, context, output: BasicVector) -> None:
        X_WP = self._kin(context)[0]
        F_W = self._wrench(context)[3:]
        output.SetFromVector([-float(X_WP.rotation().col(2) @ F_W)])


def AddProbeStateEstimator(  # noqa: N802 - Drake's naming for functions that add systems
    builder, station, controller_plant: MultibodyPlant
) -> ProbeStateEstimator:
    """Add a :class:`ProbeStateEstimator` named ``estimator`` reading the station's measured
    joints and external torques."""
    est = builder.AddNamedSystem("estimator", ProbeStateEstimator(controller_plant))
    for name in ("iiwa.position_measured", "iiwa.velocity_estimated", "iiwa.torque_external"):
        builder.Connect(station.GetOutputPort(name), est.GetInputPort(name))
    return est
