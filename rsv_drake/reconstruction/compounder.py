"""``Compounder``: the scan's 3D volumes compounded live, while the robot sweeps.

The Recorder writes frames and probe poses to the crash-safe recording; after the scan
``compound_lobes(lobe_sweeps(read_sweep_log(recording), X_WN), ...)`` computes the volumes. The
Compounder sees the very samples the Recorder writes and hands them to an
:class:`~rsv_drake.reconstruction.incremental.IncrementalCompounder`, so its running figures
(``lobe_volume_ml``, ``volume_ml``) are available during the scan and its final volumes
(:meth:`Compounder.volumes`) equal the offline ones bit for bit.

Seeing the Recorder's samples means using its events: frames are polled by a periodic *publish*
event (``frame_period_s``, ``frame_offset_s``) and poses are taken by a periodic publish event
(``pose_period_s``, offset 0) and a forced publish. Publish events see the state after the step's
updates, as the Recorder's do; an unrestricted update at the same instants would see the state
from before the plant's step and its poses would lag the recording by one step. The Recorder's
filters are repeated: frames only while ``recording`` > 0.5, no frame from an empty image, a mask
of another shape than the image taken as no mask (counted, as the recording counts it), image
times not newer than the last one skipped.

The compounding in progress is runtime state, so it lives in the Context: an initialization event
stores a new :class:`IncrementalCompounder` in abstract state, wrapped so that Drake's copies of
the state share it (:class:`~rsv_drake.state_values.SharedOnCopy`; Drake deep-copies abstract
state on every unrestricted update), and the publish handlers add to it, as a sink adds to its
files. On hardware (``background=True``) the handlers hand the frames and poses, in their
order, to a :class:`~rsv_drake.worker.Worker` thread, so that a frame's 10-20 ms of voting never
delays the robot's 5 ms control loop; :meth:`Compounder.volumes` waits for the worker first, so
the volumes are the same. Caveat: a cloned Context (``Context.Clone()``, a simulator's copy)
shares the compounding in progress with the original; re-initializing either one
(``Simulator.Initialize``) starts a new one for that Context.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem

from rsv_drake.errors import DefinitionError, RsvError
from rsv_drake.reconstruction.grid import DEFAULT_MEMORY_BUDGET_BYTES
from rsv_drake.reconstruction.incremental import IncrementalCompounder
from rsv_drake.reconstruction.lobes import ScanVolumes
from rsv_drake.state_values import SharedOnCopy
from rsv_drake.timing import timed


@dataclass
class CompounderConfig:
    """The scenario's ``compounder``: what the scan compounds and how (the settings of
    ``compound_lobes``)."""

    spacing_mm: float = 0.3  # voxel spacing of the lattice of N (mm), isotropic
    bmode: bool = True  # also compound the B-mode images (MEAN); the studies need the masks only
    pixel_rejection: float = 4.0  # B-mode pixels darker than this stay out (uncoupled columns)
    # keep each lobe mask's largest connected body (a lobe is one organ; bodies apart from it are
    # structures mistaken for thyroid); the volume dropped is reported per lobe
    keep_largest_component: bool = True
    offset_s: float = 0.0  # temporal calibration: an image stamped t takes the pose at t + offset_s
    memory_budget_bytes: float = DEFAULT_MEMORY_BUDGET_BYTES  # refuse larger accumulators (bytes)

    def validate(self) -> None:
        if not (math.isfinite(self.spacing_mm) and 0.05 <= self.spacing_mm <= 5.0):
            raise DefinitionError(
                f"compounder.spacing_mm must lie in [0.05, 5] mm, got {self.spacing_mm}"
            )
        if not 0 <= self.pixel_rejection <= 255:
            raise DefinitionError("compounder.pixel_rejection must lie in [0, 255]")
        if not (math.isfinite(self.offset_s) and abs(self.offset_s) < 1.0):
            raise DefinitionError("compounder.offset_s must be a time offset below 1 s")
        if not self.memory_budget_bytes > 0:
            raise DefinitionError("compounder.memory_budget_bytes must be positive")


class _Compounding(SharedOnCopy):
    """The Context's compounding in progress (None until the initialization event)."""

    __slots__ = ("compounder",)

    def __init__(self, compounder: IncrementalCompounder | None):
        self.compounder = compounder


