"""Random adult necks: rsv-phantom/1 definitions drawn across the adult range (issue 22).

:func:`draw_definition` draws one candidate neck as an ``rsv-phantom/1`` mapping (millimetres,
degrees); :func:`draw_neck` validates it (``parse_definition`` and ``Phantom``, which runs the
anatomy checks) together with the sampler's own checks below, measures it on the built phantom,
and redraws a rejected candidate (at most ``attempts`` times, then one line of
:class:`~rsv_drake.errors.RsvError`). :func:`sample_population` draws neck ``i`` from
``numpy.random.default_rng([seed, STREAM, i])``, so a neck is the same whatever the population's
size; ``rsv phantom sample`` (:mod:`rsv_drake.phantom.cli`) writes them.

Unlike :func:`rsv_drake.segmentation.data.random_phantom_variant` (small perturbations of
cirs074) the draws span the adult range. The order of the draw follows the anatomy from the
gland outward, so the layers always fit above the gland: lobe sizes, then the depth of the lobe
tops below the skin, then the skin, fat and strap muscles that fit above them, then the trachea
under the isthmus, the carotid postero-lateral and the jugular lateral to each lobe, the
sternocleidomastoid over the lateral lobe, nodules inside the lobes.

Ranges (mm unless stated; "U" uniform, "logN(m, s)" log-normal of median m, log-SD s, truncated
to the range by redrawing):

======================  ===============================  =========================================
quantity                draw                             source / reason
======================  ===============================  =========================================
body habitus h          N(0, 1)                          latent: neck size, lobe-top depth, muscle
                                                         and vessel size grow with it
neck semi-axis y        60 + 6 h + N(0, 2), in [48, 75]  circumference ~30-45 cm (adults); cirs074
neck semi-axis z        y * U(0.78, 0.90)                is 60 x 50; deepened (y with it) where
                                                         the vertebra needs room
neck length             U(150, 185)                      the sweep's 20 mm past the poles fit
gland class             enlarged with p = 0.35           goitres (clinical.md: 60-100+ ml);
                                                         prevalence 5-20 %, oversampled so that
                                                         wide lobes are tested
lobe length             logN(50, 0.15), x 1.15 if        clinical.md: 4-6 cm (up to 7); issue
                        enlarged, in [35, 75]            range 35-75
lobe width              logN(18.5, 0.22), x 1.8 if       clinical.md: 1.3-1.8 cm; goitres 3-4 cm;
                        enlarged, in [12, 40]            issue range 12-40
lobe depth              logN(15.5, 0.20), x 1.4 if       clinical.md: 1-2 cm; issue range 10-28
                        enlarged, in [10, 28]
size correlation        0.7 on a shared size factor      bigger lobes are bigger in all three
asymmetry               lobe volume ratio exp(N(0,       issue: up to 2:1; measured on the ground
                        0.22)), |log| <= log 1.85; each  truth (each lobe with its half of the
                        size x exp(N(0, 0.03)) per side  isthmus), redrawn beyond 2:1
lobe shape              taper U(0.55, 0.85), caudal      around cirs074's 0.7 / 0.35 / 30 deg /
                        bulk U(0, 0.45), tilt U(15, 40)  3 mm
                        (+ N(0, 3) per side) deg, pole
                        shifts U(0, 5) deep, U(-1, 3)
                        lateral (x length / 50)
lobe top depth          3.2 + 21.3 Phi(0.6 h + 0.8 z):   issue: 3-25 mm under the skin; uniform
                        uniform on [3.2, 24.5]; the      so that both ends are tested; measured
                        other lobe + U(0, 3)             on the built phantom, redrawn outside
                                                         [3, 25]
skin                    U(1.2, 2.5)                      clinical.md: ~2 mm
strap muscles           absent if under 3 mm lie above   issue: thin or absent over superficial
                        the lobe, else with p = 0.12;    glands; clinical.md: a few mm
                        15-45 % of that room, [1, 8]
fat                     the rest less U(0, 30 %) loose   issue: skin + fat 2-15 mm (capped at 15;
                        tissue                           the rest is loose tissue)
isthmus                 absent with p = 0.12, else       issue: absent to 8 mm thick; clinical.md:
                        logN(3.2, 0.4) (x 1.5 enlarged)  under 5 mm in normal glands; thinner
                        in [1.2, 8]; height U(8, 20)     where the layers leave less room;
                        (x 1.2), span auto               ``span_deg: auto`` fits it to the lobes
trachea                 lumen radius 8.2 + 0.6 h +       adult tracheal diameters 13-25 mm
                        N(0, 0.9) in [6, 11], wall
                        U(1.5, 2.8), gland gap U(0.5,
                        1.5); centre U(0, 8) below the
                        lobe centres (deeper where the
                        isthmus needs room)
lobe position           medial face 2 + U(0, 15 %) of    anterolateral to the trachea, wrapping
                        its smaller size inside the hug  around it (the hug carve-out); the
                        disc                             isthmus band ends inside the lobe
carotid                 radius U(2.8, 4.3) + 0.2 h in    CCA ~6-8 mm (clinical.md); postero-
                        [2.5, 5], U(25, 70) deg below    lateral to the lobe (the lobe medial /
                        lateral, U(0.5, 3) clear of it   anteromedial to it)
jugular                 radius U(3.5, 7), U(-10, 35)     IJV ~10 mm, variable; lateral to the
                        deg above lateral, U(0.5, 3)     carotid (turned posterior where the
                        from the carotid                 neck's side leaves no room)
sternocleidomastoid     thickness U(4, 11) + h in [3,    anterolateral over the carotid sheath;
                        14], from lateral of the lobe    the gland stays under it
                        points it would cover, 15-28 mm
vertebra                radius U(11, 15), U(6, 14) mm    the oesophagus between
                        behind the trachea
nodules                 0/1/2/3 per lobe, p = .45/.30/   issue: 0-3 per lobe; cyst 40 %, lesion
                        .15/.10; radius U(2, min(8, 0.4  60 %; inside the carved lobe (25 tries,
                        x the smaller semi-axis))        then dropped), apart from each other
======================  ===============================  =========================================

The sampler's checks beyond the phantom's own validation (a failing draw is redrawn):

- the lobe tops, measured as the skin-following depth (the metric of the layers,
  :func:`rsv_drake.phantom.geometry.depth_below_skin`) of the shallowest point of each lobe's
  carved outline, lie in [3, 25] mm, and the gland's lowest point at most
  :data:`MAX_BOTTOM_MM` (the default probe's imaging depth) under the skin;
- no gland point lies in the skin, the fat or a muscle band above it (the layers fit above the
  gland);
- each lobe is anterolateral to the trachea: its centre lies within 14 mm anterior to 4 mm
  posterior of the trachea's centre, lateral of the trachea's wall; the carotid is lateral to
  and deeper than the lobe centre;
- a 38 mm probe standing on the skin over each lobe centre touches the skin within
  :data:`MAX_FACE_GAP_MM` at both face edges (the probe can couple over the lobe), and the
  lobe's centre lies within 60 % of the neck's half width;
- both poles lie :data:`SWEEP_MARGIN_MM` inside the neck's ends (the sweep runs past the poles);
- the lobe volumes (ground truth, each with its half of the isthmus) differ by at most 2:1.

Strata (a neck can be in several; thresholds in :data:`STRATA`): ``superficial`` (shallowest
measured lobe top <= 8 mm under the skin), ``wide_lobes`` (a lobe width >= 30 mm),
``small_gland`` (total ground-truth volume <= 10 ml) and ``thick_fat`` (skin + fat >= 10 mm).

Figures (``rsv phantom sample --n 30 --seed 100``, 15.5 s on a shared 2-core machine, 44
candidates for 30 necks): thyroid 6.3-39.8 ml (median 13.8), shallowest lobe tops 3.5-23.3 mm
(median 10.9), skin + fat 3.2-15.0 mm, lobe volume ratio 1.00-1.63, isthmus absent in 5, straps
absent in 8, 46 nodules; strata superficial 8, wide_lobes 2, small_gland 6, thick_fat 8. Over
40 necks each of seeds 0, 1, 2: medians 15.4 / 13.1 / 12.3 ml, maxima 39.9 / 37.3 / 50.0 ml,
wide_lobes 9 / 3 / 5.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rsv_drake.errors import RsvError

STREAM = 22  # the rng stream of population draws (issue 22): default_rng([seed, STREAM, i])
SIDES = ("right", "left")
SIGN = {"left": 1.0, "right": -1.0}

LOBE_TOP_MM = (3.0, 25.0)  # measured lobe-top depth under the skin
LENGTH_MM = (35.0, 75.0)
WIDTH_MM = (12.0, 40.0)
DEPTH_MM = (10.0, 28.0)
MAX_VOLUME_RATIO = 2.0  # larger lobe over smaller lobe (ground truth)
MAX_BOTTOM_MM = 45.0  # the default probe's imaging depth (rsv_drake.imaging.probe ProbeConfig)
PROBE_FACE_MM = 38.0  # the default probe's face width (rsv_drake.robot.probe_geometry)
MAX_FACE_GAP_MM = 4.0  # face edge off the skin: about the indentation at the 5 N scan force
SWEEP_MARGIN_MM = 20.0  # poles this far inside the neck's ends
LAYER_TOLERANCE_MM = 0.25  # a gland point may touch the layer above it by this much

# stratum: (measured quantity, comparison, threshold)
STRATA = {
    "superficial": ("lobe_top_mm_min", "<=", 8.0),
    "wide_lobes": ("lobe_width_mm_max", ">=", 30.0),
    "small_gland": ("thyroid_ml", "<=", 10.0),
    "thick_fat": ("skin_fat_mm", ">=", 10.0),
}


class _Reject(Exception):
    """A candidate the sampler redraws (the reason, for the message after the last attempt)."""


@dataclass
class SampledNeck:
    """One validated neck of a population."""

    index: int
    name: str
    definition: dict[str, Any]  # the rsv-phantom/1 mapping (mm, degrees)
    phantom: Any = field(repr=False)  # the validated rsv_drake.phantom.Phantom
    measured: dict[str, Any]  # parameters that matter, measured on the built phantom
    ground_truth: dict[str, Any]  # thyroid_ml, lobes_ml {left, right}, isthmus_ml
    strata: list[str]
    attempts: int  # candidates drawn (1: the first was accepted)
    rejected: list[str] = field(default_factory=list)  # why each earlier candidate was redrawn

    def record(self) -> dict[str, Any]:
        """The neck's entry in ``population.json``."""
        gt = self.ground_truth
        return _rounded(
            {
                "index": self.index,
                "name": self.name,
                "file": f"{self.name}.yaml",
                **self.measured,
                "ground_truth": {
                    "thyroid_ml": gt["thyroid_ml"],
                    "lobes_ml": dict(gt["lobes_ml"]),
                    "isthmus_ml": gt["isthmus_ml"],
                },
                "strata": list(self.strata),
                "attempts": self.attempts,
            }
        )


