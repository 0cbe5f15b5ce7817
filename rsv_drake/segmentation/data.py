"""Training data for the segmenter: labelled frames synthesized from random probe poses.

This module is the one place where the segmenter meets the ultrasound synthesizer and the phantom.
It has two parts:

1. Probe pose sampling (plain numpy, no synthesizer needed): :func:`sample_probe_pose` draws a
   plausible pose of the probe on the anterior skin of the elliptic neck
   (:class:`rsv_drake.phantom.neck.NeckGeometry`): lateral offsets around either lobe centre
   (N y = +-``lobe_y_m``), positions along the neck axis that run past both lobe poles (so frames
   without thyroid occur), a tilt about probe x (rocking across the image; one side of the face
   lifts off the skin: partial contact), a rotation about probe z, and an indentation into the
   skin. :func:`element_coupling` says which transducer elements touch the skin.
2. :class:`SynthesizedSweepSource`, a :class:`rsv_drake.segmentation.train.FrameSource` that renders
   those poses with ``rsv_drake.imaging.bmode.synthesize_frame`` (``ProbeConfig``,
   ``TissueAcoustics``) over phantoms from ``rsv_drake.phantom`` (``load_phantom``, shipped
   definitions plus :func:`random_phantom_variant` draws), with domain randomization of the
   imaging settings and tissue brightness; :func:`make_sources` builds the training and held-out
   validation sources, :func:`make_eval_sources` one source per held-out phantom. They import the
   synthesizer and phantom modules lazily and raise a clear :class:`RsvError` when missing.

Frames: probe frame P has x = elevation (the sweep direction, along N x when untilted), y =
lateral (across the image width), z = axial (into the tissue); origin at the centre of the face.

Training target: the thyroid ids of the label slice (``THYROID_IDS``) restricted to image columns
whose element is acoustically coupled; thyroid behind an uncoupled element is invisible in the
B-mode frame and is not asked of the network.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from rsv_drake.errors import RsvError
from rsv_drake.phantom.labels import THYROID_IDS
from rsv_drake.phantom.neck import NeckGeometry


@dataclass(frozen=True)
class PoseRanges:
    """Ranges of the random probe poses (metres, degrees)."""

    lobe_y_m: float = 0.022  # lateral position of each lobe centre, |N y|
    lateral_spread_m: float = 0.012  # uniform lateral offset around the lobe centre, +-
    axial_margin_m: float = 0.015  # keep the probe this far inside the neck's ends along N x
    tilt_x_deg: float = 25.0  # rocking about probe x, +- (partial contact)
    yaw_z_deg: float = 10.0  # rotation about probe z, +-
    indentation_m: tuple[float, float] = (0.0005, 0.004)  # push into the skin along probe z
    face_width_m: float = 0.038  # lateral width of the probe face
    # Frames centred off the lobes, which a scan sees near a lobe pole and when a correction
    # overshoots: laterally outward of a lobe centre by ``vessel_offset_m`` (the carotid and
    # jugular under the image, the lobe at its border or out of it), or over the midline within
    # +-``midline_half_m`` (trachea and isthmus). Zero in the evaluation's distribution.
    vessel_fraction: float = 0.0
    vessel_offset_m: tuple[float, float] = (0.014, 0.030)
    midline_fraction: float = 0.0
    midline_half_m: float = 0.006


# The training's pose distribution: as the evaluation's, plus off-lobe frames (a sixth of them)
# as negatives and borders (a scan's false regions come from the vessels and the isthmus).
TRAIN_POSE_RANGES = PoseRanges(vessel_fraction=0.12, midline_fraction=0.05)


@dataclass(frozen=True)
class ProbePoseSample:
    """One random probe placement."""

    X_NP: np.ndarray  # (4, 4) pose of the probe frame P in the neck frame N
    coupling: np.ndarray  # (num_elements,) bool, element touches the skin
    indentation_m: float  # push into the skin at the face centre along probe z
    lobe_side: int  # +1: lobe at +N y, -1: at -N y
    tilt_x_rad: float  # sampled rocking angle
    yaw_z_rad: float  # sampled rotation about probe z


def _rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def skin_frame(neck: NeckGeometry, x: float, y: float) -> np.ndarray:
    """Pose (4, 4) of an untilted probe frame touching the skin at N (x, y, skin_z(y)).

    z points into the tissue (minus the outward skin normal), x along N x, y = z cross x.
    """
    z_skin = float(neck.skin_z(y))
    if not np.isfinite(z_skin):
        raise RsvError(f"lateral position {y:.4f} m lies outside the neck's half width")
    ny, nz = neck.skin_normal(y)
    z_axis = -np.array([0.0, ny, nz])
    x_axis = np.array([1.0, 0.0, 0.0])
    y_axis = np.cross(z_axis, x_axis)
    X = np.eye(4)
    X[:3, :3] = np.stack([x_axis, y_axis, z_axis], axis=1)
    X[:3, 3] = (x, y, z_skin)
    return X


def element_coupling(
    X_NP: np.ndarray, neck: NeckGeometry, face_width_m: float, num_elements: int
) -> np.ndarray:
    """Which elements (evenly spaced along probe y over the face width) lie inside the skin.

    Contact geometry of the undeformed neck: an element is coupled when its face point is inside
    the neck's elliptic section (indented into the skin), uncoupled when it is in the air.
    """
    s = (np.arange(num_elements) + 0.5) / num_elements * face_width_m - face_width_m / 2
    pts = X_NP[:3, 3][None, :] + s[:, None] * X_NP[:3, 1][None, :]
    return neck.contains(pts)


def column_indentation(
    X_NP: np.ndarray, neck: NeckGeometry, face_width_m: float, num_columns: int
) -> np.ndarray:
    """Depth (m) of each image column's face point below the undeformed skin, along the beam.

    For a face point q inside the neck's elliptic section and the beam direction b (probe z),
    the distance t back along the beam to the skin solves |(q - t b) / (a_y, a_z)| = 1 (the
    positive root: q is inside). Zero where the face point is in the air. The synthesizer looks
    labels up at q - t b + (image depth) b, so an exact t keeps the first image row in the skin.
    """
    s = (np.arange(num_columns) + 0.5) / num_columns * face_width_m - face_width_m / 2
    pts = X_NP[:3, 3][None, :] + s[:, None] * X_NP[:3, 1][None, :]
    ay, az = neck.semi_axis_y_m, neck.semi_axis_z_m
    by, bz = float(X_NP[1, 2]), float(X_NP[2, 2])
    qy, qz = pts[:, 1], pts[:, 2]
    a = (by / ay) ** 2 + (bz / az) ** 2
    b = -2.0 * (qy * by / ay**2 + qz * bz / az**2)
    c = (qy / ay) ** 2 + (qz / az) ** 2 - 1.0
    inside = c < 0
    disc = np.maximum(b * b - 4.0 * a * c, 0.0)
    t = (-b + np.sqrt(disc)) / (2.0 * a)
    # A hair less than the exact distance so rounding never puts the first row in the air.
    return np.where(inside, np.maximum(t - 1e-6, 0.0), 0.0)


def sample_probe_pose(
    rng: np.random.Generator,
    neck: NeckGeometry,
    ranges: PoseRanges = PoseRanges(),
    num_elements: int = 128,
    *,
    lobe_y_m: tuple[float, float] | None = None,
    x_range_m: tuple[float, float] | None = None,
) -> ProbePoseSample:
    """Draw one plausible probe pose on the anterior skin (see the module docstring).

    Args:
        rng: random generator (the only source of randomness).
        neck: the neck surface the probe rests on.
        ranges: pose ranges.
        num_elements: elements of the returned coupling array.
        lobe_y_m: lateral lobe centres (right, left) in N; default (-lobe_y_m, +lobe_y_m).
        x_range_m: axial positions to draw from (N x); default: the neck length less the margin.
            Pass the lobes' pole-to-pole range widened by a margin so that frames beyond both
            poles (no thyroid) occur.
    """
    side = 1 if rng.random() < 0.5 else -1
    centres = (-ranges.lobe_y_m, ranges.lobe_y_m) if lobe_y_m is None else lobe_y_m
    y_c = centres[1] if side > 0 else centres[0]
    # Drawn only when off-lobe frames are asked for, so the evaluation's stream stays as it was.
    u = rng.random() if ranges.vessel_fraction or ranges.midline_fraction else 1.0
    if u < ranges.vessel_fraction:  # outward of the lobe: away from the midline
        y = y_c + np.sign(y_c or side) * rng.uniform(*ranges.vessel_offset_m)
    elif u < ranges.vessel_fraction + ranges.midline_fraction:
        y = rng.uniform(-ranges.midline_half_m, ranges.midline_half_m)
    else:
        y = y_c + rng.uniform(-ranges.lateral_spread_m, ranges.lateral_spread_m)
    if u < 1.0:  # keep an off-lobe face on the front of the neck, not on its side
        reach = 0.75 * neck.semi_axis_y_m
        y = float(np.clip(y, -reach, reach))
    half = neck.length_m / 2 - ranges.axial_margin_m
    if half <= 0:
        raise RsvError(f"neck length {neck.length_m} m leaves no room for the probe")
    lo, hi = (-half, half) if x_range_m is None else x_range_m
    x = rng.uniform(max(lo, -half), min(hi, half))
    tilt = np.deg2rad(rng.uniform(-ranges.tilt_x_deg, ranges.tilt_x_deg))
    yaw = np.deg2rad(rng.uniform(-ranges.yaw_z_deg, ranges.yaw_z_deg))
    depth = rng.uniform(*ranges.indentation_m)
    X = skin_frame(neck, x, y)
    # Rotate about the contact point: probe x (rock) then probe z (yaw), both in the probe frame.
    X[:3, :3] = X[:3, :3] @ _rot_x(tilt) @ _rot_z(yaw)
    X[:3, 3] = X[:3, 3] + depth * X[:3, 2]
    coupling = element_coupling(X, neck, ranges.face_width_m, num_elements)
    return ProbePoseSample(X, coupling, float(depth), side, float(tilt), float(yaw))


def target_mask(label_slice: np.ndarray, coupling: np.ndarray | None) -> np.ndarray:
    """Thyroid mask (uint8) of a label slice (H, W), zero under uncoupled elements' columns."""
    mask = np.isin(np.asarray(label_slice), THYROID_IDS).astype(np.uint8)
    if coupling is not None:
        c = np.asarray(coupling, dtype=bool)
        w = mask.shape[1]
        cols = np.minimum((np.arange(w) + 0.5) * len(c) / w, len(c) - 1).astype(int)
        mask[:, ~c[cols]] = 0
    return mask


