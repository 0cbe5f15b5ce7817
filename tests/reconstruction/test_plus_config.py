import numpy as np
import pytest

from rsv_drake.errors import FileFormatError
from rsv_drake.reconstruction import read_plus_config


def test_reads_igsio_config(shared_dir):
    p = shared_dir / "conformance/igsio/Config_VolumeReconstruction_SonixRP_TRUS_D70mm_LN_MEAN.xml"
    if not p.is_file():
        pytest.skip(f"{p} is absent")
    cfg = read_plus_config(p)
    s = cfg.settings
    assert cfg.image_to_probe[0, 3] == pytest.approx(15.3978)
    assert "PhantomToReference" in cfg.transforms
    assert s.spacing_mm == (0.5, 0.5, 0.5)
    assert s.clip_rectangle_origin == (192, 16) and s.clip_rectangle_size == (420, 580)
    assert s.fan_angles_deg == (-45.0, 45.0) and s.fan_origin_pixel == (380.0, 20.0)
    assert (s.fan_radius_start_pixel, s.fan_radius_stop_pixel) == (120.0, 360.0)
    assert (s.interpolation, s.compounding, s.optimization) == ("LINEAR", "MEAN", "FULL")
    assert s.fill_holes and s.hole_filling[0].type == "STICK"
    assert s.hole_filling[0].stick_length_limit == 9


def test_bad_matrix(tmp_path):
    p = tmp_path / "c.xml"
    p.write_text(
        '<PlusConfiguration><CoordinateDefinitions><Transform From="Image" To="Probe" '
        'Matrix="1 0 0"/></CoordinateDefinitions></PlusConfiguration>'
    )
    with pytest.raises(FileFormatError, match="16 numbers"):
        read_plus_config(p)


def test_not_xml(tmp_path):
    p = tmp_path / "c.xml"
    p.write_text("<PlusConfiguration>")
    with pytest.raises(FileFormatError, match="XML"):
        read_plus_config(p)


def test_defaults_without_reconstruction_element(tmp_path):
    p = tmp_path / "c.xml"
    p.write_text(
        '<PlusConfiguration><CoordinateDefinitions><Transform From="Image" To="Probe" '
        f'Matrix="{" ".join(map(str, np.eye(4).ravel()))}"/></CoordinateDefinitions>'
        "</PlusConfiguration>"
    )
    cfg = read_plus_config(p)
    assert np.array_equal(cfg.image_to_probe, np.eye(4))
    assert cfg.settings.interpolation == "NEAREST_NEIGHBOR" and not cfg.settings.fill_holes
