import numpy as np
import pytest

from rsv_drake.errors import FileFormatError
from rsv_drake.reconstruction import Grid, Volume, read_volume, write_volume


@pytest.mark.parametrize("suffix", [".nrrd", ".nii.gz", ".mha"])
def test_round_trip_geometry(tmp_path, suffix):
    rot = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    g = Grid((5, 4, 3), (0.3, 0.4, 0.5), (1.5, -2.0, 30.25), direction=rot)
    data = np.arange(60, dtype=np.uint8).reshape(3, 4, 5)
    p = write_volume(tmp_path / f"v{suffix}", Volume(data=data, grid=g))
    back = read_volume(p)
    assert np.array_equal(back.data, data)
    assert np.allclose(back.grid.spacing_mm, g.spacing_mm)
    assert np.allclose(back.grid.origin_mm, g.origin_mm)
    assert np.allclose(back.grid.direction, rot)
    with pytest.raises(FileFormatError, match="exists"):
        write_volume(p, Volume(data=data, grid=g))


def test_unreadable_volume(tmp_path):
    p = tmp_path / "bad.nrrd"
    p.write_bytes(b"NRRD0004\ngarbage\n")
    with pytest.raises(FileFormatError):
        read_volume(p)
