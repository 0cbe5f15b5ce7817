"""Events: what the guidance and the safety supervisor report, as typed records.

An :class:`Event` is ``(time, kind, lobe, fields)``: a rotation carries ``alpha_deg``, a centering
correction ``y_corr_mm`` and ``case``, a safety trip its ``action`` and ``causes``. Reports, the
recording and the studies read the fields; :meth:`Event.describe` is the one place that turns them
into words for people. The recording stores an event as one JSON object ``{t, kind, lobe,
**fields}`` (:meth:`Event.to_record`, :func:`event_from_record`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

# Field names in the order people read them, with the unit shown after the value.
_UNITS = {
    "alpha_deg": " deg",
    "y_corr_mm": " mm",
    "force_n": " N",
    "n_steps": "",
}


@dataclass(frozen=True)
class Event:
    """One event of a run.

    Attributes:
        time: simulation (or, on hardware, the loop's) time of the event (s).
        kind: what happened: ``first_end``, ``second_end``, ``recording_start``,
            ``recording_stop``, ``rotation``, ``centering``, ``warning``, ``travel_limit``,
            ``contact``, ``paused``, ``resumed``, ``aborted``, ``done``; the supervisor's
            ``safety_<action>`` and ``safety_clear``.
        lobe: index of the lobe in scan order, -1 for events of no lobe (safety).
        fields: the event's values by name (numbers, strings, lists of strings); JSON-able.
    """

    time: float
    kind: str
    lobe: int = -1
    fields: dict[str, Any] = field(default_factory=dict)

    def get(self, name: str, default: Any = None) -> Any:
        """The field ``name``, or ``default``."""
        return self.fields.get(name, default)

    def describe(self) -> str:
        """The fields in words, for a report line (``alpha 5.0 deg``, ``causes: ...``)."""
        return describe_fields(self.fields)

    def to_record(self) -> dict:
        """The JSON object the recording and the reports store: ``{t, kind, lobe, **fields}``."""
        return {"t": float(self.time), "kind": self.kind, "lobe": int(self.lobe), **self.fields}


def describe_fields(fields: dict) -> str:
    """Words for an event's fields (see :meth:`Event.describe`)."""
    parts = []
    for name, value in fields.items():
        if isinstance(value, float):
            text = f"{value:.2f}".rstrip("0").rstrip(".") if abs(value) < 1e6 else f"{value:g}"
            parts.append(
                f"{name.removesuffix('_deg').removesuffix('_mm').removesuffix('_n')} "
                f"{text}{_UNITS.get(name, '')}"
            )
        elif isinstance(value, list | tuple):
            parts.append(f"{name}: {'; '.join(str(v) for v in value)}")
        else:
            parts.append(f"{name}: {value}")
    return ", ".join(parts)


def event_from_record(record: dict) -> Event:
    """The :class:`Event` of a stored record (:meth:`Event.to_record`)."""
    fields = {k: v for k, v in record.items() if k not in ("t", "kind", "lobe")}
    return Event(float(record["t"]), str(record["kind"]), int(record.get("lobe", -1)), fields)
