"""``UltrasoundImageSynthesizer``: the simulated scanner inside the sim station.

A periodic (30 Hz by default) producer of B-mode frames from ground truth that control never sees:
the true probe pose and the hydroelastic contact surface. Per frame:

1. X_NP = X_WN^-1 X_WP from ``probe.pose_true`` and the neck's pose.
2. Per-element face pressure from ``contact_results``: the probe face's contact surface, only its
   polygons on the face plane (the surface also covers the probe's side walls inside the tissue),
   sampled over each element's strip of the face
   (:func:`rsv_drake.imaging.contact_coupling.face_pressure_profile`, the compiled twin of
   :func:`rsv_drake.robot.contact_analysis.face_pressure_profile`); coupling from pressure by the
   smoothstep of :mod:`rsv_drake.imaging.contact_coupling`.
3. Indentation per column against the undeformed neck (ray-ellipse intersection, same module).
4. :func:`rsv_drake.imaging.bmode.synthesize_frame` through the phantom's cached label volume.

The last frame and its time live in the Context's abstract state; outputs read it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.multibody.plant import ContactResults
from pydrake.systems.framework import LeafSystem

from rsv_drake.errors import DefinitionError, RsvError
from rsv_drake.imaging.bmode import Frame, check_columns
from rsv_drake.imaging.calibration import ImageGeometry, centred_image_to_probe_mm, image_geometry
from rsv_drake.imaging.contact_coupling import coupling_from_pressure, face_pressure_profile
from rsv_drake.imaging.phantom_imager import PhantomImager
from rsv_drake.robot.contact_analysis import patch_from_contact_results
from rsv_drake.state_values import SharedOnCopy
from rsv_drake.timing import timed

IMAGE_COLUMNS = ("all", "consumed")


@dataclass
class SimUltrasound:
    """The simulated scanner: the UltrasoundImageSynthesizer inside the sim station.

    Frames come at ``rate_hz`` from the true probe pose and the contact surface; labels are
    looked up in the phantom's cached label volume at ``voxel_mm``.
    """

    rate_hz: float = 30.0  # frame rate (the paper's scanner: 30 frames/s)
    seed: int | None = None  # speckle seed; None: the scenario's random_seed
    voxel_mm: float = 0.2  # label volume voxel size (rsv_drake.phantom.build_phantom)
    # Overrides of rsv_drake.imaging.probe.ProbeConfig fields by name, e.g. {gain_db: -20}.
    probe: dict[str, float] = field(default_factory=dict)
    # Coupling of an element from its mean face pressure p: a smoothstep from 0 at
    # coupling_threshold_pa to 1 at coupling_full_pa (the gel couples at light contact).
    coupling_threshold_pa: float = 250.0
    coupling_full_pa: float = 2000.0
    # The Image-to-Probe calibration the application believes (16 numbers, row-major, mm); empty:
    # the synthesizer's exact geometry. A different matrix simulates a calibration error.
    image_to_probe: list[float] = field(default_factory=list)
    # "all" image columns, or only those the scan "consumed": with the oracle segmenter and no
    # B-mode consumer only the correction rules read the image (the shadow detector its margin
    # strips); the rest of each frame is left black and its cost saved (the studies).
    image_columns: str = "all"
    # The frame's modelled latency (s): each frame is made in a worker thread from the probe
    # pose and contact at its instant and appears this long after it, stamped with its instant,
    # as a real scanner's frame reaches the PC after its acquisition (simulation, deterministic:
    # the frame is waited for if the worker is late; rsv robot-sim on a real bus shows each
    # frame as soon as it is made). Under one frame period, so that no frame is skipped.
    latency_s: float = 0.02

    def probe_config(self):
        """The synthesizer's :class:`~rsv_drake.imaging.probe.ProbeConfig` (with ``probe``)."""
        from rsv_drake.imaging.probe import probe_config_from_overrides

        try:
            return probe_config_from_overrides(self.probe)
        except RsvError as exc:
            raise DefinitionError(f"ultrasound.probe: {exc}") from None

    def geometry(self) -> ImageGeometry:
        """The frames' geometry as the application knows it (see ``image_to_probe``)."""
        cfg = self.probe_config()
        if self.image_to_probe:
            return image_geometry(
                image_to_probe=self.image_to_probe,
                pixel_spacing_mm=[],
                shape=cfg.shape,
                what="ultrasound (SimUltrasound)",
            )
        exact = centred_image_to_probe_mm((cfg.dy * 1e3, cfg.dz * 1e3), cfg.width_m * 1e3)
        return ImageGeometry(exact, cfg.shape)

    def validate(self) -> None:
        """Raise DefinitionError naming the first impossible field."""
        if not (math.isfinite(self.rate_hz) and 0 < self.rate_hz <= 1000):
            raise DefinitionError(f"ultrasound.rate_hz must be in (0, 1000], got {self.rate_hz}")
        if not 0 < self.voxel_mm <= 5:
            raise DefinitionError(f"ultrasound.voxel_mm must be in (0, 5], got {self.voxel_mm}")
        if not 0 <= self.coupling_threshold_pa < self.coupling_full_pa:
            raise DefinitionError("ultrasound: need 0 <= coupling_threshold_pa < coupling_full_pa")
        if not (math.isfinite(self.latency_s) and 0 <= self.latency_s < 1.0 / self.rate_hz):
            raise DefinitionError(
                f"ultrasound.latency_s must be in [0, one frame period {1e3 / self.rate_hz:.1f} "
                f"ms), got {self.latency_s} s"
            )
        if self.image_columns not in IMAGE_COLUMNS:
            raise DefinitionError(
                f"ultrasound.image_columns must be one of {', '.join(IMAGE_COLUMNS)}, "
                f"got {self.image_columns!r}"
            )
        self.geometry()


