"""Acoustic properties of every tissue label, overridable per tissue.

Values are typical soft-tissue figures (Duck, *Physical Properties of Tissue*; tissue-mimicking gels
of the CIRS class at about 0.5 dB/cm/MHz) chosen so that the image shows the clinical order from
the skin inward: bright skin, hypoechoic fat and strap muscle, homogeneous thyroid brighter than
muscle, anechoic vessels and cysts, a bright air interface with total shadow behind the trachea,
bright bone with a shadow. Backscatter is in dB relative to thyroid parenchyma (0 dB); ``-inf``
means no scatterers (anechoic).

The table is keyed by the tissue names of :mod:`rsv_drake.phantom.labels`; a phantom definition may
carry overrides as ``{tissue_name: {field: value}}``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields, replace

import numpy as np

from rsv_drake.errors import RsvError
from rsv_drake.phantom.labels import TISSUE_IDS, tissue_id


@dataclass(frozen=True)
class TissueProperties:
    """Acoustic properties of one tissue (SI units unless the name says otherwise)."""

    backscatter_db: float  # diffuse backscatter intensity re thyroid parenchyma; -inf: none
    scatterer_density_per_mm3: float  # scatterers per mm^3 (low values give sub-Rayleigh speckle)
    attenuation_db_cm_mhz: float  # one-way attenuation slope
    speed_of_sound_m_s: float
    density_kg_m3: float
    impedance_mrayl: float | None = None  # None: density * speed of sound

    @property
    def impedance(self) -> float:
        """Characteristic acoustic impedance (MRayl)."""
        if self.impedance_mrayl is not None:
            return float(self.impedance_mrayl)
        return self.density_kg_m3 * self.speed_of_sound_m_s * 1e-6

    def validate(self, name: str) -> None:
        if math.isnan(self.backscatter_db) or self.backscatter_db == math.inf:
            raise RsvError(f"tissue '{name}': backscatter_db must be finite or -inf")
        checks = {
            "scatterer_density_per_mm3": (self.scatterer_density_per_mm3, 0.0, False),
            "attenuation_db_cm_mhz": (self.attenuation_db_cm_mhz, 0.0, False),
            "speed_of_sound_m_s": (self.speed_of_sound_m_s, 0.0, True),
            "density_kg_m3": (self.density_kg_m3, 0.0, True),
        }
        for field_name, (value, low, strict) in checks.items():
            bad = not math.isfinite(value) or value < low or (strict and value == low)
            if bad:
                relation = "positive" if strict else "non-negative"
                raise RsvError(f"tissue '{name}': {field_name} must be {relation}, got {value}")
        if self.impedance_mrayl is not None and not (
            math.isfinite(self.impedance_mrayl) and self.impedance_mrayl > 0
        ):
            raise RsvError(f"tissue '{name}': impedance_mrayl must be positive")


_AIR = TissueProperties(-math.inf, 0.0, 40.0, 343.0, 1.2)

DEFAULT_TISSUES: dict[str, TissueProperties] = {
    "outside": _AIR,  # air (no gel modelled): no echoes, total reflection
    "skin": TissueProperties(4.0, 1000.0, 1.2, 1600.0, 1100.0),
    "fat": TissueProperties(-9.0, 150.0, 0.6, 1450.0, 950.0),
    "strap_muscle": TissueProperties(-8.0, 1000.0, 1.0, 1580.0, 1060.0),
    "sternocleidomastoid": TissueProperties(-7.0, 1000.0, 1.0, 1580.0, 1060.0),
    "thyroid": TissueProperties(0.0, 1000.0, 0.5, 1560.0, 1050.0),
    "cyst": TissueProperties(-math.inf, 0.0, 0.05, 1520.0, 1010.0),
    "lesion": TissueProperties(-1.0, 1000.0, 0.6, 1570.0, 1060.0),
    "trachea_air": _AIR,
    "cartilage": TissueProperties(-10.0, 1000.0, 1.5, 1660.0, 1100.0),
    "carotid": TissueProperties(-math.inf, 0.0, 0.15, 1570.0, 1060.0),
    "jugular": TissueProperties(-math.inf, 0.0, 0.15, 1570.0, 1060.0),
    "soft_tissue": TissueProperties(-4.0, 1000.0, 0.5, 1540.0, 1050.0),
    "bone": TissueProperties(8.0, 1000.0, 20.0, 3500.0, 1900.0),
}

# Every label id must have properties (checked at import so a new label cannot be forgotten).
_missing = set(TISSUE_IDS) - set(DEFAULT_TISSUES)
if _missing:  # pragma: no cover - guards future label additions
    raise RuntimeError(f"imaging.tissue lacks defaults for tissues {sorted(_missing)}")


class TissueAcoustics:
    """Per-label acoustic properties with lookup tables indexed by tissue id."""

    def __init__(self, tissues: Mapping[str, TissueProperties] | None = None) -> None:
        table = dict(DEFAULT_TISSUES)
        for name, props in (tissues or {}).items():
            tissue_id(name)  # raises for unknown names
            table[name] = props
        for name, props in table.items():
            props.validate(name)
        self.tissues: dict[str, TissueProperties] = table
        n = max(TISSUE_IDS.values()) + 1
        self.n_ids = n
        self.backscatter_amplitude = np.zeros(n)  # sqrt of linear backscatter re thyroid
        self.scatterer_density_per_mm3 = np.zeros(n)
        self.attenuation_db_cm_mhz = np.zeros(n)
        self.speed_of_sound_m_s = np.zeros(n)
        self.impedance_mrayl = np.zeros(n)
        for name, props in table.items():
            i = TISSUE_IDS[name]
            if props.backscatter_db > -math.inf and props.scatterer_density_per_mm3 > 0:
                self.backscatter_amplitude[i] = 10.0 ** (props.backscatter_db / 20.0)
            self.scatterer_density_per_mm3[i] = props.scatterer_density_per_mm3
            self.attenuation_db_cm_mhz[i] = props.attenuation_db_cm_mhz
            self.speed_of_sound_m_s[i] = props.speed_of_sound_m_s
            self.impedance_mrayl[i] = props.impedance

    @classmethod
    def with_overrides(cls, overrides: Mapping[str, Mapping[str, float]]) -> TissueAcoustics:
        """Defaults with some fields replaced, e.g. ``{"thyroid": {"backscatter_db": 2.0}}``."""
        known = {f.name for f in fields(TissueProperties)}
        tissues: dict[str, TissueProperties] = {}
        for name, changes in overrides.items():
            tissue_id(name)
            unknown = set(changes) - known
            if unknown:
                raise RsvError(
                    f"tissue '{name}': unknown acoustic field(s) {sorted(unknown)}; "
                    f"use {sorted(known)}"
                )
            tissues[name] = replace(DEFAULT_TISSUES[name], **dict(changes))
        return cls(tissues)

    def __getitem__(self, name: str) -> TissueProperties:
        return self.tissues[name]