def _rounded(value: Any, digits: int = 4) -> Any:
    """Floats rounded to ``digits`` decimals, recursively (readable JSON)."""
    if isinstance(value, float):
        return round(value, digits)
    if isinstance(value, dict):
        return {k: _rounded(v, digits) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_rounded(v, digits) for v in value]
    return value


def neck_name(seed: int, index: int) -> str:
    """The name of neck ``index`` of the population drawn with ``seed``: ``sample-S-000``."""
    return f"sample-{seed}-{index:03d}"


# ---------------------------------------------------------------------------------------------
# Drawing


def _r(v: float, nd: int = 1) -> float:
    return round(float(v), nd)


def _truncated(draw, lo: float, hi: float, tries: int = 100) -> float:
    for _ in range(tries):
        v = draw()
        if lo <= v <= hi:
            return float(v)
    return float(np.clip(draw(), lo, hi))


def _half_extents(width: float, depth: float, tilt_deg: float) -> tuple[float, float]:
    """Half extents (lateral, vertical) of a lobe's largest section (width, depth, tilt)."""
    t = math.radians(tilt_deg)
    a, b = width / 2, depth / 2
    return math.hypot(a * math.cos(t), b * math.sin(t)), math.hypot(
        a * math.sin(t), b * math.cos(t)
    )


