"""Label samplers: tissue id at points in the phantom frame N.

:class:`VolumeLabelSampler` looks up a uint8 label volume (axis-aligned in N) by nearest voxel, in a
compiled loop, and returns 0 (outside) beyond the volume. It satisfies the ``label_sampler``
contract of :func:`rsv_drake.imaging.bmode.synthesize_frame` and also offers its optional fast path
``sample_beams`` (labels computed along the beams without materialising the points).
"""

from __future__ import annotations

import math

import numpy as np

from rsv_drake.errors import RsvError
from rsv_drake.imaging._kernels import lookup_beams, lookup_labels, source_columns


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
        lookup_labels(flat, self.volume, self.origin, self._inv, out)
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
        source: np.ndarray | None = None,
    ) -> None:
        """Optional fast path of the synthesizer: labels along every beam, written into ``out``.

        ``compression`` as :func:`rsv_drake.imaging.probe.compression_parameters`; ``source``
        optionally the beams' :func:`rsv_drake.imaging._kernels.source_columns` (computed when
        None). Same points as
        :func:`rsv_drake.imaging._kernels.label_points` (compression model), same
        labels as calling the sampler on them.
        """
        if source is None:
            source = np.empty((face.shape[0], n_rows, 3))
            source_columns(indentation_m, dz, n_rows, compression, source)
        lookup_beams(
            face,
            beam,
            indentation_m,
            dz,
            n_rows,
            compression,
            source,
            self.volume,
            self.origin,
            self._inv,
            out,
        )
