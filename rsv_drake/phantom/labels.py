"""Tissue label ids shared by the phantom, the ultrasound synthesizer, the segmenter and volumetry.

The ids are part of the file formats we write (label volumes, label slices), so they never change
meaning; new tissues take new ids. ``THYROID_TISSUES`` are the labels that make up the gland:
the parenchyma and the nodules inside it (a cyst and an isoechoic lesion count toward the thyroid
volume, as they do in a CT segmentation of the gland).
"""

from __future__ import annotations

TISSUE_IDS: dict[str, int] = {
    "outside": 0,  # air or coupling gel outside the neck
    "skin": 1,
    "fat": 2,  # subcutaneous fat
    "strap_muscle": 3,  # infrahyoid (strap) muscles
    "sternocleidomastoid": 4,
    "thyroid": 5,  # thyroid parenchyma (lobes and isthmus)
    "cyst": 6,  # anechoic cyst inside a lobe
    "lesion": 7,  # isoechoic stiff lesion inside a lobe
    "trachea_air": 8,
    "cartilage": 9,  # tracheal cartilage ring
    "carotid": 10,  # common carotid artery lumen
    "jugular": 11,  # internal jugular vein lumen
    "soft_tissue": 12,  # generic deep tissue filling the rest of the neck
    "bone": 13,  # clavicle / vertebra
}

TISSUE_NAMES: dict[int, str] = {v: k for k, v in TISSUE_IDS.items()}

THYROID_TISSUES: tuple[str, ...] = ("thyroid", "cyst", "lesion")
THYROID_IDS: tuple[int, ...] = tuple(TISSUE_IDS[name] for name in THYROID_TISSUES)


def tissue_id(name: str) -> int:
    """Return the label id of a tissue name; raise a clear error for unknown names."""
    from rsv_drake.errors import DefinitionError

    try:
        return TISSUE_IDS[name]
    except KeyError:
        known = ", ".join(TISSUE_IDS)
        raise DefinitionError(f"unknown tissue '{name}': use one of {known}") from None
