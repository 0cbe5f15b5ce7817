"""Voxel grids and volumes.

Axis order: ``Volume.data`` is indexed ``[k, j, i]`` = ``[z, y, x]`` (shape ``(nz, ny, nx)``), as
SimpleITK's ``GetArrayFromImage`` and MetaImage files store it; ``spacing_mm``, ``origin_mm`` and
``shape_xyz`` are in ``(x, y, z)`` order. Voxel ``(i, j, k)`` has its centre at
``origin_mm + direction @ (spacing_mm * (i, j, k))``; ``direction`` holds the grid axes as columns
(the reconstruction frame's axes unless a grid says otherwise).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rsv_drake.errors import RsvError

DEFAULT_MEMORY_BUDGET_BYTES = 4 * 1024**3


@dataclass(frozen=True)
class Grid:
    """A regular voxel grid in a named frame (mm)."""

    shape_xyz: tuple[int, int, int]
    spacing_mm: tuple[float, float, float]
    origin_mm: tuple[float, float, float]
    direction: np.ndarray = field(default_factory=lambda: np.eye(3))
    frame: str = "Reference"

    @property
    def n_voxels(self) -> int:
        return int(np.prod(np.asarray(self.shape_xyz, dtype=np.int64)))

    @property
    def voxel_volume_mm3(self) -> float:
        return float(np.prod(self.spacing_mm))

    def index_to_frame(self) -> np.ndarray:
        """4x4 matrix from voxel index (i, j, k) to frame coordinates (mm)."""
        m = np.eye(4)
        m[:3, :3] = np.asarray(self.direction) @ np.diag(self.spacing_mm)
        m[:3, 3] = self.origin_mm
        return m

    def frame_to_index(self) -> np.ndarray:
        """4x4 matrix from frame coordinates (mm) to continuous voxel index (i, j, k)."""
        return np.linalg.inv(self.index_to_frame())

    def centers_mm(self) -> np.ndarray:
        """(nz, ny, nx, 3) voxel centres in the frame (mm); mind the memory for large grids."""
        nx, ny, nz = self.shape_xyz
        k, j, i = np.meshgrid(np.arange(nz), np.arange(ny), np.arange(nx), indexing="ij")
        idx = np.stack([i, j, k], axis=-1).astype(float)
        m = self.index_to_frame()
        return idx @ m[:3, :3].T + m[:3, 3]


@dataclass
class Volume:
    """Voxel data on a grid. ``data`` has shape ``(nz, ny, nx)`` (see the module docstring)."""

    data: np.ndarray
    grid: Grid
    info: dict = field(default_factory=dict)  # counts and provenance (frames used, skipped, ...)

    def __post_init__(self) -> None:
        nx, ny, nz = self.grid.shape_xyz
        if self.data.shape != (nz, ny, nx):
            raise RsvError(
                f"volume data shape {self.data.shape} does not match grid {(nz, ny, nx)}"
            )

    @property
    def spacing_mm(self) -> tuple[float, float, float]:
        return self.grid.spacing_mm

    @property
    def origin_mm(self) -> tuple[float, float, float]:
        return self.grid.origin_mm

    @property
    def direction(self) -> np.ndarray:
        return self.grid.direction


def check_memory(grid: Grid, bytes_per_voxel: float, budget_bytes: float | None) -> None:
    """Refuse a grid whose buffers would exceed the memory budget, before allocating anything."""
    budget = DEFAULT_MEMORY_BUDGET_BYTES if budget_bytes is None else budget_bytes
    need = float(grid.n_voxels) * bytes_per_voxel
    if need > budget:
        nx, ny, nz = grid.shape_xyz
        raise RsvError(
            f"grid of {nx} x {ny} x {nz} = {grid.n_voxels:.3g} voxels at spacing "
            f"{grid.spacing_mm[0]:g} mm needs {need / 1e9:.3g} GB, over the {budget / 1e9:.3g} GB "
            "memory budget: use a larger spacing or a smaller extent"
        )


def grid_from_extent(
    lo_mm: np.ndarray, hi_mm: np.ndarray, spacing_mm, frame: str = "Reference"
) -> Grid:
    """PLUS-style automatic grid: origin = min corner, extent = round((max - origin) / spacing).

    The grid has ``round((hi - lo) / spacing) + 1`` voxels per axis.
    """
    spacing = tuple(float(s) for s in np.broadcast_to(np.asarray(spacing_mm, float), (3,)))
    lo = np.asarray(lo_mm, float)
    hi = np.asarray(hi_mm, float)
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise RsvError("the sweep's extent is not finite (NaN poses?); check the transforms")
    if any(s <= 0 or not np.isfinite(s) for s in spacing):
        raise RsvError(f"spacing {spacing} mm must be positive")
    ext = (hi - lo) / np.asarray(spacing)
    if np.any(ext > 2**31 - 2):
        raise RsvError(
            f"extent {(hi - lo).round(1).tolist()} mm at {spacing} mm spacing is not a grid any "
            "computer can hold: use a larger spacing"
        )
    # std::round in IGSIO rounds halves away from zero; extents are non-negative
    shape = tuple(int(np.floor(e + 0.5)) + 1 for e in ext)
    return Grid(shape_xyz=shape, spacing_mm=spacing, origin_mm=tuple(lo.tolist()), frame=frame)
