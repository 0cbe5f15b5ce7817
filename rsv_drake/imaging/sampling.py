"""Label samplers: tissue id at points in the phantom frame N.

:class:`VolumeLabelSampler` looks up a uint8 label volume (axis-aligned in N) by nearest voxel, in a
compiled loop, and returns 0 (outside) beyond the volume. It satisfies the ``label_sampler``
contract of :func:`rsv_drake.imaging.bmode.synthesize_frame` and also offers its optional fast path
``sample_beams`` (labels computed along the beams without materialising the points).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from rsv_drake.errors import RsvError
from rsv_drake.imaging._kernels import from_source_column, undeformed_at


@njit(cache=True, nogil=True)
def _lookup(points, volume, origin, inv_spacing, out):
    nx, ny, nz = volume.shape
    for i in range(points.shape[0]):
        fx = (points[i, 0] - origin[0]) * inv_spacing[0] + 0.5
        fy = (points[i, 1] - origin[1]) * inv_spacing[1] + 0.5
        fz = (points[i, 2] - origin[2]) * inv_spacing[2] + 0.5
        if fx >= 0.0 and fy >= 0.0 and fz >= 0.0 and fx < nx and fy < ny and fz < nz:
            out[i] = volume[int(fx), int(fy), int(fz)]
        else:
            out[i] = 0


@njit(cache=True, nogil=True)
def _lookup_beams(face, beam, indentation, dz, n_rows, comp, volume, origin, inv, out):
    """Fused label_points + lookup: labels of beam samples without materialising the points."""
    nx, ny, nz = volume.shape
    n = face.shape[0]
    cx = (0.5 * (face[0, 0] + face[n - 1, 0]) - origin[0]) * inv[0] + 0.5
    cy = (0.5 * (face[0, 1] + face[n - 1, 1]) - origin[1]) * inv[1] + 0.5
    cz = (0.5 * (face[0, 2] + face[n - 1, 2]) - origin[2]) * inv[2] + 0.5
    bx = beam[0] * inv[0]
    by = beam[1] * inv[1]
    bz = beam[2] * inv[2]
    for c in range(n):
        d = indentation[c]
        ox = (face[c, 0] - origin[0]) * inv[0] + 0.5 - cx
        oy = (face[c, 1] - origin[1]) * inv[1] + 0.5 - cy
        oz = (face[c, 2] - origin[2]) * inv[2] + 0.5 - cz
        for r in range(n_rows):
            s, k = undeformed_at((r + 0.5) * dz, d, comp)
            if k != 1.0:
                s, k = from_source_column((r + 0.5) * dz, indentation, c, k, comp)
            fx = cx + k * ox + s * bx
            fy = cy + k * oy + s * by
            fz = cz + k * oz + s * bz
            if fx >= 0.0 and fy >= 0.0 and fz >= 0.0 and fx < nx and fy < ny and fz < nz:
                out[c, r] = volume[int(fx), int(fy), int(fz)]
            else:
                out[c, r] = 0


class VolumeLabelSampler:
    """Nearest-voxel lookup in a label volume.

    Args:
        volume: (nx, ny, nz) uint8 tissue ids; voxel (i, j, k) is centred at
            origin + (i, j, k) * spacing in N.
        origin_m: (3,) centre of voxel (0, 0, 0) in N (m).
        spacing_m: (3,) voxel size (m).
    """

    def __init__(self, volume: np.ndarray, origin_m: np.ndarray, spacing_m: np.ndarray) -> None:
        vol = np.asarray(volume)
        if vol.ndim != 3 or vol.dtype != np.uint8:
            raise RsvError(f"label volume must be a 3-D uint8 array, got {vol.dtype} {vol.shape}")
        origin = np.asarray(origin_m, dtype=float)
        spacing = np.asarray(spacing_m, dtype=float)
        if origin.shape != (3,) or not np.all(np.isfinite(origin)):
            raise RsvError("label volume origin must be 3 finite numbers (m)")
        if spacing.shape != (3,) or not all(math.isfinite(s) and s > 0 for s in spacing):
            raise RsvError("label volume spacing must be 3 positive numbers (m)")
        self.volume = np.ascontiguousarray(vol)
        self.origin = origin
        self.spacing = spacing
        self._inv = 1.0 / spacing

    def __call__(self, points: np.ndarray) -> np.ndarray:
        pts = np.asarray(points, dtype=float)
        flat = np.ascontiguousarray(pts.reshape(-1, 3))
        out = np.empty(flat.shape[0], dtype=np.uint8)
        _lookup(flat, self.volume, self.origin, self._inv, out)
        return out.reshape(pts.shape[:-1])

    def sample_beams(
        self,
        face: np.ndarray,
        beam: np.ndarray,
        indentation_m: np.ndarray,
        dz: float,
        n_rows: int,
        compression: np.ndarray,
        out: np.ndarray,
    ) -> None:
        """Optional fast path of the synthesizer: labels along every beam, written into ``out``.

        ``compression`` as :func:`rsv_drake.imaging.probe.compression_parameters`. Same points as
        :func:`rsv_drake.imaging._kernels.label_points` (compression model), same
        labels as calling the sampler on them.
        """
        _lookup_beams(
            face,
            beam,
            indentation_m,
            dz,
            n_rows,
            compression,
            self.volume,
            self.origin,
            self._inv,
            out,
        )
