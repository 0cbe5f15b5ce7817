import math

import numpy as np
import pytest
from pydrake.math import RigidTransform

from rsv_drake.errors import RsvError
from rsv_drake.guidance.lobe_centering import LobeCentering
from rsv_drake.guidance.rules import correction_setting
from rsv_drake.guidance.scan_logic import GuidanceParams, Mode, Observation, ScanLogic

DY = 0.15e-3


def _logic(placements, corrections="none", guidance=None, **centering):
    """ScanLogic with the paper's setting ``corrections``; ``centering`` sets LobeCentering
    fields."""
    rules = correction_setting(corrections)
    for rule in rules:
        if isinstance(rule, LobeCentering):
            for k, v in centering.items():
                setattr(rule, k, v)
    return ScanLogic(guidance or GuidanceParams(), placements, rules=rules)


def _run(logic, lobes, *, t_end=200.0, dt=1 / 30, false_region=None, dropout=None, half_max=45):
    """Drive the logic with a 1D world: lobe k has thyroid for probe x in lobes[k], its section
    tapering to nothing over the last 10 mm toward each pole. ``false_region`` (lo, hi): a
    segmenter's false body at the image border for probe x in that range, on every lobe;
    ``dropout`` (lo, hi): the lobe's mask is empty there (a segmentation dropout)."""
    s = logic.initial_state(0.0)
    trace = []
    t = 0.0
    while t < t_end and s.mode is not Mode.DONE:
        X = logic.desired_pose(s, t)
        x = X.translation()[0] - logic.placements[s.lobe].translation()[0]
        lo, hi = lobes[s.lobe]
        present = lo <= x <= hi
        lifted = s.z_offset_m < -1e-3
        mask = np.zeros((50, 250), np.uint8)
        if dropout is not None and dropout[0] <= x <= dropout[1]:
            present = False
        if present and not lifted:
            half = max(1, int(round(half_max * min(1.0, (x - lo) / 0.01, (hi - x) / 0.01))))
            mask[10:30, 125 - half : 125 + half] = 1
        if false_region is not None and false_region[0] <= x <= false_region[1] and not lifted:
            mask[5:20, 0:12] = 1
            present = True
        force = 5.0 if s.z_offset_m >= 0 else 0.0
        obs = Observation(
            t, np.full((50, 250), 128, np.uint8), t, mask, present and not lifted, force, DY
        )
        s = logic.update(s, obs)
        trace.append((t, s.mode, x, s.recording, s.y_cmd_m))
        t += dt
    return s, trace


def test_two_lobes_complete_with_both_ends_and_full_coverage():
    p = GuidanceParams()
    placements = [RigidTransform([0.5, -0.02, 0.1]), RigidTransform([0.5, 0.02, 0.1])]
    logic = ScanLogic(p, placements)
    lobes = [(-0.021, 0.027), (-0.030, 0.018)]
    s, trace = _run(logic, lobes)
    assert s.mode is Mode.DONE
    assert s.ends_found == [2, 2]
    kinds = [e.kind for e in s.events]
    assert kinds.count("first_end") == 2 and kinds.count("second_end") == 2
    for k, (lo, hi) in enumerate(lobes):
        xs = [x for (t, m, x, rec, *_) in trace if rec and _lobe_at(trace, t, s) == k]
        assert min(xs) < lo and max(xs) > hi  # the recording spans the whole lobe
        assert min(xs) > lo - 2 * p.step_m - 1e-9  # and stops within two steps past each end
        assert max(xs) < hi + 2 * p.step_m + 1e-9


def _lobe_at(trace, t, s):
    # Events carry the lobe; recording intervals lie between recording_start/stop of each lobe.
    starts = [e for e in s.events if e.kind == "recording_start"]
    stops = [e for e in s.events if e.kind == "recording_stop"]
    for a, b in zip(starts, stops, strict=True):
        if a.time <= t <= b.time:
            return a.lobe
    return -1


def test_first_motion_goes_along_minus_x_and_lift_off_releases_force():
    logic = _logic([RigidTransform([0.5, 0, 0.1])])
    s, trace = _run(logic, [(-0.01, 0.01)])
    seek = [x for (t, m, x, r, *_) in trace if m is Mode.SEEK_FIRST_END]
    assert seek[-1] < seek[0] <= 0
    lift = [e for e in s.events if e.kind == "done"]
    assert lift and s.force_control is False and s.z_offset_m == pytest.approx(-0.03)


