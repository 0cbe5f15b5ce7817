"""Simulated operators of the user study: experts and non-experts, for both methods.

The paper's study (Sec. IV-C): 12 volunteers, 5 ultrasound experts and 7 non-experts, each did
the conventional 2D method and the robotic method three times on the CIRS 074 phantom.

- Conventional: "volunteers were asked to measure the longest line in all three directions of both
  thyroid lobes in their chosen 2D US images"; V = c m1 m2 m3 per lobe with c = 0.48.
- Robotic: "the volunteers placed the US probe on the phantom in a way that the thyroid lobe was
  visible and relatively centered. The robot then scanned the lobe".

That is all the paper says about operator behaviour. Every numeric parameter below is therefore an
ASSUMPTION of this reproduction (none is fitted to the paper's Table II): each field's comment
states what it models and why its value is plausible. Experts differ from non-experts by searching
more thoroughly for the largest section, holding the probe more precisely, placing calipers closer
to the boundary, and by knowing how to measure a lobe longer than the probe's field of view (the
length across two frames joined at a landmark, as a scanner's dual-image mode allows); a
non-expert measures what the screen shows. Caliper errors of about a millimetre are the order of
the inter-observer differences of 2D thyroid measurements; pose errors of a few millimetres and
degrees are the order of a hand-held probe's steadiness. A systematic per-operator caliper bias
(drawn once per operator) gives operators their own style, so repetitions of one operator agree
better than different operators.

All poses are in the phantom frame N; see :mod:`rsv_drake.apps.studies.conventional` for how these
parameters enter the measurement.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

from rsv_drake.guidance.placement import OperatorModel

GROUPS = ("experts", "non_experts")
GROUP_SIZES = {"experts": 5, "non_experts": 7}  # paper: 12 volunteers, 5 experts, 7 non-experts
REPETITIONS = 3  # paper: "each volunteer performed the conventional and the proposed method
# three times"
ELLIPSOID_C = 0.48  # paper Eq. (ellipsoid): "c = 0.48 is the commonly used correction factor"


@dataclass(frozen=True)
class ConventionalBehaviour:
    """How an operator of one group measures a lobe on 2D frames (assumptions; module docstring).

    Lengths in mm, angles in degrees, SDs of zero-mean normal errors unless stated.
    """

    # Transverse view: the operator slides the probe along the neck over the lobe and keeps the
    # frame that looks largest. Frames compared, spread evenly over +-search_half_range_mm around
    # the lobe centre (a thorough search compares more frames over a wider range).
    transverse_candidates: int
    search_half_range_mm: float
    # Longitudinal view: frames compared, spread over +-longitudinal_search_mm across the neck.
    longitudinal_candidates: int
    longitudinal_search_mm: float
    # Hand-held pose errors per frame: probe position across its image plane's normal, rotation
    # out of the intended plane (heel-toe: an oblique section), rotation about the beam (a
    # longitudinal plane not along the lobe's axis).
    position_sd_mm: float
    oblique_sd_deg: float
    yaw_sd_deg: float
    # Relative SD of the operator's visual judgement of which frame shows the larger section.
    area_perception_sd: float
    # Calipers: each of a line's two calipers lands caliper_bias_mm inside the boundary on
    # average (the bright capsule/halo drawn as outside the gland), plus a personal bias (drawn
    # once per operator, SD caliper_bias_between_sd_mm) and a per-caliper error caliper_sd_mm.
    caliper_bias_mm: float
    caliper_bias_between_sd_mm: float
    caliper_sd_mm: float
    # A lobe longer than the field of view: measured across two frames (each showing one pole)
    # joined at a landmark with error join_sd_mm, or (False) only the visible part is measured.
    extended_length: bool
    join_sd_mm: float
    # Probe pressed this far into the skin (gentle pressure, as taught for thyroid sonography).
    press_mm: float = 2.0

    def to_dict(self) -> dict:
        return asdict(self)


# Experts: a thorough search, steady hands, calipers on the boundary, extended lengths.
EXPERT_CONVENTIONAL = ConventionalBehaviour(
    transverse_candidates=7,
    search_half_range_mm=12.0,
    longitudinal_candidates=5,
    longitudinal_search_mm=4.0,
    position_sd_mm=1.5,
    oblique_sd_deg=3.0,
    yaw_sd_deg=4.0,
    area_perception_sd=0.05,
    caliper_bias_mm=0.3,
    caliper_bias_between_sd_mm=0.3,
    caliper_sd_mm=0.5,
    extended_length=True,
    join_sd_mm=2.0,
)

# Non-experts: a short search, less steady hands, calipers further inside the boundary, and the
# length of what the screen shows.
NON_EXPERT_CONVENTIONAL = ConventionalBehaviour(
    transverse_candidates=3,
    search_half_range_mm=6.0,
    longitudinal_candidates=2,
    longitudinal_search_mm=4.0,
    position_sd_mm=3.0,
    oblique_sd_deg=8.0,
    yaw_sd_deg=10.0,
    area_perception_sd=0.15,
    caliper_bias_mm=1.0,
    caliper_bias_between_sd_mm=0.6,
    caliper_sd_mm=1.2,
    extended_length=False,
    join_sd_mm=0.0,
)

# Initial placement before the robotic scan (guidance.placement.OperatorModel). Its defaults
# (offsets SD 5 mm, yaw SD 5 deg, tilt SD 6 deg) stand for the ablation's recorded placements by
# mixed users; experts place more precisely, non-experts less.
EXPERT_PLACEMENT = OperatorModel(
    offset_sd_mm=3.0,
    offset_max_mm=6.0,
    yaw_sd_deg=3.0,
    yaw_max_deg=6.0,
    tilt_sd_deg=4.0,
    tilt_max_deg=8.0,
)
NON_EXPERT_PLACEMENT = OperatorModel(
    offset_sd_mm=7.0,
    offset_max_mm=14.0,
    yaw_sd_deg=7.0,
    yaw_max_deg=14.0,
    tilt_sd_deg=8.0,
    tilt_max_deg=16.0,
)

CONVENTIONAL = {"experts": EXPERT_CONVENTIONAL, "non_experts": NON_EXPERT_CONVENTIONAL}
PLACEMENT = {"experts": EXPERT_PLACEMENT, "non_experts": NON_EXPERT_PLACEMENT}


def operator_model_dict(model: OperatorModel) -> dict:
    """An OperatorModel as plain JSON-able fields."""
    return asdict(model)


def parameters_table() -> list[dict]:
    """Every operator parameter per group (for the report): name, experts, non_experts."""
    rows = []
    for name, value in EXPERT_CONVENTIONAL.to_dict().items():
        rows.append(
            {
                "method": "conventional",
                "parameter": name,
                "experts": value,
                "non_experts": getattr(NON_EXPERT_CONVENTIONAL, name),
            }
        )
    for name, value in asdict(EXPERT_PLACEMENT).items():
        rows.append(
            {
                "method": "robotic placement",
                "parameter": name,
                "experts": value,
                "non_experts": getattr(NON_EXPERT_PLACEMENT, name),
            }
        )
    return rows
