"""Freehand 3D reconstruction and volumetry: PLUS IO, pose interpolation, compounding, volumes.

Public API (import from here):

- :func:`read_sequence`, :func:`write_sequence`, :class:`Sequence`: PLUS sequence files;
  :func:`parse_orientation`, :func:`convert_orientation`: PLUS's ultrasound image orientations.
- :func:`read_plus_config`, :class:`PlusConfig`, :class:`ReconstructionSettings`.
- :func:`interpolate_poses`: linear translation + slerp rotation at image timestamps.
- :func:`reconstruct`, :func:`reconstruct_labels`, :func:`compound_sweep`: compounding.
- :class:`Grid`, :class:`Volume`: voxel grids (data indexed ``[z, y, x]``; geometry ``(x, y, z)``).
- :func:`union_volumes`, :func:`largest_component`, :func:`voxel_volume_ml`,
  :func:`ellipsoid_volume_ml`, :func:`label_extents_mm`: volumetry;
  :func:`marinelli_activity_mbq`: radioiodine activity.
- :func:`write_volume`, :func:`read_volume`: NRRD / NIfTI / MetaImage via SimpleITK.
- :func:`pixel_to_lattice`, :func:`lattice_box`, :func:`lattice_grid`: grids on the lattice of the
  reconstruction frame, which compounding can grow frame by frame.
- :class:`IncrementalCompounder`: the scan's volumes compounded online, equal to the offline ones;
  :class:`Compounder` (with :class:`CompounderConfig`, :func:`AddCompounder`) its Drake system.

Submodules import lazily so that importing this package does not compile the numba kernels.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "Sequence": "sequence_io",
    "read_sequence": "sequence_io",
    "write_sequence": "sequence_io",
    "convert_orientation": "sequence_io",
    "parse_orientation": "sequence_io",
    "PlusConfig": "plus_config",
    "ReconstructionSettings": "plus_config",
    "HoleFillingElement": "plus_config",
    "read_plus_config": "plus_config",
    "interpolate_poses": "interpolation",
    "resolve_chain": "transforms",
    "Grid": "grid",
    "Volume": "grid",
    "grid_from_extent": "grid",
    "reconstruct": "compounding",
    "reconstruct_labels": "compounding",
    "auto_grid": "compounding",
    "compound_sweep": "sweep",
    "sweep_poses": "sweep",
    "union_volumes": "volumetry",
    "union_grid": "volumetry",
    "largest_component": "volumetry",
    "resample_labels": "volumetry",
    "voxel_volume_ml": "volumetry",
    "midline_split_ml": "volumetry",
    "isthmus_thickness_mm": "volumetry",
    "ellipsoid_volume_ml": "volumetry",
    "label_extents_mm": "volumetry",
    "marinelli_activity_mbq": "dose",
    "write_volume": "volume_io",
    "read_volume": "volume_io",
    "pixel_to_lattice": "lattice",
    "lattice_box": "lattice",
    "lattice_grid": "lattice",
    "IncrementalCompounder": "incremental",
    "Compounder": "compounder",
    "CompounderConfig": "compounder",
    "AddCompounder": "compounder",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