def test_centering_correction_is_clamped():
    logic = _logic([RigidTransform()], "centering", y_corr_max_m=0.004)
    s = logic.initial_state()
    s.mode = Mode.SEEK_FIRST_END
    mask = np.zeros((50, 250), np.uint8)
    mask[10:30, 150:250] = 1  # right band only, outer edge at column 150
    for i in range(10):
        obs = Observation(1.0 + i, np.full((50, 250), 128, np.uint8), 1.0 + i, mask, True, 5.0, DY)
        s = logic.update(s, obs)
    assert s.y_corr_m == pytest.approx(0.004)
    assert any(e.kind == "centering" for e in s.events)


def test_none_corrections_never_correct():
    logic = _logic([RigidTransform()])
    s = logic.initial_state()
    s.mode = Mode.SEEK_FIRST_END
    mask = np.zeros((50, 250), np.uint8)
    mask[:, 200:] = 1
    s = logic.update(s, Observation(1.0, np.zeros((50, 250), np.uint8), 1.0, mask, True, 5, DY))
    assert s.y_corr_m == 0 and s.alpha_rad == 0


def test_bad_parameters():
    with pytest.raises(RsvError, match="corrections must be one of"):
        correction_setting("sideways")
    with pytest.raises(RsvError, match="guidance.step_m must be positive"):
        ScanLogic(GuidanceParams(step_m=0.0), [RigidTransform()])
    with pytest.raises(RsvError, match="placement"):
        ScanLogic(GuidanceParams(), [])


def test_update_does_not_mutate_input_state():
    logic = ScanLogic(GuidanceParams(), [RigidTransform()])
    s0 = logic.initial_state()
    logic.update(s0, Observation(5.0, None, 5.0, None, False, 5.0, DY))
    assert s0.mode is Mode.SETTLE and math.isclose(s0.mode_start_t, 0.0)


def test_corrections_are_ramped_not_stepped():
    p = GuidanceParams(alpha_rate_deg_s=10.0, y_corr_rate_m_s=0.01)
    logic = _logic([RigidTransform()], "centering", p, max_step_m=0.05)
    s = logic.initial_state()
    s.mode = Mode.SEEK_FIRST_END
    s.last_t = 1.0
    mask = np.zeros((50, 250), np.uint8)
    mask[10:30, 150:250] = 1
    s = logic.update(s, Observation(1.0, np.full((50, 250), 128, np.uint8), 1.0, mask, True, 5, DY))
    target = s.y_corr_m
    assert target > 0.005 and s.y_cmd_m == 0.0
    s = logic.update(s, Observation(1.1, None, 1.1, None, True, 5, DY))
    assert s.y_cmd_m == pytest.approx(0.001)  # 10 mm/s for 0.1 s
    y = logic.desired_pose(s, 1.1).translation()[1]
    assert y == pytest.approx(0.001)


def test_ends_are_armed_only_after_the_thyroid_was_seen():
    # Placement 1 cm beyond the lobe's +x pole: seeking along -x must not stop at once.
    logic = _logic([RigidTransform([0.5, 0, 0.1])])
    s, trace = _run(logic, [(-0.05, -0.01)])
    assert s.mode is Mode.DONE and s.ends_found == [2]
    rec = [x for (t, m, x, r, *_) in trace if r]
    assert min(rec) < -0.05 and max(rec) > -0.01


def _centering_after_one_check(mask, track_lobe=False, **params):
    """The centering rule's first correction on ``mask`` (on the whole mask by default: the
    rule itself; ``track_lobe``: on the tracked lobe's body)."""
    logic = _logic([RigidTransform()], "centering", GuidanceParams(track_lobe=track_lobe), **params)
    s = logic.initial_state()
    s.mode = Mode.SEEK_FIRST_END
    s.last_t = 1.0
    img = np.full(mask.shape, 128, np.uint8)
    return logic.update(s, Observation(1.0, img, 1.0, mask, True, 5, DY)).y_corr_m


def test_centering_ignores_slivers_and_limits_each_step():
    # A lobe touching the right border only: its outer (left) edge goes to 6 % of the width.
    mask = np.zeros((50, 250), np.uint8)
    mask[10:30, 150:250] = 1  # 16 % of the image
    free = _centering_after_one_check(mask, max_step_m=1.0)
    assert free > 0.005  # what the paper's rule asks for in one go
    assert _centering_after_one_check(mask) == pytest.approx(0.005)  # at most 5 mm per check
    sliver = np.zeros((50, 250), np.uint8)
    sliver[10:20, 240:250] = 1  # 0.8 % of the image: a pole's tip or a false positive
    assert _centering_after_one_check(sliver) == 0.0
    assert _centering_after_one_check(sliver, min_area_fraction=0.0) != 0.0


