"""The lobe tracker: acquire the placed-on lobe, follow it as the probe moves, ignore other bodies,
confirm ends only where the lobe tapered."""

from __future__ import annotations

import numpy as np
import pytest

from rsv_drake.errors import RsvError
from rsv_drake.guidance.lobe_tracking import LobeTracker, TrackState

DY = 0.15e-3  # m per column
TRACKER = LobeTracker()


def _mask(*boxes):
    m = np.zeros((100, 254), np.uint8)
    for r0, r1, c0, c1 in boxes:
        m[r0:r1, c0:c1] = 1
    return m


def test_acquires_the_body_under_the_probe_then_follows_it_not_a_bigger_newcomer():
    lobe, other = (30, 70, 90, 160), (10, 40, 200, 254)
    body, s = TRACKER.track(_mask(lobe, (5, 15, 0, 20)), DY, 0.0, TrackState())
    assert s.present and body[50, 120] == 1 and body[10, 10] == 0  # the lobe, not the sliver
    # A narrow lobe under the probe beside a bigger other lobe at the border: the one under it.
    body, _ = TRACKER.track(_mask((30, 70, 110, 150), (20, 90, 170, 254)), DY, 0.0, TrackState())
    assert body[50, 130] == 1 and body[50, 200] == 0
    # Next frame: a bigger false body appears at the border; the lobe stays tracked.
    body, s = TRACKER.track(_mask(lobe, other, (0, 100, 230, 254)), DY, 0.0, s)
    assert body[50, 120] == 1 and body[20, 240] == 0
    assert s.max_area_px == 40 * 70


def test_follows_the_lobe_through_the_probe_s_sideways_motion():
    # Moving the probe 6 mm toward +y moves the anatomy 40 columns toward column 0; a distractor
    # stays where the lobe was.
    _, s = TRACKER.track(_mask((30, 70, 100, 160)), DY, 0.0, TrackState())
    moved = _mask((30, 70, 60, 120), (30, 70, 165, 225))
    body, s = TRACKER.track(moved, DY, 0.006, s)
    assert s.present and body[50, 90] == 1 and body[50, 200] == 0


def test_a_body_too_far_from_the_lobe_is_another_structure():
    _, s = TRACKER.track(_mask((30, 70, 100, 160)), DY, 0.0, TrackState())
    body, s2 = TRACKER.track(_mask((30, 70, 200, 254)), DY, 0.0, s)  # 15 mm away, no motion
    assert body is None and not s2.present and s2.misses == 1
    assert s2.body == s.body  # re-acquired only near where the lobe was last seen
    body, s3 = TRACKER.track(_mask((30, 70, 140, 200)), DY, 0.0, s2)  # 6 mm: within 10
    assert s3.present and body[50, 170] == 1


def test_an_end_is_confirmed_only_after_the_section_tapered():
    _, s = TRACKER.track(_mask((30, 70, 100, 160)), DY, 0.0, TrackState())
    assert not TRACKER.end_confirmed(s)  # it left at full size: a dropout
    _, s = TRACKER.track(_mask((40, 60, 120, 140)), DY, 0.0, s)  # a sixth of the section
    _, s = TRACKER.track(_mask(), DY, 0.0, s)
    assert not s.present and TRACKER.end_confirmed(s)
    assert not TRACKER.end_confirmed(TrackState())


def test_parameters_are_checked():
    for field, bad in (
        ("min_area_fraction", 0.0),
        ("max_jump_m", -1.0),
        ("reacquire_m", float("nan")),
        ("pole_area_fraction", 1.5),
        ("isthmus_fraction", 1.0),
        ("isthmus_min_m", -1.0),
    ):
        with pytest.raises(RsvError, match=f"tracking.{field}"):
            LobeTracker(**{field: bad}).validate()


def test_a_lobe_that_splits_and_merges_again_stays_the_lobe():
    # A cyst cuts the lobe in two unequal pieces whose centroids lie far from the lobe's; the
    # lobe is both pieces (the earlier rule, nearest centroid, lost it), then one body again.
    _, s = TRACKER.track(_mask((30, 70, 40, 200)), DY, 0.0, TrackState())
    body, s = TRACKER.track(
        _mask((30, 70, 40, 80), (30, 70, 86, 200), (5, 15, 240, 254)), DY, 0.0, s
    )
    assert s.present and body[50, 60] == 1 and body[50, 150] == 1 and body[10, 245] == 0
    body, s = TRACKER.track(_mask((30, 70, 40, 200)), DY, 0.0, s)
    assert s.present and body.sum() == 40 * 160


def _gland(lobe_cols, other_cols, isthmus_rows=(30, 36)):
    """A lobe and the other lobe joined by a thin isthmus: one connected body."""
    m = _mask((30, 80, *lobe_cols), (30, 80, *other_cols))
    m[
        isthmus_rows[0] : isthmus_rows[1],
        min(lobe_cols[1], other_cols[1]) : max(lobe_cols[0], other_cols[0]),
    ] = 1
    return m


def test_the_other_lobe_joined_by_the_isthmus_is_cut_off_at_its_thinnest():
    # The lobe (columns 150-230) and the other lobe's medial part (0-60) joined by a 6-row
    # isthmus: the tracked body is the lobe and the isthmus up to the cut, not the other lobe.
    m = _gland((150, 230), (0, 60))
    body, s = TRACKER.track(m, DY, 0.0, TrackState())  # acquired at the image centre (127)
    assert body[50, 200] == 1 and body[50, 30] == 0 and body[33, 100] == 1
    assert s.body.box[1] == 230 and 60 < s.body.box[0] <= 150
    cols = body.sum(axis=0)
    assert s.body.col == pytest.approx((np.arange(254) * cols).sum() / cols.sum())
    assert s.body.area_px == int(body.sum())
    # Followed as the probe moves: the anatomy shifts 40 columns; still the same lobe.
    body, s = TRACKER.track(_gland((110, 190), (0, 20)), DY, 0.006, s)
    assert body[50, 150] == 1 and body[50, 10] == 0
    # A lone lobe (no second run of lobe-thick columns) is never cut, its isthmus kept.
    lone = _mask((30, 80, 150, 230))
    lone[30:36, 60:150] = 1
    body, _ = TRACKER.track(lone, DY, 0.0, TrackState())
    assert body.sum() == lone.sum()
    # isthmus_fraction 0: the whole connected body, as before.
    body, _ = LobeTracker(isthmus_fraction=0.0).track(m, DY, 0.0, TrackState())
    assert body.sum() == m.sum()


def test_the_lobe_chosen_is_the_one_where_the_lobe_was():
    # The probe sits over the isthmus: the lobe tracked before (left of it) is kept, though the
    # other lobe is bigger in view.
    _, s = TRACKER.track(_mask((30, 80, 20, 90)), DY, 0.0, TrackState())
    body, s = TRACKER.track(_gland((20, 90), (150, 254)), DY, 0.0, s)
    assert body[50, 50] == 1 and body[50, 200] == 0
