"""Views of synthesized frames: a probe pose on a phantom's skin, display scaling, contact sheets.

Plain functions behind ``rsv image`` and the notebooks.
"""

from __future__ import annotations

import math

import numpy as np

from rsv_drake.errors import RsvError


def skin_pose_N(
    phantom,
    *,
    lobe: str = "right",
    x_m: float = 0.0,
    y_offset_m: float = 0.0,
    tilt_deg: float = 0.0,
    yaw_deg: float = 0.0,
    press_m: float = 0.0,
) -> np.ndarray:
    """X_NP (4, 4) of the CLI's simple pose (module docstring) over a phantom's lobe."""
    from pydrake.math import RigidTransform, RotationMatrix

    from rsv_drake.guidance.placement import nominal_placement

    centre = phantom.lobe_centre_N(lobe)
    x, y = float(centre[0]) + x_m, float(centre[1]) + y_offset_m
    neck = phantom.neck
    if abs(y) >= neck.semi_axis_y_m:
        raise RsvError(
            f"lateral position y = {y * 1e3:.1f} mm lies beside the neck (half width "
            f"{neck.semi_axis_y_m * 1e3:.0f} mm); use a smaller --y-offset-mm"
        )
    X = nominal_placement(neck, x, y)
    R = (
        X.rotation()
        @ RotationMatrix.MakeZRotation(math.radians(yaw_deg))
        @ RotationMatrix.MakeXRotation(math.radians(tilt_deg))
    )
    p = X.translation() + press_m * R.col(2)
    return RigidTransform(R, p).GetAsMatrix4()


def display_image(image: np.ndarray, config, raw: bool = False) -> np.ndarray:
    """The frame resampled to square pixels of the lateral size (or as is with ``raw``)."""
    import cv2

    if raw:
        return image
    rows = max(1, round(config.depth_m / config.dy))
    return cv2.resize(image, (image.shape[1], rows), interpolation=cv2.INTER_AREA)


def contact_sheet(tiles: list[np.ndarray], captions: list[str], columns: int = 0) -> np.ndarray:
    """A grid of equally sized grey tiles with a caption above each (uint8)."""
    import cv2

    if not tiles:
        raise RsvError("contact sheet needs at least one frame")
    h, w = tiles[0].shape
    n = len(tiles)
    cols = columns if columns > 0 else min(n, max(1, math.ceil(math.sqrt(n * h / w) * w / h)))
    cols = min(cols, n)
    rows = math.ceil(n / cols)
    cap, gap = 18, 4
    sheet = np.zeros((rows * (h + cap + gap) + gap, cols * (w + gap) + gap), np.uint8)
    for k, (tile, text) in enumerate(zip(tiles, captions, strict=True)):
        r, c = divmod(k, cols)
        y0, x0 = gap + r * (h + cap + gap), gap + c * (w + gap)
        sheet[y0 + cap : y0 + cap + h, x0 : x0 + w] = tile
        cv2.putText(sheet, text, (x0 + 2, y0 + cap - 5), cv2.FONT_HERSHEY_SIMPLEX, 0.4, 255, 1)
    return sheet