def test_state_copies_share_the_frozen_events_and_nothing_mutable():
    import copy
    import dataclasses
    import enum

    from rsv_drake.events import Event

    logic = ScanLogic(GuidanceParams(), [RigidTransform()], rules=correction_setting("both"))
    s = logic.initial_state()
    s.events.append(Event(0.5, "first_end", 0, {"n_steps": -7.0}))
    s.transfer_from = np.eye(4)
    c = copy.deepcopy(s)
    assert np.array_equal(c.transfer_from, s.transfer_from) and c.mode == s.mode
    assert c.events[0] is s.events[0] and c.events is not s.events
    c.events.append(Event(1.0, "second_end", 0))
    c.ends_found[0] += 1
    c.transfer_from[0, 3] = 1.0
    assert len(s.events) == 1 and s.ends_found == [0] and s.transfer_from[0, 3] == 0.0
    assert c.window is not s.window
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.events[0].kind = "changed"
    # Every field that can change in place is a new object in the copy (a field added later
    # that the copy forgets fails here).
    immutable = (int, float, bool, str, enum.Enum, type(None), tuple)
    assert all(  # the rules' states are immutable values
        dataclasses.is_dataclass(v) and v.__dataclass_params__.frozen or v is None
        for v in s.rule_states
    )
    for f in dataclasses.fields(s):
        value = getattr(s, f.name)
        frozen = dataclasses.is_dataclass(value) and value.__dataclass_params__.frozen
        if not isinstance(value, immutable) and not frozen:
            assert getattr(c, f.name) is not value, f.name
    s.window.add(0.1, True)
    w = copy.deepcopy(s.window)
    w.add(0.2, False)
    assert len(s.window._frames) == 1 and len(w._frames) == 2
    assert (w.window_s, w.min_frames) == (s.window.window_s, s.window.min_frames)


def _centering_run(follows: bool, **params):
    """Seek for 4 s over a lobe touching the right border: anatomy (its image column moves
    with -y_cmd / DY) or a region that keeps its place in the image whatever the probe does."""
    logic = _logic([RigidTransform()], "centering", **params)
    s = logic.initial_state()
    s.mode, s.last_t = Mode.SEEK_FIRST_END, 1.0
    img = np.full((50, 250), 128, np.uint8)
    t = 1.0
    while t < 5.0:
        edge = int(round(150 - s.y_cmd_m / DY)) if follows else 150
        mask = np.zeros((50, 250), np.uint8)
        mask[10:30, max(edge, 0) :] = 1
        s = logic.update(s, Observation(t, img, t, mask, True, 5.0, DY))
        t += 1 / 30
    return s


def test_centering_stops_chasing_a_region_that_does_not_follow_the_probe():
    # the paper's rule (the default) keeps shifting 5 mm a correction after a probe-fixed region
    chased = _centering_run(False)
    assert chased.y_corr_m >= 0.03 and not any(e.kind == "warning" for e in chased.events)
    # with the response check the second correction sees the region stay put and stops
    s = _centering_run(False, min_response=0.5)
    assert s.y_corr_m == pytest.approx(0.005) and s.rule_states[0].off
    (warning,) = [e for e in s.events if e.kind == "warning"]
    assert warning.get("rule") == "centering"
    assert "centering off for this lobe" in warning.get("message") and "0%" in warning.describe()
    # anatomy follows the probe: the check never fires and the lobe is centred as before
    real = _centering_run(True, min_response=0.5)
    plain = _centering_run(True)
    assert not real.rule_states[0].off and real.y_corr_m == plain.y_corr_m > 0.005
    assert [e.fields for e in real.events] == [e.fields for e in plain.events]


def test_centering_response_parameters_are_checked():
    for bad in (0.0, 1.5, float("nan")):
        with pytest.raises(RsvError, match="LobeCentering.min_response"):
            _logic([RigidTransform()], "centering", min_response=bad)
    with pytest.raises(RsvError, match="response_min_move_m"):
        _logic([RigidTransform()], "centering", response_min_move_m=0.0)


def test_centering_on_the_largest_body_ignores_a_separate_border_region():
    mask = np.zeros((50, 250), np.uint8)
    mask[10:40, 60:190] = 1  # the lobe, centred
    mask[5:15, 240:250] = 1  # a separate false region in the right band (8 % of the lobe)
    assert _centering_after_one_check(mask, min_area_fraction=0.0) != 0.0
    on_lobe = _centering_after_one_check(mask, min_area_fraction=0.0, largest_body=True)
    assert on_lobe == 0.0
    assert _centering_after_one_check(mask, track_lobe=True, min_area_fraction=0.0) == 0.0


