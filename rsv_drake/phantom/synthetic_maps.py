"""Patient-like label maps made from a parametric phantom, whose ground truth is known.

``rsv phantom import`` is meant for CT/MRI segmentations; to test it (and to walk through it
without patient data) this writes a parametric phantom's label volume the way TotalSegmentator
writes a scan's: one binary NIfTI mask per structure (``body``, ``thyroid_gland``, ``trachea``,
``common_carotid_artery_left`` ...), on an axial CT grid of any spacing, tilted by any rotation,
optionally with dents cut into the skin (a non-convex neck outline). Skin, fat and strap muscles
are left out, as TotalSegmentator's default tasks leave them: the importer's layer model paints
them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rsv_drake.phantom.importer import R_LPS_N
from rsv_drake.phantom.label_volume import LabelVolume, reversed_axes
from rsv_drake.phantom.labels import TISSUE_IDS as T


def lps_image(volume: LabelVolume):
    """The label volume as a SimpleITK image in patient LPS (as ``rsv phantom export``)."""
    import SimpleITK as sitk

    image = sitk.GetImageFromArray(reversed_axes(volume.data))
    image.SetSpacing(tuple(float(v) for v in volume.spacing_m * 1e3))
    image.SetDirection(tuple(R_LPS_N.ravel()))
    image.SetOrigin(tuple(R_LPS_N @ volume.origin_m * 1e3))
    return image


def rotation(axis, deg: float) -> np.ndarray:
    """Rotation matrix (3, 3) about ``axis`` by ``deg`` degrees (Rodrigues)."""
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    a = np.deg2rad(deg)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(a) * k + (1 - np.cos(a)) * k @ k


def covering_grid(image, spacing_mm, R: np.ndarray, size=None):
    """A SimpleITK reference image with direction R and ``spacing_mm`` covering ``image``.

    ``size`` (3 ints) fixes the grid's size, centred on the image (a CT's field of view).
    """
    import SimpleITK as sitk

    n_img = np.array(image.GetSize())
    corners = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)]) * (n_img - 1)
    pts = np.array([image.TransformContinuousIndexToPhysicalPoint(c.tolist()) for c in corners])
    local = pts @ R  # coordinates along the new axes
    lo, hi = local.min(axis=0), local.max(axis=0)
    sp = np.asarray(spacing_mm, float)
    if size is None:
        n = np.ceil((hi - lo) / sp).astype(int) + 1
    else:
        n = np.asarray(size, dtype=int)
        lo = 0.5 * (lo + hi) - 0.5 * (n - 1) * sp
    ref = sitk.Image([int(v) for v in n], sitk.sitkUInt8)
    ref.SetSpacing(tuple(sp))
    ref.SetDirection(tuple(R.ravel()))
    ref.SetOrigin(tuple(R @ lo))
    return ref


def dented(volume: LabelVolume, dents) -> LabelVolume:
    """A copy with cylinders along x (centre y, z, radius; m) cut out of the neck."""
    data = volume.data.copy()
    yy, zz = np.meshgrid(volume.centres(1), volume.centres(2), indexing="ij")
    cut = np.zeros(yy.shape, dtype=bool)
    for cy, cz, r in dents:
        cut |= (yy - cy) ** 2 + (zz - cz) ** 2 <= r * r
    data[:, cut] = 0
    return LabelVolume(data=data, spacing_m=volume.spacing_m, origin_m=volume.origin_m)


def write_mask_folder(
    volume: LabelVolume,
    folder: str | Path,
    *,
    spacing_mm=(0.8, 0.8, 2.5),
    R: np.ndarray | None = None,
    size=None,
) -> dict:
    """Resample ``volume`` (nearest neighbour) onto an axial grid (LPS axes rotated by R) and
    write TotalSegmentator-named binary masks (``NAME.nii.gz``) into ``folder``.

    Returns {"grid": the reference image, "voxel_ml", "thyroid_voxels"}.
    """
    import SimpleITK as sitk

    R = np.eye(3) if R is None else np.asarray(R, float)
    src = lps_image(volume)
    ref = covering_grid(src, spacing_mm, R, size)
    labels = sitk.Resample(src, ref, sitk.Transform(), sitk.sitkNearestNeighbor, 0, sitk.sitkUInt8)
    arr = sitk.GetArrayViewFromImage(labels)
    # Patient left is LPS x > 0: the x of each voxel centre, slice by slice.
    d = np.array(ref.GetDirection()).reshape(3, 3)
    sp = np.array(ref.GetSpacing())
    o = np.array(ref.GetOrigin())
    nk, nj, ni = arr.shape
    jj, ii = np.meshgrid(np.arange(nj), np.arange(ni), indexing="ij")
    base = o[0] + d[0, 0] * sp[0] * ii + d[0, 1] * sp[1] * jj
    left = base[None, :, :] + (d[0, 2] * sp[2] * np.arange(nk))[:, None, None] > 0
    masks = {
        "body": arr > 0,
        "thyroid_gland": np.isin(arr, [T["thyroid"], T["cyst"], T["lesion"]]),
        "trachea": np.isin(arr, [T["trachea_air"], T["cartilage"]]),
        "common_carotid_artery_left": (arr == T["carotid"]) & left,
        "common_carotid_artery_right": (arr == T["carotid"]) & ~left,
        "internal_jugular_vein_left": (arr == T["jugular"]) & left,
        "internal_jugular_vein_right": (arr == T["jugular"]) & ~left,
        "sternocleidomastoid_left": (arr == T["sternocleidomastoid"]) & left,
        "sternocleidomastoid_right": (arr == T["sternocleidomastoid"]) & ~left,
        "vertebrae_C6": arr == T["bone"],
        "kidney_left": np.zeros(arr.shape, dtype=bool),  # a structure the importer ignores
    }
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    for name, m in masks.items():
        img = sitk.GetImageFromArray(m.astype(np.uint8))
        img.CopyInformation(ref)
        sitk.WriteImage(img, str(folder / f"{name}.nii.gz"), useCompression=True)
    return {
        "grid": ref,
        "voxel_ml": float(np.prod(sp)) * 1e-3,
        "thyroid_voxels": int(masks["thyroid_gland"].sum()),
    }
