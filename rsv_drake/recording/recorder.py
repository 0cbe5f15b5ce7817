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

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import DiagramBuilder, EventStatus, LeafSystem

from rsv_drake.errors import DefinitionError
from rsv_drake.recording.sweep_log import SweepLogWriter
from rsv_drake.timing import timed


@dataclass
class RecorderConfig:
    """The scenario's ``recorder``: where the crash-safe recording goes and how often it syncs."""

    # The recording's directory (must not hold one); empty: the application chooses (rsv scan:
    # OUT/recording).
    directory: str = ""
    # fsync period (s; every record is flushed to the OS at once, so only an OS crash or power
    # loss can lose more); .inf: synced at close only (scratch recordings)
    sync_period_s: float = 0.5

    def validate(self) -> None:
        if not (self.sync_period_s > 0 or math.isinf(self.sync_period_s)):
            raise DefinitionError(
                f"recorder.sync_period_s must be positive (s), got {self.sync_period_s}"
            )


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
    lists of :class:`rsv_drake.events.Event` (the guidance's and the SafetySupervisor's), each
    only ever growing. The image is polled at ``frame_period_s`` with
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
        background: bool = False,
    ):
        super().__init__()
        self._worker = None
        if background:
            from rsv_drake.worker import Worker

            self._worker = Worker("recorder (worker)")
        self.writer = writer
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

    @timed("recorder")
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
        self._do(self._writer.add_frame, t_image, lobe, image, mask)
        return EventStatus.Succeeded()

    def _do(self, fn, *args, **kwargs) -> None:
        """Write now, or (background) hand the write to the worker, in order, after taking
        back the finished ones (a write's error, a full disk, is raised here)."""
        if self._worker is None:
            fn(*args, **kwargs)
        else:
            self._worker.submit_in_order(lambda: fn(*args, **kwargs))

    def close(self) -> None:
        """Background: wait for the writes handed over, then stop the worker (idempotent; the
        writer itself is closed by its owner)."""
        if self._worker is not None:
            self._worker.drain()
            self._worker.close()

    @timed("recorder")
    def _write_pose(self, context) -> EventStatus:
        X_WP = self.pose_port.Eval(context)
        self._do(
            self._writer.add_pose,
            context.get_time(),
            int(round(self.lobe_port.Eval(context)[0])),
            X_WP.GetAsMatrix4(),
            np.array(self.q_port.Eval(context)),
            np.array(self.wrench_port.Eval(context)),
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
            self._do(
                self._writer.add_event, event.time, event.kind, lobe=int(event.lobe), **event.fields
            )
        return EventStatus.Succeeded()


def AddRecorder(  # noqa: N802 - Drake's naming for functions that add systems
    builder: DiagramBuilder,
    config: RecorderConfig,
    *,
    station,
    segmenter,
    estimator,
    guidance,
    safety_events=None,
    frame_period_s: float,
    frame_offset_s: float,
    pose_period_s: float,
    background: bool = False,
) -> Recorder:
    """Add a :class:`Recorder` named ``recorder`` writing into ``config.directory`` (a new
    recording), connected to the station's frames and joints, the segmenter's mask, the
    estimator's pose and wrench, the guidance's flags and events and, when given, the safety
    supervisor's ``events`` port. Its writer is ``recorder.writer``; close it after the run."""
    if not config.directory:
        raise DefinitionError("recorder.directory is empty: say where the recording goes")
    writer = SweepLogWriter(Path(config.directory), sync_period_s=config.sync_period_s)
    rec = builder.AddNamedSystem(
        "recorder",
        Recorder(
            writer,
            frame_period_s=frame_period_s,
            frame_offset_s=frame_offset_s,
            pose_period_s=pose_period_s,
            background=background,
        ),
    )
    builder.Connect(
        station.GetOutputPort("iiwa.position_measured"), rec.GetInputPort("iiwa.position_measured")
    )
    # the frame the mask belongs to (on hardware the mask comes from a worker thread, later)
    for name in ("thyroid_mask", "segmented.image", "segmented.image_time"):
        rec_name = name.replace("segmented.", "us.")
        builder.Connect(segmenter.GetOutputPort(name), rec.GetInputPort(rec_name))
    for name in ("probe.pose", "probe.wrench"):
        builder.Connect(estimator.GetOutputPort(name), rec.GetInputPort(name))
    for name in ("recording", "lobe", "events"):
        builder.Connect(guidance.GetOutputPort(name), rec.GetInputPort(name))
    if safety_events is not None:
        builder.Connect(safety_events, rec.GetInputPort("safety.events"))
    return rec
