"""Radioiodine activity by the Marinelli formula (standard EANM form).

``A [MBq] = K * m [g] * D [Gy] / (U24 [%] * Teff [days])`` with K = 24.67 and m = density * V.
The paper writes ``A = 25 m D / (IU24h Teff)`` with A in GBq and Teff in hours; those units do not
give clinical activities, so we implement the standard form and keep the constant configurable.
The activity is linear in the volume, so its relative uncertainty equals the volume's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from rsv_drake.errors import RsvError

MARINELLI_CONSTANT = 24.67  # MBq d % / (g Gy)
SOFT_TISSUE_DENSITY_G_PER_ML = 1.05


def marinelli_activity_mbq(
    volume_ml: float,
    dose_gy: float,
    uptake_percent: float,
    teff_days: float,
    volume_sd_ml: float = 0.0,
    constant: float = MARINELLI_CONSTANT,
    density_g_per_ml: float = SOFT_TISSUE_DENSITY_G_PER_ML,
) -> tuple[float, float]:
    """Therapeutic I-131 activity and its standard deviation from the volume's, in MBq.

    Args:
        volume_ml: thyroid volume (ml); volume_sd_ml: its standard deviation (ml).
        dose_gy: target absorbed dose (Gy), e.g. 150 for Graves' disease.
        uptake_percent: 24 h radioiodine uptake in percent (e.g. 50, not 0.5).
        teff_days: effective half-life (days).
        constant: Marinelli constant (24.67; 25 is the rounded form).
        density_g_per_ml: tissue density used for the mass (1.05 g/ml).

    Returns:
        (activity_mbq, activity_sd_mbq).
    """
    vals = dict(
        volume_ml=volume_ml,
        dose_gy=dose_gy,
        uptake_percent=uptake_percent,
        teff_days=teff_days,
        constant=constant,
        density_g_per_ml=density_g_per_ml,
    )
    for name, v in vals.items():
        if not math.isfinite(v) or v <= 0:
            raise RsvError(f"{name} = {v} must be a positive number")
    if not math.isfinite(volume_sd_ml) or volume_sd_ml < 0:
        raise RsvError(f"volume_sd_ml = {volume_sd_ml} must be a non-negative number")
    if uptake_percent > 100:
        raise RsvError(f"uptake_percent = {uptake_percent} exceeds 100; give the uptake in percent")
    if uptake_percent < 1:
        raise RsvError(
            f"uptake_percent = {uptake_percent} is below 1 %; give it in percent (50, not 0.5)"
        )
    per_ml = constant * density_g_per_ml * dose_gy / (uptake_percent * teff_days)
    return per_ml * volume_ml, per_ml * volume_sd_ml


@dataclass
class DoseConfig:
    """The radioiodine prescription for the Marinelli activity (:func:`marinelli_activity_mbq`)."""

    # No defaults: a prescription is the clinician's (NaN until given).
    dose_gy: float = math.nan  # target absorbed dose (Gy)
    uptake_percent: float = math.nan  # 24 h iodine uptake (%)
    teff_days: float = math.nan  # effective half-life (days)

    def validate(self) -> None:
        from rsv_drake.errors import DefinitionError

        try:
            marinelli_activity_mbq(1.0, self.dose_gy, self.uptake_percent, self.teff_days)
        except RsvError as exc:
            raise DefinitionError(
                f"dose: {exc} (give dose_gy, uptake_percent and teff_days)"
            ) from None