@dataclass(frozen=True)
class DomainRandomization:
    """Ranges drawn per frame: imaging settings and tissue brightness.

    ``imaging`` maps fields of the synthesizer's ``ProbeConfig`` to (low, high) *offsets* added to
    the config's own value, drawn uniformly (fields absent from the config are skipped). Offsets,
    not absolute values, so the training distribution stays centred on the preset the scan
    images with (an absolute gain range once sat 3 dB below the preset). ``backscatter_db`` maps
    tissue names to a (low, high) offset in dB added to that tissue's default backscatter
    (contrast variation between phantoms and patients). The speckle seed is drawn for every frame.

    Why the ranges are this narrow: soft tissue is 4 dB below thyroid parenchyma, so a frame past
    a lobe pole (soft tissue only) differs from one inside the lobe mainly in brightness. With a
    +-6 dB gain range (and +-0.15 dB/cm/MHz of TGC, +-4.5 dB at 3 cm) the network could not tell
    them apart and marked thyroid on 14 of 62 frames without it (pilot, presence 0.83). A scan
    runs at one fixed preset, as a clinical scan does, so +-3 dB of gain around it covers what
    the product sees; within a frame the contrast ranges stay as they were.
    """

    imaging: dict[str, tuple[float, float]] = dataclasses.field(
        default_factory=lambda: {
            "gain_db": (-3.0, 3.0),
            "dynamic_range_db": (-6.0, 6.0),
            "depth_m": (-0.008, 0.010),  # 37-55 mm around the 45 mm preset
            "noise_floor_db": (-6.0, 6.0),
            "tgc_db_cm_mhz": (-0.06, 0.06),
        }
    )
    backscatter_db: dict[str, tuple[float, float]] = dataclasses.field(
        # Small per-tissue offsets: wider ones (+-4 dB) made soft tissue as bright as thyroid and
        # the task ambiguous; a global brightness change is the gain's job.
        default_factory=lambda: {
            "thyroid": (-1.5, 1.5),
            "fat": (-2.0, 2.0),
            "strap_muscle": (-1.5, 1.5),
            "sternocleidomastoid": (-1.5, 1.5),
            "soft_tissue": (-1.5, 1.5),
            "lesion": (-1.5, 1.5),
        }
    )


