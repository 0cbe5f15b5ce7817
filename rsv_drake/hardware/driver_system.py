"""The real iiwa driver's rules as a LeafSystem of ``rsv robot-sim`` (see
:mod:`rsv_drake.hardware.driver_rules` for the rules themselves)."""

from __future__ import annotations

import numpy as np
from drake import lcmt_iiwa_command, lcmt_iiwa_status
from pydrake.common.value import AbstractValue
from pydrake.lcm import DrakeLcmInterface
from pydrake.systems.framework import LeafSystem
from pydrake.systems.lcm import _Serializer_

from rsv_drake.hardware.driver_rules import N_JOINTS, DriverRules, DriverState, driver_cycle
from rsv_drake.timing import timed


class DriverRulesSystem(LeafSystem):
    """Plays drake-iiwa-driver's command handling and status publishing with its rules.

    .. pydrake_system::

        name: DriverRulesSystem
        input_ports:
        - position_measured
        - velocity_estimated
        - torque_external
        - status
        output_ports:
        - torque

    Every ``rules.status_period_s`` (offset 0) a cycle (an unrestricted update) takes the
    ``lcmt_iiwa_command`` messages that arrived on ``command_channel`` since the previous one,
    and runs :func:`~rsv_drake.hardware.driver_rules.driver_cycle` on them and the measured
    state: ``torque`` (7, N m, to the station's ``iiwa.torque``) is the command, the holding
    controller's torque, or, after a stop, the hold where the arm stopped. At the same times a
    publish event sends ``status`` (the ``lcmt_iiwa_status`` of Drake's IiwaStatusSender) on
    ``status_channel`` while the driver serves: after an abort or a stop no status leaves (the
    status that showed the violation is the last one).

    Commands are taken as the real driver takes them: freshness is an arrival, whatever the
    message's ``utime``, and a cycle takes the latest message (the driver's subscription queues
    one; the others are counted as superseded). The LCM handler only keeps that count and the
    latest raw bytes (the one piece of runtime state on the system, as in Drake's
    LcmSubscriberSystem); each cycle moves them into the Context. The
    driver's state (a :class:`~rsv_drake.hardware.driver_rules.DriverState`) is the abstract
    state; read it with :meth:`driver_state`.
    """

    def __init__(
        self,
        rules: DriverRules,
        *,
        lcm: DrakeLcmInterface,
        command_channel: str,
        status_channel: str,
    ):
        super().__init__()
        rules.validate()
        self._rules = rules
        self._lcm = lcm
        self._status_channel = status_channel
        self._mail: list = [0, b""]  # messages arrived since the last cycle, the latest's bytes
        lcm.Subscribe(command_channel, self._on_command)
        self._serializer = _Serializer_[lcmt_iiwa_status]()

        self._q = self.DeclareVectorInputPort("position_measured", N_JOINTS)
        self._v = self.DeclareVectorInputPort("velocity_estimated", N_JOINTS)
        self._tau_ext = self.DeclareVectorInputPort("torque_external", N_JOINTS)
        self._status = self.DeclareAbstractInputPort(
            "status", self._serializer.CreateDefaultValue()
        )
        self._state = self.DeclareAbstractState(AbstractValue.Make(DriverState()))
        self.DeclareVectorOutputPort(
            "torque",
            N_JOINTS,
            self._calc_torque,
            prerequisites_of_calc={self.abstract_state_ticket(self._state)},
        )
        period = rules.status_period_s
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._cycle)
        self.DeclarePeriodicPublishEvent(period, 0.0, self._publish)

    @property
    def rules(self) -> DriverRules:
        return self._rules

    def driver_state(self, context) -> DriverState:
        """The driver's state in ``context`` (this system's context)."""
        return context.get_abstract_state(self._state).get_value()

    def _on_command(self, data: bytes) -> None:
        self._mail[0] += 1
        self._mail[1] = data

    @timed("driver rules")
    def _cycle(self, context, state) -> None:
        arrived, data = self._mail
        self._mail[0] = 0
        command = None
        if arrived:
            msg = lcmt_iiwa_command.decode(data)
            # As the driver's GetTorqueCommand: a message without 7 torques is no torque command.
            if msg.num_torques >= N_JOINTS:
                command = np.asarray(msg.joint_torque[:N_JOINTS], dtype=float)
        new = driver_cycle(
            self._rules,
            self.driver_state(context),
            t=context.get_time(),
            arrived=arrived,
            command=command,
            q=self._q.Eval(context),
            v=self._v.Eval(context),
            torque_external=self._tau_ext.Eval(context),
        )
        state.get_mutable_abstract_state(self._state).set_value(new)

    def _publish(self, context) -> None:
        if self.driver_state(context).serving:
            data = self._serializer.Serialize(self._status.EvalAbstract(context))
            self._lcm.Publish(self._status_channel, data, context.get_time())

    def _calc_torque(self, context, output) -> None:
        output.SetFromVector(self.driver_state(context).torque)
