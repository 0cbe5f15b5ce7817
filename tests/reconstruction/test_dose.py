import pytest

from rsv_drake.errors import RsvError
from rsv_drake.reconstruction import marinelli_activity_mbq


def test_worked_example():
    # facts/clinical.md: m = 30 g, D = 150 Gy, U24 = 50 %, Teff = 5.5 d -> about 404 MBq
    a, sd = marinelli_activity_mbq(30 / 1.05, 150, 50, 5.5)
    assert a == pytest.approx(24.67 * 30 * 150 / (50 * 5.5))
    assert a == pytest.approx(403.7, abs=0.1)
    assert sd == 0.0


def test_uncertainty_propagates_linearly():
    a, sd = marinelli_activity_mbq(30.0, 150, 50, 5.5, volume_sd_ml=0.6)
    assert sd / a == pytest.approx(0.6 / 30.0)
    a25, _ = marinelli_activity_mbq(30.0, 150, 50, 5.5, constant=25.0, density_g_per_ml=1.0)
    assert a25 == pytest.approx(25 * 30 * 150 / (50 * 5.5))


@pytest.mark.parametrize(
    "kw,match",
    [
        (dict(volume_ml=-1), "volume_ml"),
        (dict(uptake_percent=0.5), "percent"),
        (dict(uptake_percent=120), "exceeds"),
        (dict(teff_days=float("nan")), "teff_days"),
        (dict(volume_sd_ml=-0.1), "volume_sd_ml"),
    ],
)
def test_bad_arguments(kw, match):
    args = dict(volume_ml=30.0, dose_gy=150.0, uptake_percent=50.0, teff_days=5.5)
    args.update(kw)
    with pytest.raises(RsvError, match=match):
        marinelli_activity_mbq(**args)