def randomize_config(config: Any, rng: np.random.Generator, dr: DomainRandomization) -> Any:
    """A copy of a dataclass imaging config with the ranged fields offset at random.

    Raises:
        RsvError: when none of the ranged fields exist on the config (the names no longer match
            the synthesizer's config: update ``DomainRandomization.imaging``).
    """
    if not dataclasses.is_dataclass(config):
        raise RsvError(f"imaging config must be a dataclass, got {type(config).__name__}")
    names = {f.name for f in dataclasses.fields(config)}
    changes = {
        k: float(getattr(config, k)) + float(rng.uniform(*r))
        for k, r in dr.imaging.items()
        if k in names
    }
    if dr.imaging and not changes:
        raise RsvError(
            f"none of the randomized settings {sorted(dr.imaging)} exist on "
            f"{type(config).__name__} (fields: {sorted(names)}); update DomainRandomization"
        )
    return dataclasses.replace(config, **changes)


def _require(module: str, names: Sequence[str]):
    """Import ``module`` and return the named attributes, or fail with the reason and the fix."""
    import importlib

    try:
        mod = importlib.import_module(module)
        return [getattr(mod, n) for n in names]
    except (ImportError, AttributeError) as exc:
        raise RsvError(
            f"segmenter training data needs {module}.{'/'.join(names)} ({exc}); install the "
            f"ultrasound synthesizer and phantom modules (or use --source toy for a smoke run)"
        ) from None