def _skin_drop(ay: float, az: float, y: float) -> float:
    """How far the skin at lateral y lies below the anterior apex plane (mm)."""
    return az - az * math.sqrt(max(0.0, 1.0 - (y / ay) ** 2))


def _lobe_outline_depths(lobe_mm: dict, side: str, ay: float, az: float) -> np.ndarray:
    """(y, depth below the skin) of the uncarved outline of a lobe mapping, mm (N, 2)."""
    from rsv_drake.phantom.definition import _lobe, _Section
    from rsv_drake.phantom.geometry import depth_below_skin
    from rsv_drake.phantom.thyroid import LobeShape

    ld = _lobe(_Section(copy.deepcopy(lobe_mm), "lobe"), side, False)
    shape = LobeShape(
        ld, thyroid_scale=1.0, skin_apex_z=az * 1e-3, trachea_z=0.0, hug_radius=0.0, field=side
    )
    x0, x1 = shape.x_range
    pts = shape.outline(np.linspace(x0, x1, 42)[1:-1], 96)
    dep = depth_below_skin(pts[:, 1], pts[:, 2], ay * 1e-3, az * 1e-3)
    return np.stack([pts[:, 1] * 1e3, dep * 1e3], -1), pts * 1e3


def _place_lobe_depth(lobe: dict, side: str, ay: float, az: float, top: float) -> None:
    """Set ``centre_depth_mm`` so the lobe's shallowest point lies ``top`` mm under the skin."""
    _, hz = _half_extents(lobe["width_mm"], lobe["depth_mm"], lobe["tilt_deg"])
    lobe["centre_depth_mm"] = _skin_drop(ay, az, abs(lobe["y_mm"])) + top + hz
    for _ in range(4):
        yd, _ = _lobe_outline_depths(lobe, side, ay, az)
        measured = float(np.nanmin(yd[:, 1]))
        lobe["centre_depth_mm"] += top - measured
        if abs(top - measured) < 0.02:
            break
    lobe["centre_depth_mm"] = _r(lobe["centre_depth_mm"])


def _hugging_y(lobe: dict, side: str, trachea_z: float, reach: float, az: float) -> float:
    """|y| of the lobe centre at which its largest section comes within ``reach`` mm of the
    trachea's axis (0, trachea_z) (mm, N frame)."""
    t = math.radians(lobe["tilt_deg"])
    s = SIGN[side]
    e1 = np.array([s * math.cos(t), -math.sin(t)])
    e2 = np.array([s * math.sin(t), math.cos(t)])
    ang = np.linspace(0.0, 2 * np.pi, 256, endpoint=False)
    ring = np.outer(0.5 * lobe["width_mm"] * np.cos(ang), e1) + np.outer(
        0.5 * lobe["depth_mm"] * np.sin(ang), e2
    )
    z0 = az - lobe["centre_depth_mm"]

    def nearest(y: float) -> float:
        p = ring + np.array([s * y, z0])
        return float(np.min(np.hypot(p[:, 0], p[:, 1] - trachea_z)))

    lo, hi = 0.0, 80.0  # nearest() grows with |y| once the section is lateral of the axis
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        if nearest(mid) < reach or float(np.min(s * (ring[:, 0]) + mid)) < 0:
            lo = mid
        else:
            hi = mid
    return hi


def _clearance(centre: np.ndarray, outline_yz: np.ndarray) -> float:
    """Distance (mm) from a point (y, z) to the nearest lobe outline point (y, z)."""
    return float(np.min(np.hypot(outline_yz[:, 0] - centre[0], outline_yz[:, 1] - centre[1])))


def _inside_lobe_ellipse(points_yz: np.ndarray, lobe: dict, az: float) -> np.ndarray:
    """Points (y, z) inside the lobe's largest section (the projection's core), mm."""
    t = math.radians(lobe["tilt_deg"])
    s = 1.0 if lobe["y_mm"] > 0 else -1.0
    e1 = np.array([s * math.cos(t), -math.sin(t)])
    e2 = np.array([s * math.sin(t), math.cos(t)])
    c = np.array([lobe["y_mm"], az - lobe["centre_depth_mm"]])
    d = points_yz - c
    al, be = d @ e1, d @ e2
    return (al / (lobe["width_mm"] / 2)) ** 2 + (be / (lobe["depth_mm"] / 2)) ** 2 <= 1.0


def _place_vessel(
    start: np.ndarray,
    direction: np.ndarray,
    radius: float,
    outline_yz: np.ndarray,
    lobe: dict,
    az: float,
    gap: float,
) -> np.ndarray:
    """The first centre along ``start + s direction`` whose circle clears the lobe by ``gap``."""
    for s in np.arange(0.0, 60.0, 0.25):
        c = start + s * direction
        if (
            _clearance(c, outline_yz) >= radius + gap
            and not _inside_lobe_ellipse(c[None, :], lobe, az).any()
        ):
            return c
    raise _Reject("no room for a vessel beside the lobe")