class Compounder(LeafSystem):
    """Live compounding of the recorded frames into per-lobe volumes in the phantom frame N.

    .. pydrake_system::

        name: Compounder
        input_ports:
        - us.image
        - us.image_time
        - thyroid_mask
        - probe.pose
        - recording
        - lobe
        output_ports:
        - lobe_volume_ml
        - volume_ml

    ``us.image`` and ``thyroid_mask`` are abstract numpy uint8 (H, W) arrays (the mask 0/1);
    ``us.image_time``, ``recording`` and ``lobe`` 1-vectors; ``probe.pose`` an abstract
    RigidTransform (X_WP from the measured joints). ``lobe_volume_ml``: running volume of the lobe
    ``lobe`` names (ml); ``volume_ml``: running volume of all lobes so far (their union). Both
    count the majority of the votes so far, before hole filling and the largest-body cut, so they
    differ slightly from the final figures of :meth:`volumes`.

    The outputs change when a publish event adds a frame, which writes no state: they declare
    the time (and ``lobe``) as their prerequisites so that Drake's cache never serves a value
    from an earlier time. (A value evaluated at the very instant of a frame event, before the
    event, is served again after it until the time advances: the next step's figure has it.)

    Args:
        config: what to compound (:class:`CompounderConfig`).
        image_to_probe_mm: 4x4 Image-to-Probe calibration, pixel (u, v, 0, 1) -> probe frame P
            (mm): ``image_to_probe_mm(ProbeConfig)`` for the simulated probe, the frame grabber's
            calibration on hardware.
        X_WN: pose of the phantom frame N in the world (RigidTransform or 4x4, metres).
        frame_period_s, frame_offset_s, pose_period_s: the Recorder's periods and offset.
        sides: the side of lobe index 0, 1, ... (default right, then left: the scan's lobes).
    """

    def __init__(
        self,
        config: CompounderConfig,
        *,
        image_to_probe_mm: np.ndarray,
        X_WN: RigidTransform | np.ndarray,
        frame_period_s: float,
        frame_offset_s: float,
        pose_period_s: float,
        sides: list[str] | None = None,
        background: bool = False,
    ):
        super().__init__()
        self._worker = None
        if background:
            from rsv_drake.worker import Worker

            self._worker = Worker("compounder (worker)")
        self._volume_snapshot = 0.0  # background: the union's volume after the latest frame
        self._sides = list(sides) if sides is not None else ["right", "left"]
        for name, value in (("frame_period_s", frame_period_s), ("pose_period_s", pose_period_s)):
            if not (np.isfinite(value) and value > 0):
                raise RsvError(f"Compounder {name} must be positive, got {value}")
        if not (np.isfinite(frame_offset_s) and frame_offset_s >= 0):
            raise RsvError(f"Compounder frame_offset_s must be non-negative, got {frame_offset_s}")
        self._config = config
        self._calib = np.array(image_to_probe_mm, dtype=float)
        if isinstance(X_WN, RigidTransform):
            X_WN = X_WN.GetAsMatrix4()
        self._X_WN = np.array(X_WN, dtype=float)
        self._new_compounder()  # refuse a bad calibration or configuration now
        empty = np.zeros((1, 1), np.uint8)
        self.image_port = self.DeclareAbstractInputPort("us.image", AbstractValue.Make(empty))
        self.image_time_port = self.DeclareVectorInputPort("us.image_time", 1)
        self.mask_port = self.DeclareAbstractInputPort("thyroid_mask", AbstractValue.Make(empty))
        self.pose_port = self.DeclareAbstractInputPort(
            "probe.pose", AbstractValue.Make(RigidTransform())
        )
        self.recording_port = self.DeclareVectorInputPort("recording", 1)
        self.lobe_port = self.DeclareVectorInputPort("lobe", 1)
        self._index = self.DeclareAbstractState(AbstractValue.Make(_Compounding(None)))
        self.DeclareInitializationUnrestrictedUpdateEvent(self._initialize)
        self.DeclarePeriodicPublishEvent(frame_period_s, frame_offset_s, self._add_frame)
        self.DeclarePeriodicPublishEvent(pose_period_s, 0.0, self._add_pose)
        self.DeclareForcedPublishEvent(self._add_pose)
        time = self.time_ticket()
        self.lobe_volume_port = self.DeclareVectorOutputPort(
            "lobe_volume_ml",
            1,
            self._calc_lobe_volume,
            prerequisites_of_calc={time, self.input_port_ticket(self.lobe_port.get_index())},
        )
        self.volume_port = self.DeclareVectorOutputPort(
            "volume_ml", 1, self._calc_volume, prerequisites_of_calc={time}
        )

    def _new_compounder(self) -> IncrementalCompounder:
        c = self._config
        return IncrementalCompounder(
            image_to_probe_mm=self._calib,
            X_WN=self._X_WN,
            spacing_mm=c.spacing_mm,
            bmode=c.bmode,
            pixel_rejection=c.pixel_rejection,
            keep_largest_component=c.keep_largest_component,
            offset_s=c.offset_s,
            sides=list(self._sides),
            memory_budget_bytes=c.memory_budget_bytes,
        )

    def _initialize(self, context, state) -> EventStatus:
        state.get_mutable_abstract_state(self._index).set_value(
            _Compounding(self._new_compounder())
        )
        return EventStatus.Succeeded()

    def _compounding(self, context) -> IncrementalCompounder | None:
        return context.get_abstract_state(self._index).get_value().compounder

    def _require(self, context) -> IncrementalCompounder:
        compounder = self._compounding(context)
        if compounder is None:
            raise RsvError(
                "the Compounder's context was never initialized: run Simulator.Initialize() "
                "(AdvanceTo does it) before compounding"
            )
        return compounder

    def _recording(self, context) -> bool:
        return bool(self.recording_port.Eval(context)[0] > 0.5)

    @timed("compounder")
    def _add_frame(self, context) -> EventStatus:
        if not self._recording(context):
            return EventStatus.DidNothing()
        image = self.image_port.Eval(context)
        if image.size <= 1:
            return EventStatus.DidNothing()
        mask = self.mask_port.Eval(context) if self.mask_port.HasValue(context) else None
        if mask is not None and mask.shape != image.shape[:2]:
            mask = None  # recorded without a mask: counted, as the recording counts it
        lobe = int(round(self.lobe_port.Eval(context)[0]))
        t_image = float(self.image_time_port.Eval(context)[0])
        compounder = self._require(context)
        if self._worker is not None:
            self._worker.submit_in_order(
                self._insert_in_background, compounder, t_image, lobe, image, mask
            )
            return EventStatus.Succeeded()
        if not compounder.add_frame(t_image, lobe, image, mask):
            return EventStatus.DidNothing()
        return EventStatus.Succeeded()

    def _insert_in_background(self, compounder, t_image, lobe, image, mask) -> None:
        if compounder.add_frame(t_image, lobe, image, mask):
            self._volume_snapshot = compounder.volume_ml()

    @timed("compounder")
    def _add_pose(self, context) -> EventStatus:
        X_WP = self.pose_port.Eval(context).GetAsMatrix4()
        compounder = self._require(context)
        if self._worker is not None:
            self._worker.submit_in_order(compounder.add_pose, context.get_time(), X_WP)
        else:
            compounder.add_pose(context.get_time(), X_WP)
        return EventStatus.Succeeded()

    def close(self) -> None:
        """Stop the background worker after the jobs queued (idempotent)."""
        if self._worker is not None:
            self._worker.close()

    def _calc_lobe_volume(self, context, output: BasicVector) -> None:
        compounder = self._compounding(context)
        lobe = None  # unconnected: the lobe of the latest frame
        if self.lobe_port.HasValue(context):
            lobe = int(round(self.lobe_port.Eval(context)[0]))
        output.SetAtIndex(0, 0.0 if compounder is None else compounder.lobe_volume_ml(lobe))

    def _calc_volume(self, context, output: BasicVector) -> None:
        compounder = self._compounding(context)
        if self._worker is not None:  # the worker's figure: the union is its to compute
            output.SetAtIndex(0, self._volume_snapshot)
            return
        output.SetAtIndex(0, 0.0 if compounder is None else compounder.volume_ml())

    def volumes(self, context, lobes: list[int] | None = None) -> ScanVolumes:
        """Finish the compounding of ``context`` (this system's own Context): the volumes
        ``compound_lobes`` computes from the recording (``lobes``: of these lobe indices only).
        Idempotent; the compounding goes on if the simulation does."""
        self.ValidateContext(context)
        if self._worker is not None:
            self._worker.drain()  # every frame and pose handed over is in
        return self._require(context).finish(lobes)

    def compounding(self, context) -> IncrementalCompounder:
        """The compounding in progress of ``context`` (frames pending, running figures)."""
        self.ValidateContext(context)
        return self._require(context)


def AddCompounder(
    builder,
    config: CompounderConfig,
    *,
    image_to_probe_mm: np.ndarray,
    X_WN: RigidTransform | np.ndarray,
    frame_period_s: float,
    frame_offset_s: float,
    pose_period_s: float,
    sides: list[str] | None = None,
    background: bool = False,
) -> Compounder:
    """Add a :class:`Compounder` named ``compounder`` to ``builder`` (its ports left for the
    caller to connect: the same sources as the Recorder's, with the Recorder's periods;
    ``background``: compound in a worker thread, the hardware client's mode)."""
    return builder.AddNamedSystem(
        "compounder",
        Compounder(
            config,
            image_to_probe_mm=image_to_probe_mm,
            X_WN=X_WN,
            frame_period_s=frame_period_s,
            frame_offset_s=frame_offset_s,
            pose_period_s=pose_period_s,
            sides=sides,
            background=background,
        ),
    )
