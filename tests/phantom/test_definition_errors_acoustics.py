import pytest

from rsv_drake.errors import DefinitionError
from rsv_drake.phantom import load_phantom
from rsv_drake.phantom.definition import _acoustics


def test_cirs074_gel_has_one_speed_of_sound_and_imager_uses_it():
    from rsv_drake.imaging.tissue import TissueAcoustics

    ph = load_phantom("cirs074")
    ac = TissueAcoustics.with_overrides(ph.definition.acoustics)
    assert ac["thyroid"].speed_of_sound_m_s == 1540 and ac["fat"].speed_of_sound_m_s == 1540
    assert ac["trachea_air"].speed_of_sound_m_s < 400  # air stays air


def test_specific_tissue_overrides_all_tissues_and_bad_fields_are_named():
    out = _acoustics({"thyroid": {"backscatter_db": 2}, "all_tissues": {"backscatter_db": 1}})
    assert out["thyroid"]["backscatter_db"] == 2 and out["fat"]["backscatter_db"] == 1
    with pytest.raises(DefinitionError, match="acoustics.thyroid.colour"):
        _acoustics({"thyroid": {"colour": 1}})
    with pytest.raises(DefinitionError, match="unknown tissue 'liver'"):
        _acoustics({"liver": {"backscatter_db": 1}})