def draw_definition(rng: np.random.Generator, name: str) -> dict[str, Any]:
    """One candidate neck: an ``rsv-phantom/1`` mapping (mm, degrees); see the module docstring.

    Args:
        rng: the only source of randomness.
        name: the definition's ``name``.

    Returns:
        The mapping, with nodules placed inside the lobes. The candidate is not yet validated:
        :func:`draw_neck` validates it and redraws a rejected one. Raises ``_Reject`` where the
        draw itself finds no room (a vessel, the sternocleidomastoid).
    """
    from rsv_drake.phantom.geometry import inside_shrunk_ellipse

    u, nrm = rng.uniform, rng.normal
    h = float(nrm())  # habitus
    enlarged = bool(rng.random() < 0.35)

    # Neck.
    ay = _truncated(lambda: 60.0 + 6.0 * h + nrm(0.0, 2.0), 48.0, 75.0)
    az = ay * u(0.78, 0.90)
    length = u(150.0, 185.0)

    # Lobe sizes: a shared size factor, per-side asymmetry.
    def size(median, sigma, factor, lo, hi):
        return lambda g: _truncated(
            lambda: median * factor * math.exp(sigma * (0.7 * g + 0.714 * nrm())), lo, hi
        )

    while True:
        g = float(nrm())
        base = {
            "length_mm": size(50.0, 0.15, 1.15 if enlarged else 1.0, *LENGTH_MM)(g),
            "width_mm": size(18.5, 0.22, 1.8 if enlarged else 1.0, *WIDTH_MM)(g),
            "depth_mm": size(15.5, 0.20, 1.4 if enlarged else 1.0, *DEPTH_MM)(g),
        }
        log_ratio = _truncated(lambda: nrm(0.0, 0.22), -math.log(1.85), math.log(1.85))
        dims = {}
        for side, sgn in (("left", 1.0), ("right", -1.0)):
            f = math.exp(sgn * log_ratio / 6.0)  # volume ratio left / right = exp(log_ratio)
            dims[side] = {k: _r(v * f * math.exp(nrm(0.0, 0.03))) for k, v in base.items()}
        ranges = {"length_mm": LENGTH_MM, "width_mm": WIDTH_MM, "depth_mm": DEPTH_MM}
        if all(ranges[k][0] <= d[k] <= ranges[k][1] for d in dims.values() for k in ranges):
            break

    # Trachea and the hug disc.
    lumen = _truncated(lambda: 8.2 + 0.6 * h + nrm(0.0, 0.9), 6.0, 11.0)
    wall = u(1.5, 2.8)
    gap = u(0.5, 1.5)
    hug = lumen + wall + gap

    # Lobe shapes.
    shape = {
        "taper": _r(u(0.55, 0.85), 2),
        "caudal_bulk": _r(u(0.0, 0.45), 2),
        "tilt_deg": u(15.0, 40.0),
        "pole_shift_depth_mm": u(0.0, 5.0),
        "pole_shift_y_mm": u(-1.0, 3.0),
    }
    x_common = u(-6.0, 6.0)
    lobes: dict[str, dict] = {}
    embed: dict[str, float] = {}
    for side in SIDES:
        d = dims[side]
        tilt = _r(shape["tilt_deg"] + nrm(0.0, 3.0))
        hy, _ = _half_extents(d["width_mm"], d["depth_mm"], tilt)
        # How far the lobe's section reaches into the hug disc around the trachea: the medial
        # face wraps around the trachea, and the isthmus band ends inside the lobe.
        embed[side] = u(2.0, 2.0 + 0.15 * min(d["width_mm"], d["depth_mm"]))
        lobes[side] = {
            "x_mm": _r(x_common + nrm(0.0, 1.5)),
            "y_mm": _r(SIGN[side] * (hug + 0.8 * hy)),
            "centre_depth_mm": 0.0,
            **d,
            "taper": shape["taper"],
            "caudal_bulk": shape["caudal_bulk"],
            "tilt_deg": tilt,
            "pole_shift_y_mm": _r(shape["pole_shift_y_mm"] * d["length_mm"] / 50.0),
            "pole_shift_depth_mm": _r(shape["pole_shift_depth_mm"] * d["length_mm"] / 50.0),
        }

    # Depth of the lobe tops (Gaussian copula with the habitus: uniform marginal), then the
    # layers that fit above the shallower one.
    from scipy.stats import norm

    q = float(norm.cdf(0.6 * h + 0.8 * nrm()))
    top = 3.2 + (24.5 - 3.2) * q
    deeper = "left" if rng.random() < 0.5 else "right"
    tops = {side: top + (u(0.0, 3.0) if side == deeper else 0.0) for side in SIDES}
    skin = u(1.2, min(2.5, top - 1.3))
    room = top - skin
    strap = None
    if room >= 3.0 and rng.random() >= 0.12:
        strap = min(8.0, max(1.0, u(0.15, 0.45) * room))
    rest = room - (strap or 0.0)
    fat = rest * (1.0 - u(0.0, 0.3))  # the rest: loose tissue between the layers and the gland
    skin = _r(skin)
    fat = _r(min(fat, 15.0 - skin))
    strap = _r(strap) if strap is not None else None
    cover_mid = skin + fat + (strap or 0.0)

    # Isthmus thickness, the trachea's depth under the lobes, the vertebra behind it.
    ist_t = None
    if rng.random() >= 0.12:
        ist_t = _truncated(
            lambda: 3.2 * (1.5 if enlarged else 1.0) * math.exp(nrm(0, 0.4)), 1.2, 8.0
        )
    ahead = u(0.0, 8.0)  # the trachea's centre below the lobe centres (mean)
    vert_r = u(11.0, 15.0)
    oesophagus = u(6.0, 14.0)

    # Fixed point: the lobes' depth depends on their lateral position (the skin curves), the
    # trachea's on the lobes' depth, the lateral position on the trachea.
    trachea_depth = 0.0
    for _ in range(4):
        for side in SIDES:
            _place_lobe_depth(lobes[side], side, ay, az, tops[side])
        mean_cd = 0.5 * sum(lobes[s]["centre_depth_mm"] for s in SIDES)
        # The isthmus (or, without one, the trachea's wall) stays under the layers.
        need = cover_mid + 0.3 + hug + (ist_t if ist_t is not None else 1.2)
        trachea_depth = max(mean_cd + ahead, need)
        need_az = (trachea_depth + lumen + wall + oesophagus + 2 * vert_r + 10.0) / 2
        if need_az > az:
            az = need_az
            ay = max(ay, 1.05 * az)
        for side in SIDES:
            lobes[side]["y_mm"] = _r(
                SIGN[side]
                * _hugging_y(lobes[side], side, az - trachea_depth, hug - embed[side], az)
            )
    for side in SIDES:
        _place_lobe_depth(lobes[side], side, ay, az, tops[side])
    if ist_t is not None:
        ist_t = min(ist_t, trachea_depth - hug - cover_mid - 0.3)
        if ist_t < 1.2:
            ist_t = None  # no room for it under the layers

    isthmus = None
    if ist_t is not None:
        lx0 = max(lobes[s]["x_mm"] - lobes[s]["length_mm"] / 2 for s in SIDES)
        lx1 = min(lobes[s]["x_mm"] + lobes[s]["length_mm"] / 2 for s in SIDES)
        height = u(8.0, 20.0) * (1.2 if enlarged else 1.0)
        height = min(height, 0.4 * (lx1 - lx0))
        centre = 0.5 * (lx0 + lx1) + u(-0.05, 0.15) * (lx1 - lx0)
        isthmus = {
            "x_mm": _r(centre),
            "height_mm": _r(height),
            "thickness_mm": _r(ist_t),
            "span_deg": "auto",
            "taper": _r(u(0.35, 0.7), 2),
        }

    # Vessels per side.
    carotids, jugulars = {}, {}
    for side in SIDES:
        lobe = lobes[side]
        _, pts = _lobe_outline_depths(lobe, side, ay, az)
        outline_yz = pts[:, 1:]
        s = SIGN[side]
        c0 = np.array([lobe["y_mm"], az - lobe["centre_depth_mm"]])
        rc = _truncated(lambda: u(2.8, 4.3) + 0.2 * h, 2.5, 5.0)
        th = math.radians(u(25.0, 70.0))
        cc = _place_vessel(
            c0,
            np.array([s * math.cos(th), -math.sin(th)]),
            rc,
            outline_yz,
            lobe,
            az,
            u(0.5, 3.0),
        )
        rj = u(3.5, 7.0)
        phi = u(-10.0, 35.0)
        dist = rc + rj + u(0.5, 3.0)
        # Lateral of the carotid; turned toward posterior where the neck's side leaves no room.
        ring = np.linspace(0.0, 2 * np.pi, 48, endpoint=False)
        for turn in np.arange(0.0, 80.0, 5.0):
            a = math.radians(phi - turn)
            cj = cc + dist * np.array([s * math.cos(a), math.sin(a)])
            ry, rz = cj[0] + rj * np.cos(ring), cj[1] + rj * np.sin(ring)
            fits = inside_shrunk_ellipse(ry, rz, ay, az, skin + 1.0).all()
            if fits and _clearance(cj, outline_yz) >= rj + 0.5:
                break
        else:
            raise _Reject("no room for the jugular lateral of the carotid")
        carotids[side] = {
            "y_mm": _r(abs(cc[0])),
            "centre_depth_mm": _r(az - cc[1]),
            "radius_mm": _r(rc),
        }
        jugulars[side] = {
            "y_mm": _r(abs(cj[0])),
            "centre_depth_mm": _r(az - cj[1]),
            "radius_mm": _r(rj),
        }

    # Strap muscles over the lobes; the sternocleidomastoid lateral of the gland points it
    # would cover.
    straps = None
    if strap is not None:
        reach = min(
            abs(lobes[s]["y_mm"])
            + _half_extents(lobes[s]["width_mm"], lobes[s]["depth_mm"], lobes[s]["tilt_deg"])[0]
            * u(0.3, 0.9)
            for s in SIDES
        )
        straps = {
            "thickness_mm": strap,
            "half_width_mm": _r(reach),
            "midline_gap_mm": _r(u(0.0, 8.0)),
        }
    scm_t = _truncated(lambda: u(4.0, 11.0) + h, 3.0, 14.0)
    limit = skin + fat + scm_t + 0.5
    y_min = 0.0
    for side in SIDES:
        yd, _ = _lobe_outline_depths(lobes[side], side, ay, az)
        shallow = yd[:, 1] < limit
        if shallow.any():
            y_min = max(y_min, float(np.abs(yd[shallow, 0]).max()))
    y_min = max(y_min, min(abs(lobes[s]["y_mm"]) for s in SIDES)) + u(0.5, 4.0)
    y_max = min(ay - 4.0, y_min + u(15.0, 28.0))
    if y_max - y_min < 8.0:
        raise _Reject("no room for the sternocleidomastoid lateral of the gland")
    scm = {"thickness_mm": _r(scm_t), "y_min_mm": _r(y_min), "y_max_mm": _r(y_max)}

    vertebra = {
        "centre_depth_mm": _r(trachea_depth + lumen + wall + oesophagus + vert_r),
        "radius_mm": _r(vert_r),
    }

    data: dict[str, Any] = {
        "format": "rsv-phantom/1",
        "name": name,
        "description": (
            f"Random adult neck ({'enlarged' if enlarged else 'normal-sized'} gland) drawn by "
            "rsv_drake.phantom.population"
        ),
        "neck": {"semi_axis_y_mm": _r(ay), "semi_axis_z_mm": _r(az), "length_mm": _r(length)},
        "layers": {"skin_mm": skin, "fat_mm": fat},
        "strap_muscles": straps,
        "sternocleidomastoids": scm,
        "trachea": {
            "centre_depth_mm": _r(trachea_depth),
            "lumen_radius_mm": _r(lumen),
            "wall_mm": _r(wall),
        },
        "carotids": carotids,
        "jugulars": jugulars,
        "vertebra": vertebra,
        "clavicle": None,
        "thyroid": {
            "nodules": True,
            "trachea_gap_mm": _r(gap),
            "isthmus": isthmus,
            "lobes": {side: lobes[side] for side in SIDES},
        },
    }
    _draw_nodules(rng, data)
    return data


