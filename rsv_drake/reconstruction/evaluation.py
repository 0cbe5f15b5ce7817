"""A compounded thyroid mask against the phantom's ground truth, voxel by voxel.

:func:`truth_mask_on_grid` samples the phantom's label volume (the one the scanner images, in the
phantom frame N) at the centres of a compounded volume's grid in N; :func:`mask_agreement` gives
the Dice coefficient and the voxel volumes of agreement and disagreement. The compounded mask sees
the tissue as the probe compressed it, the truth is undeformed: a few tenths of a millimetre of
disagreement near the skin are expected.
"""

from __future__ import annotations

import numpy as np

from rsv_drake.errors import RsvError
from rsv_drake.phantom.labels import THYROID_IDS


def truth_mask_on_grid(phantom, grid, *, voxel_mm: float = 0.2) -> np.ndarray:
    """Thyroid (parenchyma and nodules) at each voxel centre of ``grid`` (frame N, mm).

    Returns:
        bool array indexed [z, y, x] like :class:`~rsv_drake.reconstruction.grid.Volume` data.
    """
    from rsv_drake.imaging.phantom_imager import phantom_label_sampler

    if grid.frame not in ("N", "Reference"):
        raise RsvError(f"the grid must be in the phantom frame N, got frame '{grid.frame}'")
    sampler = phantom_label_sampler(phantom, voxel_mm)
    labels = sampler(grid.centers_mm() * 1e-3)
    return np.isin(labels, THYROID_IDS)


def mask_agreement(mask: np.ndarray, truth: np.ndarray, voxel_volume_mm3: float) -> dict:
    """Dice and the volumes (ml) of the mask, the truth, their overlap and both differences."""
    a, b = np.asarray(mask, bool), np.asarray(truth, bool)
    if a.shape != b.shape:
        raise RsvError(f"mask and truth must have the same shape, got {a.shape} and {b.shape}")
    if not voxel_volume_mm3 > 0:
        raise RsvError(f"voxel volume must be > 0 mm^3, got {voxel_volume_mm3}")
    ml = voxel_volume_mm3 / 1000.0
    na, nb, both = int(a.sum()), int(b.sum()), int(np.count_nonzero(a & b))
    return {
        "dice": 2.0 * both / (na + nb) if na + nb else 1.0,
        "mask_ml": na * ml,
        "truth_ml": nb * ml,
        "overlap_ml": both * ml,
        "false_positive_ml": (na - both) * ml,
        "false_negative_ml": (nb - both) * ml,
    }
