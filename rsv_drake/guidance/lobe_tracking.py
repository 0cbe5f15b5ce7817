"""Which body of the thyroid mask is the lobe being scanned (ours, not the paper's).

The paper's guidance reads the whole mask: any labelled pixel keeps "thyroid present" true and
pulls the centering. A segmenter adds false regions (QuickNAT, near a lobe pole, in the bright
band over shallow carotid and jugular vessels at the image border); fed the whole mask, the
centering rule shifts the probe onto them, they keep the lobe "present" past its pole and an end
is declared far beyond it (issue 22). A lobe is one organ that moves through the image only as
the probe moves, so it is tracked from frame to frame:

- **Acquire**: of the first bodies of at least ``min_area_fraction`` of the image seen on a lobe,
  the one nearest the image centre (the operator placed the probe on the lobe; a narrow lobe
  near the midline shares the view with the other lobe), among those at least a quarter of the
  largest.
- **Follow**: in each new mask, every body that meets the tracked lobe's box of the last frame,
  moved by the probe's commanded sideways motion since (moving the probe by +dy moves the
  anatomy by -dy in the image) and grown by ``max_jump_m`` sideways: connected to what was
  tracked before, so a lobe that splits (a cyst, a dropout) and merges again stays the lobe, and
  a region apart from it does not join. Less than ``min_area_fraction`` of the image: the lobe is
  not in this frame (a miss).
- **Re-acquire** after misses (past a pole, after the reversal at the first end): only a body
  within ``reacquire_m`` of where the lobe was last seen, never a distant false region.
- **Cut at the isthmus**: at the isthmus's level the lobe, the isthmus and the other lobe are one
  connected body. Its thickness per image column (rows of thyroid) has a run of lobe-thick
  columns (at least ``isthmus_fraction`` of its thickest column) per lobe in view; the lobe is
  the run nearest where it was (the image centre when acquiring), and the body is cut at the
  thinnest column between that run and each other run. The tracked body keeps the lobe and its
  half of the isthmus, so the centering's both-borders case (centre of mass to the image centre)
  is not pulled onto the other lobe: one neck's probe walked 27 mm medially and rotated 30 deg
  chasing it, and its lobe read -13 %.

Decisions built on it (:mod:`rsv_drake.guidance.scan_logic`, :mod:`lobe_centering`): presence is
the tracked body's presence; centering aligns the tracked body only and refuses a shift that
would put it outside the image's central part; an end counts in ``ends_found`` only when it is
confirmed, i.e. the lobe's cross-section had tapered (its last tracked area at most
``pole_area_fraction`` of the largest seen on the lobe) before it left the view: a pole, not a
segmentation dropout in the lobe's middle.

Anatomical plausibility is judged by continuity and the operator's placement only: the mask
alone does not show the carotid or the trachea.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rsv_drake.errors import DefinitionError
from rsv_drake.imaging.components import connected_components


@dataclass(frozen=True)
class Body:
    """A connected body of a mask: centroid (column, row), area, box [c0, c1) x [r0, r1) (px)."""

    col: float
    row: float
    area_px: int
    box: tuple[int, int, int, int]  # c0, c1, r0, r1


@dataclass(frozen=True)
class TrackState:
    """Per lobe: the last tracked body, the lateral command when it was seen, the largest
    cross-section so far, the misses since and the tracked area of the last frame it was in."""

    body: Body | None = None
    y_cmd_m: float = 0.0
    max_area_px: int = 0
    misses: int = 0
    present: bool = False  # the lobe is in the latest frame


@dataclass
class LobeTracker:
    """Track the lobe's body through the masks (module docstring); plain data, no Drake."""

    min_area_fraction: float = 0.002  # a body smaller than this is no cross-section (~3.4 mm2)
    max_jump_m: float = 0.004  # the lobe's edge moves at most this far sideways between frames
    reacquire_m: float = 0.010  # after misses: a body this close to where the lobe was last
    pole_area_fraction: float = 0.5  # an end is confirmed when the lobe had tapered to this
    # a column thinner than this fraction of the body's thickest is no lobe (isthmus cut);
    # 0 keeps the whole connected body
    isthmus_fraction: float = 0.4
    isthmus_min_m: float = 0.005  # narrower gaps between lobe-thick runs: a split lobe, not cut

    def validate(self) -> None:
        if not 0 < self.min_area_fraction < 0.5:
            raise DefinitionError(
                f"tracking.min_area_fraction must lie in (0, 0.5), got {self.min_area_fraction}"
            )
        for name in ("max_jump_m", "reacquire_m", "isthmus_min_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise DefinitionError(f"tracking.{name} must be positive, got {value}")
        if not 0 < self.pole_area_fraction <= 1:
            raise DefinitionError(
                f"tracking.pole_area_fraction must lie in (0, 1], got {self.pole_area_fraction}"
            )
        if not 0 <= self.isthmus_fraction < 1:
            raise DefinitionError(
                f"tracking.isthmus_fraction must lie in [0, 1), got {self.isthmus_fraction}"
            )

    def track(
        self, mask: np.ndarray, lateral_spacing_m: float, y_cmd_m: float, state: TrackState
    ) -> tuple[np.ndarray | None, TrackState]:
        """The tracked body's mask in this frame (uint8 0/1, or None: not in it), the new state."""
        import cv2

        m = (np.asarray(mask) != 0).astype(np.uint8)
        n, labels, stats, centroids = connected_components(m)
        keep = self._choose(n, labels, stats, centroids, lateral_spacing_m, y_cmd_m, state)
        area = int(stats[keep, cv2.CC_STAT_AREA].sum()) if keep else 0
        if area < self.min_area_fraction * m.size:
            return None, TrackState(
                state.body, state.y_cmd_m, state.max_area_px, state.misses + 1, False
            )
        # The body's figures from the components' own (no pass over the pixels): the centroid
        # of the union is the area-weighted one, its box the union of the boxes.
        w = stats[keep, cv2.CC_STAT_AREA].astype(float)
        col, row = (w[:, None] * centroids[keep]).sum(axis=0) / w.sum()
        left, top = stats[keep, cv2.CC_STAT_LEFT], stats[keep, cv2.CC_STAT_TOP]
        right = left + stats[keep, cv2.CC_STAT_WIDTH]
        bottom = top + stats[keep, cv2.CC_STAT_HEIGHT]
        body = Body(
            float(col),
            float(row),
            area,
            (int(left.min()), int(right.max()), int(top.min()), int(bottom.max())),
        )
        lut = np.zeros(n, dtype=np.uint8)
        lut[keep] = 1
        # the body lies in its box: the pixels outside it are not looked up
        c0, c1, r0, r1 = body.box
        lobe = np.zeros(m.shape, dtype=np.uint8)
        lobe[r0:r1, c0:c1] = lut[labels[r0:r1, c0:c1]]
        if self.isthmus_fraction > 0:
            if state.body is None:
                where = 0.5 * m.shape[1]
            else:
                where = state.body.col - (y_cmd_m - state.y_cmd_m) / lateral_spacing_m
            thickness = np.zeros(m.shape[1], dtype=np.int32)
            thickness[c0:c1] = lobe[r0:r1, c0:c1].sum(axis=0, dtype=np.int32)
            cut = isthmus_cut(
                thickness,
                where,
                self.isthmus_fraction,
                min_gap_px=self.isthmus_min_m / lateral_spacing_m,
            )
            if cut is not None:
                lobe[:, : cut[0]] = 0
                lobe[:, cut[1] :] = 0
                thickness[: cut[0]] = 0
                thickness[cut[1] :] = 0
                body = _body_of(lobe, thickness)
                area = body.area_px
        lobe.setflags(write=False)  # shared by the scan state's copies: never changed in place
        return lobe, TrackState(body, y_cmd_m, max(state.max_area_px, area), 0, True)

    def _choose(self, n, labels, stats, centroids, spacing, y_cmd_m, state) -> list[int]:
        """The component labels that make up the lobe in this frame (module docstring)."""
        import cv2

        big = [k for k in range(1, n) if stats[k, cv2.CC_STAT_AREA] >= 0.25 * self._min_px(labels)]
        if not big:
            return []
        prev = state.body
        if prev is None:
            # Acquire: the operator placed the probe on the lobe, so the lobe is the body under
            # the image centre (nearest to it), among those at least a quarter of the largest:
            # a narrow lobe near the midline shares the view with the other lobe, which may be
            # bigger in it.
            largest = max(stats[k, cv2.CC_STAT_AREA] for k in big)
            centre = 0.5 * labels.shape[1]
            return [
                min(
                    (k for k in big if stats[k, cv2.CC_STAT_AREA] >= 0.25 * largest),
                    key=lambda k: _gap_to(stats[k], centre),
                )
            ]
        shift_px = -(y_cmd_m - state.y_cmd_m) / spacing  # the anatomy's motion in the image
        if state.misses == 0:
            # Follow: every body that meets the lobe's box of the last frame (moved with the
            # probe, grown by max_jump_m sideways): a lobe that splits (a cyst, a dropout) or
            # merges again stays the lobe; a region apart from it is not.
            grow = self.max_jump_m / spacing
            c0 = int(math.floor(prev.box[0] + shift_px - grow))
            c1 = int(math.ceil(prev.box[1] + shift_px + grow))
            r_grow = max(1, (prev.box[3] - prev.box[2]) // 4)
            r0, r1 = prev.box[2] - r_grow, prev.box[3] + r_grow
            h, w = labels.shape
            window = labels[max(r0, 0) : min(r1, h), max(c0, 0) : min(c1, w)]
            inside = np.bincount(window.ravel(), minlength=n) > 0
            return [k for k in big if inside[k]]
        # Re-acquire after misses: the largest body near where the lobe was last seen.
        near = [
            k
            for k in big
            if abs(centroids[k, 0] - prev.col - shift_px) * spacing <= self.reacquire_m
        ]
        return [max(near, key=lambda k: stats[k, cv2.CC_STAT_AREA])] if near else []

    def _min_px(self, labels: np.ndarray) -> float:
        return self.min_area_fraction * labels.size

    def end_confirmed(self, state: TrackState) -> bool:
        """Whether the lobe had tapered before it left the view (module docstring)."""
        if state.body is None or state.max_area_px <= 0:
            return False
        return state.body.area_px <= self.pole_area_fraction * state.max_area_px


def isthmus_cut(
    thickness: np.ndarray, column: float, fraction: float, *, min_gap_px: float = 0.0
) -> tuple[int, int] | None:
    """The columns [c0, c1) of the lobe nearest ``column`` in a body joined to another lobe by
    the isthmus, from the body's thickness per column; None when one lobe is in view.

    Lobe columns are those at least ``fraction`` of the thickest (smoothed over 7 columns, so a
    ragged edge makes no run of its own); a run of them is a lobe, and runs less than
    ``min_gap_px`` apart are one (a lobe split by a cyst or a dropout: the trachea keeps the
    lobes farther apart). The cut between the chosen run and a neighbouring one lies at the
    thinnest column of the gap between them.
    """
    t = np.convolve(np.asarray(thickness, float), np.ones(7) / 7.0, mode="same")
    if t.size == 0 or t.max() <= 0:
        return None
    thick = t >= fraction * t.max()
    edges = np.flatnonzero(np.diff(np.concatenate([[0], thick.astype(np.int8), [0]])))
    runs = []  # [start, stop) of each lobe run
    for start, stop in zip(edges[::2], edges[1::2], strict=True):
        if runs and start - runs[-1][1] < min_gap_px:
            runs[-1] = (runs[-1][0], stop)
        else:
            runs.append((start, stop))
    if len(runs) < 2:
        return None
    i = min(range(len(runs)), key=lambda k: max(runs[k][0] - column, column - runs[k][1], 0.0))
    c0, c1 = 0, t.size
    if i > 0:
        gap = slice(runs[i - 1][1], runs[i][0])
        c0 = gap.start + int(np.argmin(t[gap]))
    if i + 1 < len(runs):
        gap = slice(runs[i][1], runs[i + 1][0])
        c1 = gap.start + int(np.argmin(t[gap])) + 1
    return c0, c1


def _body_of(mask: np.ndarray, cols: np.ndarray) -> Body:
    """A (non-empty) mask's body figures from its column profile ``cols`` (pixels per column,
    already at hand) and its row profile."""
    rows = mask.sum(axis=1, dtype=np.int64)
    area = int(cols.sum())
    c = np.flatnonzero(cols)
    r = np.flatnonzero(rows)
    col = float((np.arange(cols.size) * cols).sum() / area)  # pixel centres, as OpenCV's
    row = float((np.arange(rows.size) * rows).sum() / area)
    return Body(col, row, area, (int(c[0]), int(c[-1]) + 1, int(r[0]), int(r[-1]) + 1))


def _gap_to(stat: np.ndarray, column: float) -> float:
    """Columns between a body's box (a connectedComponentsWithStats row) and ``column``."""
    left = float(stat[0])
    right = left + float(stat[2])
    return max(left - column, column - right, 0.0)
