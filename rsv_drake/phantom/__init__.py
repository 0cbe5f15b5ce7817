"""Neck phantoms: parametric definitions, label volumes, contact geometry, ground-truth volumes;
phantoms imported from CT/MRI label maps (:mod:`rsv_drake.phantom.importer`,
:class:`~rsv_drake.phantom.imported.ImportedPhantom`).

Frame N and units: see :mod:`rsv_drake.phantom.neck` (x caudal, y patient left, z anterior;
metres). Tissue ids: :mod:`rsv_drake.phantom.labels`.

    from rsv_drake.phantom import load_phantom, build_phantom
    ph = load_phantom("cirs074")          # validated; DefinitionError names a bad field
    ph.labels_at(points_N)                # continuous labels, uint8
    ph.ground_truth()["thyroid_ml"]       # Cavalieri volume, independent of any grid
    result = build_phantom("cirs074")     # cached label volume (.nrrd), neck OBJ, summary JSON
    result.label_volume.sample(points_N)  # fast nearest-voxel lookup
"""

from rsv_drake.phantom.anatomy import Phantom, Structure, load_phantom
from rsv_drake.phantom.build import BuildResult, build_phantom, default_cache_dir
from rsv_drake.phantom.contact import neck_proximity_properties, register_neck
from rsv_drake.phantom.definition import (
    PhantomDefinition,
    available_phantoms,
    load_definition,
    phantom_dir,
)
from rsv_drake.phantom.imported import ImportedPhantom, load_imported_phantom
from rsv_drake.phantom.label_volume import LabelVolume, build_label_volume, read_label_volume
from rsv_drake.phantom.labels import THYROID_IDS, THYROID_TISSUES, TISSUE_IDS, TISSUE_NAMES
from rsv_drake.phantom.neck import NeckGeometry, extruded_ellipse_mesh, write_obj

__all__ = [
    "BuildResult",
    "ImportedPhantom",
    "LabelVolume",
    "NeckGeometry",
    "Phantom",
    "PhantomDefinition",
    "Structure",
    "THYROID_IDS",
    "THYROID_TISSUES",
    "TISSUE_IDS",
    "TISSUE_NAMES",
    "available_phantoms",
    "build_label_volume",
    "build_phantom",
    "default_cache_dir",
    "extruded_ellipse_mesh",
    "load_definition",
    "load_imported_phantom",
    "load_phantom",
    "neck_proximity_properties",
    "phantom_dir",
    "read_label_volume",
    "register_neck",
    "write_obj",
]