def _draw_nodules(rng: np.random.Generator, data: dict) -> None:
    """Add 0-3 nodules per lobe, inside the (carved) lobe and apart from each other."""
    from rsv_drake.phantom.anatomy import Phantom
    from rsv_drake.phantom.definition import parse_definition
    from rsv_drake.phantom.geometry import fibonacci_sphere

    try:
        ph = Phantom(parse_definition(data, source="population draw"), validate=False)
    except RsvError as exc:
        raise _Reject(str(exc)) from None
    dirs = fibonacci_sphere(200)
    for side in SIDES:
        lobe = ph.lobes[side]
        spec = data["thyroid"]["lobes"][side]
        count = int(rng.choice(4, p=[0.45, 0.30, 0.15, 0.10]))
        placed: list[tuple[np.ndarray, np.ndarray]] = []
        nodules = []
        r_max = min(8.0, 0.4 * min(spec["width_mm"], spec["depth_mm"]) / 2)
        for _ in range(count):
            tissue = "cyst" if rng.random() < 0.4 else "lesion"
            r = rng.uniform(2.0, max(2.0, r_max))
            radii = np.array([r * rng.uniform(1.0, 1.3), r * rng.uniform(0.85, 1.1), r])
            radii = np.round(radii, 1)
            for _ in range(25):
                uu = rng.uniform(-0.6, 0.6)
                x = lobe.x0 + uu * lobe.half_length
                valid, yc, zc, a, b = lobe.section(np.array(x))
                ang, rad = rng.uniform(0, 2 * np.pi), 0.6 * math.sqrt(rng.random())
                al, be = rad * float(a) * math.cos(ang), rad * float(b) * math.sin(ang)
                py = float(yc) + al * lobe.e1[0] + be * lobe.e2[0]
                pz = float(zc) + al * lobe.e1[1] + be * lobe.e2[1]
                offset = np.round((np.array([x, py, pz]) - lobe.centre) * 1e3, 1)
                centre = lobe.centre + offset * 1e-3
                surf = centre + dirs * radii * 1e-3
                if not lobe.contains(surf).all():
                    continue
                if any(
                    (np.sum(((surf - c) / rr) ** 2, axis=1) <= 1.0).any()
                    or (
                        np.sum(((c + dirs * rr - centre) / (radii * 1e-3)) ** 2, axis=1) <= 1.0
                    ).any()
                    for c, rr in placed
                ):
                    continue
                placed.append((centre, radii * 1e-3))
                nodules.append(
                    {
                        "tissue": tissue,
                        "offset_mm": [float(v) for v in offset],
                        "radii_mm": [float(v) for v in radii],
                    }
                )
                break
        spec["nodules"] = nodules


