"""Volume files: NRRD, NIfTI, MetaImage through SimpleITK, with spacing, origin and direction.

3D Slicer, ITK-SNAP and PLUS open these. Our :class:`Volume` keeps data as ``(nz, ny, nx)``, which
is SimpleITK's array order, and the grid's geometry in the reconstruction frame's mm (LPS for
SimpleITK's physical space: the frame's axes are written as they are).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rsv_drake.errors import FileFormatError
from rsv_drake.reconstruction.grid import Grid, Volume

_SUFFIXES = (".nrrd", ".nhdr", ".nii", ".nii.gz", ".mha", ".mhd")


def _check_suffix(path: Path) -> None:
    if not any(path.name.lower().endswith(s) for s in _SUFFIXES):
        raise FileFormatError(f"{path}: write volumes as one of {', '.join(_SUFFIXES)}")


def write_volume(
    path: str | Path, volume: Volume, compress: bool = True, overwrite: bool = False
) -> Path:
    """Write a volume (format from the suffix). Refuses to overwrite unless ``overwrite``."""
    import SimpleITK as sitk

    path = Path(path)
    _check_suffix(path)
    if path.exists() and not overwrite:
        raise FileFormatError(f"{path} exists; choose a new name or pass overwrite=True")
    path.parent.mkdir(parents=True, exist_ok=True)
    img = sitk.GetImageFromArray(np.ascontiguousarray(volume.data))
    img.SetSpacing([float(s) for s in volume.grid.spacing_mm])
    img.SetOrigin([float(o) for o in volume.grid.origin_mm])
    img.SetDirection([float(d) for d in np.asarray(volume.grid.direction).ravel()])
    sitk.WriteImage(img, str(path), useCompression=compress)
    return path


def read_volume(path: str | Path, frame: str = "Reference") -> Volume:
    """Read a NRRD / NIfTI / MetaImage volume into a :class:`Volume`."""
    import SimpleITK as sitk

    path = Path(path)
    if not path.is_file():
        raise FileFormatError(f"{path}: no such volume file")
    try:
        img = sitk.ReadImage(str(path))
    except RuntimeError as exc:
        first = str(exc).strip().splitlines()[-1] if str(exc).strip() else "unreadable"
        raise FileFormatError(f"{path}: cannot read volume ({first[:120]})") from exc
    if img.GetDimension() != 3 or img.GetNumberOfComponentsPerPixel() != 1:
        raise FileFormatError(f"{path}: expected a 3D single-channel volume")
    data = sitk.GetArrayFromImage(img)
    grid = Grid(
        shape_xyz=tuple(int(s) for s in img.GetSize()),
        spacing_mm=tuple(float(s) for s in img.GetSpacing()),
        origin_mm=tuple(float(o) for o in img.GetOrigin()),
        direction=np.array(img.GetDirection(), dtype=float).reshape(3, 3),
        frame=frame,
    )
    return Volume(data=data, grid=grid, info={"path": str(path)})
