"""Safety rules of the scan, as a plain function of what a real system measures.

Rules (defaults from ../shared/facts/clinical.md and the issue):

- probe force: above ``force_hold_n`` (15 N) hold the pose and retract; above ``force_stop_n``
  (25 N) stop;
- workspace: the probe origin must stay inside an axis-aligned box in the world (around the neck);
  leaving it stops;
- joints: positions within ``joint_margin_rad`` of a limit, or speeds above
  ``velocity_fraction`` of the limit, stop;
- stale robot status: no status for ``status_hold_periods`` periods (3 x 5 ms) holds; for
  ``status_stop_s`` (100 ms) stops and retracts;
- stale images: no new frame for ``image_pause_s`` (0.5 s) pauses the sweep;
- an external stop input stops.

The result is the most severe action with every cause that applies; the supervisor system latches
stops (a stop is never cleared by the rules getting quiet again).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np


class Action(IntEnum):
    NONE = 0
    PAUSE = 1  # stop advancing the sweep, keep contact
    HOLD = 2  # hold the current pose
    RETRACT = 3  # hold, then lift the probe off along -z
    STOP = 4  # stop: hold position with brakes-on semantics (no further motion)


@dataclass
class SafetyLimits:
    force_hold_n: float = 15.0
    force_stop_n: float = 25.0
    workspace_min_m: list[float] = field(default_factory=lambda: [-np.inf] * 3)
    workspace_max_m: list[float] = field(default_factory=lambda: [np.inf] * 3)
    joint_lower_rad: list[float] = field(default_factory=list)
    joint_upper_rad: list[float] = field(default_factory=list)
    joint_velocity_limit_rad_s: list[float] = field(default_factory=list)
    joint_margin_rad: float = 0.035  # 2 degrees
    velocity_fraction: float = 0.9
    status_period_s: float = 0.005
    status_hold_periods: int = 3
    status_stop_s: float = 0.1
    image_pause_s: float = 0.5


@dataclass(frozen=True)
class SafetyInputs:
    time_s: float
    force_n: float  # contact force along probe z
    p_WP: np.ndarray  # probe origin in world (m)
    q: np.ndarray
    v: np.ndarray
    last_status_time_s: float
    last_image_time_s: float  # host/sim time at which the last new frame arrived
    external_stop: bool = False


@dataclass(frozen=True)
class SafetyVerdict:
    action: Action
    causes: tuple[str, ...]


def evaluate_safety(inputs: SafetyInputs, limits: SafetyLimits) -> SafetyVerdict:
    """All rules at once; the action is the most severe that applies."""
    causes: list[tuple[Action, str]] = []
    f = inputs.force_n
    if not np.isfinite(f):
        causes.append((Action.STOP, "force estimate is not finite"))
    elif f > limits.force_stop_n:
        causes.append((Action.STOP, f"force {f:.1f} N above stop limit {limits.force_stop_n} N"))
    elif f > limits.force_hold_n:
        causes.append((Action.RETRACT, f"force {f:.1f} N above hold limit {limits.force_hold_n} N"))
    p = np.asarray(inputs.p_WP, float)
    lo, hi = np.asarray(limits.workspace_min_m), np.asarray(limits.workspace_max_m)
    if not np.all(np.isfinite(p)) or np.any(p < lo) or np.any(p > hi):
        causes.append((Action.STOP, f"probe at {np.round(p, 3).tolist()} left the workspace box"))
    q, v = np.asarray(inputs.q, float), np.asarray(inputs.v, float)
    if limits.joint_lower_rad:
        lower = np.asarray(limits.joint_lower_rad) + limits.joint_margin_rad
        upper = np.asarray(limits.joint_upper_rad) - limits.joint_margin_rad
        bad = np.flatnonzero((q < lower) | (q > upper) | ~np.isfinite(q))
        if bad.size:
            causes.append((Action.STOP, f"joint {bad[0] + 1} within its limit margin"))
    if limits.joint_velocity_limit_rad_s:
        vmax = limits.velocity_fraction * np.asarray(limits.joint_velocity_limit_rad_s)
        bad = np.flatnonzero((np.abs(v) > vmax) | ~np.isfinite(v))
        if bad.size:
            causes.append((Action.STOP, f"joint {bad[0] + 1} speed above its limit"))
    status_age = inputs.time_s - inputs.last_status_time_s
    if status_age >= limits.status_stop_s - 1e-9:  # at the limit, not a rounding after it
        causes.append((Action.STOP, f"no robot status for {status_age * 1e3:.0f} ms"))
    elif status_age > limits.status_hold_periods * limits.status_period_s + 1e-9:  # not at ==
        causes.append((Action.HOLD, f"robot status late by {status_age * 1e3:.0f} ms"))
    image_age = inputs.time_s - inputs.last_image_time_s
    if image_age >= limits.image_pause_s:
        causes.append((Action.PAUSE, f"no image for {image_age:.2f} s"))
    if inputs.external_stop:
        causes.append((Action.STOP, "external stop"))
    if not causes:
        return SafetyVerdict(Action.NONE, ())
    action = max(a for a, _ in causes)
    return SafetyVerdict(action, tuple(c for _, c in sorted(causes, key=lambda x: -x[0])))