def _synthesizer():
    """(synthesize_frame, ProbeConfig, TissueAcoustics) of rsv_drake.imaging."""
    (synth,) = _require("rsv_drake.imaging.bmode", ["synthesize_frame"])
    (probe_config,) = _require("rsv_drake.imaging.probe", ["ProbeConfig"])
    (acoustics,) = _require("rsv_drake.imaging.tissue", ["TissueAcoustics"])
    return synth, probe_config, acoustics


def _unpack_frame(result: Any) -> tuple[np.ndarray, np.ndarray]:
    """(image uint8 (H, W), label slice (H, W)) from what ``synthesize_frame`` returns."""
    for img_name, lab_name in (("image", "labels"), ("image", "label_truth")):
        if hasattr(result, img_name) and hasattr(result, lab_name):
            return np.asarray(getattr(result, img_name)), np.asarray(getattr(result, lab_name))
    if isinstance(result, tuple | list) and len(result) >= 2:
        return np.asarray(result[0]), np.asarray(result[1])
    raise RsvError(
        f"synthesize_frame returned {type(result).__name__}; expected a Frame with .image and "
        f".labels"
    )


def _label_sampler(phantom: Any):
    volume = getattr(phantom, "label_volume", None)
    if volume is not None:
        return volume.sample
    if hasattr(phantom, "labels_at"):
        return phantom.labels_at
    raise RsvError(f"phantom {phantom!r} has neither .label_volume nor .labels_at")


def _lobe_geometry(phantom: Any, ranges: PoseRanges, pole_margin_m: float):
    """(lobe centres y (right, left), axial range) from the phantom's anatomy, if it says."""
    try:
        y = (float(phantom.lobe_centre_N("right")[1]), float(phantom.lobe_centre_N("left")[1]))
        xr = [phantom.lobe_x_range(side) for side in ("right", "left")]
        lo = min(r[0] for r in xr) - pole_margin_m
        hi = max(r[1] for r in xr) + pole_margin_m
        return y, (lo, hi)
    except AttributeError:
        return None, None


