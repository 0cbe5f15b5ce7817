"""Neck outer geometry shared by the phantom, the contact model and the station.

The neck is an elliptic cylinder in the phantom frame N: x cranio-caudal along the neck axis (+x
caudal), y patient left-right (+y toward the patient's left), z anterior-posterior (+z anterior, so
a supine patient's front skin faces +z). N's origin is the centre of the ellipse at mid-length:
the neck fills x in [-length/2, +length/2] and (y / a_y)^2 + (z / a_z)^2 <= 1, and the anterior skin
apex is at (x, 0, a_z).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rsv_drake.atomic_files import write_text_atomic
from rsv_drake.errors import DefinitionError


@dataclass(frozen=True)
class NeckGeometry:
    """Outer surface of the neck (metres)."""

    semi_axis_y_m: float = 0.060  # half the left-right width (12 cm neck)
    semi_axis_z_m: float = 0.050  # half the anterior-posterior depth (10 cm neck)
    length_m: float = 0.16  # along the neck axis

    def __post_init__(self) -> None:
        for name in ("semi_axis_y_m", "semi_axis_z_m", "length_m"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise DefinitionError(f"neck.{name} must be a positive finite length, got {value}")

    def skin_z(self, y: np.ndarray | float) -> np.ndarray:
        """Anterior skin height z (m) of the undeformed neck above lateral position y (m).

        NaN where |y| exceeds the half width.
        """
        y = np.asarray(y, dtype=float)
        r = 1.0 - (y / self.semi_axis_y_m) ** 2
        return np.where(r >= 0, self.semi_axis_z_m * np.sqrt(np.clip(r, 0, None)), np.nan)

    def skin_normal(self, y: np.ndarray | float) -> np.ndarray:
        """Outward unit normal (ny, nz) of the anterior skin at lateral position y (m)."""
        y = np.asarray(y, dtype=float)
        z = self.skin_z(y)
        n = np.stack([y / self.semi_axis_y_m**2, z / self.semi_axis_z_m**2], axis=-1)
        return n / np.linalg.norm(n, axis=-1, keepdims=True)

    def contains(self, points_N: np.ndarray) -> np.ndarray:
        """Boolean mask of points (..., 3) in N that lie inside the undeformed neck."""
        p = np.asarray(points_N, dtype=float)
        inside_section = (p[..., 1] / self.semi_axis_y_m) ** 2 + (
            p[..., 2] / self.semi_axis_z_m
        ) ** 2 <= 1.0
        return inside_section & (np.abs(p[..., 0]) <= self.length_m / 2)


def extruded_ellipse_mesh(
    neck: NeckGeometry, *, segments: int = 96
) -> tuple[np.ndarray, np.ndarray]:
    """Triangle mesh of the neck's elliptic cylinder, in N (metres).

    Returns:
        (vertices (2 * segments, 3), triangles (4 * segments - 4, 3)), outward-facing.
    """
    if segments < 8:
        raise DefinitionError(f"segments must be at least 8, got {segments}")
    theta = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    y = neck.semi_axis_y_m * np.cos(theta)
    z = neck.semi_axis_z_m * np.sin(theta)
    half = neck.length_m / 2
    front = np.stack([np.full(segments, -half), y, z], axis=1)
    back = np.stack([np.full(segments, half), y, z], axis=1)
    vertices = np.vstack([front, back])
    tris = []
    for i in range(segments):
        j = (i + 1) % segments
        tris.append((i, segments + j, segments + i))
        tris.append((i, j, segments + j))
    for i in range(1, segments - 1):
        tris.append((0, i + 1, i))  # cap at -x, facing -x
        tris.append((segments, segments + i, segments + i + 1))  # cap at +x, facing +x
    return vertices, np.asarray(tris, dtype=np.int64)


def write_obj(path: Path, vertices: np.ndarray, triangles: np.ndarray) -> Path:
    """Write a Wavefront OBJ (1-based indices) and return its path.

    The file is renamed into place (:mod:`rsv_drake.atomic_files`), so a reader (another worker
    sharing the cache) sees either no file or the whole file.
    """
    lines = [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in triangles]
    return write_text_atomic(path, "\n".join(lines) + "\n")
