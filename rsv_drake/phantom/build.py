"""Derived phantom files, cached: label volume, neck contact mesh, gland surface, JSON summary.

``build_phantom`` writes into ``<cache_dir>/<name>-<hash12>-<voxel>um/`` (default cache dir:
``.cache/phantoms/`` at the repository root, or ``$RSV_CACHE_DIR/phantoms``). The folder name
carries the definition hash (which covers the merged definition and the derivation version) and
the voxel size, so a changed definition builds into a new folder and an unchanged one is read
back from the cache.
"""

from __future__ import annotations

import json
import os
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rsv_drake.atomic_files import write_text_atomic
from rsv_drake.errors import RsvError
from rsv_drake.phantom.anatomy import Phantom, load_phantom
from rsv_drake.phantom.label_volume import LabelVolume, build_label_volume, read_label_volume
from rsv_drake.phantom.labels import THYROID_IDS, TISSUE_IDS
from rsv_drake.phantom.mesh_volume import marching_tetrahedra, mesh_volume
from rsv_drake.phantom.neck import extruded_ellipse_mesh, write_obj

SUMMARY = "summary.json"
LABELS = "labels.nrrd"
NECK_MESH = "neck.obj"
THYROID_MESH = "thyroid.obj"
NECK_SEGMENTS = 64  # as the station's Convex neck: 5 mm facets (more cost more in SAP)


def default_cache_dir() -> Path:
    """``$RSV_CACHE_DIR/phantoms`` if set (as the station's cache), else ``.cache/phantoms/``."""
    env = os.environ.get("RSV_CACHE_DIR")
    if env:
        return Path(env) / "phantoms"
    import rsv_drake

    return Path(rsv_drake.__file__).resolve().parents[1] / ".cache" / "phantoms"


@dataclass
class BuildResult:
    """Paths and figures of a built phantom."""

    phantom: Phantom
    folder: Path
    label_volume_path: Path
    neck_mesh_path: Path
    thyroid_mesh_path: Path
    summary_path: Path
    summary: dict
    cached: bool  # True when read back from the cache
    _volume: LabelVolume | None = field(default=None, repr=False)

    @property
    def label_volume(self) -> LabelVolume:
        """The label volume (read from disk on first use when the build was cached)."""
        if self._volume is None:
            self._volume = read_label_volume(self.label_volume_path)
        return self._volume


def contact_summary(phantom: Phantom) -> dict:
    c = phantom.contact
    return {
        "hydroelastic_modulus_pa": c.hydroelastic_modulus_pa,
        "hunt_crossley_dissipation_s_per_m": c.hunt_crossley_dissipation_s_per_m,
        "mu_static": c.mu_static,
        "mu_dynamic": c.mu_dynamic,
    }


def build_phantom(
    name_or_path: str | Path,
    voxel_mm: float = 0.2,
    cache_dir: str | Path | None = None,
    *,
    force: bool = False,
    mesh_step_mm: float = 0.5,
    progress: bool = False,
) -> BuildResult:
    """Build (or read from the cache) the derived files of a phantom definition.

    Args:
        name_or_path: a phantom name (``phantom/NAME.yaml``) or a YAML path.
        voxel_mm: label volume voxel size (mm).
        cache_dir: where builds live (default ``.cache/phantoms/`` at the repository root).
        force: rebuild even when a complete cached build exists.
        mesh_step_mm: grid step of the gland's surface mesh (its volume is a cross-check).
        progress: print progress lines on stderr.

    Returns:
        A :class:`BuildResult`; its ``summary`` is also written as ``summary.json``.
    """
    phantom = name_or_path if _is_phantom(name_or_path) else load_phantom(name_or_path)
    if hasattr(phantom, "label_volume_path"):  # an imported phantom: its files are its build
        return _imported_result(phantom)
    if not (isinstance(voxel_mm, int | float) and np.isfinite(voxel_mm) and voxel_mm > 0):
        raise RsvError(f"voxel size must be a positive number of mm, got {voxel_mm!r}")
    cache = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    tag = f"{phantom.name}-{phantom.definition_hash[:12]}-{round(voxel_mm * 1000)}um"
    folder = cache / tag
    paths = {
        "labels": folder / LABELS,
        "neck": folder / NECK_MESH,
        "thyroid": folder / THYROID_MESH,
        "summary": folder / SUMMARY,
    }
    if not force and (cached := _read_cached(phantom, folder, paths)) is not None:
        return cached
    folder.mkdir(parents=True, exist_ok=True)
    # Parallel workers (a study's process pool, pytest-xdist) may ask for the same build at
    # once: one builds under the lock, the others wait and read its files.
    with _build_lock(folder):
        if not force and (cached := _read_cached(phantom, folder, paths)) is not None:
            return cached
        return _build(phantom, voxel_mm, folder, paths, mesh_step_mm, progress)


def _is_phantom(obj) -> bool:
    from rsv_drake.phantom.imported import ImportedPhantom

    return isinstance(obj, Phantom | ImportedPhantom)


