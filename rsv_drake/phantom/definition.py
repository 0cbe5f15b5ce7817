"""Parametric anatomy definitions: read, merge and validate a phantom YAML file.

A definition is a YAML mapping (format ``rsv-phantom/1``; see ``phantom/cirs074.yaml`` at the
repository root for a complete, commented example). Lengths in the file are millimetres and angles
degrees (the field names say so: ``length_mm``, ``tilt_deg``); the dataclasses built here hold
metres and radians. A definition may start from another one with ``base: NAME`` (a file
``NAME.yaml`` beside it or a named phantom): mappings merge key by key, anything else (numbers,
lists, ``null``) replaces the base value, and ``null`` removes an optional structure.

Positions of internal structures are given as ``centre_depth_mm``, the depth below the plane of the
anterior skin apex (N's ``z = semi_axis_z``), so a bigger or smaller neck carries its anatomy with
its front surface; lateral positions are N's ``y`` (patient left positive). Layers that follow the
skin (skin, fat, strap muscles, sternocleidomastoids, clavicle) use the depth below the local skin,
measured between concentric shrunken ellipses.

Every problem raises :class:`rsv_drake.errors.DefinitionError` naming the field, e.g.
``thyroid.lobes.right.length_mm must be positive, got -3``; unknown fields are errors too.

Fields (``?`` optional, with its default; a section set to ``null`` is absent):

    format? (rsv-phantom/1)  name? (file stem)  description? ("")  base? (none)
    neck: semi_axis_y_mm, semi_axis_z_mm, length_mm            -> NeckGeometry
    layers: skin_mm, fat_mm                                    skin-following shells
    strap_muscles?: thickness_mm, half_width_mm, midline_gap_mm? (0)
    sternocleidomastoids?: thickness_mm, y_min_mm, y_max_mm    bands under the fat, z > 0
    trachea: centre_depth_mm, lumen_radius_mm, wall_mm         air inside a cartilage wall
    carotids, jugulars: y_mm (lateral, mirrored), centre_depth_mm, radius_mm,
                        left?/right?: {any of those three}     per-side overrides
    vertebra?: centre_depth_mm, radius_mm                      bone on the midline
    clavicle?: x_mm, centre_depth_mm (below the local skin), radius_x_mm, radius_depth_mm,
               half_width_mm                                   bone bar across the front
    thyroid: scale? (1), nodules? (true), trachea_gap_mm? (1)
      isthmus?: x_mm? (0), height_mm, thickness_mm, span_deg? (auto), taper? (0.5)
      lobes: left, right: x_mm? (0), y_mm (signed), centre_depth_mm, length_mm, width_mm,
             depth_mm, taper? (0.5), caudal_bulk? (0), tilt_deg? (0), pole_shift_y_mm? (0),
             pole_shift_depth_mm? (0), scale? (1),
             nodules?: [{tissue: cyst|lesion, offset_mm: [dx, dy, dz], radii_mm: [rx, ry, rz]}]
    extras?: [{name?, tissue, shape: ellipsoid|cylinder, x_mm? (0), y_mm, centre_depth_mm,
               radii_mm: [rx, ry, rz]}]                        cylinders run along x
    contact?: hydroelastic_modulus_pa? (2e5), hunt_crossley_dissipation_s_per_m? (5),
              mu_static? (0.2), mu_dynamic? (0.2)

The lobe and isthmus geometry is described in :mod:`rsv_drake.phantom.thyroid`, the paint order
of the structures in :mod:`rsv_drake.phantom.anatomy`.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import yaml

from rsv_drake.errors import DefinitionError
from rsv_drake.phantom.labels import THYROID_TISSUES, TISSUE_IDS, tissue_id
from rsv_drake.phantom.neck import NeckGeometry

FORMAT = "rsv-phantom/1"
# Bump when the derivation (geometry, labels, ground truth) changes so cached builds are redone.
DERIVATION_VERSION = 1

MM = 1e-3
_REQUIRED = object()


def phantom_dir() -> Path:
    """The folder of named phantom definitions (``phantom/`` at the repository root)."""
    import rsv_drake

    return Path(rsv_drake.__file__).resolve().parents[1] / "phantom"


def available_phantoms() -> list[str]:
    """Names of the definitions shipped in :func:`phantom_dir`."""
    d = phantom_dir()
    return sorted(p.stem for p in d.glob("*.yaml")) if d.is_dir() else []


# ---------------------------------------------------------------------------------------------
# Dataclasses (SI units)


@dataclass(frozen=True)
class LayerDef:
    skin_m: float  # skin thickness under the whole neck surface
    fat_m: float  # subcutaneous fat under the skin


@dataclass(frozen=True)
class BandDef:
    """A muscle band under the fat following the skin, anterior half (z > 0) only."""

    thickness_m: float
    y_min_m: float  # |y| range covered by the band
    y_max_m: float


@dataclass(frozen=True)
class TracheaDef:
    centre_depth_m: float  # below the anterior skin apex plane
    lumen_radius_m: float  # air
    wall_m: float  # cartilage ring thickness


@dataclass(frozen=True)
class CircleDef:
    """A tube along x with a circular section (vessel lumen, vertebra); y signed (N)."""

    y_m: float
    centre_depth_m: float
    radius_m: float


@dataclass(frozen=True)
class ClavicleDef:
    """A bone bar across the anterior neck at one x, following the skin."""

    x_m: float  # centre of the bar along the neck axis (the clavicle line)
    centre_depth_m: float  # of the bar's centre below the local skin
    radius_x_m: float  # half its extent along x
    radius_depth_m: float  # half its extent in depth
    half_width_m: float  # |y| extent


@dataclass(frozen=True)
class NoduleDef:
    tissue: str  # "cyst" or "lesion"
    offset_m: tuple[float, float, float]  # centre relative to the lobe centre, N axes
    radii_m: tuple[float, float, float]  # ellipsoid semi-axes along N x, y, z


@dataclass(frozen=True)
class LobeDef:
    side: str  # "left" (+y) or "right" (-y)
    x_m: float  # lobe centre (mid-length) along the neck axis
    y_m: float  # lobe centre, lateral (signed, N)
    centre_depth_m: float  # lobe centre below the anterior skin apex plane
    length_m: float  # cranio-caudal extent (pole to pole)
    width_m: float  # largest extent along the lobe's width axis
    depth_m: float  # largest extent along the lobe's depth axis
    taper: float  # pole shape exponent p in (1 - u^2)^p: 0.5 round, larger tapered
    caudal_bulk: float  # skew k of the profile exp(k u): > 0 moves the bulk toward the lower pole
    tilt_rad: float  # width axis turned from lateral toward posterior (mirrored per side)
    pole_shift_y_m: float  # centre line offset at the poles, lateral (+) or medial (-)
    pole_shift_depth_m: float  # centre line offset at the poles, deeper (+)
    scale: float  # linear scale of this lobe (sizes, shifts, nodules)
    nodules: tuple[NoduleDef, ...]


@dataclass(frozen=True)
class IsthmusDef:
    x_m: float  # centre along the neck axis
    height_m: float  # cranio-caudal extent
    thickness_m: float  # largest thickness (radial, over the trachea)
    span_rad: float | None  # half angle of the arc over the trachea from anterior; None: auto
    taper: float  # thickness profile exponent in x


@dataclass(frozen=True)
class ThyroidDef:
    scale: float  # overall linear scale of the gland (lobe sizes, isthmus, nodules)
    nodules_enabled: bool
    trachea_gap_m: float  # gland keeps this gap to the trachea's outer wall
    isthmus: IsthmusDef | None
    lobes: dict[str, LobeDef]


@dataclass(frozen=True)
class ExtraDef:
    """A user structure painted after the built-in soft tissues and before vessels and gland."""

    name: str
    tissue: str
    shape: str  # "ellipsoid" or "cylinder" (along x)
    centre_x_m: float
    centre_y_m: float
    centre_depth_m: float
    radii_m: tuple[float, float, float]  # x radius unused for cylinders


@dataclass(frozen=True)
class ContactDef:
    """Compliant hydroelastic properties of the neck for the station's contact model."""

    hydroelastic_modulus_pa: float
    hunt_crossley_dissipation_s_per_m: float
    mu_static: float
    mu_dynamic: float


