"""PLUS XML configuration: coordinate definitions and volume reconstruction settings.

Reads ``<CoordinateDefinitions>`` ``<Transform From=.. To=.. Matrix=../>`` elements (static
transforms such as the Image-to-Probe calibration, in mm) and the ``<VolumeReconstruction>``
element (spacing, clipping, fan, interpolation, compounding, hole filling) as IGSIO's
``vtkIGSIOVolumeReconstructor::ReadConfiguration`` does, with the same defaults.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rsv_drake.errors import FileFormatError, RsvError


@dataclass
class HoleFillingElement:
    """One hole-filling kernel, tried in order until one succeeds for a hole voxel."""

    type: str = "STICK"  # STICK, NEAREST_NEIGHBOR, GAUSSIAN, GAUSSIAN_ACCUMULATION, DISTANCE_...
    size: int = 3  # kernel edge length in voxels (odd) for the neighbourhood kernels
    stdev: float = 1.0  # Gaussian standard deviation in voxels
    min_ratio: float = 0.5  # fraction of known voxels in the kernel needed to fill
    stick_length_limit: int = 9  # STICK: longest stick in voxels
    number_of_sticks_to_use: int = 1  # STICK: best-scoring sticks averaged


@dataclass
class ReconstructionSettings:
    """Volume reconstruction settings (PLUS names in comments; pixels are image pixels)."""

    spacing_mm: tuple[float, float, float] = (0.5, 0.5, 0.5)  # OutputSpacing
    origin_mm: tuple[float, float, float] | None = None  # OutputOrigin (None: automatic)
    extent: tuple[int, int, int, int, int, int] | None = None  # OutputExtent (None: automatic)
    clip_rectangle_origin: tuple[int, int] = (0, 0)  # ClipRectangleOrigin, pixels (column, row)
    clip_rectangle_size: tuple[int, int] = (0, 0)  # ClipRectangleSize; 0 = no clipping
    fan_angles_deg: tuple[float, float] = (0.0, 0.0)  # FanAnglesDeg; both 0 = no fan clipping
    fan_origin_pixel: tuple[float, float] = (0.0, 0.0)  # FanOriginPixel (column, row)
    fan_radius_start_pixel: float = 0.0  # FanRadiusStartPixel
    fan_radius_stop_pixel: float = 1e30  # FanRadiusStopPixel
    interpolation: str = "NEAREST_NEIGHBOR"  # Interpolation: NEAREST_NEIGHBOR or LINEAR
    compounding: str = "MEAN"  # CompoundingMode: MEAN, MAXIMUM, LATEST
    optimization: str = "FULL"  # Optimization: FULL (fixed point, as PLUS) or NONE (float)
    pixel_rejection_threshold: float | None = None  # PixelRejectionThreshold; None = off
    fill_holes: bool = False  # FillHoles
    hole_filling: list[HoleFillingElement] = field(default_factory=list)
    reference_frame: str = "Reference"  # ReferenceCoordinateFrame
    image_frame: str = "Image"  # ImageCoordinateFrame
    skip_interval: int = 1  # SkipInterval

    def validate(self) -> None:
        """Raise RsvError for settings no reconstruction can use."""
        if any(not np.isfinite(s) or s <= 0 for s in self.spacing_mm):
            raise RsvError(f"spacing {self.spacing_mm} mm must be positive; give e.g. 0.5")
        if self.interpolation not in ("NEAREST_NEIGHBOR", "LINEAR"):
            raise RsvError(
                f"interpolation {self.interpolation!r}: use NEAREST_NEIGHBOR (nn) or LINEAR"
            )
        if self.compounding not in ("MEAN", "MAXIMUM", "LATEST"):
            raise RsvError(f"compounding {self.compounding!r}: use MEAN, MAXIMUM or LATEST")
        if self.optimization not in ("FULL", "PARTIAL", "NONE", "NO_OPTIMIZATION"):
            raise RsvError(f"optimization {self.optimization!r}: use FULL or NONE")
        for el in self.hole_filling:
            if el.type not in (
                "STICK",
                "NEAREST_NEIGHBOR",
                "GAUSSIAN",
                "GAUSSIAN_ACCUMULATION",
                "DISTANCE_WEIGHT_INVERSE",
            ):
                raise RsvError(
                    f"hole filling type {el.type!r} is unknown; use STICK or NEAREST_NEIGHBOR"
                )


@dataclass
class PlusConfig:
    """A parsed PLUS configuration: static transforms and reconstruction settings."""

    transforms: dict[str, np.ndarray]  # "ImageToProbe" -> 4x4 (mm)
    settings: ReconstructionSettings

    @property
    def image_to_probe(self) -> np.ndarray | None:
        return self.transforms.get("ImageToProbe")


def read_plus_config(path: str | Path) -> PlusConfig:
    """Read a PLUS XML configuration file.

    Raises:
        FileFormatError: unreadable XML, malformed matrices or attributes.
    """
    path = Path(path)
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as exc:
        raise FileFormatError(f"{path}: not a readable PLUS XML configuration ({exc})") from exc
    transforms: dict[str, np.ndarray] = {}
    for el in root.iter("Transform"):
        src, dst = el.get("From"), el.get("To")
        if not src or not dst or el.get("Matrix") is None:
            continue
        try:
            m = np.array([float(v) for v in el.get("Matrix").split()]).reshape(4, 4)
        except ValueError as exc:
            raise FileFormatError(
                f"{path}: Transform {src}To{dst} Matrix is not 16 numbers"
            ) from exc
        if not np.all(np.isfinite(m)):
            raise FileFormatError(f"{path}: Transform {src}To{dst} Matrix contains NaN")
        transforms[f"{src}To{dst}"] = m
    settings = ReconstructionSettings()
    rec = root.find(".//VolumeReconstruction")
    if rec is not None:
        settings = _read_settings(path, rec)
    return PlusConfig(transforms=transforms, settings=settings)


def _vec(path, el, name, n, cast=float):
    text = el.get(name)
    if text is None:
        return None
    try:
        vals = [cast(float(v)) for v in text.split()]
    except ValueError as exc:
        raise FileFormatError(f"{path}: {name}={text!r} is not numeric") from exc
    if len(vals) != n:
        raise FileFormatError(f"{path}: {name} needs {n} values, got {len(vals)}")
    return tuple(vals)


def _read_settings(path: Path, rec) -> ReconstructionSettings:
    s = ReconstructionSettings()
    if (v := _vec(path, rec, "OutputSpacing", 3)) is not None:
        s.spacing_mm = v
    else:
        raise FileFormatError(f"{path}: VolumeReconstruction needs OutputSpacing")
    s.origin_mm = _vec(path, rec, "OutputOrigin", 3)
    s.extent = _vec(path, rec, "OutputExtent", 6, int)
    s.clip_rectangle_origin = _vec(path, rec, "ClipRectangleOrigin", 2, int) or (0, 0)
    s.clip_rectangle_size = _vec(path, rec, "ClipRectangleSize", 2, int) or (0, 0)
    s.fan_angles_deg = (
        _vec(path, rec, "FanAnglesDeg", 2) or _vec(path, rec, "FanAngles", 2) or (0.0, 0.0)
    )
    s.fan_origin_pixel = (
        _vec(path, rec, "FanOriginPixel", 2) or _vec(path, rec, "FanOrigin", 2) or (0.0, 0.0)
    )
    if rec.get("FanRadiusStartPixel") is not None:
        s.fan_radius_start_pixel = float(rec.get("FanRadiusStartPixel"))
    stop = rec.get("FanRadiusStopPixel", rec.get("FanDepth"))
    if stop is not None:
        s.fan_radius_stop_pixel = float(stop)
    s.interpolation = rec.get("Interpolation", "NEAREST_NEIGHBOR").upper()
    s.optimization = rec.get("Optimization", "FULL").upper()
    s.compounding = rec.get("CompoundingMode", "MEAN").upper()
    if rec.get("PixelRejectionThreshold") is not None:
        s.pixel_rejection_threshold = float(rec.get("PixelRejectionThreshold"))
    s.fill_holes = rec.get("FillHoles", "OFF").upper() == "ON"
    s.reference_frame = rec.get("ReferenceCoordinateFrame", "Reference")
    s.image_frame = rec.get("ImageCoordinateFrame", "Image")
    s.skip_interval = max(1, int(rec.get("SkipInterval", "1")))
    for el in rec.iter("HoleFillingElement"):
        h = HoleFillingElement(type=el.get("Type", "STICK").upper())
        h.size = int(el.get("Size", h.size))
        h.stdev = float(el.get("Stdev", h.stdev))
        h.min_ratio = float(el.get("MinimumKnownVoxelsRatio", h.min_ratio))
        h.stick_length_limit = int(el.get("StickLengthLimit", h.stick_length_limit))
        h.number_of_sticks_to_use = int(el.get("NumberOfSticksToUse", h.number_of_sticks_to_use))
        s.hole_filling.append(h)
    if s.fill_holes and not s.hole_filling:
        raise FileFormatError(f"{path}: FillHoles=ON needs a <HoleFilling> element")
    s.validate()
    return s
