"""Label volumes: tissue ids on a regular grid in the phantom frame N, and their files.

``LabelVolume.data[i, j, k]`` is the tissue id of the voxel centred at
``origin_m + (i, j, k) * spacing_m`` (N's x, y, z in metres). Files (.nrrd, .nhdr, .mha, .mhd,
.nii, .nii.gz, through SimpleITK) store the same grid in **millimetres**, the convention of ITK,
3D Slicer and PLUS, with an identity direction: the file's physical space is frame N in mm. ITK's
index (i, j, k) is our (i, j, k); note that ``SimpleITK.GetArrayFromImage`` returns the array
transposed, indexed (k, j, i).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rsv_drake.atomic_files import replaced_on_success
from rsv_drake.errors import FileFormatError, RsvError
from rsv_drake.progress import ProgressLine

SUFFIXES = (".nrrd", ".nhdr", ".mha", ".mhd", ".nii", ".nii.gz")
MM = 1e-3


def reversed_axes(array: np.ndarray) -> np.ndarray:
    """A C-contiguous copy of ``array`` (3D) with its axes reversed: ``out[i, j, k] = a[k, j, i]``.

    Image files hold ``(k, j, i)`` arrays and the label volume is indexed ``(i, j, k)``; numpy's
    copy of the transposed view walks memory with a large stride and took 3-5 s for a cirs074
    label volume (242 M voxels), once per scan. This copies 32^3 blocks (0.5 s).
    """
    from rsv_drake.phantom._kernels import reverse_axes_into

    if array.ndim != 3:
        raise ValueError(f"reversed_axes needs a 3D array, got {array.ndim}D")
    out = np.empty(array.shape[::-1], dtype=array.dtype)
    reverse_axes_into(array, out)
    return out


def _suffix(path: Path) -> str:
    name = path.name.lower()
    return ".nii.gz" if name.endswith(".nii.gz") else path.suffix.lower()


@dataclass
class LabelVolume:
    """uint8 tissue ids on a grid in N; see the module docstring for the indexing."""

    data: np.ndarray  # (nx, ny, nz) uint8, indexed along N x, y, z
    spacing_m: np.ndarray  # (3,) voxel size along N x, y, z
    origin_m: np.ndarray  # (3,) N position of the centre of voxel [0, 0, 0]

    def __post_init__(self) -> None:
        self.data = np.ascontiguousarray(self.data, dtype=np.uint8)
        self.spacing_m = np.asarray(self.spacing_m, dtype=float).reshape(3)
        self.origin_m = np.asarray(self.origin_m, dtype=float).reshape(3)
        if self.data.ndim != 3:
            raise RsvError(f"label volume data must be 3D, got shape {self.data.shape}")
        if not np.all(np.isfinite(self.spacing_m)) or np.any(self.spacing_m <= 0):
            raise RsvError(f"label volume spacing must be positive, got {self.spacing_m}")
        if not np.all(np.isfinite(self.origin_m)):
            raise RsvError(f"label volume origin must be finite, got {self.origin_m}")

    @property
    def shape(self) -> tuple[int, int, int]:
        return self.data.shape  # type: ignore[return-value]

    @property
    def voxel_volume_m3(self) -> float:
        return float(np.prod(self.spacing_m))

    def centres(self, axis: int) -> np.ndarray:
        """Voxel centre coordinates (m) along one axis of N."""
        return self.origin_m[axis] + self.spacing_m[axis] * np.arange(self.data.shape[axis])

    def sample(self, points_N: np.ndarray) -> np.ndarray:
        """Nearest-voxel tissue ids (uint8, shape (...)) of points (..., 3) in N; 0 outside.

        Vectorised: per axis round to the nearest index, accumulate a flat index, one ``take``.
        """
        p = np.asarray(points_N, dtype=float)
        shape = p.shape[:-1]
        p = p.reshape(-1, 3)
        data = np.ascontiguousarray(self.data, dtype=np.uint8)  # no copy unless reassigned
        dims = data.shape
        strides = (dims[1] * dims[2], dims[2], 1)
        ok = np.ones(p.shape[0], dtype=bool)
        flat = np.zeros(p.shape[0], dtype=np.int64)
        for axis in range(3):
            q = np.rint((p[:, axis] - self.origin_m[axis]) * (1.0 / self.spacing_m[axis]))
            inside = (q >= 0) & (q < dims[axis])  # False for NaN
            ok &= inside
            flat += np.where(inside, q, 0.0).astype(np.int64) * strides[axis]
        flat[~ok] = 0
        out = data.reshape(-1).take(flat)
        out[~ok] = 0
        return out.reshape(shape)

    def count(self, ids) -> int:
        """Number of voxels whose id is in ``ids`` (slab by slab: no big temporaries)."""
        lut = np.zeros(256, dtype=bool)
        lut[np.atleast_1d(np.asarray(ids, dtype=np.int64))] = True
        total = 0
        for i in range(0, self.data.shape[0], 32):
            total += int(np.count_nonzero(lut[self.data[i : i + 32]]))
        return total

    def write(self, path: str | Path, *, compress: bool = True) -> Path:
        """Write as .nrrd/.nhdr/.mha/.mhd/.nii(.gz) in millimetres (see the module docstring)."""
        import SimpleITK as sitk

        path = Path(path)
        if _suffix(path) not in SUFFIXES:
            raise RsvError(
                f"cannot write a label volume as {path.name}: use one of {', '.join(SUFFIXES)}"
            )
        path.parent.mkdir(parents=True, exist_ok=True)
        # A contiguous (k, j, i) copy: SimpleITK is very slow on a transposed view.
        image = sitk.GetImageFromArray(reversed_axes(self.data))
        image.SetSpacing(tuple(float(v) / MM for v in self.spacing_m))
        image.SetOrigin(tuple(float(v) / MM for v in self.origin_m))
        image.SetDirection((1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0))
        if _suffix(path) in (".nhdr", ".mhd"):
            # Detached header: the header names its data file, so write in place.
            sitk.WriteImage(image, str(path), useCompression=compress)
        else:
            with replaced_on_success(path, suffix=_suffix(path)) as tmp:
                sitk.WriteImage(image, str(tmp), useCompression=compress)
        return path


def read_label_volume(path: str | Path) -> LabelVolume:
    """Read a label volume written by :meth:`LabelVolume.write` (or any 3D uint8 image in mm)."""
    import SimpleITK as sitk

    path = Path(path)
    if not path.is_file():
        raise RsvError(f"label volume {path} does not exist")
    try:
        image = sitk.ReadImage(str(path))
    except RuntimeError as exc:
        first = str(exc).strip().splitlines()[-1] if str(exc).strip() else "unreadable"
        raise FileFormatError(f"cannot read label volume {path}: {first}") from None
    if image.GetDimension() != 3 or image.GetNumberOfComponentsPerPixel() != 1:
        raise FileFormatError(f"{path} is not a 3D single-channel image")
    direction = np.array(image.GetDirection()).reshape(3, 3)
    if not np.allclose(direction, np.eye(3), atol=1e-6):
        raise FileFormatError(
            f"{path} has a non-identity direction matrix: label volumes are axis-aligned in N"
        )
    arr = sitk.GetArrayViewFromImage(image)
    if arr.dtype != np.uint8:
        if arr.min() < 0 or arr.max() > 255 or not np.issubdtype(arr.dtype, np.integer):
            raise FileFormatError(f"{path} does not hold uint8 tissue ids (dtype {arr.dtype})")
        arr = arr.astype(np.uint8)
    return LabelVolume(
        data=reversed_axes(arr),
        spacing_m=np.array(image.GetSpacing()) * MM,
        origin_m=np.array(image.GetOrigin()) * MM,
    )


def neck_grid(phantom, voxel_mm: float, *, margin_voxels: int = 1):
    """Grid (shape (3,), origin (3,), spacing (3,)) covering the neck, symmetric about N's origin.

    x spans exactly the neck length (rounded up to whole voxels); y and z add ``margin_voxels``
    of outside on each side.
    """
    if not (isinstance(voxel_mm, int | float) and math.isfinite(voxel_mm) and voxel_mm > 0):
        raise RsvError(f"voxel size must be a positive number of mm, got {voxel_mm!r}")
    h = voxel_mm * MM
    neck = phantom.neck
    ext = np.array(
        [
            neck.length_m,
            2 * neck.semi_axis_y_m + 2 * margin_voxels * h,
            2 * neck.semi_axis_z_m + 2 * margin_voxels * h,
        ]
    )
    shape = np.ceil(ext / h - 1e-9).astype(int)
    if np.prod(shape.astype(float)) > 2.0e9:
        raise RsvError(
            f"a {voxel_mm:g} mm grid over this neck has {np.prod(shape.astype(float)):.3g} voxels "
            "(over 2e9): use a coarser voxel size"
        )
    origin = -0.5 * (shape - 1) * h
    return shape, origin, np.full(3, h)


def build_label_volume(phantom, voxel_mm: float = 0.2, *, progress: bool = False) -> LabelVolume:
    """Label volume of a phantom over the neck's bounding box, evaluated slice by slice in x.

    Structures that do not vary along x (layers, muscles, vessels, trachea, vertebra) are
    evaluated once on the y-z grid; per x slice only the x-dependent ones (gland, nodules,
    clavicle, extra ellipsoids) are evaluated, inside their bounding boxes, and painted where no
    later x-invariant structure covers the voxel. The result equals ``phantom.labels_at`` at the
    voxel centres.
    """
    shape, origin, spacing = neck_grid(phantom, voxel_mm)
    h = spacing[0]
    xs = origin[0] + h * np.arange(shape[0])
    ys = origin[1] + h * np.arange(shape[1])
    zs = origin[2] + h * np.arange(shape[2])
    yy, zz = np.meshgrid(ys, zs, indexing="ij")
    plane = np.stack([np.zeros_like(yy), yy, zz], axis=-1)

    base = np.zeros(yy.shape, dtype=np.uint8)
    top = np.full(yy.shape, -1, dtype=np.int32)  # order of the last x-invariant structure
    dependent = []
    for order, s in enumerate(phantom.structures):
        if s.x_range is None:
            m = s.contains(plane)
            base[m] = s.tissue_id
            top[m] = order
        else:
            dependent.append((order, s))

    data = np.empty(tuple(shape), dtype=np.uint8)
    line = ProgressLine(enabled=progress)
    for i, x in enumerate(xs):
        sl = base.copy()
        for order, s in dependent:
            if not (s.x_range[0] <= x <= s.x_range[1]):
                continue
            box = s.yz_box(float(x)) if s.yz_box is not None else None
            if box is None and s.yz_box is not None:
                continue
            if box is None:
                j0, j1, k0, k1 = 0, shape[1], 0, shape[2]
            else:
                j0 = max(0, int(np.floor((box[0] - origin[1]) / h)))
                j1 = min(shape[1], int(np.ceil((box[1] - origin[1]) / h)) + 1)
                k0 = max(0, int(np.floor((box[2] - origin[2]) / h)))
                k1 = min(shape[2], int(np.ceil((box[3] - origin[2]) / h)) + 1)
                if j0 >= j1 or k0 >= k1:
                    continue
            pts = plane[j0:j1, k0:k1].copy()
            pts[..., 0] = x
            m = s.contains(pts) & (top[j0:j1, k0:k1] < order)
            sl[j0:j1, k0:k1][m] = s.tissue_id
        data[i] = sl
        if i % 50 == 0 or i == shape[0] - 1:
            line.show(f"label volume: slice {i + 1}/{shape[0]}")
    line.close()
    return LabelVolume(data=data, spacing_m=spacing, origin_m=origin)