@dataclass(frozen=True)
class PhantomDefinition:
    name: str
    description: str
    neck: NeckGeometry
    layers: LayerDef
    strap_muscles: BandDef | None
    sternocleidomastoids: BandDef | None
    trachea: TracheaDef
    carotids: dict[str, CircleDef]
    jugulars: dict[str, CircleDef]
    vertebra: CircleDef | None
    clavicle: ClavicleDef | None
    thyroid: ThyroidDef
    extras: tuple[ExtraDef, ...]
    contact: ContactDef
    # Acoustic property overrides per tissue name (rsv_drake.imaging.tissue.TissueProperties
    # fields), applied over the imaging defaults; ``all_tissues`` expands to every soft tissue.
    acoustics: dict[str, dict[str, float]]
    source: str  # file the definition was read from
    resolved: dict[str, Any] = field(repr=False)  # merged YAML mapping (base applied)

    @property
    def definition_hash(self) -> str:
        """SHA-256 of the merged definition and the derivation version (cache key)."""
        payload = json.dumps(
            {"derivation": DERIVATION_VERSION, "definition": self.resolved},
            sort_keys=True,
            separators=(",", ":"),
        )
        return hashlib.sha256(payload.encode()).hexdigest()


# ---------------------------------------------------------------------------------------------
# Reading