class SynthesizedSweepSource:
    """FrameSource of synthesized B-mode frames with thyroid masks over a set of phantoms.

    Per frame: a phantom is drawn, then a probe pose (:func:`sample_probe_pose`, lateral around
    that phantom's lobe centres and axially over its lobes' pole-to-pole range widened by
    ``pole_margin_m``), the imaging settings and tissue brightness (:class:`DomainRandomization`)
    and a speckle seed. Frames are resized to the default configuration's image shape so that
    depth randomization still stacks (the network resizes every frame to its input anyway).

    Args:
        phantoms: phantom objects (``rsv_drake.phantom.load_phantom`` or random variants) with
            ``.neck`` and ``.labels_at`` (or ``.label_volume.sample``).
        config: the synthesizer's ``ProbeConfig`` (default: its defaults).
        pose_ranges: probe pose ranges.
        dr: domain randomization ranges.
        pole_margin_m: how far beyond the lobe poles probe positions reach (N x).
    """

    def __init__(
        self,
        phantoms: Sequence[Any],
        config: Any = None,
        *,
        pose_ranges: PoseRanges = PoseRanges(),
        dr: DomainRandomization = DomainRandomization(),
        pole_margin_m: float = 0.012,
    ):
        if not phantoms:
            raise RsvError("SynthesizedSweepSource needs at least one phantom")
        self._synthesize, probe_config, self._acoustics_cls = _synthesizer()
        self.phantoms = list(phantoms)
        self.config = probe_config() if config is None else config
        self.shape = tuple(self.config.shape)
        self.pose_ranges = dataclasses.replace(pose_ranges, face_width_m=self.config.width_m)
        self.dr = dr
        self.pole_margin_m = float(pole_margin_m)

    def _acoustics(self, rng: np.random.Generator):
        if not self.dr.backscatter_db:
            return self._acoustics_cls()
        base = self._acoustics_cls()
        overrides = {}
        for name, (lo, hi) in self.dr.backscatter_db.items():
            b = base[name].backscatter_db
            if np.isfinite(b):
                overrides[name] = {"backscatter_db": float(b + rng.uniform(lo, hi))}
        return self._acoustics_cls.with_overrides(overrides)

    def frame(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """One (image uint8 (H, W), target mask uint8 (H, W)) at ``self.shape``."""
        import cv2

        phantom = self.phantoms[int(rng.integers(len(self.phantoms)))]
        neck = getattr(phantom, "neck", None) or NeckGeometry()
        y_c, x_range = _lobe_geometry(phantom, self.pose_ranges, self.pole_margin_m)
        config = randomize_config(self.config, rng, self.dr)
        pose = sample_probe_pose(
            rng, neck, self.pose_ranges, config.n_elements, lobe_y_m=y_c, x_range_m=x_range
        )
        indentation = column_indentation(pose.X_NP, neck, config.width_m, config.n_cols)
        result = self._synthesize(
            pose.X_NP,
            _label_sampler(phantom),
            pose.coupling.astype(float),
            indentation,
            config,
            self._acoustics(rng),
            int(rng.integers(2**31 - 1)),
        )
        image, labels = _unpack_frame(result)
        mask = target_mask(labels, pose.coupling)
        if image.shape != self.shape:
            h, w = self.shape
            image = cv2.resize(image, (w, h), interpolation=cv2.INTER_AREA)
            mask = cv2.resize(mask, (w, h), interpolation=cv2.INTER_NEAREST)
        return np.asarray(image, dtype=np.uint8), mask

    def __call__(self, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
        frames = [self.frame(rng) for _ in range(n)]
        return np.stack([f[0] for f in frames]), np.stack([f[1] for f in frames])


# Phantom variants ---------------------------------------------------------------------------

# Random parameter draws applied to a shipped definition: (dotted key, kind, low, high) where
# kind "scale" multiplies the value and "add" adds to it. Keys missing from a definition are
# skipped; draws that the phantom's validation rejects (overlapping structures) are redrawn.
VARIANT_DRAWS: tuple[tuple[str, str, float, float], ...] = (
    ("neck.semi_axis_y_mm", "scale", 0.9, 1.12),
    ("neck.semi_axis_z_mm", "scale", 0.9, 1.12),
    ("layers.fat_mm", "scale", 0.6, 2.0),
    ("strap_muscles.thickness_mm", "scale", 0.7, 1.4),
    ("thyroid.scale", "scale", 0.75, 1.2),
    ("thyroid.lobes.left.y_mm", "add", -3.0, 3.0),
    ("thyroid.lobes.right.y_mm", "add", -3.0, 3.0),
    ("thyroid.lobes.left.length_mm", "scale", 0.8, 1.15),
    ("thyroid.lobes.right.length_mm", "scale", 0.8, 1.15),
    ("thyroid.lobes.left.width_mm", "scale", 0.8, 1.15),
    ("thyroid.lobes.right.width_mm", "scale", 0.8, 1.15),
    ("thyroid.lobes.left.depth_mm", "scale", 0.8, 1.15),
    ("thyroid.lobes.right.depth_mm", "scale", 0.8, 1.15),
    ("thyroid.lobes.left.x_mm", "add", -8.0, 8.0),
    ("thyroid.lobes.right.x_mm", "add", -8.0, 8.0),
    ("thyroid.lobes.left.tilt_deg", "add", -10.0, 10.0),
    ("thyroid.lobes.right.tilt_deg", "add", -10.0, 10.0),
)


def _get(d: dict, key: str):
    for part in key.split("."):
        if not isinstance(d, dict) or part not in d:
            return None
        d = d[part]
    return d


def _set(d: dict, key: str, value: float) -> None:
    parts = key.split(".")
    for part in parts[:-1]:
        d = d[part]
    d[parts[-1]] = value


def _load_phantom_fn():
    """``load_phantom`` from rsv_drake.phantom (re-exported) or rsv_drake.phantom.anatomy."""
    import rsv_drake.phantom as phantom_pkg

    fn = getattr(phantom_pkg, "load_phantom", None)
    if fn is not None:
        return fn
    (fn,) = _require("rsv_drake.phantom.anatomy", ["load_phantom"])
    return fn


def random_phantom_variant(base: Any, rng: np.random.Generator, *, name: str, attempts: int = 20):
    """A random variant of a loaded phantom: its definition with :data:`VARIANT_DRAWS` applied.

    Uses ``rsv_drake.phantom`` (``parse_definition`` and ``Phantom``) so the variant passes the
    same validation as a shipped definition; rejected draws are redrawn up to ``attempts`` times.
    """
    import copy

    (parse_definition,) = _require("rsv_drake.phantom.definition", ["parse_definition"])
    (phantom_cls,) = _require("rsv_drake.phantom.anatomy", ["Phantom"])
    resolved = base.definition.resolved
    last = None
    for _ in range(attempts):
        data = copy.deepcopy(resolved)
        data["name"] = name
        for key, kind, lo, hi in VARIANT_DRAWS:
            v = _get(data, key)
            if isinstance(v, int | float) and not isinstance(v, bool):
                r = float(rng.uniform(lo, hi))
                _set(data, key, float(v) * r if kind == "scale" else float(v) + r)
        try:
            return phantom_cls(parse_definition(data, source=f"random variant of {base.name}"))
        except RsvError as exc:
            last = exc
    raise RsvError(f"no valid random variant of {base.name} in {attempts} draws ({last})")


def build_phantoms(
    seed: int, names: Sequence[str], random_variants: int, stream: int, base_name: str
) -> list[Any]:
    """Shipped phantoms by name plus ``random_variants`` random draws from ``base_name``."""
    load_phantom = _load_phantom_fn()
    out = [load_phantom(n) for n in names]
    if random_variants:
        base = load_phantom(base_name)
        rng = np.random.default_rng([seed, stream])
        out += [
            random_phantom_variant(base, rng, name=f"{base_name}-var{stream}-{i}")
            for i in range(random_variants)
        ]
    return out


TRAIN_VARIANT_STREAM = 11  # random phantoms the network trains on
HELDOUT_VARIANT_STREAM = 12  # random phantoms for validation during training (model selection)
TEST_VARIANT_STREAM = 13  # random phantoms for rsv eval-segmenter, never seen in training


def population_phantoms(population: tuple[int, int] | None) -> list[Any]:
    """Necks 0 .. n-1 of ``rsv phantom sample``'s population ``(seed, n)`` (none for None).

    Drawn again from the seed rather than read from files, so the weights' meta names them
    exactly and anyone can rebuild what a run trained on."""
    if population is None:
        return []
    from rsv_drake.phantom.population import draw_neck

    seed, n = (int(v) for v in population)
    if n < 1:
        raise RsvError(f"a training population needs at least one neck, got {n}")
    return [draw_neck(seed, i, fine=False).phantom for i in range(n)]


def make_sources(
    seed: int,
    train_phantoms: Sequence[str] = ("cirs074",),
    val_phantoms: Sequence[str] = (),
    random_train_variants: int = 12,
    random_val_variants: int = 3,
    base_phantom: str = "cirs074",
    train_pose_ranges: PoseRanges = TRAIN_POSE_RANGES,
    *,
    train_population: tuple[int, int] | None = None,
    val_population: tuple[int, int] | None = None,
) -> tuple[SynthesizedSweepSource, SynthesizedSweepSource]:
    """Training and held-out validation sources over shipped and random phantom variants.

    The held-out phantoms (``val_phantoms`` and random variants drawn from their own seed
    stream) are never used for training. Phantoms are names or definition files; the
    populations ``(seed, n)`` add ``rsv phantom sample``'s necks (:func:`population_phantoms`).
    Training frames draw their poses from ``train_pose_ranges`` (off-lobe frames included);
    validation frames from the evaluation's distribution, so the validation figures that choose
    the weights are those ``rsv eval-segmenter`` reports.
    """
    overlap = set(train_phantoms) & set(val_phantoms)
    if overlap:
        raise RsvError(f"phantoms {sorted(overlap)} are both training and held-out: pick one")
    if train_population is not None and val_population is not None:
        if int(train_population[0]) == int(val_population[0]):
            raise RsvError(
                f"the training and validation populations share seed {train_population[0]}: "
                "give the validation population a seed of its own"
            )
    train = build_phantoms(
        seed, train_phantoms, random_train_variants, TRAIN_VARIANT_STREAM, base_phantom
    ) + population_phantoms(train_population)
    held = build_phantoms(
        seed, val_phantoms, random_val_variants, HELDOUT_VARIANT_STREAM, base_phantom
    ) + population_phantoms(val_population)
    if not held:
        raise RsvError("no held-out phantoms: give --val-phantoms or random validation variants")
    return (
        SynthesizedSweepSource(train, pose_ranges=train_pose_ranges),
        SynthesizedSweepSource(held),
    )


def make_eval_sources(
    seed: int,
    phantoms: Sequence[str] = (),
    random_variants: int = 3,
    base_phantom: str = "cirs074",
) -> dict[str, SynthesizedSweepSource]:
    """One source per held-out phantom, for the per-phantom table of ``rsv eval-segmenter``.

    Random variants come from their own seed stream (:data:`TEST_VARIANT_STREAM`): neither
    trained on nor used for model selection by a training run with the same seed.
    """
    out = {}
    for ph in build_phantoms(seed, phantoms, random_variants, TEST_VARIANT_STREAM, base_phantom):
        out[ph.name] = SynthesizedSweepSource([ph])
    if not out:
        raise RsvError("no phantoms to evaluate: give --phantoms or --random-variants")
    return out


# What ``rsv train-segmenter`` drew its synthetic phantoms from before the weights' meta said so.
LEGACY_SYNTHETIC = {
    "train_phantoms": ["cirs074"],
    "val_phantoms": [],
    "random_train_variants": 12,
    "random_val_variants": 3,
    "train_population": None,
    "val_population": None,
    "off_lobe_poses": False,
}


def synthetic_from_meta(meta: dict) -> dict:
    """The synthetic data a weights file was trained on (its meta's ``synthetic`` entry, or the
    defaults of the runs that wrote none)."""
    import json

    text = meta.get("synthetic")
    if not text:
        return dict(LEGACY_SYNTHETIC)
    try:
        return LEGACY_SYNTHETIC | json.loads(text)
    except (TypeError, ValueError):
        raise RsvError(
            "the weights' meta 'synthetic' entry is not JSON: the file is damaged; export the "
            "weights again"
        ) from None


def synthetic_sources(
    seed: int, synthetic: dict
) -> tuple[SynthesizedSweepSource, SynthesizedSweepSource]:
    """:func:`make_sources` for a ``synthetic`` mapping (:data:`LEGACY_SYNTHETIC`'s keys)."""
    s = LEGACY_SYNTHETIC | dict(synthetic)

    def pair(v):
        return None if v is None else (int(v[0]), int(v[1]))

    return make_sources(
        seed,
        s["train_phantoms"],
        s["val_phantoms"],
        s["random_train_variants"],
        s["random_val_variants"],
        train_pose_ranges=TRAIN_POSE_RANGES if s["off_lobe_poses"] else PoseRanges(),
        train_population=pair(s["train_population"]),
        val_population=pair(s["val_population"]),
    )