# ---------------------------------------------------------------------------------------------
# Checking and measuring


def _face_gap_mm(neck, y_m: float) -> float:
    """Largest distance (mm) between the skin and an edge of a straight probe face standing on
    the skin at lateral y, tangent to it, measured along the face normal."""
    ay, az = neck.semi_axis_y_m, neck.semi_axis_z_m
    s = np.array([y_m, float(neck.skin_z(y_m))])
    n = np.asarray(neck.skin_normal(y_m), dtype=float)
    t = np.array([n[1], -n[0]])
    worst = 0.0
    for sign in (1.0, -1.0):
        q = s + sign * 0.5 * PROBE_FACE_MM * 1e-3 * t
        d = -n  # into the neck
        a = (d[0] / ay) ** 2 + (d[1] / az) ** 2
        b = 2.0 * (q[0] * d[0] / ay**2 + q[1] * d[1] / az**2)
        c = (q[0] / ay) ** 2 + (q[1] / az) ** 2 - 1.0
        disc = b * b - 4 * a * c
        if disc < 0:
            return math.inf
        tau = (-b - math.sqrt(disc)) / (2 * a)
        worst = max(worst, tau)
    return worst * 1e3


def measure(phantom) -> dict[str, Any]:
    """Parameters that matter, measured on a built :class:`~rsv_drake.phantom.Phantom` (mm).

    Lobe tops are the skin-following depth (:func:`~rsv_drake.phantom.geometry.depth_below_skin`,
    the metric of the layers) of the shallowest point of each lobe's carved outline; the gland's
    bottom is the vertical depth of its lowest point below the skin above it.
    """
    from rsv_drake.phantom.geometry import depth_below_skin

    d = phantom.definition
    neck = d.neck
    ay, az = neck.semi_axis_y_m, neck.semi_axis_z_m

    def depths(pts):
        dep = depth_below_skin(pts[:, 1], pts[:, 2], ay, az)
        vertical = neck.skin_z(pts[:, 1]) - pts[:, 2]
        return dep * 1e3, vertical * 1e3

    tops, bottoms, lobes = {}, {}, {}
    gland_pts = []
    for side in SIDES:
        lobe = phantom.lobes[side]
        x0, x1 = lobe.x_range
        pts = lobe.outline(np.linspace(x0, x1, 98)[1:-1], 128)
        pts = pts[lobe._outside_hug(pts)]
        gland_pts.append(pts)
        dep, vert = depths(pts)
        tops[side] = float(np.nanmin(dep))
        bottoms[side] = float(np.nanmax(vert))
        ld = d.thyroid.lobes[side]
        s = d.thyroid.scale * ld.scale
        lobes[side] = {
            "length_mm": ld.length_m * s * 1e3,
            "width_mm": ld.width_m * s * 1e3,
            "depth_mm": ld.depth_m * s * 1e3,
            "y_mm": ld.y_m * 1e3,
            "centre_depth_mm": ld.centre_depth_m * 1e3,
            "nodules": len(ld.nodules),
        }
    ist = phantom.isthmus
    if ist is not None:
        x0, x1 = ist.x_range
        gland_pts.append(ist.outline(np.linspace(x0, x1, 34)[1:-1], 64))
    allp = np.concatenate(gland_pts)
    dep, vert = depths(allp)
    band = d.strap_muscles
    scm = d.sternocleidomastoids
    # metres back to mm: rounded to a nanometre so 15 mm of skin and fat reads 15.0
    return _rounded(
        {
            "lobe_top_mm": tops,
            "lobe_top_mm_min": min(tops.values()),
            "gland_top_mm": float(np.nanmin(dep)),
            "gland_bottom_mm": float(np.nanmax(vert)),
            "lobe_bottom_mm": bottoms,
            "skin_mm": d.layers.skin_m * 1e3,
            "fat_mm": d.layers.fat_m * 1e3,
            "skin_fat_mm": (d.layers.skin_m + d.layers.fat_m) * 1e3,
            "strap_mm": band.thickness_m * 1e3 if band is not None else None,
            "sternocleidomastoid_mm": scm.thickness_m * 1e3 if scm is not None else None,
            "lobes": lobes,
            "lobe_width_mm_max": max(v["width_mm"] for v in lobes.values()),
            "isthmus_thickness_mm": ist.t0 * 1e3 if ist is not None else None,
            "isthmus_span_deg": math.degrees(ist.span) if ist is not None else None,
            "nodules": sum(v["nodules"] for v in lobes.values()),
            "neck_mm": {
                "semi_axis_y": ay * 1e3,
                "semi_axis_z": az * 1e3,
                "length": neck.length_m * 1e3,
            },
            "trachea_depth_mm": d.trachea.centre_depth_m * 1e3,
            "carotids_mm": {
                side: {"depth": v.centre_depth_m * 1e3, "radius": v.radius_m * 1e3}
                for side, v in d.carotids.items()
            },
            "jugulars_mm": {
                side: {"depth": v.centre_depth_m * 1e3, "radius": v.radius_m * 1e3}
                for side, v in d.jugulars.items()
            },
        },
        6,
    )