class _Section:
    """A mapping being read: typed getters that name the field, and an unknown-key check."""

    def __init__(self, data: Any, path: str):
        if not isinstance(data, dict):
            raise DefinitionError(f"{path or 'definition'} must be a mapping, got {data!r}")
        self.data = data
        self.path = path
        self.used: set[str] = set()

    def field(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def raw(self, key: str, default: Any = _REQUIRED) -> Any:
        self.used.add(key)
        if key in self.data:
            return self.data[key]
        if default is _REQUIRED:
            raise DefinitionError(f"{self.field(key)} is missing: add it to the definition")
        return default

    def number(
        self,
        key: str,
        default: Any = _REQUIRED,
        *,
        positive: bool = False,
        nonneg: bool = False,
        lo: float | None = None,
        hi: float | None = None,
    ) -> float:
        value = self.raw(key, default)
        name = self.field(key)
        if isinstance(value, str):  # PyYAML reads 2.0e5 (no exponent sign) as a string
            try:
                value = float(value)
            except ValueError:
                pass
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise DefinitionError(f"{name} must be a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise DefinitionError(f"{name} must be finite, got {value}")
        if positive and value <= 0:
            raise DefinitionError(f"{name} must be positive, got {value:g}")
        if nonneg and value < 0:
            raise DefinitionError(f"{name} must not be negative, got {value:g}")
        if lo is not None and value < lo:
            raise DefinitionError(f"{name} must be at least {lo:g}, got {value:g}")
        if hi is not None and value > hi:
            raise DefinitionError(f"{name} must be at most {hi:g}, got {value:g}")
        return value

    def mm(self, key: str, default: Any = _REQUIRED, **kw) -> float:
        return self.number(key, default, **kw) * MM

    def triple(self, key: str, *, positive: bool = False) -> tuple[float, float, float]:
        value = self.raw(key)
        name = self.field(key)
        if not isinstance(value, list | tuple) or len(value) != 3:
            raise DefinitionError(f"{name} must be a list of 3 numbers, got {value!r}")
        holder = _Section({str(i): v for i, v in enumerate(value)}, name)
        out = tuple(holder.number(str(i), positive=positive) for i in range(3))
        return out  # type: ignore[return-value]

    def boolean(self, key: str, default: Any = _REQUIRED) -> bool:
        value = self.raw(key, default)
        if not isinstance(value, bool):
            raise DefinitionError(f"{self.field(key)} must be true or false, got {value!r}")
        return value

    def text(self, key: str, default: Any = _REQUIRED) -> str:
        value = self.raw(key, default)
        if not isinstance(value, str):
            raise DefinitionError(f"{self.field(key)} must be a string, got {value!r}")
        return value

    def section(self, key: str, default: Any = _REQUIRED) -> _Section | None:
        value = self.raw(key, default)
        if value is None:
            return None
        return _Section(value, self.field(key))

    def finish(self) -> None:
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            known = ", ".join(sorted(self.used))
            raise DefinitionError(
                f"unknown field {self.field(str(unknown[0]))}: the known fields here are {known}"
            )


def _deep_merge(base: dict, override: dict) -> dict:
    out = copy.deepcopy(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def _read_yaml(path: Path) -> dict:
    try:
        data = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise DefinitionError(f"phantom definition {path} does not exist") from None
    except yaml.YAMLError as exc:
        line = str(exc).replace("\n", " ")
        raise DefinitionError(f"{path} is not valid YAML: {line}") from None
    if not isinstance(data, dict):
        raise DefinitionError(f"{path} must hold a YAML mapping, got {type(data).__name__}")
    return data


def resolve_path(name_or_path: str | Path) -> Path:
    """A definition file from a phantom name (``phantom/NAME.yaml``) or a path."""
    text = str(name_or_path)
    p = Path(text)
    if p.is_dir() and (p / "phantom.yaml").is_file():  # a label-volume phantom's folder
        return (p / "phantom.yaml").resolve()
    if p.suffix in (".yaml", ".yml") or p.exists() or "/" in text:
        if not p.is_file():
            raise DefinitionError(f"phantom definition {p} does not exist")
        return p.resolve()
    candidate = phantom_dir() / f"{text}.yaml"
    if not candidate.is_file():
        names = ", ".join(available_phantoms()) or "(none found)"
        raise DefinitionError(f"unknown phantom '{text}': use one of {names} or a YAML path")
    return candidate


def _load_merged(path: Path, seen: tuple[Path, ...] = ()) -> dict:
    if path in seen:
        chain = " -> ".join(str(p.name) for p in (*seen, path))
        raise DefinitionError(f"base: definitions include each other ({chain})")
    data = _read_yaml(path)
    base = data.pop("base", None)
    if base is None:
        return data
    if not isinstance(base, str):
        raise DefinitionError(f"base must be a phantom name or file, got {base!r}")
    beside = path.parent / (base if base.endswith((".yaml", ".yml")) else f"{base}.yaml")
    base_path = beside if beside.is_file() else resolve_path(base)
    inherited = _load_merged(base_path.resolve(), (*seen, path))
    # A derived definition has its own identity: name (default: its file stem) and description.
    inherited.pop("name", None)
    inherited.pop("description", None)
    return _deep_merge(inherited, data)


def load_definition(name_or_path: str | Path) -> PhantomDefinition:
    """Read, merge (``base:``) and validate a definition; raise DefinitionError naming the field."""
    path = resolve_path(name_or_path)
    merged = _load_merged(path)
    merged.setdefault("name", path.stem)
    return parse_definition(merged, source=str(path))


def parse_definition(data: dict, *, source: str = "<mapping>") -> PhantomDefinition:
    """Validate a merged definition mapping (mm, degrees) and return SI dataclasses."""
    root = _Section(data, "")
    fmt = root.text("format", FORMAT)
    if fmt != FORMAT:
        raise DefinitionError(f"format must be '{FORMAT}', got '{fmt}'")
    name = root.text("name")
    description = root.text("description", "")

    neck_s = root.section("neck")
    neck_kw = {
        "semi_axis_y_m": neck_s.mm("semi_axis_y_mm", positive=True),
        "semi_axis_z_m": neck_s.mm("semi_axis_z_mm", positive=True),
        "length_m": neck_s.mm("length_mm", positive=True),
    }
    neck_s.finish()
    neck = NeckGeometry(**neck_kw)

    lay = root.section("layers")
    layers = LayerDef(skin_m=lay.mm("skin_mm", positive=True), fat_m=lay.mm("fat_mm", nonneg=True))
    lay.finish()
    min_semi = min(neck.semi_axis_y_m, neck.semi_axis_z_m)
    if layers.skin_m + layers.fat_m >= min_semi:
        raise DefinitionError(
            "layers.skin_mm + layers.fat_mm must be less than the neck's smaller semi-axis"
        )

    strap = _band(root.section("strap_muscles", None), midline=True)
    scm = _band(root.section("sternocleidomastoids", None), midline=False)

    tr = root.section("trachea")
    trachea = TracheaDef(
        centre_depth_m=tr.mm("centre_depth_mm", positive=True),
        lumen_radius_m=tr.mm("lumen_radius_mm", positive=True),
        wall_m=tr.mm("wall_mm", positive=True),
    )
    tr.finish()

    carotids = _vessel_pair(root.section("carotids"))
    jugulars = _vessel_pair(root.section("jugulars"))

    vertebra = None
    vs = root.section("vertebra", None)
    if vs is not None:
        vertebra = CircleDef(
            y_m=0.0,
            centre_depth_m=vs.mm("centre_depth_mm", positive=True),
            radius_m=vs.mm("radius_mm", positive=True),
        )
        vs.finish()

    clavicle = None
    cs = root.section("clavicle", None)
    if cs is not None:
        clavicle = ClavicleDef(
            x_m=cs.mm("x_mm"),
            centre_depth_m=cs.mm("centre_depth_mm", positive=True),
            radius_x_m=cs.mm("radius_x_mm", positive=True),
            radius_depth_m=cs.mm("radius_depth_mm", positive=True),
            half_width_m=cs.mm("half_width_mm", positive=True),
        )
        cs.finish()
        if clavicle.radius_depth_m >= clavicle.centre_depth_m:
            raise DefinitionError(
                "clavicle.radius_depth_mm must be less than clavicle.centre_depth_mm "
                "(the bone lies under the skin)"
            )

    thyroid = _thyroid(root.section("thyroid"))

    extras = []
    raw_extras = root.raw("extras", [])
    if raw_extras is None:
        raw_extras = []
    if not isinstance(raw_extras, list):
        raise DefinitionError(f"extras must be a list, got {raw_extras!r}")
    for i, item in enumerate(raw_extras):
        es = _Section(item, f"extras[{i}]")
        tissue = es.text("tissue")
        tissue_id(tissue)  # unknown tissue -> error listing the known ones
        if tissue in THYROID_TISSUES:
            raise DefinitionError(
                f"extras[{i}].tissue '{tissue}' is a thyroid tissue: gland tissue belongs in "
                "thyroid.lobes (nodules) so the ground truth sees it"
            )
        if tissue == "outside":
            raise DefinitionError(f"extras[{i}].tissue 'outside' cannot be placed inside the neck")
        shape = es.text("shape")
        if shape not in ("ellipsoid", "cylinder"):
            raise DefinitionError(
                f"extras[{i}].shape must be 'ellipsoid' or 'cylinder', got '{shape}'"
            )
        extras.append(
            ExtraDef(
                name=es.text("name", f"extras[{i}]"),
                tissue=tissue,
                shape=shape,
                centre_x_m=es.mm("x_mm", 0.0),
                centre_y_m=es.mm("y_mm"),
                centre_depth_m=es.mm("centre_depth_mm"),
                radii_m=tuple(r * MM for r in es.triple("radii_mm", positive=True)),
            )
        )
        es.finish()

    cs = root.section("contact", {})
    contact = ContactDef(
        hydroelastic_modulus_pa=cs.number("hydroelastic_modulus_pa", 2.0e5, positive=True),
        hunt_crossley_dissipation_s_per_m=cs.number(
            "hunt_crossley_dissipation_s_per_m", 5.0, nonneg=True
        ),
        mu_static=cs.number("mu_static", 0.2, nonneg=True),
        mu_dynamic=cs.number("mu_dynamic", 0.2, nonneg=True),
    )
    cs.finish()
    acoustics = _acoustics(root.raw("acoustics", {}))
    if contact.mu_dynamic > contact.mu_static:
        raise DefinitionError(
            f"contact.mu_dynamic ({contact.mu_dynamic:g}) must not exceed contact.mu_static "
            f"({contact.mu_static:g})"
        )
    root.finish()

    if trachea.centre_depth_m <= trachea.lumen_radius_m + trachea.wall_m:
        raise DefinitionError(
            "trachea.centre_depth_mm must exceed lumen_radius_mm + wall_mm (the trachea lies "
            "under the skin)"
        )

    return PhantomDefinition(
        name=name,
        description=description,
        neck=neck,
        layers=layers,
        strap_muscles=strap,
        sternocleidomastoids=scm,
        trachea=trachea,
        carotids=carotids,
        jugulars=jugulars,
        vertebra=vertebra,
        clavicle=clavicle,
        thyroid=thyroid,
        extras=tuple(extras),
        contact=contact,
        acoustics=acoustics,
        source=source,
        resolved=copy.deepcopy(data),
    )


def _band(s: _Section | None, *, midline: bool) -> BandDef | None:
    if s is None:
        return None
    thickness = s.mm("thickness_mm", positive=True)
    if midline:
        y_min = s.mm("midline_gap_mm", 0.0, nonneg=True) / 2
        y_max = s.mm("half_width_mm", positive=True)
    else:
        y_min = s.mm("y_min_mm", nonneg=True)
        y_max = s.mm("y_max_mm", positive=True)
    s.finish()
    if y_max <= y_min:
        raise DefinitionError(
            f"{s.path}: the lateral extent is empty ({y_min / MM:g} mm to {y_max / MM:g} mm)"
        )
    return BandDef(thickness_m=thickness, y_min_m=y_min, y_max_m=y_max)


def _vessel_pair(s: _Section) -> dict[str, CircleDef]:
    common = {
        "y": s.raw("y_mm", None),
        "depth": s.raw("centre_depth_mm", None),
        "radius": s.raw("radius_mm", None),
    }
    out = {}
    for side, sign in (("left", 1.0), ("right", -1.0)):
        over = s.section(side, {})
        merged = {
            k: v
            for k, v in {
                "y_mm": over.raw("y_mm", common["y"]),
                "centre_depth_mm": over.raw("centre_depth_mm", common["depth"]),
                "radius_mm": over.raw("radius_mm", common["radius"]),
            }.items()
            if v is not None
        }
        over.finish()
        m = _Section(merged, f"{s.path}.{side}")
        out[side] = CircleDef(
            y_m=sign * m.mm("y_mm", positive=True),
            centre_depth_m=m.mm("centre_depth_mm", positive=True),
            radius_m=m.mm("radius_mm", positive=True),
        )
    s.finish()
    return out


def _thyroid(s: _Section) -> ThyroidDef:
    scale = s.number("scale", 1.0, positive=True)
    nodules_enabled = s.boolean("nodules", True)
    gap = s.mm("trachea_gap_mm", 1.0, nonneg=True)
    isthmus = None
    i_s = s.section("isthmus", None)
    if i_s is not None:
        isthmus = IsthmusDef(
            x_m=i_s.mm("x_mm", 0.0),
            height_m=i_s.mm("height_mm", positive=True),
            thickness_m=i_s.mm("thickness_mm", positive=True),
            span_rad=_span(i_s),
            taper=i_s.number("taper", 0.5, positive=True),
        )
        i_s.finish()
    lobes_s = s.section("lobes")
    lobes = {}
    for side in ("left", "right"):
        ls = lobes_s.section(side)
        lobes[side] = _lobe(ls, side, nodules_enabled)
    lobes_s.finish()
    s.finish()
    return ThyroidDef(
        scale=scale,
        nodules_enabled=nodules_enabled,
        trachea_gap_m=gap,
        isthmus=isthmus,
        lobes=lobes,
    )


def _span(s: _Section) -> float | None:
    if s.raw("span_deg", "auto") == "auto":
        return None
    return math.radians(s.number("span_deg", positive=True, hi=170.0))


def _lobe(s: _Section, side: str, nodules_enabled: bool) -> LobeDef:
    y = s.mm("y_mm")
    if (side == "left" and y <= 0) or (side == "right" and y >= 0):
        sign = "positive" if side == "left" else "negative"
        raise DefinitionError(
            f"{s.field('y_mm')} must be {sign} (patient left is +y in the phantom frame), "
            f"got {y / MM:g}"
        )
    raw_nodules = s.raw("nodules", [])
    if raw_nodules is None:
        raw_nodules = []
    if not isinstance(raw_nodules, list):
        raise DefinitionError(f"{s.field('nodules')} must be a list, got {raw_nodules!r}")
    nodules = []
    for i, item in enumerate(raw_nodules):
        ns = _Section(item, f"{s.field('nodules')}[{i}]")
        tissue = ns.text("tissue")
        tissue_id(tissue)
        if tissue not in ("cyst", "lesion"):
            raise DefinitionError(
                f"{ns.field('tissue')} must be 'cyst' or 'lesion' (a nodule of the gland), "
                f"got '{tissue}'"
            )
        nodules.append(
            NoduleDef(
                tissue=tissue,
                offset_m=tuple(v * MM for v in ns.triple("offset_mm")),
                radii_m=tuple(v * MM for v in ns.triple("radii_mm", positive=True)),
            )
        )
        ns.finish()
    lobe = LobeDef(
        side=side,
        x_m=s.mm("x_mm", 0.0),
        y_m=y,
        centre_depth_m=s.mm("centre_depth_mm", positive=True),
        length_m=s.mm("length_mm", positive=True),
        width_m=s.mm("width_mm", positive=True),
        depth_m=s.mm("depth_mm", positive=True),
        taper=s.number("taper", 0.5, lo=0.2, hi=3.0),
        caudal_bulk=s.number("caudal_bulk", 0.0, lo=-3.0, hi=3.0),
        tilt_rad=math.radians(s.number("tilt_deg", 0.0, lo=-80.0, hi=80.0)),
        pole_shift_y_m=s.mm("pole_shift_y_mm", 0.0),
        pole_shift_depth_m=s.mm("pole_shift_depth_mm", 0.0),
        scale=s.number("scale", 1.0, positive=True),
        nodules=tuple(nodules) if nodules_enabled else (),
    )
    s.finish()
    return lobe


__all__ = [
    "FORMAT",
    "PhantomDefinition",
    "available_phantoms",
    "load_definition",
    "parse_definition",
    "phantom_dir",
    "resolve_path",
    "TISSUE_IDS",
]


# Tissues that ``acoustics.all_tissues`` covers: all but air, the outside and bone.
_NOT_SOFT = ("outside", "trachea_air", "bone")


def _acoustics(raw) -> dict[str, dict[str, float]]:
    """Validate ``acoustics``: {tissue or all_tissues: {TissueProperties field: number}}."""
    from rsv_drake.imaging.tissue import TissueProperties

    if raw is None:
        return {}
    if not isinstance(raw, dict):
        raise DefinitionError(f"acoustics must be a mapping of tissue names, got {raw!r}")
    known = {f.name for f in fields(TissueProperties)}
    out: dict[str, dict[str, float]] = {}
    expanded = []
    for name, changes in raw.items():
        if name == "all_tissues":
            targets = [t for t in TISSUE_IDS if t not in _NOT_SOFT]
        else:
            tissue_id(str(name))
            targets = [str(name)]
        if not isinstance(changes, dict):
            raise DefinitionError(f"acoustics.{name} must be a mapping of fields, got {changes!r}")
        for key, value in changes.items():
            if key not in known:
                raise DefinitionError(
                    f"unknown field acoustics.{name}.{key}: use one of {', '.join(sorted(known))}"
                )
            if not isinstance(value, (int, float)) or value != value:
                raise DefinitionError(f"acoustics.{name}.{key} must be a number, got {value!r}")
        expanded.append((name == "all_tissues", targets, changes))
    # all_tissues first, so tissue-specific entries override it.
    for _, targets, changes in sorted(expanded, key=lambda e: not e[0]):
        for t in targets:
            out.setdefault(t, {}).update({k: float(v) for k, v in changes.items()})
    return out
