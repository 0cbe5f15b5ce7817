"""Conventional 2D volumetry by a simulated operator, measured on synthesized frames.

Per lobe (the paper: "measure the longest line in all three directions of both thyroid lobes in
their chosen 2D US images", then V = c m1 m2 m3 with c = 0.48):

1. Transverse view. The probe stands across the neck (image plane normal to the neck axis N x).
   The operator compares ``transverse_candidates`` frames spread over +-``search_half_range_mm``
   around the lobe centre, each with its own hand-held pose error (position across the image
   plane, oblique tilt, yaw), and keeps the one whose lobe section looks largest (its area in the
   image times a perception error). On it: width = the longest line across the lobe section (its
   maximal Feret diameter), depth = the section's extent perpendicular to that line.
2. Longitudinal view. The probe turned 90 degrees (image lateral axis along the neck), compared
   over ``longitudinal_candidates`` lateral positions; length = the longest line of the lobe.
   When the lobe runs off the image (its section touches a lateral image edge) an operator with
   ``extended_length`` slides the probe along the neck in 5 mm steps until each pole is inside
   the image and measures pole to pole across the two frames joined at a landmark (join error
   ``join_sd_mm``); otherwise the visible length is measured.
3. Calipers. Each line's two calipers land inside the boundary by the group bias plus the
   operator's personal bias, plus a random error each; V = 0.48 L W D.

What the operator sees of the lobe is the synthesized frame's own tissue map (``Frame.labels``:
the pixels the synthesizer imaged as thyroid, cyst or lesion, after the probe's compression):
the oracle segmentation of that image. The lobe is told apart from the isthmus (a thin band
over the trachea) as a sonographer does, by its thickness: parts thinner than
``min_thickness_mm`` joining the lobe body are not lobe. All measurement numbers come from these
frames; the behaviour parameters are in :mod:`rsv_drake.apps.studies.operators`.

Plain numpy / OpenCV on label images; the imager is
:class:`~rsv_drake.imaging.phantom_imager.PhantomImager`.
"""

from __future__ import annotations

import cv2
import numpy as np
from pydrake.math import RotationMatrix

from rsv_drake.apps.studies.operators import ELLIPSOID_C, ConventionalBehaviour
from rsv_drake.guidance.placement import nominal_placement
from rsv_drake.imaging.components import connected_components
from rsv_drake.phantom.labels import THYROID_IDS
from rsv_drake.reconstruction.volumetry import ellipsoid_volume_ml

MIN_THICKNESS_MM = 6.0  # isthmus of cirs074: 4 mm thick; lobes 20 mm deep
EXTEND_STEP_MM = 5.0  # probe slide per look when following a lobe beyond the image
EXTEND_MAX_STEPS = 8


def _disk(radius_rows: float, radius_cols: float) -> np.ndarray:
    ry, rx = max(1, int(round(radius_rows))), max(1, int(round(radius_cols)))
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * rx + 1, 2 * ry + 1))


def lobe_region(
    thyroid: np.ndarray, pixel_mm: tuple[float, float], min_thickness_mm: float = MIN_THICKNESS_MM
) -> np.ndarray:
    """The lobe's pixels in a thyroid mask: the largest body thicker than ``min_thickness_mm``.

    Opening with a disk of that diameter keeps only parts at least that thick; the largest such
    body is the lobe, and the mask's pixels within the disk radius of it are restored (so pole
    tips and the lobe's rim count; the isthmus beyond that does not).

    Args:
        thyroid: (rows, cols) bool mask of gland pixels.
        pixel_mm: (row, col) pixel size in mm.
        min_thickness_mm: thinner parts (the isthmus) are not lobe.

    Returns:
        (rows, cols) bool mask; all False when no part is thick enough.
    """
    m = np.ascontiguousarray(thyroid, dtype=np.uint8)
    r = 0.5 * min_thickness_mm
    disk = _disk(r / pixel_mm[0], r / pixel_mm[1])
    core = cv2.morphologyEx(m, cv2.MORPH_OPEN, disk)
    n, lab, stats, _ = connected_components(core)
    if n <= 1:
        return np.zeros(m.shape, dtype=bool)
    body = (lab == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))).astype(np.uint8)
    grown = cv2.dilate(body, _disk(r / pixel_mm[0] + 1, r / pixel_mm[1] + 1)) & m
    n, lab = cv2.connectedComponents(grown, connectivity=8)
    ids = np.unique(lab[body.astype(bool)])
    return np.isin(lab, ids[ids > 0])


def _hull_mm(region: np.ndarray, pixel_mm: tuple[float, float]) -> np.ndarray:
    """Convex hull of the region's pixel squares, (k, 2) points (row_mm, col_mm)."""
    rc = np.argwhere(region)
    corners = (rc[:, None, :] + np.array([[0, 0], [0, 1], [1, 0], [1, 1]])[None]).reshape(-1, 2)
    hull = cv2.convexHull(corners[:, ::-1].astype(np.int32)).reshape(-1, 2)[:, ::-1]
    return hull * np.asarray(pixel_mm, float)