def _check(phantom, m: dict[str, Any]) -> None:
    """The sampler's checks beyond the phantom's validation (module docstring); raise _Reject."""
    from rsv_drake.phantom.geometry import depth_below_skin

    d = phantom.definition
    neck = d.neck
    lo, hi = LOBE_TOP_MM
    for side, top in m["lobe_top_mm"].items():
        if not lo <= top <= hi:
            raise _Reject(f"the {side} lobe's top lies {top:.1f} mm under the skin")
    if m["gland_bottom_mm"] > MAX_BOTTOM_MM:
        raise _Reject(f"the gland reaches {m['gland_bottom_mm']:.1f} mm under the skin")

    # The layers fit above the gland.
    pts = np.concatenate(
        [lobe.outline(np.linspace(*lobe.x_range, 62)[1:-1], 96) for lobe in phantom.lobes.values()]
        + (
            [phantom.isthmus.outline(np.linspace(*phantom.isthmus.x_range, 18)[1:-1], 48)]
            if phantom.isthmus is not None
            else []
        )
    )
    pts = pts[phantom.lobes["left"]._outside_hug(pts)]
    dep = depth_below_skin(pts[:, 1], pts[:, 2], neck.semi_axis_y_m, neck.semi_axis_z_m)
    dep = np.where(np.isfinite(dep), dep, np.inf)
    ya = np.abs(pts[:, 1])
    cover = d.layers.skin_m + d.layers.fat_m
    need = np.full(dep.shape, cover)
    for band in (d.strap_muscles, d.sternocleidomastoids):
        if band is not None:
            on = (ya >= band.y_min_m) & (ya <= band.y_max_m) & (pts[:, 2] > 0)
            need = np.where(on, np.maximum(need, cover + band.thickness_m), need)
    if (dep < need - LAYER_TOLERANCE_MM * 1e-3).any():
        raise _Reject("the gland reaches into a layer above it")

    # Relations and reach.
    half = neck.length_m / 2 - SWEEP_MARGIN_MM * 1e-3
    outer = d.trachea.lumen_radius_m + d.trachea.wall_m
    for side in SIDES:
        lobe = phantom.lobes[side]
        ld = d.thyroid.lobes[side]
        x0, x1 = lobe.x_range
        if x0 < -half or x1 > half:
            raise _Reject(f"the {side} lobe's poles leave no room for the sweep")
        ahead = d.trachea.centre_depth_m - ld.centre_depth_m
        if not -4e-3 <= ahead <= 14e-3 or abs(ld.y_m) <= outer:
            raise _Reject(f"the {side} lobe is not anterolateral to the trachea")
        car = d.carotids[side]
        if abs(car.y_m) <= abs(ld.y_m) or car.centre_depth_m <= ld.centre_depth_m:
            raise _Reject(f"the {side} carotid is not postero-lateral to the lobe")
        if abs(ld.y_m) > 0.6 * neck.semi_axis_y_m or _face_gap_mm(neck, ld.y_m) > MAX_FACE_GAP_MM:
            raise _Reject(f"a probe on the skin over the {side} lobe cannot couple")


def _ground_truth(phantom, fine: bool) -> dict[str, Any]:
    from rsv_drake.phantom.ground_truth import thyroid_ground_truth

    if fine:
        return phantom.ground_truth()
    return thyroid_ground_truth(phantom, n_rays=512, n_slices=150)


def strata_of(measured: dict[str, Any], thyroid_ml: float) -> list[str]:
    """The strata (:data:`STRATA`) a neck belongs to, in :data:`STRATA` order."""
    values = {**measured, "thyroid_ml": thyroid_ml}
    out = []
    for name, (key, op, threshold) in STRATA.items():
        v = values[key]
        if (op == "<=" and v <= threshold) or (op == ">=" and v >= threshold):
            out.append(name)
    return out


