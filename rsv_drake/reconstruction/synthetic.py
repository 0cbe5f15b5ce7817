"""Synthetic sweeps with known geometry, for tests and benchmarks (perfect tracking).

Reference frame axes: x = sweep direction (normal to the image plane), y = lateral (image columns),
z = depth (image rows), as the probe frame P in DESIGN.md. Pixel (column u, row v) of frame n sits
at ``(x0 + n * step, y0 + u * du, z0 + v * dv)`` before an optional wobble about the depth axis.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np


def linear_sweep(
    n_frames: int,
    step_mm: float,
    pixel_mm: tuple[float, float],
    start_mm: tuple[float, float, float] = (0.0, 0.0, 0.0),
    wobble_deg: float = 0.0,
    width_px: int = 0,
) -> np.ndarray:
    """(N, 4, 4) image-pixel-to-reference poses of a straight sweep.

    ``wobble_deg`` rotates frame n by ``wobble_deg * sin(n / 7)`` about the depth axis through
    the image centre line (``width_px`` gives that centre), as a freehand hand would.
    """
    du, dv = pixel_mm
    mats = np.zeros((n_frames, 4, 4))
    for n in range(n_frames):
        ang = np.radians(wobble_deg * np.sin(n / 7.0))
        c, s = np.cos(ang), np.sin(ang)
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        # image axes in the reference frame: columns along +y, rows along +z
        lin = rot @ np.array([[0.0, 0.0], [du, 0.0], [0.0, dv]])
        centre = np.array([0.0, du * (width_px - 1) / 2.0, 0.0])
        origin = np.array(start_mm) + np.array([n * step_mm, 0.0, 0.0]) + centre - rot @ centre
        mats[n, :3, 0] = lin[:, 0]
        mats[n, :3, 1] = lin[:, 1]
        mats[n, :3, 2] = rot[:, 0]  # unused by 2D images; keeps the matrix invertible
        mats[n, :3, 3] = origin
        mats[n, 3, 3] = 1.0
    return mats


def slice_labels(
    label_fn: Callable[[np.ndarray], np.ndarray],
    image_to_reference: np.ndarray,
    height_px: int,
    width_px: int,
) -> np.ndarray:
    """Evaluate ``label_fn`` ((P, 3) mm -> (P,) ints) at every pixel: (N, H, W) uint8 labels."""
    v, u = np.mgrid[0:height_px, 0:width_px]
    pix = np.stack([u.ravel(), v.ravel(), np.zeros(u.size), np.ones(u.size)], axis=1)
    out = np.zeros((image_to_reference.shape[0], height_px, width_px), dtype=np.uint8)
    for n, m in enumerate(image_to_reference):
        pts = (pix @ m.T)[:, :3]
        out[n] = np.asarray(label_fn(pts)).reshape(height_px, width_px)
    return out


def ellipsoid_fn(center_mm, semi_axes_mm, label: int = 1):
    """Label function of an axis-aligned ellipsoid (``label`` inside, 0 outside)."""
    c = np.asarray(center_mm, float)
    a = np.asarray(semi_axes_mm, float)

    def fn(pts: np.ndarray) -> np.ndarray:
        r = (((pts - c) / a) ** 2).sum(axis=1)
        return np.where(r <= 1.0, label, 0).astype(np.uint8)

    return fn


def scan_like_lobe_sweep(
    n_frames: int = 81,
    shape_hw: tuple[int, int] = (80, 60),
    pixel_mm: tuple[float, float] = (0.5, 0.4),
    step_mm: float = 0.5,
    tilt_deg: float = 8.0,
    seed: int = 0,
):
    """A lobe sweep as a scan records it, with known anatomy: (LobeSweep, Image-to-Probe (4, 4)).

    The probe moves along N x (``step_mm`` per frame) looking down N -z, rocking up to
    ``tilt_deg`` about its x axis; its masks show an ellipsoid lobe (semi-axes 12, 8, 6 mm at
    N (0, 0, -14) mm) and, apart from it, a sphere of radius 2.5 mm (a structure segmented as
    thyroid); its images are speckle, brighter inside the lobe.
    """
    from rsv_drake.reconstruction.lobes import LobeSweep

    h, w = shape_hw
    du, dv = pixel_mm
    calib = np.array(
        [
            [0.0, 0.0, 1.0, 0.0],
            [du, 0.0, 0.0, -0.5 * w * du + 0.5 * du],
            [0.0, dv, 0.0, 0.5 * dv],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )
    poses = np.zeros((n_frames, 4, 4))
    for i in range(n_frames):
        a = np.radians(tilt_deg * np.sin(i / 9.0))
        c, s = np.cos(a), np.sin(a)
        rot_x = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
        down = np.diag([1.0, -1.0, -1.0])  # probe z into the tissue = N -z
        poses[i, :3, :3] = down @ rot_x
        poses[i, :3, 3] = (-0.5 * (n_frames - 1) * step_mm + i * step_mm, 0.3, 0.0)
        poses[i, 3, 3] = 1.0
    mats = poses @ calib
    lobe = ellipsoid_fn((0.0, 0.0, -14.0), (12.0, 8.0, 6.0))
    blob = ellipsoid_fn((3.0, 10.5, -26.0), (2.5, 2.5, 2.5))

    def label(pts):
        return np.maximum(lobe(pts), blob(pts))

    masks = slice_labels(label, mats, h, w)
    rng = np.random.default_rng(seed)
    images = rng.integers(20, 90, (n_frames, h, w)).astype(np.uint8)
    images[masks > 0] += 60
    times = 10.0 + np.arange(n_frames) / 30.0
    sweep = LobeSweep(0, "right", times, images, masks, poses, {})
    return sweep, calib
