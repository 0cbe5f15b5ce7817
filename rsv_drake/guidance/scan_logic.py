"""The scan state machine (paper, Algorithms 1 and 2) as plain Python on plain data.

:class:`ScanLogic` holds only parameters; all runtime data lives in :class:`ScanState`, which the
``ScanGuidance`` LeafSystem keeps in its Context (abstract state) and advances with
:meth:`ScanLogic.update`. Nothing here knows Drake systems, so every transition is testable with
hand-made observations.

Sequence per lobe (Algorithm 2), with continuous motion between checks:

1. ``SETTLE``: hold the initial placement in contact for ``settle_s``.
2. ``SEEK_FIRST_END``: move along -x of the initial probe frame; every ``step_m`` of travel, check
   presence (every frame of the last ``presence_window_s`` has thyroid). Absent: the first end is
   found; reverse, start recording.
3. ``RECORD``: move along +x, recording. The first step after the reversal is taken unconditionally
   ("move probe into thyroid again") and the presence window restarts there; the second end is
   armed only once a check has found the thyroid present again, so frames from beyond the first
   end (or from a tapered pole the probe is still leaving) do not stop the sweep at once. Absent
   again after that: the second end; stop recording. Seeking is armed the same way, so a
   placement just off the lobe does not count as an end.
   With ``track_lobe`` (ours, the default) presence is the tracked lobe's
   (:mod:`rsv_drake.guidance.lobe_tracking`), and an end counts in ``ends_found`` only where the
   lobe tapered before it left the view. A lobe wider than the image (its tracked body in both
   lateral border bands in ``wide_fraction`` of the recorded frames) is then swept twice more,
   still recording: shifted sideways by ``wide_offset_fraction`` of the image width to one side
   and swept back, then to the other side and swept forth (no centering on these sweeps).
4. ``LIFT_OFF``: retract along the initial probe -z by ``lift_m`` (force control off).
5. ``TRANSFER``: move, lifted, to above the next lobe's initial placement; ``DESCEND``: lower until
   the measured contact force reaches ``contact_force_fraction`` of the setpoint (or, at the
   descent's end 5 mm past the placement, a quarter of it); then ``SETTLE``.
6. After the last lobe: ``DONE`` (lifted).

Safety (``Observation.safety_action``, the SafetySupervisor's action): while it is PAUSE or HOLD
the motion clock stands still (every mode's timers are shifted by the time spent paused, no
presence checks, no corrections, no ramps), so when the hold clears the sweep resumes from the
pose it held, without a jump (the SafetyOverride holds the pose meanwhile). RETRACT or STOP ends
the scan: ``ABORTED``, recording off, force control off and no further motion (the override
retracts or stops the arm); an ``aborted`` event says why.

Pose corrections (Algorithm 1) run every ``correction_period_s`` while seeking and recording: the
scenario's correction rules (:mod:`rsv_drake.guidance.rules`) in their order, the paper's shadow
prevention first, then lobe centering; the first rule that changes the correction targets ends
the iteration. The targets (rotation ``alpha`` about the initial probe x, lateral offset
``y_corr``) are commanded as ramps. Events are :class:`rsv_drake.events.Event` records.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field
from enum import Enum

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix

from rsv_drake.errors import DefinitionError, RsvError
from rsv_drake.events import Event
from rsv_drake.guidance.corrections import probe_target_pose
from rsv_drake.guidance.lobe_tracking import LobeTracker, TrackState
from rsv_drake.guidance.presence import PresenceWindow
from rsv_drake.guidance.rules import CorrectionInputs


class Mode(Enum):
    SETTLE = "settle"
    SEEK_FIRST_END = "seek_first_end"
    RECORD = "record"
    LIFT_OFF = "lift_off"
    TRANSFER = "transfer"
    DESCEND = "descend"
    DONE = "done"
    ABORTED = "aborted"  # ended by the safety supervisor (RETRACT or STOP)


# The SafetySupervisor's actions (rsv_drake.robot.safety_rules.Action) that matter here.
SAFETY_PAUSE = 1  # PAUSE and HOLD: stop advancing
SAFETY_RETRACT = 3  # RETRACT and STOP: end the scan
_SAFETY_NAMES = {1: "PAUSE", 2: "HOLD", 3: "RETRACT", 4: "STOP"}


@dataclass
class GuidanceParams:
    """How the guidance moves the probe; defaults are the paper's values where it gives them.

    The correction rules carry their own parameters (the scenario's ``corrections``)."""

    step_m: float = 0.005  # step along probe x between presence checks (paper: 0.5 cm)
    speed_m_per_s: float = 0.005  # continuous sweep speed
    presence_window_s: float = 1.0  # thyroid present if every frame of the last second has it
    min_frames_in_window: int = 5
    correction_period_s: float = 0.5  # time between correction iterations (lets the image settle)
    settle_s: float = 1.0
    lift_m: float = 0.03
    lift_speed_m_per_s: float = 0.02
    transfer_speed_m_per_s: float = 0.03
    descend_speed_m_per_s: float = 0.005
    contact_force_fraction: float = 0.6  # of the force setpoint: contact detected on descent
    max_travel_m: float = 0.12  # safety: give up a sweep direction after this much travel
    # Corrections are commanded as ramps, not steps, so the impedance does not jerk the contact.
    alpha_rate_deg_s: float = 10.0
    y_corr_rate_m_s: float = 0.01
    # Ours: presence, centering and ends follow the tracked lobe's body, not every labelled
    # pixel (rsv_drake.guidance.lobe_tracking); false: the paper's whole-mask rules.
    track_lobe: bool = True
    tracking: LobeTracker = field(default_factory=LobeTracker)
    # Ours: a lobe wider than the image (its tracked body touched both lateral border bands,
    # 4 % of the width each, in at least wide_fraction of the recorded frames) gets two more
    # sweeps, back and forth, shifted sideways by wide_offset_fraction of the image width to
    # either side (overlapping the first by the rest), recorded into the same lobe; 0 turns it
    # off. The tracked body is cut at the isthmus (LobeTracker.isthmus_fraction), so the other
    # lobe in the view no longer makes a narrow lobe near the midline look wide: of 30 sampled
    # necks scanned with the oracle, the two of the wide_lobes stratum took the extra sweeps.
    wide_fraction: float = 0.1
    wide_offset_fraction: float = 0.4

    def validate(self) -> None:
        for name in (
            "step_m",
            "speed_m_per_s",
            "presence_window_s",
            "correction_period_s",
            "lift_m",
            "lift_speed_m_per_s",
            "transfer_speed_m_per_s",
            "descend_speed_m_per_s",
            "max_travel_m",
            "alpha_rate_deg_s",
            "y_corr_rate_m_s",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise DefinitionError(f"guidance.{name} must be positive, got {value}")
        if self.settle_s < 0 or self.min_frames_in_window < 1:
            raise DefinitionError("guidance.settle_s must be >= 0 and min_frames_in_window >= 1")
        if not 0 < self.contact_force_fraction <= 1:
            raise DefinitionError("guidance.contact_force_fraction must lie in (0, 1]")
        self.tracking.validate()
        if not 0 <= self.wide_fraction <= 1:
            raise DefinitionError(
                f"guidance.wide_fraction must lie in [0, 1], got {self.wide_fraction}"
            )
        if not 0 < self.wide_offset_fraction < 1:
            raise DefinitionError(
                "guidance.wide_offset_fraction must lie in (0, 1) (of the image width), got "
                f"{self.wide_offset_fraction}"
            )


@dataclass
class Observation:
    """What guidance sees at one update: only what a real system has."""

    time: float
    image: np.ndarray | None  # latest B-mode image (uint8, rows = depth)
    image_time: float
    mask: np.ndarray | None  # latest thyroid mask (uint8)
    thyroid_present: bool  # the segmenter's presence flag for that image
    contact_force_n: float  # measured force along probe z (positive pushing into tissue)
    lateral_spacing_m: float
    safety_action: int = 0  # the SafetySupervisor's action (0 NONE ... 4 STOP)


@dataclass
class ScanState:
    mode: Mode = Mode.SETTLE
    lobe: int = 0
    mode_start_t: float = 0.0
    n_start: float = 0.0  # step position at the start of the current motion
    direction: int = -1
    n_steps: float = 0.0
    last_check_index: int = 0
    checks_to_skip: int = 0
    armed: bool = False  # a lobe end counts only after a check found the thyroid present
    alpha_rad: float = 0.0
    y_corr_m: float = 0.0
    z_offset_m: float = 0.0
    alpha_cmd_rad: float = 0.0  # the commanded rotation, ramping toward alpha_rad
    y_cmd_m: float = 0.0  # the commanded lateral offset, ramping toward y_corr_m
    rule_states: tuple = ()  # each correction rule's own state (immutable values), this lobe
    last_t: float = 0.0
    transfer_from: np.ndarray | None = None  # (4, 4) pose at the start of a transfer
    recording: bool = False
    force_control: bool = True
    last_correction_t: float = -math.inf
    paused: bool = False  # the safety supervisor holds the motion (PAUSE or HOLD)
    paused_s: float = 0.0  # total time spent paused (s)
    window: PresenceWindow = field(default_factory=PresenceWindow)
    events: list[Event] = field(default_factory=list)
    ends_found: list[int] = field(default_factory=list)  # per lobe: how many ends found
    track: TrackState = field(default_factory=TrackState)  # the lobe's body (track_lobe)
    track_image_t: float = -math.inf  # image time of the last mask tracked
    tracked_mask: np.ndarray | None = None  # the lobe's body in that mask (None: not in it)
    sweep: int = 0  # of this lobe: 0 the paper's sweep, 1 and 2 the extra ones (wide lobe)
    recorded_frames: int = 0  # of this lobe's first sweep, tracked
    wide_frames: int = 0  # of those, the lobe touching both lateral border bands
    y_sweep_m: float = 0.0  # lateral offset of the extra sweeps (+ first, - second)
    image_width_m: float = 0.0  # of the latest mask
    y_centre_m: float = 0.0  # the lateral offset the first sweep ended at
    sweep_length_m: float = 0.0  # how far the first sweep travelled (bounds the extra ones)

    def __deepcopy__(self, memo):
        # Copied on every update and twice more inside Drake, so field by field: the scalars, the
        # mode and the rules' states are immutable, events are frozen (the copy's list shares
        # them, so a copy does not grow with the number of events), and the rest is copied as
        # deep as it goes.
        clone = copy.copy(self)
        clone.events = list(self.events)
        clone.ends_found = list(self.ends_found)
        clone.window = copy.deepcopy(self.window, memo)
        if self.transfer_from is not None:
            clone.transfer_from = self.transfer_from.copy()
        return clone


class ScanLogic:
    """Parameters and transitions of the guided scan; see the module docstring."""

    def __init__(
        self,
        params: GuidanceParams,
        placements: list[RigidTransform],
        *,
        rules: list | tuple = (),
        force_setpoint_n: float = 5.0,
    ):
        """
        Args:
            params: guidance parameters.
            placements: the initial probe pose X_WPinit of each lobe, in scan order.
            rules: the correction rules, in the order they are tried (:mod:`.rules`).
            force_setpoint_n: the controller's contact force setpoint (N): contact is detected
                on a descent at ``params.contact_force_fraction`` of it.
        """
        params.validate()
        for rule in rules:
            rule.validate()
        if len(placements) < 1:
            raise RsvError("a scan needs at least one lobe placement, got none")
        if not force_setpoint_n > 0:
            raise DefinitionError(f"force_setpoint_n must be positive, got {force_setpoint_n}")
        self.params = params
        self.rules = tuple(rules)
        self.force_setpoint_n = float(force_setpoint_n)
        self.placements = [RigidTransform(X) for X in placements]
        self.n_lobes = len(self.placements)

    def initial_state(self, t0: float = 0.0) -> ScanState:
        p = self.params
        return ScanState(
            mode_start_t=t0,
            window=PresenceWindow(p.presence_window_s, p.min_frames_in_window),
            ends_found=[0] * self.n_lobes,
            rule_states=self._rule_states(),
        )

    def _rule_states(self) -> tuple:
        return tuple(rule.initial_state() for rule in self.rules)

    # -- helpers -------------------------------------------------------------------------------
    def _enter(self, s: ScanState, mode: Mode, t: float) -> None:
        s.mode = mode
        s.mode_start_t = t
        s.n_start = s.n_steps

    def _event(self, s: ScanState, t: float, kind: str, **fields) -> None:
        s.events.append(Event(t, kind, s.lobe, fields))

    # -- the update ------------------------------------------------------------------------------
    def update(self, state: ScanState, obs: Observation) -> ScanState:
        """Advance the state machine by one observation; returns a new state (input untouched)."""
        s = copy.deepcopy(state)
        p = self.params
        t = obs.time
        dt = max(0.0, t - s.last_t)
        s.last_t = t
        if s.mode in (Mode.DONE, Mode.ABORTED):
            return s
        if obs.safety_action >= SAFETY_RETRACT:
            self._abort(s, t, obs.safety_action)
            return s
        pause_now = obs.safety_action >= SAFETY_PAUSE
        if s.paused or pause_now:
            # Stand still since the last update: shift every timer by the time paused.
            s.mode_start_t += dt
            s.last_correction_t += dt
            s.paused_s += dt
        if pause_now != s.paused:
            s.paused = pause_now
            name = _SAFETY_NAMES.get(obs.safety_action, "")
            self._event(s, t, "paused" if pause_now else "resumed", safety=name)
        if pause_now:
            return s
        s.alpha_cmd_rad = _ramp(s.alpha_cmd_rad, s.alpha_rad, math.radians(p.alpha_rate_deg_s) * dt)
        s.y_cmd_m = _ramp(s.y_cmd_m, s.y_corr_m, p.y_corr_rate_m_s * dt)
        if obs.mask is not None and s.mode in (Mode.SEEK_FIRST_END, Mode.RECORD):
            present = obs.thyroid_present
            if p.track_lobe and obs.image_time > s.track_image_t:
                s.track_image_t = obs.image_time
                s.image_width_m = obs.mask.shape[1] * obs.lateral_spacing_m
                s.tracked_mask, s.track = p.tracking.track(
                    obs.mask, obs.lateral_spacing_m, s.y_cmd_m, s.track
                )
                if s.mode is Mode.RECORD and s.sweep == 0 and s.track.present:
                    s.recorded_frames += 1
                    s.wide_frames += int(_touches_both_bands(s.tracked_mask))
            if p.track_lobe:
                present = s.track.present
            s.window.add(obs.image_time, present)

        if s.mode is Mode.SETTLE:
            s.force_control = True
            if t - s.mode_start_t >= p.settle_s:
                s.direction = -1
                s.last_check_index = 0
                s.armed = False
                s.window.clear()
                s.track, s.tracked_mask = TrackState(), None  # a new lobe is acquired afresh
                s.sweep, s.recorded_frames, s.wide_frames = 0, 0, 0
                self._enter(s, Mode.SEEK_FIRST_END, t)
        elif s.mode in (Mode.SEEK_FIRST_END, Mode.RECORD):
            self._sweep(s, obs)
        elif s.mode is Mode.LIFT_OFF:
            s.force_control = False
            s.z_offset_m = max(-p.lift_m, -(t - s.mode_start_t) * p.lift_speed_m_per_s)
            if s.z_offset_m <= -p.lift_m:
                if s.lobe + 1 < self.n_lobes:
                    s.transfer_from = self.desired_pose(s, t).GetAsMatrix4()
                    s.lobe += 1
                    s.n_steps, s.alpha_rad, s.y_corr_m = 0.0, 0.0, 0.0
                    s.alpha_cmd_rad, s.y_cmd_m = 0.0, 0.0
                    s.rule_states = self._rule_states()
                    s.last_correction_t = -math.inf
                    self._enter(s, Mode.TRANSFER, t)
                else:
                    self._enter(s, Mode.DONE, t)
                    self._event(s, t, "done")
        elif s.mode is Mode.TRANSFER:
            s.force_control = False
            start = RigidTransform(s.transfer_from)
            goal = self._pose(s.lobe, 0.0, 0.0, 0.0, -p.lift_m)
            if t - s.mode_start_t >= self._transfer_duration(start, goal):
                s.z_offset_m = -p.lift_m
                self._enter(s, Mode.DESCEND, t)
        elif s.mode is Mode.DESCEND:
            s.force_control = False
            s.z_offset_m = min(0.005, -p.lift_m + (t - s.mode_start_t) * p.descend_speed_m_per_s)
            # At the descent's end (5 mm past the placement) a thick, soft layer may still hold
            # the force under the contact threshold: touching is then enough, force control
            # presses on to the setpoint (a sampled neck with 13 mm of fat stalled at 2.9 N of
            # 3.0 N and waited out the scan's time limit).
            touching = s.z_offset_m >= 0.005 and obs.contact_force_n >= 0.25 * self.force_setpoint_n
            if touching or obs.contact_force_n >= p.contact_force_fraction * self.force_setpoint_n:
                s.force_control = True
                s.z_offset_m = 0.0
                self._event(s, t, "contact", force_n=float(obs.contact_force_n))
                self._enter(s, Mode.SETTLE, t)
        return s

    def _abort(self, s: ScanState, t: float, action: int) -> None:
        if s.recording:
            s.recording = False
            self._event(s, t, "recording_stop")
        s.force_control = False
        name = _SAFETY_NAMES.get(action, str(action))
        self._event(s, t, "aborted", safety=name, mode=s.mode.value)
        s.transfer_from = self.desired_pose(s, t).GetAsMatrix4()
        s.paused = False
        s.mode = Mode.ABORTED
        s.mode_start_t = t

    def desired_pose(self, s: ScanState, t: float) -> RigidTransform:
        """The probe pose guidance asks for now (paper's pose formula, plus lift and transfer)."""
        p = self.params
        if s.mode is Mode.ABORTED:  # no further motion: the pose at the abort
            return RigidTransform(s.transfer_from)
        if s.mode is Mode.TRANSFER:
            if s.paused:
                t = s.last_t  # standing still (the override holds the pose meanwhile)
            start = RigidTransform(s.transfer_from)
            goal = self._pose(s.lobe, 0.0, 0.0, 0.0, -p.lift_m)
            duration = self._transfer_duration(start, goal)
            frac = min(1.0, (t - s.mode_start_t) / duration)
            q = start.rotation().ToQuaternion().slerp(frac, goal.rotation().ToQuaternion())
            pos = (1 - frac) * start.translation() + frac * goal.translation()
            return RigidTransform(RotationMatrix(q), pos)
        return self._pose(s.lobe, s.n_steps, s.y_cmd_m, s.alpha_cmd_rad, s.z_offset_m)

    def _pose(self, lobe, n_steps, y_corr, alpha, z_offset) -> RigidTransform:
        return probe_target_pose(
            self.placements[lobe],
            step_m=self.params.step_m,
            n_steps=n_steps,
            y_corr_m=y_corr,
            alpha_rad=alpha,
            z_offset_m=z_offset,
        )

    def _transfer_duration(self, start: RigidTransform, goal: RigidTransform) -> float:
        distance = np.linalg.norm(goal.translation() - start.translation())
        return max(1.0, distance / self.params.transfer_speed_m_per_s)

    def _sweep(self, s: ScanState, obs: Observation) -> None:
        p = self.params
        t = obs.time
        s.force_control = True
        travelled = (t - s.mode_start_t) * p.speed_m_per_s
        s.n_steps = s.n_start + s.direction * travelled / p.step_m
        index = int(math.floor(travelled / p.step_m))
        if index > s.last_check_index:
            s.last_check_index = index
            if s.checks_to_skip > 0:
                s.checks_to_skip -= 1
                s.window.clear()
            else:
                present = s.window.present(obs.image_time)
                if present:
                    s.armed = True
                # An extra sweep (wide lobe) goes no farther than the first sweep did, plus two
                # steps: it covers the same stretch of neck, never beyond.
                limit = p.max_travel_m if s.sweep == 0 else s.sweep_length_m + 2 * p.step_m
                if (present is False and s.armed) or travelled >= limit:
                    self._lobe_end(s, t, present is False and s.armed)
                    return
        if t - s.last_correction_t >= p.correction_period_s and obs.image is not None:
            self._correct(s, obs)

    def _lobe_end(self, s: ScanState, t: float, found: bool) -> None:
        if not found and s.sweep > 0:
            self._event(s, t, "extra_sweep_limit", message="the first sweep's length reached")
        elif not found:
            self._event(s, t, "travel_limit", message="no lobe end within max_travel_m")
        elif self.params.track_lobe and not self.params.tracking.end_confirmed(s.track):
            # The lobe left the view at full size: a dropout or a lost track, not a pole.
            last = 0 if s.track.body is None else s.track.body.area_px
            self._event(
                s,
                t,
                "end_unconfirmed",
                message="the lobe left the view without tapering: not counted as an end",
                last_area_px=int(last),
                max_area_px=int(s.track.max_area_px),
            )
            found = False
        if s.mode is Mode.SEEK_FIRST_END:
            s.ends_found[s.lobe] += int(found)
            self._event(s, t, "first_end", n_steps=float(s.n_steps))
            s.direction = +1
            s.last_check_index = 0
            s.checks_to_skip = 1
            s.armed = False
            s.window.clear()
            s.recording = True
            self._event(s, t, "recording_start")
            self._enter(s, Mode.RECORD, t)
        elif s.sweep > 0:
            self._event(s, t, "extra_sweep_end", sweep=s.sweep, n_steps=float(s.n_steps))
            if s.sweep == 1:
                self._extra_sweep(s, t, s.y_centre_m - s.y_sweep_m)
            else:
                self._stop_recording(s, t)
        else:
            s.ends_found[s.lobe] += int(found)
            self._event(s, t, "second_end", n_steps=float(s.n_steps))
            if self.params.track_lobe and s.recorded_frames:
                self._event(
                    s,
                    t,
                    "lobe_width",
                    frames_touching_both_borders=int(s.wide_frames),
                    frames=int(s.recorded_frames),
                )
            wide = self._wide(s)
            if wide is not None:
                self._event(s, t, "wide_lobe", **wide)
                s.y_sweep_m = wide["offset_mm"] * 1e-3
                s.y_centre_m = s.y_corr_m
                s.sweep_length_m = abs(s.n_steps - s.n_start) * self.params.step_m
                self._extra_sweep(s, t, s.y_centre_m + s.y_sweep_m)
            else:
                self._stop_recording(s, t)

    def _stop_recording(self, s: ScanState, t: float) -> None:
        s.recording = False
        self._event(s, t, "recording_stop")
        self._enter(s, Mode.LIFT_OFF, t)

    def _wide(self, s: ScanState) -> dict | None:
        """The wide-lobe figures when the lobe was wider than the image, else None."""
        p = self.params
        if not p.track_lobe or p.wide_fraction <= 0 or s.recorded_frames == 0:
            return None
        fraction = s.wide_frames / s.recorded_frames
        if fraction < p.wide_fraction or s.image_width_m <= 0:
            return None
        return {
            "frames_touching_both_borders": int(s.wide_frames),
            "frames": int(s.recorded_frames),
            "offset_mm": float(p.wide_offset_fraction * s.image_width_m * 1e3),
        }

    def _extra_sweep(self, s: ScanState, t: float, y_corr_m: float) -> None:
        """Shift sideways (the ramp) and sweep back over the lobe, still recording."""
        s.sweep += 1
        s.y_corr_m = max(-0.08, min(0.08, y_corr_m))
        s.direction = -s.direction
        s.last_check_index = 0
        s.checks_to_skip = 1
        s.armed = False
        s.window.clear()
        self._event(s, t, "extra_sweep", sweep=s.sweep, y_corr_mm=s.y_corr_m * 1e3)
        self._enter(s, Mode.RECORD, t)

    def _correct(self, s: ScanState, obs: Observation) -> None:
        """One correction iteration: the rules in order until one changes the targets."""
        t = obs.time
        states = list(s.rule_states)
        mask = s.tracked_mask if self.params.track_lobe else obs.mask
        if self.params.track_lobe and mask is None and obs.mask is not None:
            mask = np.zeros_like(obs.mask)  # the lobe is not in view: nothing to centre on
        for i, rule in enumerate(self.rules):
            if s.sweep > 0 and rule.name == "centering":
                continue  # the extra sweeps keep their sideways offset
            inputs = CorrectionInputs(
                time=t,
                image=obs.image,
                mask=mask,
                lateral_spacing_m=obs.lateral_spacing_m,
                alpha_rad=s.alpha_rad,
                y_corr_m=s.y_corr_m,
                alpha_cmd_rad=s.alpha_cmd_rad,
                y_cmd_m=s.y_cmd_m,
            )
            correction, states[i] = rule.correct(inputs, states[i])
            for kind, fields in correction.events:
                self._event(s, t, kind, **fields)
            changed = False
            if correction.alpha_rad is not None and correction.alpha_rad != s.alpha_rad:
                s.alpha_rad, changed = float(correction.alpha_rad), True
            if correction.y_corr_m is not None and correction.y_corr_m != s.y_corr_m:
                refused = self._off_the_lobe(s, obs, float(correction.y_corr_m))
                if refused:
                    self._event(s, t, "correction_refused", rule=rule.name, message=refused)
                    s.last_correction_t = t
                    break
                s.y_corr_m, changed = float(correction.y_corr_m), True
            if changed:
                s.last_correction_t = t
                break
        s.rule_states = tuple(states)

    def _off_the_lobe(self, s: ScanState, obs: Observation, y_corr_m: float) -> str | None:
        """Why a sideways correction to ``y_corr_m`` would move the probe off the tracked lobe
        (its centroid would leave the image's central 80 %), or None."""
        if not self.params.track_lobe or s.track.body is None or not s.track.present:
            return None
        width = obs.mask.shape[1] if obs.mask is not None else None
        if not width:
            return None
        col = s.track.body.col - (y_corr_m - s.y_cmd_m) / obs.lateral_spacing_m
        if 0.1 * width <= col <= 0.9 * width:
            return None
        return (
            f"a shift to y_corr {y_corr_m * 1e3:.1f} mm would put the tracked lobe's centre at "
            f"column {col:.0f} of {width}: off the lobe it follows"
        )


def _touches_both_bands(mask: np.ndarray | None, band_fraction: float = 0.04) -> bool:
    """Whether a mask has thyroid in both lateral border bands (the lobe is wider than it)."""
    if mask is None:
        return False
    width = mask.shape[1]
    band = max(1, int(round(band_fraction * width)))
    return bool(np.any(mask[:, :band]) and np.any(mask[:, width - band :]))


def _ramp(current: float, target: float, max_step: float) -> float:
    """Move ``current`` toward ``target`` by at most ``max_step``."""
    return current + max(-max_step, min(max_step, target - current))