def _imported_result(phantom) -> BuildResult:
    """The files of a label-volume phantom as a build (nothing is rebuilt or cached)."""
    gt = phantom.ground_truth()
    summary = {
        "name": phantom.name,
        "definition": str(phantom.path),
        "definition_hash": phantom.definition_hash,
        "thyroid_ml": gt["thyroid_ml"],
        "lobes_ml": gt["lobes_ml"],
        "isthmus_ml": gt["isthmus_ml"],
        "ground_truth_method": gt.get("method", ""),
        "label_grid_thyroid_ml": gt.get("grid_thyroid_ml"),
        "mesh_thyroid_ml": gt.get("mesh_thyroid_ml"),
        "label_volume": str(phantom.label_volume_path),
        "neck_mesh": str(phantom.contact_mesh_path),
        "thyroid_mesh": str(phantom.thyroid_mesh_path),
    }
    return BuildResult(
        phantom,
        phantom.folder,
        phantom.label_volume_path,
        phantom.contact_mesh_path,
        phantom.thyroid_mesh_path,
        phantom.path,
        summary,
        cached=True,
    )


def _read_cached(phantom: Phantom, folder: Path, paths: dict) -> BuildResult | None:
    if not all(p.is_file() for p in paths.values()):
        return None
    try:
        summary = json.loads(paths["summary"].read_text())
    except json.JSONDecodeError:
        return None
    if not (summary and summary.get("definition_hash") == phantom.definition_hash):
        return None
    return _result(phantom, folder, paths, summary, cached=True)


def _result(phantom, folder, paths, summary, *, cached, volume=None) -> BuildResult:
    return BuildResult(
        phantom,
        folder,
        paths["labels"],
        paths["neck"],
        paths["thyroid"],
        paths["summary"],
        summary,
        cached=cached,
        _volume=volume,
    )


@contextmanager
def _build_lock(folder: Path):
    """An exclusive lock on ``folder/.lock`` (POSIX ``flock``; no lock where fcntl is absent)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - Windows: builds are not shared between processes
        yield
        return
    with open(folder / ".lock", "a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _build(
    phantom: Phantom,
    voxel_mm: float,
    folder: Path,
    paths: dict,
    mesh_step_mm: float,
    progress: bool,
) -> BuildResult:
    t0 = time.perf_counter()
    gt = phantom.ground_truth()
    t_gt = time.perf_counter() - t0

    t0 = time.perf_counter()
    volume = build_label_volume(phantom, voxel_mm, progress=progress)
    t_labels = time.perf_counter() - t0
    t0 = time.perf_counter()
    volume.write(paths["labels"])
    t_write = time.perf_counter() - t0

    write_obj(paths["neck"], *extruded_ellipse_mesh(phantom.neck, segments=NECK_SEGMENTS))

    t0 = time.perf_counter()
    lo, hi = phantom.thyroid_bounds()
    verts, tris = marching_tetrahedra(phantom.thyroid_implicit, lo, hi, mesh_step_mm * 1e-3)
    mesh_ml = mesh_volume(verts, tris) * 1e6
    write_obj(paths["thyroid"], verts, tris)
    t_mesh = time.perf_counter() - t0

    grid_ml = volume.count(THYROID_IDS) * volume.voxel_volume_m3 * 1e6
    summary = {
        "name": phantom.name,
        "definition": phantom.definition.source,
        "definition_hash": phantom.definition_hash,
        "thyroid_ml": gt["thyroid_ml"],
        "lobes_ml": gt["lobes_ml"],
        "isthmus_ml": gt["isthmus_ml"],
        "ground_truth_method": gt["method"],
        "label_grid_thyroid_ml": grid_ml,
        "mesh_thyroid_ml": mesh_ml,
        "label_volume": str(paths["labels"]),
        "label_volume_units": "mm (frame N, identity direction)",
        "voxel_mm": voxel_mm,
        "shape": list(volume.shape),
        "origin_m": volume.origin_m.tolist(),
        "spacing_m": volume.spacing_m.tolist(),
        "labels": dict(TISSUE_IDS),
        "neck_mesh": str(paths["neck"]),
        "thyroid_mesh": str(paths["thyroid"]),
        "neck": {
            "semi_axis_y_m": phantom.neck.semi_axis_y_m,
            "semi_axis_z_m": phantom.neck.semi_axis_z_m,
            "length_m": phantom.neck.length_m,
        },
        "contact": contact_summary(phantom),
        "lobe_centres_N_m": {s: phantom.lobe_centre_N(s).tolist() for s in ("left", "right")},
        "lobe_x_ranges_N_m": {s: list(phantom.lobe_x_range(s)) for s in ("left", "right")},
        "timings_s": {
            "ground_truth": t_gt,
            "label_volume": t_labels,
            "write": t_write,
            "mesh": t_mesh,
        },
    }
    write_text_atomic(paths["summary"], json.dumps(summary, indent=2) + "\n")
    if progress:
        print(
            f"built {phantom.name} in {folder} (labels {t_labels:.1f} s, write {t_write:.1f} s)",
            file=sys.stderr,
        )
    return _result(phantom, folder, paths, summary, cached=False, volume=volume)