def test_a_false_region_at_the_border_neither_keeps_the_lobe_present_nor_pulls_the_probe():
    # A false body at the image's left border from 5 mm inside the right lobe's lower pole to
    # 25 mm past it. The paper's whole-mask rules: "present" stays true past the pole and the
    # centering shifts toward the false body. Tracking the lobe: the end is found at the pole.
    placements = [RigidTransform([0.5, -0.02, 0.1])]
    lobes = [(-0.021, 0.027)]
    false = (0.022, 0.052)
    paper = GuidanceParams(track_lobe=False)
    s, trace = _run(_logic(placements, "centering", paper), lobes, false_region=false)
    far = max(x for (t, m, x, rec, *_) in trace if rec)
    assert far > 0.05  # the sweep ran on past the pole, on the false region
    s, trace = _run(_logic(placements, "centering"), lobes, false_region=false)
    assert s.mode is Mode.DONE and s.ends_found == [2]
    assert max(x for (t, m, x, rec, *_) in trace if rec) < lobes[0][1] + 2 * 0.005 + 1e-9
    assert not [e for e in s.events if e.kind == "centering"]  # the lobe stays centred


def test_an_end_is_counted_only_where_the_lobe_tapered():
    # The mask drops out 10-16 mm into the sweep at the lobe's full width: the sweep ends there
    # (all of the last second without thyroid), but the end is not counted.
    placements = [RigidTransform([0.5, -0.02, 0.1])]
    s, _ = _run(_logic(placements), [(-0.021, 0.027)], dropout=(0.004, 0.010))
    kinds = [e.kind for e in s.events]
    assert "end_unconfirmed" in kinds
    assert s.ends_found == [1]  # the first end (a pole) counts, the dropout does not


def test_a_shift_that_would_leave_the_tracked_lobe_is_refused():
    from rsv_drake.guidance.lobe_tracking import TrackState
    from rsv_drake.guidance.scan_logic import ScanState

    logic = _logic([RigidTransform([0.5, -0.02, 0.1])], "centering")
    mask = np.zeros((50, 250), np.uint8)
    mask[10:30, 100:150] = 1
    obs = Observation(1.0, np.full((50, 250), 128, np.uint8), 1.0, mask, True, 5.0, DY)
    s = ScanState()
    _, s.track = logic.params.tracking.track(mask, DY, 0.0, TrackState())
    assert logic._off_the_lobe(s, obs, 0.003) is None  # 20 columns: still in view
    why = logic._off_the_lobe(s, obs, 0.015)  # 100 columns: the centre leaves the image
    assert why is not None and "off the lobe it follows" in why


def test_a_lobe_wider_than_the_image_gets_two_overlapping_extra_sweeps():
    # The lobe's section fills the whole 250-column image over most of its length: after its
    # second end the probe sweeps back 40 % of the image width (15 mm) to one side and forth
    # again to the other, still recording; the ends counted are the lobe's two.
    placements = [RigidTransform([0.5, -0.02, 0.1])]
    s, trace = _run(_logic(placements, "both"), [(-0.021, 0.027)], half_max=125)
    kinds = [e.kind for e in s.events]
    assert s.mode is Mode.DONE and s.ends_found == [2]
    assert kinds.count("wide_lobe") == 1 and kinds.count("extra_sweep") == 2
    (wide,) = [e for e in s.events if e.kind == "wide_lobe"]
    assert wide.fields["offset_mm"] == pytest.approx(0.4 * 250 * DY * 1e3)
    ys = [y for (t, m, x, rec, y) in trace if rec]
    assert max(ys) == pytest.approx(0.015, abs=1e-4) and min(ys) == pytest.approx(-0.015, abs=1e-4)
    # a lobe narrower than the image, or wide_fraction 0 (off): one sweep
    s, _ = _run(_logic(placements, "both"), [(-0.021, 0.027)])
    assert "extra_sweep" not in [e.kind for e in s.events]
    off = GuidanceParams(wide_fraction=0.0)
    s, _ = _run(_logic(placements, "both", off), [(-0.021, 0.027)], half_max=125)
    assert "extra_sweep" not in [e.kind for e in s.events]


def test_a_descent_onto_a_soft_thick_layer_that_stalls_below_the_threshold_still_makes_contact():
    # The force saturates at 2.9 N (the threshold is 3 N) once the descent reaches its end.
    p = GuidanceParams()
    placements = [RigidTransform([0.5, -0.02, 0.1]), RigidTransform([0.5, 0.02, 0.1])]
    logic = ScanLogic(p, placements)
    s = logic.initial_state(0.0)
    s.mode, s.lobe, s.z_offset_m, s.mode_start_t = Mode.DESCEND, 1, -p.lift_m, 0.0
    img = np.full((50, 250), 128, np.uint8)
    t = 0.0
    while s.mode is Mode.DESCEND and t < 30.0:
        t += 1 / 30
        force = 2.9 if s.z_offset_m >= 0.0 else 0.0
        s = logic.update(s, Observation(t, img, t, None, False, force, DY))
    assert s.mode is Mode.SETTLE and s.force_control
    assert [e.kind for e in s.events] == ["contact"]