def longest_line(region: np.ndarray, pixel_mm: tuple[float, float]) -> tuple[float, np.ndarray]:
    """Maximal Feret diameter (mm) of a region and its unit direction (row, col).

    Measured between the outer edges of the pixels (a caliper on the boundary).
    """
    if not region.any():
        return 0.0, np.array([0.0, 1.0])
    h = _hull_mm(region, pixel_mm)
    d = np.linalg.norm(h[:, None, :] - h[None, :, :], axis=-1)
    i, j = np.unravel_index(int(np.argmax(d)), d.shape)
    v = h[j] - h[i]
    n = float(np.linalg.norm(v))
    return n, (v / n if n > 0 else np.array([0.0, 1.0]))


def extent_across(
    region: np.ndarray, pixel_mm: tuple[float, float], direction: np.ndarray
) -> float:
    """The region's extent (mm) perpendicular to ``direction`` (unit, (row, col))."""
    if not region.any():
        return 0.0
    h = _hull_mm(region, pixel_mm)
    normal = np.array([-direction[1], direction[0]])
    p = h @ normal
    return float(p.max() - p.min())


def touches_edges(region: np.ndarray) -> tuple[bool, bool]:
    """Whether the region reaches the first / last image column (runs off the image)."""
    return bool(region[:, 0].any()), bool(region[:, -1].any())


def caliper_length(true_mm: float, inward_mm: float, sd_mm: float, rng) -> float:
    """A line measured with two calipers each ``inward_mm`` inside the boundary +- ``sd_mm``."""
    e = rng.normal(inward_mm, sd_mm, size=2) if sd_mm > 0 else np.full(2, inward_mm)
    return float(max(0.0, true_mm - e.sum()))


def probe_pose(
    neck,
    x_m: float,
    y_m: float,
    *,
    longitudinal: bool,
    yaw_deg: float,
    oblique_deg: float,
    press_m: float,
) -> np.ndarray:
    """X_NP (4x4) of a hand-held probe on the skin above (x, y).

    Transverse (``longitudinal=False``): image plane across the neck (P x along N x), as the
    robot's nominal placement; longitudinal: turned 90 degrees about the beam (P y along the
    neck). ``yaw_deg`` turns about the beam, ``oblique_deg`` tilts the plane about its lateral
    axis (heel-toe), ``press_m`` pushes the face into the skin along the beam.
    """
    X = nominal_placement(neck, x_m, y_m)
    turn = 90.0 if longitudinal else 0.0
    R = (
        X.rotation()
        @ RotationMatrix.MakeZRotation(np.deg2rad(turn + yaw_deg))
        @ RotationMatrix.MakeYRotation(np.deg2rad(oblique_deg))
    ).matrix()
    out = np.eye(4)
    out[:3, :3] = R
    out[:3, 3] = X.translation() + press_m * R[:, 2]
    return out


class _Viewer:
    """Frames at poses and their lobe regions; counts the frames looked at."""

    def __init__(self, imager, min_thickness_mm: float):
        self.imager = imager
        cfg = imager.config
        self.pixel_mm = (cfg.dz * 1e3, cfg.dy * 1e3)
        self.min_thickness_mm = min_thickness_mm
        self.frames = 0
        # work at about isotropic pixels: every k-th row (rows are much finer than columns)
        self.row_step = max(1, int(round(cfg.dy / cfg.dz)))

    def look(self, X_NP: np.ndarray) -> tuple[np.ndarray, tuple[float, float]]:
        frame = self.imager.frame_on_skin(X_NP)
        self.frames += 1
        labels = frame.labels[:: self.row_step]
        px = (self.pixel_mm[0] * self.row_step, self.pixel_mm[1])
        region = lobe_region(np.isin(labels, THYROID_IDS), px, self.min_thickness_mm)
        return region, px


def _pick_largest(viewer: _Viewer, poses: list[np.ndarray], perception_sd: float, rng):
    """The candidate whose lobe section looks largest: (index, region, pixel_mm)."""
    best = None
    for i, X in enumerate(poses):
        region, px = viewer.look(X)
        seen = region.sum() * px[0] * px[1] * float(np.exp(rng.normal(0.0, perception_sd)))
        if best is None or seen > best[0]:
            best = (seen, i, region, px)
    return best[1], best[2], best[3]


def _pole(region: np.ndarray, px: tuple[float, float], low: bool, config) -> np.ndarray:
    """The lobe's extreme point toward the low (or high) columns, in P (y, z) mm."""
    rc = np.argwhere(region)
    col = rc[:, 1].min() if low else rc[:, 1].max()
    rows = rc[rc[:, 1] == col, 0]
    edge = col if low else col + 1  # the outer edge of the extreme pixel
    y = -0.5 * config.width_m * 1e3 + edge * px[1]
    return np.array([y, float(np.mean(rows) + 0.5) * px[0]])