class _AllColumns(SharedOnCopy):
    """The image-columns parameter's default: every column (a Python None cannot be a Value)."""


@dataclass(frozen=True)
class _FrameState(SharedOnCopy):
    """The last frame (arrays are never modified after a frame is stored, so Drake's copies of
    the state share them)."""

    image: np.ndarray  # (rows, cols) uint8
    labels: np.ndarray  # (rows, cols) uint8
    coupling: np.ndarray  # (n_elements,) in [0, 1]
    time: float  # s; -1 before the first frame


class UltrasoundImageSynthesizer(LeafSystem):
    """B-mode frames of the phantom from the true probe pose and the contact surface.

    .. pydrake_system::

        name: UltrasoundImageSynthesizer
        input_ports:
        - probe.pose_true
        - contact_results
        output_ports:
        - us.image
        - us.label_truth
        - us.coupling
        - us.image_time

    ``probe.pose_true``: RigidTransform X_WP of the probe face frame. ``contact_results``: the
    plant's ContactResults. ``us.image``: numpy uint8 (rows, cols), row 0 at the face, column 0 at
    P's -y (as the frame grabber's). ``us.label_truth``: numpy uint8 (rows, cols), the tissue id
    imaged at each pixel (``Frame.labels``; see :meth:`compute_frame`). ``us.coupling``
    (n_elements,): coupling per transducer element in [0, 1] (NaN while no image column is
    synthesized: see below). ``us.image_time`` (1,): simulation
    time of the frame (s), -1 before the first. All outputs hold the last frame (zeros before the
    first), which a periodic unrestricted update at ``period_s`` (first at ``offset_s``) replaces.

    A context parameter (:meth:`set_image_columns`) picks the image columns synthesized, all by
    default; the others are 0 in ``us.image``. A diagram whose consumers read only part of the
    image (an oracle-segmented scan reads only the shadow detector's margin strips) saves most of
    a frame's cost; ``us.label_truth`` is always whole. With no column at all (an oracle scan
    without shadow prevention) the contact coupling, which only scales echoes, is not computed
    either and ``us.coupling`` reads NaN.

    Args:
        imager: the phantom, its label sampler, the probe configuration, acoustics and seed.
        X_WN: pose of the phantom frame N in the world.
        probe_geometry_id: GeometryId of the probe face's collision geometry.
        face_thickness_m: the face's extent along P's x (the elevational footprint).
        period_s: frame period (s).
        offset_s: time of the first frame (s).
        coupling_threshold_pa, coupling_full_pa: the pressure-to-coupling map (Pa).
        background: make each frame in a worker thread (``rsv robot-sim``: the plant's status
            never waits for a frame). The frame's inputs are taken at its instant, the frame
            appears at the first update (every ``poll_s``) after it is done, stamped with its
            instant, as a real scanner's arrives after its acquisition; a frame instant that
            finds the worker busy is skipped (counted).
        modelled_latency_s: background, deterministic (the lockstep runs): each frame appears
            this long after its instant, waited for if need be.
    """

    def __init__(
        self,
        imager: PhantomImager,
        *,
        X_WN: RigidTransform,
        probe_geometry_id,
        face_thickness_m: float,
        period_s: float = 1.0 / 30.0,
        offset_s: float = 0.0,
        coupling_threshold_pa: float = 250.0,
        coupling_full_pa: float = 2000.0,
        background: bool = False,
        modelled_latency_s: float | None = None,
        poll_s: float = 0.005,
    ):
        super().__init__()
        if not (np.isfinite(period_s) and period_s > 0 and np.isfinite(offset_s) and offset_s >= 0):
            raise RsvError(f"synthesizer period ({period_s}) must be > 0 s, offset >= 0 s")
        if not (np.isfinite(face_thickness_m) and face_thickness_m > 0):
            raise RsvError(f"face_thickness_m must be positive, got {face_thickness_m}")
        coupling_from_pressure(np.zeros(1), coupling_threshold_pa, coupling_full_pa)  # validate
        self._imager = imager
        self._X_NW = X_WN.inverse().GetAsMatrix4()
        self._gid = probe_geometry_id
        self._thickness = float(face_thickness_m)
        self._p0, self._p1 = float(coupling_threshold_pa), float(coupling_full_pa)
        cfg = imager.config
        blank = _FrameState(
            np.zeros(cfg.shape, np.uint8),
            np.zeros(cfg.shape, np.uint8),
            np.zeros(cfg.n_elements),
            -1.0,
        )
        self._pose = self.DeclareAbstractInputPort(
            "probe.pose_true", AbstractValue.Make(RigidTransform())
        )
        self._results = self.DeclareAbstractInputPort(
            "contact_results", AbstractValue.Make(ContactResults())
        )
        self._state = self.DeclareAbstractState(AbstractValue.Make(blank))
        self._n_cols = cfg.n_cols
        self._columns = self.DeclareAbstractParameter(AbstractValue.Make(_AllColumns()))
        self._worker = None
        if background:
            from rsv_drake.worker import LatencyModel, Worker

            self._worker = Worker("synthesizer (worker)")
            self._latency = LatencyModel(self._worker, modelled_latency_s)
            self.frames_skipped = 0  # frame instants that found the worker busy
            self.DeclarePeriodicUnrestrictedUpdateEvent(period_s, offset_s, self._capture)
            self.DeclarePeriodicUnrestrictedUpdateEvent(poll_s, offset_s, self._poll)
        else:
            self.DeclarePeriodicUnrestrictedUpdateEvent(period_s, offset_s, self._update)
        ticket = {self.abstract_state_ticket(self._state)}
        self.DeclareAbstractOutputPort(
            "us.image",
            lambda: AbstractValue.Make(blank.image),
            lambda c, out: out.set_value(self._last(c).image),
            prerequisites_of_calc=ticket,
        )
        self.DeclareAbstractOutputPort(
            "us.label_truth",
            lambda: AbstractValue.Make(blank.labels),
            lambda c, out: out.set_value(self._last(c).labels),
            prerequisites_of_calc=ticket,
        )
        self.DeclareVectorOutputPort(
            "us.coupling",
            cfg.n_elements,
            lambda c, out: out.SetFromVector(self._last(c).coupling),
            prerequisites_of_calc=ticket,
        )
        self.DeclareVectorOutputPort(
            "us.image_time",
            1,
            lambda c, out: out.SetAtIndex(0, self._last(c).time),
            prerequisites_of_calc=ticket,
        )

    @property
    def imager(self) -> PhantomImager:
        return self._imager

    def set_image_columns(self, context, columns: np.ndarray | None) -> None:
        """Synthesize only these image columns ((n_cols,) bool; None: all) in ``context``
        (this system's context)."""
        value = _AllColumns() if columns is None else check_columns(columns, self._n_cols).copy()
        context.get_mutable_abstract_parameter(self._columns).set_value(value)

    def image_columns(self, context) -> np.ndarray | None:
        """The image columns synthesized in ``context`` ((n_cols,) bool), None for all."""
        value = context.get_abstract_parameter(self._columns).get_value()
        return None if isinstance(value, _AllColumns) else value

    def _last(self, context) -> _FrameState:
        return context.get_abstract_state(self._state).get_value()

    def coupling_from_contact(self, X_WP: RigidTransform, results: ContactResults) -> np.ndarray:
        """Per-element coupling (n_elements,) from the face pressure of the contact results."""
        cfg = self._imager.config
        patch = patch_from_contact_results(results, self._gid)
        if patch.num_triangles == 0:
            return np.zeros(cfg.n_elements)
        pressure = face_pressure_profile(
            patch,
            X_WP,
            face_width_m=cfg.width_m,
            face_thickness_m=self._thickness,
            n_elements=cfg.n_elements,
        )
        return coupling_from_pressure(pressure, self._p0, self._p1)

    def compute_frame(
        self, X_WP: RigidTransform, results: ContactResults, columns: np.ndarray | None = None
    ) -> tuple[Frame, np.ndarray]:
        """The frame (and the coupling per element) for a probe pose and contact results.

        ``Frame.labels`` is the tissue id of the label-volume voxel imaged at each pixel: the
        nearest voxel to the pixel's undeformed point (compression model, and with the probe's
        ``model_speed_of_sound`` the depth remapping by the tissue's speed of sound). With
        ``model_speed_of_sound`` off it equals ``LabelVolume.sample`` at
        ``pixel_points_N(X_NP, config, indentation)``. ``Frame.envelope`` is None: the system
        keeps the image and the labels only.
        """
        return self._synthesize(*self._frame_inputs(X_WP, results, columns))

    def _frame_inputs(self, X_WP: RigidTransform, results: ContactResults, columns):
        """What a frame is made from: the pose in N, the coupling (from the contact results,
        which only this thread may read), the indentation and the columns."""
        X_NP = self._X_NW @ X_WP.GetAsMatrix4()
        indentation = self._imager.indentation(X_NP)
        if columns is not None and not np.any(columns):
            # No image column wanted: the coupling would only scale echoes that are not computed
            # (the labels do not depend on it), so it is not worked out and reads NaN.
            return X_NP, None, np.full(self._imager.config.n_elements, np.nan), indentation, columns
        coupling = self.coupling_from_contact(X_WP, results)
        return X_NP, coupling, coupling, indentation, columns

    def _synthesize(self, X_NP, coupling, coupling_out, indentation, columns):
        frame = self._imager.frame(X_NP, coupling, indentation, columns, envelope=False)
        return frame, coupling_out

    @timed("synthesizer")
    def _update(self, context, state) -> None:
        frame, coupling = self.compute_frame(
            self._pose.Eval(context), self._results.Eval(context), self.image_columns(context)
        )
        state.get_mutable_abstract_state(self._state).set_value(
            _FrameState(frame.image, frame.labels, coupling, float(context.get_time()))
        )

    @timed("synthesizer")
    def _capture(self, context, state) -> None:
        """Background: hand the frame of this instant to the worker (skipped while it is busy)."""
        if self._worker.busy:
            self.frames_skipped += 1
            return
        inputs = self._frame_inputs(
            self._pose.Eval(context), self._results.Eval(context), self.image_columns(context)
        )
        t = float(context.get_time())
        self._worker.submit(lambda: (*self._synthesize(*inputs), t))
        self._latency.submitted(t)

    @timed("synthesizer")
    def _poll(self, context, state) -> None:
        """Background: take the finished frame (modelled: at its due time, waiting for it)."""
        done = self._latency.take(context.get_time())
        if done is not None:
            frame, coupling, t = done[0]
            state.get_mutable_abstract_state(self._state).set_value(
                _FrameState(frame.image, frame.labels, coupling, t)
            )

    def background_summary(self) -> dict | None:
        """Background: frames made, skipped, and the worker's CPU time and latency (None
        inline)."""
        if self._worker is None:
            return None
        return {"frames_skipped": self.frames_skipped, "worker": self._worker.stats.summary()}

    def close(self) -> None:
        """Stop the background worker (idempotent)."""
        if self._worker is not None:
            self._worker.close()


def make_synthesizer(
    config: SimUltrasound,
    *,
    phantom,
    X_WN: RigidTransform,
    probe_geometry_id,
    face_thickness_m: float,
    random_seed: int,
    background: bool = False,
    modelled_latency_s: float | None = None,
) -> UltrasoundImageSynthesizer:
    """The synthesizer of ``config`` imaging ``phantom`` (a :class:`~rsv_drake.phantom.Phantom`
    placed at ``X_WN``); its label volume at ``config.voxel_mm`` is built and cached on first use.
    The speckle seed is ``config.seed``, else ``random_seed``."""
    seed = random_seed if config.seed is None else config.seed
    imager = PhantomImager.make(
        phantom, config=config.probe_config(), seed=seed, voxel_mm=config.voxel_mm
    )
    return UltrasoundImageSynthesizer(
        imager,
        X_WN=X_WN,
        probe_geometry_id=probe_geometry_id,
        face_thickness_m=face_thickness_m,
        period_s=1.0 / config.rate_hz,
        coupling_threshold_pa=config.coupling_threshold_pa,
        coupling_full_pa=config.coupling_full_pa,
        background=background,
        modelled_latency_s=modelled_latency_s,
    )