def draw_neck(seed: int, index: int, *, attempts: int = 60, fine: bool = True) -> SampledNeck:
    """Neck ``index`` of the population of ``seed``, validated and measured.

    Args:
        seed: the population's seed.
        index: the neck's index; its draws come from ``default_rng([seed, STREAM, index])``
            alone, so it does not depend on how many necks are drawn.
        attempts: candidates drawn before giving up with RsvError.
        fine: report the ground truth of ``Phantom.ground_truth()``; False: a coarser
            quadrature (about 1e-5 relative, four times faster), for tests. Acceptance never
            depends on it (the 2:1 check uses the coarse one).

    Returns:
        The :class:`SampledNeck`.
    """
    from rsv_drake.phantom.anatomy import Phantom
    from rsv_drake.phantom.definition import parse_definition

    rng = np.random.default_rng([seed, STREAM, index])
    name = neck_name(seed, index)
    rejected: list[str] = []
    for attempt in range(1, attempts + 1):
        try:
            data = draw_definition(rng, name)
            phantom = Phantom(parse_definition(copy.deepcopy(data), source=f"{name} (drawn)"))
            m = measure(phantom)
            _check(phantom, m)
            gt = _ground_truth(phantom, False)
            lobes_ml = gt["lobes_ml"]
            ratio = max(lobes_ml.values()) / min(lobes_ml.values())
            if ratio > MAX_VOLUME_RATIO:
                raise _Reject(f"the lobe volumes differ {ratio:.2f}:1")
        except (_Reject, RsvError) as exc:
            rejected.append(str(exc))
            continue
        if fine:
            gt = _ground_truth(phantom, True)
        m["volume_ratio"] = ratio
        m["enlarged"] = data["description"].startswith("Random adult neck (enlarged")
        gt = {k: gt[k] for k in ("thyroid_ml", "lobes_ml", "isthmus_ml")}
        return SampledNeck(
            index=index,
            name=name,
            definition=data,
            phantom=phantom,
            measured=m,
            ground_truth=gt,
            strata=strata_of(m, gt["thyroid_ml"]),
            attempts=attempt,
            rejected=rejected,
        )
    raise RsvError(
        f"no valid neck for {name} in {attempts} draws (the last: {rejected[-1]}); "
        "try another --seed"
    )


def sample_population(n: int, seed: int, *, fine: bool = True, progress=None) -> list[SampledNeck]:
    """Necks 0 .. n-1 of the population of ``seed`` (:func:`draw_neck`).

    Args:
        n: how many necks (at least 1).
        seed: the population's seed (0 .. 2**32 - 1).
        fine: see :func:`draw_neck`.
        progress: called with each :class:`SampledNeck` as it is drawn.
    """
    if int(n) != n or n < 1:
        raise RsvError(f"the number of necks must be a whole number of at least 1, got {n}")
    if int(seed) != seed or not 0 <= seed <= 2**32 - 1:
        raise RsvError(f"the seed must be a whole number from 0 to 2**32 - 1, got {seed}")
    out = []
    for i in range(int(n)):
        neck = draw_neck(int(seed), i, fine=fine)
        if progress is not None:
            progress(neck)
        out.append(neck)
    return out


# ---------------------------------------------------------------------------------------------
# Files


def definition_yaml(neck: SampledNeck, seed: int) -> str:
    """The neck's definition as YAML text with a header saying how it was drawn."""
    import yaml

    m, gt = neck.measured, neck.ground_truth
    tops = m["lobe_top_mm"]
    header = [
        f"# Drawn by `rsv phantom sample --seed {seed}`: neck {neck.index} of the population",
        "# (rsv_drake/phantom/population.py; the same seed and index draw the same neck).",
        f"# Measured: lobe tops R {tops['right']:.1f} mm, L {tops['left']:.1f} mm under the "
        f"skin; thyroid {gt['thyroid_ml']:.2f} ml (R {gt['lobes_ml']['right']:.2f}, "
        f"L {gt['lobes_ml']['left']:.2f}); strata: {', '.join(neck.strata) or 'none'}.",
        "# Format rsv-phantom/1 (see phantom/cirs074.yaml); millimetres and degrees.",
    ]
    body = yaml.safe_dump(neck.definition, sort_keys=False, default_flow_style=None, width=100)
    return "\n".join(header) + "\n" + body


def population_paths(out_dir, n: int, seed: int) -> list:
    """The files ``rsv phantom sample`` writes into ``out_dir``: each neck's YAML, then
    ``population.json``."""
    from pathlib import Path

    out_dir = Path(out_dir)
    return [out_dir / f"{neck_name(seed, i)}.yaml" for i in range(n)] + [
        out_dir / "population.json"
    ]


def population_summary(necks: list[SampledNeck], seed: int) -> dict[str, Any]:
    """The ``population.json`` document: thresholds, per-neck records, distribution figures."""
    vols = np.array([k.ground_truth["thyroid_ml"] for k in necks])
    tops = np.array([k.measured["lobe_top_mm_min"] for k in necks])
    counts = {s: sum(s in k.strata for k in necks) for s in STRATA}
    return {
        "format": "rsv-population/1",
        "generator": "rsv_drake.phantom.population",
        "seed": seed,
        "stream": STREAM,
        "n": len(necks),
        "strata_thresholds": {
            s: {"value": k, "op": op, "threshold": t} for s, (k, op, t) in STRATA.items()
        },
        "summary": _rounded(
            {
                "thyroid_ml": _quantiles(vols),
                "lobe_top_mm_min": _quantiles(tops),
                "strata": counts,
            }
        ),
        "necks": [k.record() for k in necks],
    }


def _quantiles(v: np.ndarray) -> dict[str, float]:
    q = np.percentile(v, [0, 25, 50, 75, 100])
    return dict(zip(("min", "q25", "median", "q75", "max"), (float(x) for x in q), strict=True))
