"""Label maps from other tools to our tissues: the shipped TotalSegmentator names, ``--labels``.

A mapping takes a source label (an integer id in a multi-label map, or a structure name: a mask
file's name without ``.nii.gz``) to one of our tissue names (:mod:`rsv_drake.phantom.labels`) or
to a role:

    body            the body outline (not a tissue: inside it, what no other label covers gets
                    the layer model: skin, fat, muscle, soft tissue)
    thyroid_left    gland tissue of the patient's left lobe (a map that splits the gland)
    thyroid_right   gland tissue of the patient's right lobe
    ignore          left out (as if unlabelled)

A ``--labels`` file is YAML: ``labels: {1: thyroid, 2: trachea_air, 7: body, ...}`` (ids or
names as keys), and optionally ``acoustics:`` as in a phantom definition (tissue or
``all_tissues`` to TissueProperties fields), which the imported phantom keeps: ``rsv phantom
export`` writes the exported phantom's (cirs074 is a gel phantom: 1540 m/s throughout), so a
round trip images as the original.
"""

from __future__ import annotations

from pathlib import Path

import yaml

from rsv_drake.errors import DefinitionError
from rsv_drake.phantom.labels import TISSUE_IDS

ROLES = ("body", "thyroid_left", "thyroid_right", "ignore")

# TotalSegmentator's default mask names (tasks total, body, headneck_muscles, tissue_types) that a
# neck scan holds, to our tissues. Names it writes that are not here are ignored (reported).
TOTALSEGMENTATOR: dict[str, str] = {
    "body": "body",
    "body_trunc": "body",
    "skin": "skin",
    "subcutaneous_fat": "fat",
    "thyroid_gland": "thyroid",
    "trachea": "trachea_air",
    "esophagus": "soft_tissue",
    "spinal_cord": "soft_tissue",
    "common_carotid_artery_left": "carotid",
    "common_carotid_artery_right": "carotid",
    "brachiocephalic_trunk": "carotid",
    "subclavian_artery_left": "carotid",
    "subclavian_artery_right": "carotid",
    "internal_jugular_vein_left": "jugular",
    "internal_jugular_vein_right": "jugular",
    "brachiocephalic_vein_left": "jugular",
    "brachiocephalic_vein_right": "jugular",
    "sternocleidomastoid_left": "sternocleidomastoid",
    "sternocleidomastoid_right": "sternocleidomastoid",
    "sternohyoid_left": "strap_muscle",
    "sternohyoid_right": "strap_muscle",
    "sternothyroid_left": "strap_muscle",
    "sternothyroid_right": "strap_muscle",
    "thyrohyoid_left": "strap_muscle",
    "thyrohyoid_right": "strap_muscle",
    "omohyoid_left": "strap_muscle",
    "omohyoid_right": "strap_muscle",
    "skeletal_muscle": "strap_muscle",
    "clavicula_left": "bone",
    "clavicula_right": "bone",
    "sternum": "bone",
    "scapula_left": "bone",
    "scapula_right": "bone",
    "humerus_left": "bone",
    "humerus_right": "bone",
    **{f"vertebrae_C{i}": "bone" for i in range(1, 8)},
    **{f"vertebrae_T{i}": "bone" for i in range(1, 13)},
    **{f"rib_{s}_{i}": "bone" for s in ("left", "right") for i in range(1, 13)},
}

# Painting order where masks overlap (later wins): the gland over everything it may touch.
PRIORITY: tuple[str, ...] = (
    "skin",
    "fat",
    "soft_tissue",
    "strap_muscle",
    "sternocleidomastoid",
    "bone",
    "jugular",
    "carotid",
    "cartilage",
    "trachea_air",
    "thyroid",
    "cyst",
    "lesion",
)


def check_target(target: str, where: str) -> str:
    """A tissue name or role; DefinitionError naming ``where`` otherwise."""
    if target in ROLES or (target in TISSUE_IDS and target != "outside"):
        return target
    known = ", ".join([*ROLES, *(t for t in TISSUE_IDS if t != "outside")])
    raise DefinitionError(f"{where}: unknown tissue or role '{target}': use one of {known}")


def read_label_map(path: str | Path) -> dict:
    """A ``--labels`` YAML file as {int id or str name: tissue or role}."""
    path = Path(path)
    if not path.is_file():
        raise DefinitionError(f"label map {path} does not exist")
    try:
        raw = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        kind = exc.__class__.__name__
        raise DefinitionError(f"label map {path}: not valid YAML ({kind})") from None
    labels = raw.get("labels") if isinstance(raw, dict) else None
    if not isinstance(labels, dict) or not labels:
        raise DefinitionError(f"label map {path} needs a 'labels:' mapping of ids or names")
    out: dict = {}
    for key, value in labels.items():
        k = int(key) if isinstance(key, int) or str(key).lstrip("-").isdigit() else str(key)
        out[k] = check_target(str(value), f"label map {path.name}, label {key}")
    return out


def read_label_map_acoustics(path: str | Path) -> dict:
    """The validated ``acoustics`` of a ``--labels`` file ({} when it has none)."""
    from rsv_drake.phantom.definition import _acoustics

    raw = yaml.safe_load(Path(path).read_text())
    return _acoustics(raw.get("acoustics")) if isinstance(raw, dict) else {}


def write_label_map(path: str | Path, mapping: dict, acoustics: dict | None = None) -> Path:
    """Write a ``--labels`` YAML file (ids or names to tissues or roles; optional acoustics)."""
    path = Path(path)
    doc = {"labels": dict(mapping)}
    if acoustics:
        doc["acoustics"] = {k: dict(v) for k, v in acoustics.items()}
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path