def _extended_length(viewer, neck, start: dict, behaviour, rng) -> tuple[float, bool]:
    """Pole-to-pole length (mm) across two frames that each show one pole; and whether both
    poles were found inside the image within EXTEND_MAX_STEPS slides."""
    cfg = viewer.imager.config
    found = True
    poles = []
    origins = []
    axes = []
    for low in (True, False):
        X = None
        for k in range(1, EXTEND_MAX_STEPS + 1):
            e_y = start["R_y"]
            # slide toward the lobe's continuation: -P y for the low columns
            dx = (-1.0 if low else 1.0) * k * EXTEND_STEP_MM * 1e-3 * e_y[0]
            X = probe_pose(neck, start["x"] + dx, start["y"], **start["errors"])
            region, px = viewer.look(X)
            if not region.any():
                continue
            lo_edge, hi_edge = touches_edges(region)
            if not (lo_edge if low else hi_edge):
                break
        else:
            found = False
        poles.append(_pole(region, px, low, cfg))
        origins.append(X[:3, 3] * 1e3)
        axes.append(X[:3, 1])
    offset = float(np.dot(origins[1] - origins[0], axes[0]))  # frame 2's y in frame 1's y
    offset += rng.normal(0.0, behaviour.join_sd_mm) if behaviour.join_sd_mm > 0 else 0.0
    p_hi = poles[1] + np.array([offset, 0.0])
    return float(np.linalg.norm(p_hi - poles[0])), found


def measure_lobe(
    imager,
    side: str,
    behaviour: ConventionalBehaviour,
    rng: np.random.Generator,
    personal_bias_mm: float = 0.0,
    min_thickness_mm: float = MIN_THICKNESS_MM,
) -> dict:
    """One conventional measurement of one lobe: three lengths (mm) and the ellipsoid volume (ml).

    Args:
        imager: a PhantomImager of the phantom (frames at poses X_NP).
        side: "right" or "left".
        behaviour: the operator group's behaviour.
        rng: the operator's random stream for this measurement.
        personal_bias_mm: this operator's own caliper bias (added to the group's).
    """
    phantom = imager.phantom
    neck = phantom.neck
    centre = phantom.lobe_centre_N(side)
    b = behaviour
    viewer = _Viewer(imager, min_thickness_mm)
    press = b.press_mm * 1e-3

    def errors():
        return {
            "yaw_deg": float(rng.normal(0.0, b.yaw_sd_deg)),
            "oblique_deg": float(rng.normal(0.0, b.oblique_sd_deg)),
            "press_m": press,
        }

    # 1. transverse: the largest-looking section along the neck
    xs = centre[0] + np.linspace(-1.0, 1.0, b.transverse_candidates) * (
        b.search_half_range_mm * 1e-3 if b.transverse_candidates > 1 else 0.0
    )
    poses = [
        probe_pose(
            neck,
            float(x),
            centre[1] + rng.normal(0.0, b.position_sd_mm) * 1e-3,
            longitudinal=False,
            **errors(),
        )
        for x in xs
    ]
    i_t, region_t, px_t = _pick_largest(viewer, poses, b.area_perception_sd, rng)
    width_true, direction = longest_line(region_t, px_t)
    depth_true = extent_across(region_t, px_t, direction)
    width_cut = any(touches_edges(region_t))

    # 2. longitudinal: the largest-looking section across the neck
    ys = centre[1] + np.linspace(-1.0, 1.0, b.longitudinal_candidates) * (
        b.longitudinal_search_mm * 1e-3 if b.longitudinal_candidates > 1 else 0.0
    )
    starts = []
    for y in ys:
        s = {
            "x": centre[0] + rng.normal(0.0, b.position_sd_mm) * 1e-3,
            "y": float(y) + rng.normal(0.0, b.position_sd_mm) * 1e-3,
            "errors": {"longitudinal": True, **errors()},
        }
        s["X"] = probe_pose(neck, s["x"], s["y"], **s["errors"])
        s["R_y"] = s["X"][:3, 1]
        starts.append(s)
    i_l, region_l, px_l = _pick_largest(viewer, [s["X"] for s in starts], b.area_perception_sd, rng)
    length_true, _ = longest_line(region_l, px_l)
    truncated = any(touches_edges(region_l))
    extended = False
    poles_found = None
    if truncated and b.extended_length:
        length_true, poles_found = _extended_length(viewer, neck, starts[i_l], b, rng)
        extended = True

    # 3. calipers
    inward = b.caliper_bias_mm + personal_bias_mm
    lengths = [
        caliper_length(v, inward, b.caliper_sd_mm, rng)
        for v in (length_true, width_true, depth_true)
    ]
    return {
        "length_mm": lengths[0],
        "width_mm": lengths[1],
        "depth_mm": lengths[2],
        "volume_ml": ellipsoid_volume_ml(*lengths, c=ELLIPSOID_C),
        "boundary_lengths_mm": [length_true, width_true, depth_true],
        "length_truncated": truncated,
        "length_extended": extended,
        "poles_found": poles_found,
        "width_truncated": width_cut,
        "transverse_offset_mm": float((xs[i_t] - centre[0]) * 1e3),
        "frames": viewer.frames,
    }
