"""``Recorder``: writes the scan to a crash-safe scan directory while the diagram runs.

Frames (with their own image times) and masks are written when the guidance's ``recording`` flag is
on (or always, with ``record_all_frames``); probe poses from the measured joints, the joint
positions, the wrench estimate and the recording flag at the robot rate; guidance events as they
appear. Images and poses keep their own clocks, as on the real system: frames are stamped with
``us.image_time``, poses with the robot time, and the compounding interpolates poses to image
times afterwards. Events come from two lists, merged into one file in time order per write: the
guidance's (``events``) and the safety supervisor's (``safety.events``: every trip with its time
and cause); either may be left unconnected.

The writer's record of what it already wrote (last image time, number of events) belongs to the
files it writes, like any sink's; the diagram's state stays in the Context.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import EventStatus, LeafSystem

from rsv_drake.recording.sweep_log import SweepLogWriter


class Recorder(LeafSystem):
    """Crash-safe scan recorder.

    .. pydrake_system::

        name: Recorder
        input_ports:
        - us.image
        - us.image_time
        - thyroid_mask
        - probe.pose
        - iiwa.position_measured
        - probe.wrench
        - recording
        - lobe
        - events (optional)
        - safety.events (optional)

    ``probe.pose`` is an abstract RigidTransform (X_WP from the measured joints); ``probe.wrench``
    a 6-vector; ``recording`` and ``lobe`` 1-vectors; ``events`` and ``safety.events`` abstract
    lists of events (objects with ``time``, ``kind``, ``lobe``, ``detail``; the guidance's and the
    SafetySupervisor's), each only ever growing. The image is polled at ``frame_period_s`` with
    ``frame_offset_s`` (offset it from the image producer's events: events at the same time see
    the state from before that step's updates); duplicate image times are skipped.
    """

    def __init__(
        self,
        writer: SweepLogWriter,
        *,
        num_joints: int = 7,
        frame_period_s: float = 1.0 / 30.0,
        frame_offset_s: float = 0.5 / 30.0,
        pose_period_s: float = 0.005,
        record_all_frames: bool = False,
    ):
        super().__init__()
        self._writer = writer
        self._record_all = record_all_frames
        self._events_written = [0, 0]  # per events input
        empty = np.zeros((1, 1), np.uint8)
        self.image_port = self.DeclareAbstractInputPort("us.image", AbstractValue.Make(empty))
        self.image_time_port = self.DeclareVectorInputPort("us.image_time", 1)
        self.mask_port = self.DeclareAbstractInputPort("thyroid_mask", AbstractValue.Make(empty))
        self.pose_port = self.DeclareAbstractInputPort(
            "probe.pose", AbstractValue.Make(RigidTransform())
        )
        self.q_port = self.DeclareVectorInputPort("iiwa.position_measured", num_joints)
        self.wrench_port = self.DeclareVectorInputPort("probe.wrench", 6)
        self.recording_port = self.DeclareVectorInputPort("recording", 1)
        self.lobe_port = self.DeclareVectorInputPort("lobe", 1)
        self.events_port = self.DeclareAbstractInputPort("events", AbstractValue.Make([]))
        self.safety_events_port = self.DeclareAbstractInputPort(
            "safety.events", AbstractValue.Make([])
        )
        self.DeclarePeriodicPublishEvent(frame_period_s, frame_offset_s, self._write_frame)
        self.DeclarePeriodicPublishEvent(pose_period_s, 0.0, self._write_pose)
        self.DeclareForcedPublishEvent(self._write_pose)

    def _recording(self, context) -> bool:
        return bool(self.recording_port.Eval(context)[0] > 0.5)

    def _write_frame(self, context) -> EventStatus:
        if not (self._record_all or self._recording(context)):
            return EventStatus.DidNothing()
        image = self.image_port.Eval(context)
        if image.size <= 1:
            return EventStatus.DidNothing()
        mask = self.mask_port.Eval(context) if self.mask_port.HasValue(context) else None
        if mask is not None and mask.shape != image.shape[:2]:
            mask = None
        lobe = int(round(self.lobe_port.Eval(context)[0]))
        t_image = float(self.image_time_port.Eval(context)[0])
        self._writer.add_frame(t_image, lobe, image, mask)
        return EventStatus.Succeeded()

    def _write_pose(self, context) -> EventStatus:
        X_WP = self.pose_port.Eval(context)
        self._writer.add_pose(
            context.get_time(),
            int(round(self.lobe_port.Eval(context)[0])),
            X_WP.GetAsMatrix4(),
            self.q_port.Eval(context),
            self.wrench_port.Eval(context),
            self._recording(context),
        )
        new = []
        for i, port in enumerate((self.events_port, self.safety_events_port)):
            if not port.HasValue(context):
                continue
            events = port.Eval(context)
            new += events[self._events_written[i] :]
            self._events_written[i] = len(events)
        for event in sorted(new, key=lambda e: e.time):
            self._writer.add_event(
                event.time, event.kind, lobe=int(event.lobe), detail=str(event.detail)
            )
        return EventStatus.Succeeded()
