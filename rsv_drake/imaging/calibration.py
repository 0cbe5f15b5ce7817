"""Image geometry: the Image-to-Probe calibration and the image size an image source delivers.

PLUS's convention: ``ImageToProbe`` maps a pixel (column u, row v, 0, 1) to the probe frame P in
millimetres, the pixel scaling inside the matrix. Our simulated probe's image is centred on the
face: pixel centres at P y = -width/2 + (u + 1/2) dy and P z = (v + 1/2) dz, x = 0 (the image
plane). A real probe's calibration comes from PLUS's fCal (a 4x4 matrix) and the frame grabber's
crop; every consumer of images (guidance, compounding, the PLUS files we write) takes its
geometry from :class:`ImageGeometry`, never from the simulated probe's configuration.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rsv_drake.errors import DefinitionError


@dataclass(frozen=True)
class ImageGeometry:
    """What the application must know of an image source's frames.

    Attributes:
        image_to_probe_mm: (4, 4) pixel (u, v, 0, 1) -> probe frame P (mm).
        shape: (rows, cols) of the frames (rows = depth).
    """

    image_to_probe_mm: np.ndarray
    shape: tuple[int, int]

    @property
    def pixel_spacing_mm(self) -> tuple[float, float]:
        """(lateral, axial) pixel size (mm): the lengths of the matrix's first two columns."""
        m = np.asarray(self.image_to_probe_mm, float)
        return float(np.linalg.norm(m[:3, 0])), float(np.linalg.norm(m[:3, 1]))

    @property
    def lateral_spacing_m(self) -> float:
        return self.pixel_spacing_mm[0] * 1e-3

    @property
    def pixel_area_mm2(self) -> float:
        lateral, axial = self.pixel_spacing_mm
        return lateral * axial


def centred_image_to_probe_mm(pixel_spacing_mm, width_mm: float) -> np.ndarray:
    """The Image-to-Probe matrix of an image centred on the probe face (see the module docstring).

    Args:
        pixel_spacing_mm: (lateral, axial) pixel size (mm).
        width_mm: the image's width (mm): its column count times the lateral pixel size.
    """
    dy, dz = (float(s) for s in pixel_spacing_mm)
    M = np.zeros((4, 4))
    M[1, 0] = dy
    M[2, 1] = dz
    M[0, 2] = 1.0  # elevation (unused by 2D images): keeps the matrix invertible, right-handed
    M[1, 3] = -0.5 * float(width_mm) + 0.5 * dy
    M[2, 3] = 0.5 * dz
    M[3, 3] = 1.0
    return M


def configured_geometry(source, shape) -> ImageGeometry:
    """The geometry of an image source configured by its ``image_to_probe`` and
    ``pixel_spacing_mm`` fields, for frames of ``shape`` (rows, cols); see
    :func:`image_geometry`."""
    if len(shape) != 2:
        raise DefinitionError("ultrasound.image_shape must be [rows, cols]")
    return image_geometry(
        image_to_probe=source.image_to_probe,
        pixel_spacing_mm=source.pixel_spacing_mm,
        shape=tuple(shape),
        what=f"ultrasound ({type(source).__name__})",
    )


def image_geometry(
    *, image_to_probe: list[float], pixel_spacing_mm: list[float], shape: tuple[int, int], what: str
) -> ImageGeometry:
    """An image source's geometry from its configuration fields.

    Args:
        image_to_probe: 16 numbers, row-major (mm), PLUS's ImageToProbe; empty: the image is
            centred on the face with ``pixel_spacing_mm``.
        pixel_spacing_mm: (lateral, axial) pixel size (mm), used when ``image_to_probe`` is empty.
        shape: (rows, cols) of the frames.
        what: the configuration's name, for errors (e.g. ``ultrasound (FrameGrabber)``).

    Raises:
        DefinitionError: a matrix of the wrong size, not finite, singular in the image plane or
            not affine; a spacing that is not two positive numbers; an empty image.
    """
    rows, cols = (int(v) for v in shape)
    if rows < 2 or cols < 2:
        raise DefinitionError(f"{what}: the image must be at least 2 x 2 pixels, got {shape}")
    if image_to_probe:
        m = np.asarray(image_to_probe, dtype=float)
        if m.size != 16 or not np.all(np.isfinite(m)):
            raise DefinitionError(
                f"{what}.image_to_probe must be 16 finite numbers (row-major 4x4, mm), got "
                f"{m.size}: copy the ImageToProbe matrix of your PLUS configuration"
            )
        m = m.reshape(4, 4)
        if not np.allclose(m[3], [0, 0, 0, 1]):
            raise DefinitionError(f"{what}.image_to_probe: the last row must be 0 0 0 1")
        u, v = m[:3, 0], m[:3, 1]
        if np.linalg.norm(np.cross(u, v)) < 1e-9:
            raise DefinitionError(
                f"{what}.image_to_probe maps the image plane to a line (its first two columns "
                "are parallel or zero): check the calibration"
            )
    else:
        if len(pixel_spacing_mm) != 2 or not all(
            math.isfinite(s) and s > 0 for s in pixel_spacing_mm
        ):
            raise DefinitionError(
                f"{what}.pixel_spacing_mm must be two positive sizes [lateral, axial] in mm, "
                f"got {pixel_spacing_mm}"
            )
        m = centred_image_to_probe_mm(pixel_spacing_mm, cols * float(pixel_spacing_mm[0]))
    return ImageGeometry(m, (rows, cols))
