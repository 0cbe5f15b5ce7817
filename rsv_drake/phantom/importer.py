"""``rsv phantom import``: a CT/MRI label map (or a folder of masks) to a label-volume phantom.

The steps, each a plain function on arrays (SimpleITK reads the files and resamples):

1. Read the source in physical space. SimpleITK's physical space is LPS in mm for every format
   (it converts a NIfTI's RAS qform/sform), so RAS and LPS files, oblique direction cosines and
   anisotropic voxels all arrive as (voxel index -> LPS point) maps. A multi-label map is mapped
   to our tissues with ``--labels``; a folder of binary masks by their file names
   (:data:`rsv_drake.phantom.label_maps.TOTALSEGMENTATOR`), painted in
   :data:`~rsv_drake.phantom.label_maps.PRIORITY` order where they overlap.
2. Fit the neck frame N from the anatomy: x along the trachea's principal axis (the trachea
   within 60 mm of the gland, pointing caudal), z the header's anterior made orthogonal to x and
   checked against the gland (which lies anterior to the trachea; a contradicting header is
   overruled), y = z cross x (patient left); N's y = 0 is the trachea axis (the midline). The
   neck keeps the gland's cranio-caudal extent plus ``margin_mm`` each way (within the body).
3. Resample tissues onto N's grid (``voxel_mm``, nearest neighbour; the body outline and the
   gland from their masks' trilinear interpolation at 0.5, so a coarse grid's staircase does not
   become air pockets or a jagged gland), and
   fill what the map leaves unlabelled inside the body with the layer model: skin, fat, muscle
   bands by in-plane depth below the body outline (a 2-D distance transform per axial slice),
   soft tissue deeper; an airway labelled as one tube with no cartilage gets a 2 mm cartilage
   wall the same way.
4. Ground truth: the gland's voxel count in the source map (its own grid: no resampling error)
   and a surface mesh of it (marching tetrahedra on the trilinear mask at level 0.5), each per
   lobe: the map's left/right labels if it has them, else the midline y = 0 of N.
5. The contact neck: the body's typical section (in the body in at least half the kept axial
   slices) as a star-shaped outline, extruded; a tetrahedral mesh for Drake
   (:mod:`rsv_drake.phantom.outline_neck`).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from rsv_drake.errors import DefinitionError, FileFormatError, RsvError
from rsv_drake.phantom.imported import FORMAT, PHANTOM_FILE, ImportedPhantom
from rsv_drake.phantom.label_maps import PRIORITY, TOTALSEGMENTATOR, check_target, read_label_map
from rsv_drake.phantom.label_volume import LabelVolume, reversed_axes
from rsv_drake.phantom.labels import THYROID_IDS, TISSUE_IDS
from rsv_drake.phantom.outline_neck import (
    OutlineNeck,
    star_outline,
    surface_neck_mesh,
    tetrahedral_neck_mesh,
    write_vtk_tetrahedra,
)

MAX_SOURCE_SPACING_MM = 3.0  # coarser voxels cannot resolve a 15-20 mm wide lobe's outline
MIN_THYROID_VOXELS = 200
TRACHEA_WINDOW_MM = 60.0  # trachea points within this of the gland along the axis fit the axis
SIDE_LEFT, SIDE_RIGHT = 1, 2
OUTLINE_TARGETS = ("body", "skin", "fat", "soft_tissue")  # labels that reach the body's outline
_OUTER_IDS = [TISSUE_IDS[t] for t in ("skin", "fat", "soft_tissue")]
# N's axes in LPS for a map in our own convention (x caudal, y patient left, z anterior): the
# columns of the direction matrix ``rsv phantom export`` writes.
R_LPS_N = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])


@dataclass(frozen=True)
class Layers:
    """The layer model for unlabelled tissue inside the body outline (mm below the outline)."""

    skin_mm: float = 2.0
    fat_mm: float = 3.5
    muscle_mm: float = 4.0  # a muscle band (strap_muscle acoustics) under the fat
    # A map that labels the airway as one tube (TotalSegmentator's ``trachea``) and no cartilage:
    # its outer shell of this thickness becomes the cartilage wall (cirs074's is 2 mm).
    trachea_wall_mm: float = 2.0


@dataclass
class SourceMap:
    """A source mapped to our tissues, on its own grid (numpy (k, j, i) arrays, as SimpleITK)."""

    tissue: np.ndarray  # uint8 tissue ids
    body: np.ndarray  # bool
    side: np.ndarray | None  # uint8 SIDE_LEFT / SIDE_RIGHT on the gland, when the map splits it
    image: object  # a SimpleITK image with the grid (spacing, origin, direction)
    kind: str  # "label map" or "mask folder"
    ignored: list  # source labels or mask names left out
    has_outline: bool  # a body label, or the outer tissues (skin, fat, soft tissue), present


# ---------------------------------------------------------------------------------------------
# 1. Reading


def _read_image(path: Path):
    import SimpleITK as sitk

    try:
        image = sitk.ReadImage(str(path))
    except RuntimeError as exc:
        text = str(exc).strip()
        first = text.splitlines()[-1] if text else "unreadable"
        raise FileFormatError(f"cannot read {path}: {first}") from None
    if image.GetDimension() != 3 or image.GetNumberOfComponentsPerPixel() != 1:
        raise FileFormatError(f"{path} is not a 3D single-channel image")
    return image


def _check_spacing(image, path: Path) -> None:
    sp = np.array(image.GetSpacing())
    if np.any(sp > MAX_SOURCE_SPACING_MM):
        raise RsvError(
            f"{path} is too coarse to image: {sp[0]:.2g} x {sp[1]:.2g} x {sp[2]:.2g} mm voxels "
            f"(at most {MAX_SOURCE_SPACING_MM:g} mm along every axis)"
        )


def read_label_map_source(path: Path, mapping: dict) -> SourceMap:
    """A multi-label map (NIfTI, NRRD, MetaImage) mapped through ``mapping`` (ids or names)."""
    import SimpleITK as sitk

    image = _read_image(path)
    _check_spacing(image, path)
    arr = sitk.GetArrayViewFromImage(image)
    if not np.issubdtype(arr.dtype, np.integer):
        if not np.all(np.mod(arr[:: max(1, arr.shape[0] // 16)], 1) == 0):
            raise FileFormatError(f"{path} does not hold integer labels (dtype {arr.dtype})")
        arr = arr.astype(np.int64)
    lo, hi = int(arr.min()), int(arr.max())
    if lo < 0 or hi > 65535:
        raise FileFormatError(f"{path}: labels must lie in [0, 65535], got [{lo}, {hi}]")
    tissue_lut = np.zeros(hi + 1, dtype=np.uint8)
    body_lut = np.zeros(hi + 1, dtype=bool)
    side_lut = np.zeros(hi + 1, dtype=np.uint8)
    present = set(np.flatnonzero(np.bincount(arr[:: max(1, arr.shape[0] // 64)].ravel())))
    ignored = []
    for key, target in mapping.items():
        if not isinstance(key, int):
            raise DefinitionError(
                f"label map key '{key}': a multi-label map's labels are integer ids"
            )
        if key > hi or key < 0:
            continue
        if target == "ignore":
            ignored.append(key)
            continue
        body_lut[key] = True
        if target == "body":
            continue
        if target in ("thyroid_left", "thyroid_right"):
            side_lut[key] = SIDE_LEFT if target == "thyroid_left" else SIDE_RIGHT
            target = "thyroid"
        tissue_lut[key] = TISSUE_IDS[target]
    unmapped = sorted(int(v) for v in present if v != 0 and v not in mapping)
    ignored += unmapped
    body_lut[0] = False
    tissue = tissue_lut[arr]
    body = body_lut[arr]
    side = side_lut[arr] if side_lut.any() else None
    outer = [k for k, t in mapping.items() if t in OUTLINE_TARGETS and isinstance(k, int)]
    has_outline = any(k in present for k in outer) or bool(
        np.isin(tissue[:: max(1, arr.shape[0] // 64)], _OUTER_IDS).any()
    )
    return SourceMap(tissue, body, side, image, "label map", ignored, has_outline)


def read_mask_folder(folder: Path, mapping: dict | None = None) -> SourceMap:
    """A folder of binary masks (``NAME.nii.gz`` ...), names mapped by ``mapping`` (default the
    shipped TotalSegmentator names); all masks must share one grid."""
    import SimpleITK as sitk

    mapping = dict(TOTALSEGMENTATOR if mapping is None else mapping)
    files = sorted(
        p
        for p in folder.iterdir()
        if p.is_file() and p.name.lower().endswith((".nii.gz", ".nii", ".nrrd", ".mha"))
    )
    if not files:
        raise RsvError(f"{folder} holds no masks (NAME.nii.gz, one per structure)")
    by_tissue: dict[str, list[Path]] = {}
    ignored = []
    for p in files:
        name = p.name
        for suf in (".nii.gz", ".nii", ".nrrd", ".mha"):
            if name.lower().endswith(suf):
                name = name[: -len(suf)]
                break
        target = mapping.get(name)
        if target is None or target == "ignore":
            ignored.append(name)
            continue
        by_tissue.setdefault(check_target(target, f"mask {p.name}"), []).append(p)
    ref = None
    tissue = body = side = None
    order = ["body", *PRIORITY]
    gland_targets = ("thyroid_left", "thyroid_right")
    for target in order + list(gland_targets):
        for p in by_tissue.get(target, []):
            image = _read_image(p)
            if ref is None:
                ref = image
                _check_spacing(ref, p)
                shape = sitk.GetArrayViewFromImage(ref).shape
                tissue = np.zeros(shape, dtype=np.uint8)
                body = np.zeros(shape, dtype=bool)
            elif not _same_grid(ref, image):
                raise FileFormatError(
                    f"{p.name} is not on the grid of the other masks (size, spacing, origin "
                    "and direction must match)"
                )
            m = sitk.GetArrayViewFromImage(image) > 0
            body |= m
            if target == "body":
                continue
            if target in gland_targets:
                if side is None:
                    side = np.zeros(tissue.shape, dtype=np.uint8)
                side[m] = SIDE_LEFT if target == "thyroid_left" else SIDE_RIGHT
                target = "thyroid"
            tissue[m] = TISSUE_IDS[target]
    if ref is None:
        raise RsvError(
            f"{folder}: no mask has a known name (e.g. thyroid_gland.nii.gz, body.nii.gz)"
        )
    has_outline = any(by_tissue.get(t) for t in OUTLINE_TARGETS)
    return SourceMap(tissue, body, side, ref, "mask folder", ignored, has_outline)


def _same_grid(a, b) -> bool:
    return (
        a.GetSize() == b.GetSize()
        and np.allclose(a.GetSpacing(), b.GetSpacing(), atol=1e-6)
        and np.allclose(a.GetOrigin(), b.GetOrigin(), atol=1e-4)
        and np.allclose(a.GetDirection(), b.GetDirection(), atol=1e-6)
    )


def read_source(source: str | Path, labels: str | Path | None = None) -> SourceMap:
    """A label map file (with ``labels``, or its ``<stem>.labels.yaml`` beside it) or a mask
    folder (``labels`` optional: names to tissues, default TotalSegmentator's)."""
    source = Path(source)
    if source.is_dir():
        mapping = read_label_map(labels) if labels is not None else None
        return read_mask_folder(source, mapping)
    if not source.is_file():
        raise RsvError(f"import source {source} does not exist")
    if labels is None:
        beside = source.parent / f"{_stem(source)}.labels.yaml"
        if not beside.is_file():
            raise RsvError(
                f"{source} is a multi-label map: give --labels MAP.yaml (ids to tissues; "
                f"or write {beside.name} beside it)"
            )
        labels = beside
    return read_label_map_source(source, read_label_map(labels))


def _stem(path: Path) -> str:
    name = path.name
    for suf in (".nii.gz", ".nii", ".nrrd", ".nhdr", ".mha", ".mhd"):
        if name.lower().endswith(suf):
            return name[: -len(suf)]
    return path.stem


# ---------------------------------------------------------------------------------------------
# 2. The neck frame


def _ids_mask(tissue: np.ndarray, ids) -> np.ndarray:
    """``np.isin`` for uint8 ids by one table lookup (a 240 M voxel map: 0.3 s, not 2 s)."""
    lut = np.zeros(256, dtype=bool)
    lut[list(ids)] = True
    return lut[tissue]


def voxel_points(image, idx_kji: np.ndarray) -> np.ndarray:
    """LPS points (m) of voxel indices given as (n, 3) (k, j, i) rows."""
    d = np.array(image.GetDirection()).reshape(3, 3)
    sp = np.array(image.GetSpacing())
    o = np.array(image.GetOrigin())
    ijk = idx_kji[:, ::-1].astype(float)
    return (o + (ijk * sp) @ d.T) * 1e-3


@dataclass
class NeckFrame:
    """N in LPS: columns of ``R`` are N's x, y, z; ``origin`` N's origin (m, LPS)."""

    R: np.ndarray
    origin: np.ndarray
    length_m: float
    lo_yz: np.ndarray  # body extent in N's y, z over the kept length
    hi_yz: np.ndarray
    trachea_points: int
    trachea_radius_m: float  # the airway's outer radius about the axis (0: no trachea)
    header_anterior_agrees: bool

    def to_N(self, p_lps: np.ndarray) -> np.ndarray:
        return (p_lps - self.origin) @ self.R


def fit_neck_frame(src: SourceMap, *, margin_mm: float = 40.0) -> NeckFrame:
    """Fit N (module docstring, step 2)."""
    thy_idx = np.argwhere(_ids_mask(src.tissue, THYROID_IDS))
    if thy_idx.shape[0] < MIN_THYROID_VOXELS:
        raise RsvError(
            "the map has no thyroid (or under "
            f"{MIN_THYROID_VOXELS} voxels of it): label the gland (thyroid, thyroid_left, "
            "thyroid_right; thyroid_gland.nii.gz in a mask folder)"
        )
    if not src.has_outline or not src.body.any():
        raise RsvError(
            "the map has no body outline: label the body (body in --labels, body.nii.gz from "
            "TotalSegmentator's body task) or the outer tissues (skin, fat, soft_tissue)"
        )
    gland = voxel_points(src.image, thy_idx)
    g = gland.mean(axis=0)
    sup = np.array([0.0, 0.0, 1.0])
    # Every n-th voxel per axis (about 1 mm apart) is plenty for an axis through 1000s of them.
    n = max(1, int(round(1.0 / min(src.image.GetSpacing()))))
    sub = src.tissue[::n, ::n, ::n]
    tr_idx = np.argwhere(_ids_mask(sub, [TISSUE_IDS["trachea_air"], TISSUE_IDS["cartilage"]])) * n
    tr = voxel_points(src.image, tr_idx) if tr_idx.size else np.zeros((0, 3))
    if tr.shape[0]:
        tr = tr[np.abs((tr - g) @ sup) <= TRACHEA_WINDOW_MM * 1e-3]
    if tr.shape[0] >= 50:
        t0 = tr.mean(axis=0)
        w, v = np.linalg.eigh(np.cov((tr - t0).T))
        x = v[:, -1]
    else:  # no trachea: the header's cranio-caudal axis through the gland
        t0, x = g, -sup
    if x @ sup > 0:
        x = -x  # caudal
    ant = np.array([0.0, -1.0, 0.0])
    z = ant - (ant @ x) * x
    z /= np.linalg.norm(z)
    agrees = bool((g - t0) @ z >= 0) or tr.shape[0] < 50
    if not agrees:
        z = -z
    y = np.cross(z, x)
    R = np.column_stack([x, y, z])
    trachea_radius = 0.0
    if tr.shape[0] >= 50:  # the 95th percentile of the trachea voxels' distance from its axis
        d = tr - t0
        radial = d - np.outer(d @ x, x)
        trachea_radius = float(np.percentile(np.linalg.norm(radial, axis=1), 95))

    gx = (gland - t0) @ x
    # The body: every 2nd voxel per axis is enough for its extent.
    step = max(2, n)
    b_idx = np.argwhere(src.body[::step, ::step, ::step]) * step
    body = (voxel_points(src.image, b_idx) - t0) @ R
    bx0, bx1 = body[:, 0].min(), body[:, 0].max()
    x0 = max(gx.min() - margin_mm * 1e-3, bx0)
    x1 = min(gx.max() + margin_mm * 1e-3, bx1)
    keep = (body[:, 0] >= x0) & (body[:, 0] <= x1)
    lo = body[keep, 1:].min(axis=0)
    hi = body[keep, 1:].max(axis=0)
    z_mid = 0.5 * (lo[1] + hi[1])
    x_mid = 0.5 * (x0 + x1)
    origin = t0 + x_mid * x + z_mid * z
    # The subsampled body can miss up to `step` voxels of skin: pad by that and one more.
    sp = (step + 1) * max(src.image.GetSpacing()) * 1e-3
    return NeckFrame(
        R=R,
        origin=origin,
        length_m=float(x1 - x0),
        lo_yz=np.array([lo[0] - sp, lo[1] - z_mid - sp]),
        hi_yz=np.array([hi[0] + sp, hi[1] - z_mid + sp]),
        trachea_points=int(tr.shape[0]),
        trachea_radius_m=trachea_radius,
        header_anterior_agrees=agrees,
    )


# ---------------------------------------------------------------------------------------------
# 3. Resampling and the layer model


def _n_grid(frame: NeckFrame, voxel_mm: float):
    h = voxel_mm * 1e-3
    lo = np.array([-frame.length_m / 2, *frame.lo_yz])
    hi = np.array([frame.length_m / 2, *frame.hi_yz])
    shape = np.floor((hi - lo) / h + 1e-9).astype(int) + 1
    # Centre the grid on the box so both ends lose the same fraction of a voxel.
    origin = 0.5 * (lo + hi) - 0.5 * (shape - 1) * h
    return shape, origin, h


def resample_to_n(
    src: SourceMap, array: np.ndarray, frame: NeckFrame, voxel_mm: float, *, smooth: bool = False
):
    """``array`` (on the source grid, uint8) resampled to N's grid; (i, j, k).

    Nearest neighbour (labels), or with ``smooth`` a binary mask's trilinear interpolation
    thresholded at 0.5: a coarse or oblique grid's staircase (2.5 mm steps across a 10-degree
    tilted neck) becomes the surface between the voxel centres instead of air pockets under the
    probe and a jagged gland.
    """
    import SimpleITK as sitk

    if smooth:
        m = np.ascontiguousarray(array, dtype=np.uint8) * np.uint8(254)  # 0 / 254: 127 is 0.5
        out, origin, h = _resample(src, m, frame, voxel_mm, sitk.sitkLinear)
        return out >= 127, origin, h
    return _resample(src, array, frame, voxel_mm, sitk.sitkNearestNeighbor)


def _resample(src: SourceMap, array: np.ndarray, frame: NeckFrame, voxel_mm: float, interp):
    import SimpleITK as sitk

    shape, origin, h = _n_grid(frame, voxel_mm)
    img = sitk.GetImageFromArray(np.ascontiguousarray(array, dtype=np.uint8))
    img.CopyInformation(src.image)
    ref = sitk.Image([int(v) for v in shape], sitk.sitkUInt8)
    ref.SetSpacing([voxel_mm] * 3)
    ref.SetDirection(tuple(frame.R.ravel()))
    ref.SetOrigin(tuple((frame.origin + frame.R @ origin) * 1e3))
    out = sitk.Resample(img, ref, sitk.Transform(), interp, 0, sitk.sitkUInt8)
    return reversed_axes(sitk.GetArrayViewFromImage(out)), origin, h


def fill_layers(tissue: np.ndarray, body: np.ndarray, h: float, layers: Layers) -> int:
    """Paint unlabelled voxels inside ``body`` (both (nx, ny, nz), axial slices along x) with
    skin / fat / muscle / soft tissue by in-plane depth below the outline; returns the count."""
    from scipy.ndimage import distance_transform_edt

    bounds = np.cumsum([layers.skin_mm, layers.fat_mm, layers.muscle_mm]) * 1e-3
    ids = np.array(
        [TISSUE_IDS[t] for t in ("skin", "fat", "strap_muscle", "soft_tissue")], dtype=np.uint8
    )
    filled = 0
    for i in range(tissue.shape[0]):
        free = body[i] & (tissue[i] == 0)
        if not free.any():
            continue
        # Depth of a pixel centre below the outline: the distance to the nearest outside pixel
        # less half a pixel (a boundary pixel's centre lies h/2 inside).
        padded = np.pad(body[i], 1)
        depth = distance_transform_edt(padded, sampling=h)[1:-1, 1:-1] - 0.5 * h
        band = np.searchsorted(bounds, depth[free], side="right")
        sl = tissue[i]
        sl[free] = ids[band]
        filled += int(free.sum())
    return filled


def add_trachea_wall(tissue: np.ndarray, h: float, wall_mm: float) -> int:
    """Turn the outer ``wall_mm`` of the airway (``trachea_air``, per axial slice) into
    cartilage; returns the count. For maps whose trachea label is the whole tube."""
    from scipy.ndimage import distance_transform_edt

    air, cart = TISSUE_IDS["trachea_air"], TISSUE_IDS["cartilage"]
    n = 0
    for i in range(tissue.shape[0]):
        sl = tissue[i]
        m = sl == air
        if not m.any():
            continue
        jj, kk = np.nonzero(m)
        a0, a1 = max(jj.min() - 1, 0), min(jj.max() + 2, m.shape[0])
        b0, b1 = max(kk.min() - 1, 0), min(kk.max() + 2, m.shape[1])
        sub = m[a0:a1, b0:b1]
        depth = distance_transform_edt(np.pad(sub, 1), sampling=h)[1:-1, 1:-1] - 0.5 * h
        wall = sub & (depth < wall_mm * 1e-3)
        sl[a0:a1, b0:b1][wall] = cart
        n += int(wall.sum())
    return n


# ---------------------------------------------------------------------------------------------
# 4. Ground truth


def _mesh_of_mask(mask: np.ndarray, step: int):
    """Surface (vertices in (k, j, i) index units, triangles) of a (k, j, i) bool mask."""
    from scipy.ndimage import map_coordinates

    from rsv_drake.phantom.mesh_volume import marching_tetrahedra

    idx = np.argwhere(mask)
    lo, hi = idx.min(axis=0), idx.max(axis=0)
    pad = 2 * step + 1
    a = np.maximum(lo - pad, 0)
    b = np.minimum(hi + pad + 1, mask.shape)
    sub = np.pad(mask[a[0] : b[0], a[1] : b[1], a[2] : b[2]].astype(np.float32), pad)

    def level(p):
        q = p.reshape(-1, 3).T + pad
        return 0.5 - map_coordinates(sub, q, order=1, mode="constant", cval=0.0).reshape(
            p.shape[:-1]
        )

    verts, tris = marching_tetrahedra(
        level, np.zeros(3), np.array(sub.shape, dtype=float) - 2 * pad - 1, float(step)
    )
    return verts + a, tris


def thyroid_ground_truth(src: SourceMap, frame: NeckFrame, *, mesh_step_mm: float = 0.5):
    """Gland volume of the source map by voxel count and by surface mesh, per lobe (ml).

    Returns (ground-truth dict, gland surface (vertices in N, m; triangles), lobe centres and x
    ranges in N (m), gland bounds in N (m)).
    """
    from rsv_drake.phantom.mesh_volume import mesh_volume

    gland = _ids_mask(src.tissue, THYROID_IDS)
    idx = np.argwhere(gland)
    p_n = frame.to_N(voxel_points(src.image, idx))
    d = np.array(src.image.GetDirection()).reshape(3, 3)
    sp = np.array(src.image.GetSpacing())
    voxel_ml = float(np.prod(sp) * abs(np.linalg.det(d))) * 1e-3
    if src.side is not None:
        s = src.side[tuple(idx.T)]
        left = s == SIDE_LEFT
        right = s == SIDE_RIGHT
        split = "map labels (thyroid_left / thyroid_right)"
        if not (left.any() and right.any()):
            raise RsvError("the map labels only one thyroid lobe: label both, or neither")
        rest = ~(left | right)  # gland voxels with no side: by the midline
        left |= rest & (p_n[:, 1] > 0)
        right |= rest & (p_n[:, 1] <= 0)
    else:
        left = p_n[:, 1] > 0
        right = ~left
        split = "midline y = 0 of the fitted neck frame (the trachea axis)"
    lobes_ml = {"left": float(left.sum()) * voxel_ml, "right": float(right.sum()) * voxel_ml}
    if min(left.sum(), right.sum()) < MIN_THYROID_VOXELS // 4:
        raise RsvError("the gland lies on one side of the trachea: the map needs both lobes")

    # Surface mesh per lobe (the cross-check): every `step`-th voxel, trilinear, level 0.5.
    step = max(1, int(round(mesh_step_mm / float(sp.min()))))
    mesh_ml = {}
    all_v, all_t, n_v = [], [], 0
    for side, sel in (("left", left), ("right", right)):
        m = np.zeros(gland.shape, dtype=bool)
        m[tuple(idx[sel].T)] = True
        v, t = _mesh_of_mask(m, step)
        # Index units to mm: |det| of the voxel map, oriented by its sign.
        det = float(np.prod(sp) * np.linalg.det(d))
        mesh_ml[side] = mesh_volume(v, t) * abs(det) * 1e-3
        v_n = frame.to_N(voxel_points(src.image, v))  # (k, j, i) rows, fractional
        if mesh_volume(v_n, t) < 0:  # the index-to-N map reverses orientation
            t = t[:, [0, 2, 1]]
        all_v.append(v_n)
        all_t.append(t + n_v)
        n_v += v.shape[0]
    # A lobe's centre as the parametric phantoms define it (``LobeShape.centre``): mid-length
    # along the neck axis, on the centre line: the centroid of the lobe's section there (a slab
    # one source voxel thick), lateral of the trachea (the isthmus crosses in front of it and is
    # not the lobe); where placement puts the probe to seek both poles.
    slab = max(float(sp.max()) * 1e-3, 1e-3)
    centres = {}
    for side, sel in (("left", left), ("right", right)):
        q = p_n[sel]
        mid = 0.5 * (q[:, 0].min() + q[:, 0].max())
        near = np.abs(q[:, 0] - mid) <= 0.5 * slab
        lateral = near & (np.abs(q[:, 1]) >= frame.trachea_radius_m)
        near = lateral if lateral.sum() >= 10 else near
        centres[side] = np.array([mid, *q[near, 1:].mean(axis=0)])
    x_ranges = {
        "left": (float(p_n[left, 0].min()), float(p_n[left, 0].max())),
        "right": (float(p_n[right, 0].min()), float(p_n[right, 0].max())),
    }
    gt = {
        "thyroid_ml": lobes_ml["left"] + lobes_ml["right"],
        "lobes_ml": lobes_ml,
        "isthmus_ml": 0.0,
        "method": f"voxel count of the source map ({sp[0]:.3g} x {sp[1]:.3g} x {sp[2]:.3g} mm)",
        "split": split,
        "mesh_thyroid_ml": mesh_ml["left"] + mesh_ml["right"],
        "mesh_lobes_ml": mesh_ml,
        "mesh_method": f"marching tetrahedra, trilinear mask at 0.5, every {step} voxel(s)",
        "voxels": int(idx.shape[0]),
    }
    bounds = (p_n.min(axis=0), p_n.max(axis=0))
    return gt, (np.concatenate(all_v), np.concatenate(all_t)), centres, x_ranges, bounds


# ---------------------------------------------------------------------------------------------
# The whole import


def import_phantom(
    source: str | Path,
    out: str | Path,
    *,
    labels: str | Path | None = None,
    name: str | None = None,
    voxel_mm: float = 0.2,
    margin_mm: float = 40.0,
    layers: Layers | None = None,
    progress: bool = False,
) -> ImportedPhantom:
    """Import ``source`` into the phantom folder ``out`` (module docstring); return the phantom.

    Args:
        source: a multi-label map file, or a folder of binary masks.
        out: the phantom folder to write (created; files in it are replaced).
        labels: a ``--labels`` YAML (ids or names to tissues and roles).
        name: the phantom's name (default the folder's name).
        voxel_mm: the imaging grid's voxel size (mm).
        margin_mm: neck length kept beyond each pole of the gland (mm).
        layers: the layer model for unlabelled tissue in the body.
        progress: print the steps' times on stderr.
    """
    import sys

    from rsv_drake.phantom.neck import write_obj

    if not (isinstance(voxel_mm, int | float) and 0 < voxel_mm <= 1.0):
        raise RsvError(f"--voxel-mm must lie in (0, 1] mm, got {voxel_mm!r}")
    layers = layers or Layers()
    out = Path(out)
    timings: dict[str, float] = {}

    def tick(label, t0):
        timings[label] = time.perf_counter() - t0
        if progress:
            print(f"import: {label} {timings[label]:.1f} s", file=sys.stderr)
        return time.perf_counter()

    t = time.perf_counter()
    src = read_source(source, labels)
    acoustics = {}
    if labels is not None:
        from rsv_drake.phantom.label_maps import read_label_map_acoustics

        acoustics = read_label_map_acoustics(labels)
    elif not Path(source).is_dir():
        beside = Path(source).parent / f"{_stem(Path(source))}.labels.yaml"
        if beside.is_file():
            from rsv_drake.phantom.label_maps import read_label_map_acoustics

            acoustics = read_label_map_acoustics(beside)
    t = tick("read", t)
    frame = fit_neck_frame(src, margin_mm=margin_mm)
    t = tick("frame", t)
    gt, (gv, gtri), centres, x_ranges, bounds = thyroid_ground_truth(src, frame)
    t = tick("ground truth", t)
    tissue, origin, h = resample_to_n(src, src.tissue, frame, voxel_mm)
    # The body outline and the gland from their masks' interpolation (``resample_to_n``); tissue
    # that nearest-neighbour put outside the smooth body is dropped, gland voxels outside the
    # smooth gland are left to the layer model, and the smooth gland's new voxels are thyroid.
    body, _, _ = resample_to_n(src, src.body.view(np.uint8), frame, voxel_mm, smooth=True)
    gland_src = _ids_mask(src.tissue, THYROID_IDS)
    gland, _, _ = resample_to_n(src, gland_src.view(np.uint8), frame, voxel_mm, smooth=True)
    del gland_src
    lut = np.zeros(256, dtype=bool)
    lut[list(THYROID_IDS)] = True
    for i in range(tissue.shape[0]):  # slab by slab: no full-size temporaries
        sl, g, b = tissue[i], gland[i], body[i]
        was = lut[sl]
        sl[was & ~g] = 0
        sl[g & ~was] = TISSUE_IDS["thyroid"]
        sl[~b] = 0
    del gland
    t = tick("resample", t)
    filled = fill_layers(tissue, body, h, layers)
    walled = 0
    if not np.any(src.tissue == TISSUE_IDS["cartilage"]) and layers.trachea_wall_mm > 0:
        walled = add_trachea_wall(tissue, h, layers.trachea_wall_mm)
    t = tick("layers", t)
    volume = LabelVolume(data=tissue, spacing_m=np.full(3, h), origin_m=origin)
    gt["grid_thyroid_ml"] = volume.count(THYROID_IDS) * volume.voxel_volume_m3 * 1e6

    ys, zs = volume.centres(1), volume.centres(2)
    # The typical section: where the body is in at least half the axial slices kept (the union
    # would take the outermost staircase step of a coarse oblique grid everywhere).
    typical = np.count_nonzero(body, axis=0) >= 0.5 * body.shape[0]
    outline, centre = star_outline(typical, ys, zs)
    ax = np.abs(outline)
    neck = OutlineNeck(
        semi_axis_y_m=float(ax[:, 0].max()),
        semi_axis_z_m=float(outline[:, 1].max()),
        length_m=frame.length_m,
        outline_yz=outline,
        centre_yz=centre,
    )
    out.mkdir(parents=True, exist_ok=True)
    volume.write(out / "labels.nrrd")
    write_vtk_tetrahedra(out / "neck.vtk", *tetrahedral_neck_mesh(neck))
    write_obj(out / "neck.obj", *surface_neck_mesh(neck))
    write_obj(out / "thyroid.obj", gv, gtri)
    t = tick("write", t)

    mm = 1e3
    doc = {
        "format": FORMAT,
        "name": name or out.resolve().name,
        "label_volume": "labels.nrrd",
        "contact_mesh": "neck.vtk",
        "visual_mesh": "neck.obj",
        "thyroid_mesh": "thyroid.obj",
        "neck": {
            "length_mm": neck.length_m * mm,
            "semi_axis_y_mm": neck.semi_axis_y_m * mm,
            "semi_axis_z_mm": neck.semi_axis_z_m * mm,
            "centre_yz_mm": (neck.centre_yz * mm).tolist(),
            "outline_yz_mm": np.round(neck.outline_yz * mm, 4).tolist(),
        },
        "lobes": {
            s: {
                "centre_mm": (centres[s] * mm).tolist(),
                "x_range_mm": [x_ranges[s][0] * mm, x_ranges[s][1] * mm],
            }
            for s in ("left", "right")
        },
        "thyroid_bounds_mm": [(bounds[0] * mm).tolist(), (bounds[1] * mm).tolist()],
        "ground_truth": gt,
        "contact": {
            "hydroelastic_modulus_pa": 2.0e5,
            "hunt_crossley_dissipation_s_per_m": 5.0,
            "mu_static": 0.2,
            "mu_dynamic": 0.2,
        },
        "acoustics": acoustics,
        "layers": {
            "skin_mm": layers.skin_mm,
            "fat_mm": layers.fat_mm,
            "muscle_mm": layers.muscle_mm,
            "filled_voxels": filled,
            "trachea_wall_mm": layers.trachea_wall_mm,
            "trachea_wall_voxels": walled,
        },
        "source": {
            "path": str(Path(source).resolve()),
            "kind": src.kind,
            "labels": str(Path(labels).resolve()) if labels is not None else None,
            "size": list(src.image.GetSize()),
            "spacing_mm": list(src.image.GetSpacing()),
            "direction_lps": list(src.image.GetDirection()),
            "ignored": [str(v) for v in src.ignored],
            "frame": {
                "R_lps_n": frame.R.tolist(),
                "origin_lps_mm": (frame.origin * mm).tolist(),
                "trachea_points": frame.trachea_points,
                "trachea_radius_mm": frame.trachea_radius_m * mm,
                "header_anterior_agrees": frame.header_anterior_agrees,
            },
        },
        "voxel_mm": voxel_mm,
        "timings_s": timings,
    }
    text = yaml.safe_dump(json.loads(json.dumps(doc)), sort_keys=False, width=120)
    (out / PHANTOM_FILE).write_text(text)
    return ImportedPhantom(out / PHANTOM_FILE)


# ---------------------------------------------------------------------------------------------
# Export


def export_label_volume(
    volume: LabelVolume, path: str | Path, *, acoustics: dict | None = None
) -> tuple[Path, Path]:
    """Write a phantom's label volume as a patient-oriented image (NIfTI, NRRD, MetaImage).

    The header carries N in patient space: N's x (caudal) along -S, y (patient left) along +L,
    z (anterior) along -P (:data:`R_LPS_N`), so a viewer shows the neck as a scan of a supine
    patient and ``rsv phantom import`` reads it back. Our tissue ids are the labels; a
    ``<stem>.labels.yaml`` beside the image names them and carries ``acoustics`` (the phantom's
    tissue overrides), which an import keeps.

    Returns:
        (the image, its label map).
    """
    import SimpleITK as sitk

    from rsv_drake.phantom.label_maps import write_label_map
    from rsv_drake.phantom.labels import TISSUE_NAMES

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    image = sitk.GetImageFromArray(reversed_axes(volume.data))
    image.SetSpacing(tuple(float(v) * 1e3 for v in volume.spacing_m))
    image.SetDirection(tuple(R_LPS_N.ravel()))
    image.SetOrigin(tuple(R_LPS_N @ volume.origin_m * 1e3))
    sitk.WriteImage(image, str(path), useCompression=True)
    mapping = {i: name for i, name in sorted(TISSUE_NAMES.items()) if i != 0}
    labels = write_label_map(path.parent / f"{_stem(path)}.labels.yaml", mapping, acoustics)
    return path, labels
