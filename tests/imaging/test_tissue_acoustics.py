"""Tissue acoustic table: complete over the label ids, overridable, validated."""

from __future__ import annotations

import math

import pytest

from rsv_drake.errors import RsvError
from rsv_drake.imaging.tissue import DEFAULT_TISSUES, TissueAcoustics
from rsv_drake.phantom.labels import TISSUE_IDS


def test_every_label_has_properties():
    assert set(DEFAULT_TISSUES) == set(TISSUE_IDS)
    ac = TissueAcoustics()
    assert ac.n_ids == max(TISSUE_IDS.values()) + 1
    for name, i in TISSUE_IDS.items():
        assert ac.impedance_mrayl[i] > 0, name


def test_clinical_order_and_air():
    ac = TissueAcoustics()
    amp = {n: ac.backscatter_amplitude[i] for n, i in TISSUE_IDS.items()}
    assert amp["thyroid"] > amp["strap_muscle"]
    for anechoic in ("cyst", "carotid", "jugular", "outside", "trachea_air"):
        assert amp[anechoic] == 0.0
    z_air = ac.impedance_mrayl[TISSUE_IDS["trachea_air"]]
    z_soft = ac.impedance_mrayl[TISSUE_IDS["soft_tissue"]]
    r = (z_air - z_soft) / (z_air + z_soft)
    assert 1 - r * r < 2e-3  # two-way amplitude through a tissue/air interface < -50 dB
    assert ac.impedance_mrayl[TISSUE_IDS["bone"]] > 4.0


def test_overrides_replace_fields():
    ac = TissueAcoustics.with_overrides({"thyroid": {"backscatter_db": 6.0}})
    assert ac.backscatter_amplitude[TISSUE_IDS["thyroid"]] == pytest.approx(10 ** (6 / 20))
    assert ac["fat"] == DEFAULT_TISSUES["fat"]


@pytest.mark.parametrize(
    "overrides",
    [
        {"spleen": {"backscatter_db": 0.0}},
        {"thyroid": {"colour": 1.0}},
        {"thyroid": {"speed_of_sound_m_s": 0.0}},
        {"thyroid": {"attenuation_db_cm_mhz": -1.0}},
        {"thyroid": {"backscatter_db": math.nan}},
    ],
)
def test_bad_overrides_raise(overrides):
    with pytest.raises(RsvError):
        TissueAcoustics.with_overrides(overrides)
