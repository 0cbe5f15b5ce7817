"""Phantoms backed by a label volume (``format: rsv-phantom-labels/1``), e.g. imported from CT/MRI.

A phantom folder (written by ``rsv phantom import``, :mod:`rsv_drake.phantom.importer`) holds::

    phantom.yaml   the description below
    labels.nrrd    tissue ids (rsv_drake.phantom.labels) on a grid in frame N, mm, identity
                   direction: the same file a parametric build caches
    neck.vtk       the neck's compliant contact geometry: a tetrahedral mesh of the extruded
                   skin outline (rsv_drake.phantom.outline_neck)
    neck.obj       the same neck's triangle surface (the visual)
    thyroid.obj    the gland's surface mesh (the ground truth's cross-check)

``phantom.yaml``::

    format: rsv-phantom-labels/1
    name: patient01
    label_volume: labels.nrrd            # relative to the folder
    contact_mesh: neck.vtk
    visual_mesh: neck.obj
    thyroid_mesh: thyroid.obj
    neck: {length_mm, semi_axis_y_mm, semi_axis_z_mm, centre_yz_mm: [y, z],
           outline_yz_mm: [[y, z], ...]}   # star-shaped section, CCW
    lobes: {left|right: {centre_mm: [x, y, z], x_range_mm: [lo, hi]}}   # in N
    ground_truth: {thyroid_ml, lobes_ml: {left, right}, isthmus_ml, method, ...}
    contact: {hydroelastic_modulus_pa, hunt_crossley_dissipation_s_per_m, mu_static, mu_dynamic}
    acoustics: {}                         # as in a parametric definition
    source: {...}                         # where it came from and how N was fitted (record only)

:class:`ImportedPhantom` offers what the commands use of a parametric
:class:`~rsv_drake.phantom.anatomy.Phantom`: ``name``, ``neck``, ``contact``, ``definition``
(``acoustics``, ``source``), ``definition_hash``, ``lobe_centre_N``, ``lobe_x_range``,
``labels_at``, ``ground_truth``, ``thyroid_bounds``; ``build_phantom`` returns its files as
they are (the label volume is not rebuilt at another voxel size).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from rsv_drake.errors import DefinitionError
from rsv_drake.phantom.definition import ContactDef, _acoustics
from rsv_drake.phantom.outline_neck import OutlineNeck

FORMAT = "rsv-phantom-labels/1"
PHANTOM_FILE = "phantom.yaml"
MM = 1e-3


def phantom_file(path: str | Path) -> Path | None:
    """The ``phantom.yaml`` of a label-volume phantom at ``path`` (a folder or the YAML), or None
    when ``path`` is no such phantom (a parametric definition, a name, nothing)."""
    p = Path(path)
    if p.is_dir():
        p = p / PHANTOM_FILE
    if not p.is_file() or p.suffix not in (".yaml", ".yml"):
        return None
    try:
        with open(p) as fh:
            head = fh.read(4096)
    except OSError:
        return None
    if f"format: {FORMAT}" not in head:
        return None
    return p


@dataclass
class ImportedDefinition:
    """The parts of a definition the commands read (``acoustics``, ``source``)."""

    name: str
    source: str  # the phantom.yaml path
    acoustics: dict = field(default_factory=dict)
    definition_hash: str = ""


class ImportedPhantom:
    """A phantom whose anatomy is a label volume; see the module docstring."""

    def __init__(self, path: str | Path):
        path = Path(path)
        self.path = path.resolve()
        self.folder = self.path.parent
        try:
            raw = yaml.safe_load(path.read_text())
        except yaml.YAMLError as exc:
            raise DefinitionError(f"{path}: not valid YAML ({exc.__class__.__name__})") from None
        if not isinstance(raw, dict) or raw.get("format") != FORMAT:
            raise DefinitionError(f"{path}: format must be {FORMAT}")
        self.raw = raw
        self.name = str(raw.get("name") or self.folder.name)
        try:
            nk = raw["neck"]
            self.neck = OutlineNeck(
                semi_axis_y_m=float(nk["semi_axis_y_mm"]) * MM,
                semi_axis_z_m=float(nk["semi_axis_z_mm"]) * MM,
                length_m=float(nk["length_mm"]) * MM,
                outline_yz=np.asarray(nk["outline_yz_mm"], dtype=float) * MM,
                centre_yz=np.asarray(nk["centre_yz_mm"], dtype=float) * MM,
            )
            self._lobes = {
                side: (
                    np.asarray(raw["lobes"][side]["centre_mm"], dtype=float) * MM,
                    tuple(float(v) * MM for v in raw["lobes"][side]["x_range_mm"]),
                )
                for side in ("left", "right")
            }
            gt = raw["ground_truth"]
            self._ground_truth = {
                **gt,
                "thyroid_ml": float(gt["thyroid_ml"]),
                "lobes_ml": {s: float(gt["lobes_ml"][s]) for s in ("left", "right")},
                "isthmus_ml": float(gt.get("isthmus_ml", 0.0)),
            }
            c = raw.get("contact", {})
            self.contact = ContactDef(
                hydroelastic_modulus_pa=float(c.get("hydroelastic_modulus_pa", 2.0e5)),
                hunt_crossley_dissipation_s_per_m=float(
                    c.get("hunt_crossley_dissipation_s_per_m", 5.0)
                ),
                mu_static=float(c.get("mu_static", 0.2)),
                mu_dynamic=float(c.get("mu_dynamic", 0.2)),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise DefinitionError(f"{path}: missing or invalid field {exc}") from None
        self.label_volume_path = self._file("label_volume")
        self.contact_mesh_path = self._file("contact_mesh")
        self.visual_mesh_path = self._file("visual_mesh")
        self.thyroid_mesh_path = self._file("thyroid_mesh", required=False)
        digest = hashlib.sha256(path.read_bytes())
        digest.update(str(self.label_volume_path.stat().st_size).encode())
        self.definition_hash = digest.hexdigest()
        self.definition = ImportedDefinition(
            name=self.name,
            source=str(self.path),
            acoustics=_acoustics(raw.get("acoustics")),
            definition_hash=self.definition_hash,
        )
        self._volume = None

    def _file(self, key: str, *, required: bool = True) -> Path | None:
        rel = self.raw.get(key)
        if rel is None:
            if required:
                raise DefinitionError(f"{self.path}: {key} is missing")
            return None
        p = (self.folder / rel).resolve()
        if not p.is_file():
            raise DefinitionError(f"{self.path}: {key} {p} does not exist")
        return p

    # -- what the commands use ------------------------------------------------------------

    @property
    def label_volume(self):
        """The label volume in N (read on first use)."""
        if self._volume is None:
            from rsv_drake.phantom.label_volume import read_label_volume

            self._volume = read_label_volume(self.label_volume_path)
        return self._volume

    def labels_at(self, points_N: np.ndarray) -> np.ndarray:
        """Tissue ids (uint8) of points (..., 3) in N: the nearest voxel of the label volume."""
        return self.label_volume.sample(points_N)

    def lobe_centre_N(self, side: str) -> np.ndarray:
        """Reference centre of a lobe ('left' = +y, 'right' = -y) in N, metres (3,): mid-length
        along x, on the centre line (the centroid of its section there), as a parametric lobe's."""
        return self._lobes[self._side(side)][0].copy()

    def lobe_x_range(self, side: str) -> tuple[float, float]:
        """Cranio-caudal extent (x_min, x_max) of a lobe's voxels in N, metres."""
        return self._lobes[self._side(side)][1]

    def thyroid_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounding box (lo, hi) of the gland in N, metres."""
        b = self.raw.get("thyroid_bounds_mm")
        if b is not None:
            return np.asarray(b[0]) * MM, np.asarray(b[1]) * MM
        from rsv_drake.phantom.labels import THYROID_IDS

        v = self.label_volume
        idx = np.argwhere(np.isin(v.data, THYROID_IDS))
        return v.origin_m + idx.min(0) * v.spacing_m, v.origin_m + idx.max(0) * v.spacing_m

    def ground_truth(self) -> dict:
        """The gland's volume in the source map (see ``ground_truth.method``); lobes split as
        the import says (``ground_truth.split``)."""
        gt = self._ground_truth
        return {**gt, "lobes_ml": dict(gt["lobes_ml"])}

    @staticmethod
    def _side(side: str) -> str:
        if side not in ("left", "right"):
            raise ValueError(f"side must be 'left' or 'right', got {side!r}")
        return side


def load_imported_phantom(path: str | Path) -> ImportedPhantom:
    """Load a label-volume phantom from its folder or its ``phantom.yaml``."""
    p = phantom_file(path)
    if p is None:
        raise DefinitionError(f"{path} is not a {FORMAT} phantom (no phantom.yaml with its format)")
    return ImportedPhantom(p)
