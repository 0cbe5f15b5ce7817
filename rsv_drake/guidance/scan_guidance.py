"""``ScanGuidance``: the image-guided scan state machine as a Drake LeafSystem.

A thin wrapper around :class:`rsv_drake.guidance.scan_logic.ScanLogic`: the :class:`ScanState`
lives in abstract state and advances in a periodic unrestricted update; the outputs are computed
from that state. Everything it reads is what a real system has (image, mask, the contact force
estimated from the measured joint torques); it never reads the plant.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem

from rsv_drake.guidance.scan_logic import GuidanceParams, Mode, Observation, ScanLogic, ScanState
from rsv_drake.timing import timed

_MODES = list(Mode)


class ScanGuidance(LeafSystem):
    """Image-guided scan of the thyroid lobes (paper, Algorithms 1 and 2).

    .. pydrake_system::

        name: ScanGuidance
        input_ports:
        - us.image
        - us.image_time
        - thyroid_mask
        - thyroid_present
        - probe.contact_force
        - safety.action (optional)
        output_ports:
        - probe.pose_desired
        - force_control
        - recording
        - lobe
        - mode
        - events
        - state

    ``us.image`` and ``thyroid_mask`` are abstract numpy uint8 arrays (rows = depth);
    ``us.image_time``, ``thyroid_present`` and ``probe.contact_force`` (N, along probe z, positive
    pushing into tissue) are 1-vectors; ``safety.action`` (1) the supervisor's Action value
    (unconnected: NONE). ``probe.pose_desired`` is an abstract RigidTransform (X_WP);
    ``force_control``, ``recording``, ``lobe`` and ``mode`` (index into :class:`Mode`) are
    1-vectors; ``events`` is the abstract list of :class:`rsv_drake.events.Event` so far;
    ``state`` the whole :class:`ScanState` (for notebooks and reports).

    Args:
        params: the guidance's motion parameters.
        placements: the initial probe pose X_WP of each lobe, in scan order.
        rules: the correction rules, in order (:mod:`rsv_drake.guidance.rules`).
        force_setpoint_n: the controller's force setpoint (contact detection on descent).
        lateral_spacing_m: the image's column width (m), from the image source's calibration.
        period_s, offset_s: update period and offset (s).
    """

    def __init__(
        self,
        *,
        params: GuidanceParams,
        placements: list[RigidTransform],
        rules: list | tuple = (),
        force_setpoint_n: float = 5.0,
        lateral_spacing_m: float,
        period_s: float = 1.0 / 30.0,
        offset_s: float = 0.0,
    ):
        super().__init__()
        self.logic = ScanLogic(params, placements, rules=rules, force_setpoint_n=force_setpoint_n)
        self._lateral_spacing_m = float(lateral_spacing_m)
        empty = np.zeros((1, 1), np.uint8)
        self.image_port = self.DeclareAbstractInputPort("us.image", AbstractValue.Make(empty))
        self.image_time_port = self.DeclareVectorInputPort("us.image_time", 1)
        self.mask_port = self.DeclareAbstractInputPort("thyroid_mask", AbstractValue.Make(empty))
        self.present_port = self.DeclareVectorInputPort("thyroid_present", 1)
        self.force_port = self.DeclareVectorInputPort("probe.contact_force", 1)
        self.safety_port = self.DeclareVectorInputPort("safety.action", 1)
        self._state_index = self.DeclareAbstractState(
            AbstractValue.Make(self.logic.initial_state(0.0))
        )
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_s, offset_s, self._update)
        self.DeclareAbstractOutputPort(
            "probe.pose_desired",
            lambda: AbstractValue.Make(RigidTransform()),
            self._calc_pose,
            prerequisites_of_calc={self.abstract_state_ticket(self._state_index)},
        )
        for name, fn in (
            ("force_control", lambda s: float(s.force_control)),
            ("recording", lambda s: float(s.recording)),
            ("lobe", lambda s: float(s.lobe)),
            ("mode", lambda s: float(_MODES.index(s.mode))),
        ):
            self.DeclareVectorOutputPort(
                name,
                1,
                self._vector_calc(fn),
                prerequisites_of_calc={self.abstract_state_ticket(self._state_index)},
            )
        self.DeclareAbstractOutputPort(
            "events",
            lambda: AbstractValue.Make([]),
            lambda c, out: out.set_value(list(self._state(c).events)),
            prerequisites_of_calc={self.abstract_state_ticket(self._state_index)},
        )
        self.DeclareAbstractOutputPort(
            "state",
            lambda: AbstractValue.Make(self.logic.initial_state(0.0)),
            lambda c, out: out.set_value(self._state(c)),
            prerequisites_of_calc={self.abstract_state_ticket(self._state_index)},
        )

    def _state(self, context) -> ScanState:
        return context.get_abstract_state(self._state_index).get_value()

    def _vector_calc(self, fn):
        def calc(context, output: BasicVector):
            output.SetAtIndex(0, fn(self._state(context)))

        return calc

    @timed("guidance")
    def _update(self, context, state) -> None:
        s = self._state(context)
        obs = Observation(
            time=context.get_time(),
            image=self.image_port.Eval(context),
            image_time=float(self.image_time_port.Eval(context)[0]),
            mask=self.mask_port.Eval(context),
            thyroid_present=bool(self.present_port.Eval(context)[0] > 0.5),
            contact_force_n=float(self.force_port.Eval(context)[0]),
            lateral_spacing_m=self._lateral_spacing_m,
            safety_action=int(round(self.safety_port.Eval(context)[0]))
            if self.safety_port.HasValue(context)
            else 0,
        )
        if obs.image is not None and obs.image.size <= 1:
            obs.image, obs.mask = None, None  # no frame yet
        state.get_mutable_abstract_state(self._state_index).set_value(self.logic.update(s, obs))

    def _calc_pose(self, context, output) -> None:
        output.set_value(self.logic.desired_pose(self._state(context), context.get_time()))

    def is_done(self, context) -> bool:
        """True once the scan has finished: completed (DONE) or ended by safety (ABORTED)."""
        return self._state(context).mode in (Mode.DONE, Mode.ABORTED)


def AddScanGuidance(  # noqa: N802 - Drake's naming for functions that add systems
    builder: DiagramBuilder,
    params: GuidanceParams,
    *,
    rules: list | tuple,
    placements: list[RigidTransform],
    force_setpoint_n: float,
    lateral_spacing_m: float,
    station,
    segmenter,
    estimator,
    period_s: float,
    offset_s: float,
) -> ScanGuidance:
    """Add a :class:`ScanGuidance` named ``guidance`` reading the segmenter's mask and presence
    and the frame they belong to (``segmented.image``, ``segmented.image_time``), and the
    estimator's contact force.

    The caller connects its outputs (the desired pose and force-control flag to the safety
    layer or the controller) and, with a safety supervisor, its ``safety.action`` input."""
    guidance = builder.AddNamedSystem(
        "guidance",
        ScanGuidance(
            params=params,
            placements=placements,
            rules=rules,
            force_setpoint_n=force_setpoint_n,
            lateral_spacing_m=lateral_spacing_m,
            period_s=period_s,
            offset_s=offset_s,
        ),
    )
    # the frame the mask belongs to (the segmenter's: on hardware the mask comes later than
    # the frame, from a worker thread)
    for name in ("us.image", "us.image_time"):
        builder.Connect(
            segmenter.GetOutputPort(f"segmented.{name[3:]}"), guidance.GetInputPort(name)
        )
    for name in ("thyroid_mask", "thyroid_present"):
        builder.Connect(segmenter.GetOutputPort(name), guidance.GetInputPort(name))
    builder.Connect(
        estimator.GetOutputPort("probe.contact_force"), guidance.GetInputPort("probe.contact_force")
    )
    return guidance
