"""Transform chains: compose named per-frame and static transforms, as PLUS's repository does.

Transforms are named ``<From>To<To>`` (``ProbeToTracker``); a chain from frame A to frame B is found
by breadth-first search over the known transforms and their inverses, e.g.
``ImageToReference = inv(ReferenceToTracker) @ ProbeToTracker @ ImageToProbe``.
"""

from __future__ import annotations

import re
from collections import deque

import numpy as np

from rsv_drake.errors import RsvError

_NAME = re.compile(r"^([A-Z0-9][A-Za-z0-9]*?)To([A-Z0-9][A-Za-z0-9]*)$")


def split_name(name: str) -> tuple[str, str]:
    """``"ProbeToTracker"`` -> ``("Probe", "Tracker")``."""
    m = _NAME.match(name)
    if m is None:
        raise RsvError(f"transform name {name!r} is not of the form <From>To<To>")
    return m.group(1), m.group(2)


def resolve_chain(
    source: str,
    target: str,
    per_frame: dict[str, np.ndarray],
    per_frame_ok: dict[str, np.ndarray],
    static: dict[str, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Compose ``<source>To<target>`` for every frame.

    Args:
        source, target: coordinate frame names (``"Image"``, ``"Reference"``).
        per_frame: name -> (N, 4, 4) transforms; per_frame_ok: name -> (N,) bool statuses.
        static: name -> 4x4 transforms valid for every frame (e.g. from a PLUS configuration);
            a static transform wins over a per-frame one of the same name.

    Returns:
        (N, 4, 4) matrices and (N,) bool validity (False where any link is INVALID).
    """
    static = static or {}
    n = next(iter(per_frame.values())).shape[0] if per_frame else 1
    edges: dict[str, list[tuple[str, str, bool]]] = {}
    names = {**{k: False for k in per_frame}, **{k: True for k in static}}
    for name in names:
        a, b = split_name(name)
        edges.setdefault(a, []).append((b, name, False))
        edges.setdefault(b, []).append((a, name, True))
    if source == target:
        return np.tile(np.eye(4), (n, 1, 1)), np.ones(n, dtype=bool)
    prev: dict[str, tuple[str, str, bool]] = {}
    queue = deque([source])
    seen = {source}
    while queue:
        node = queue.popleft()
        for nxt, name, inverse in edges.get(node, []):
            if nxt not in seen:
                seen.add(nxt)
                prev[nxt] = (node, name, inverse)
                queue.append(nxt)
    if target not in prev:
        known = ", ".join(sorted(names)) or "none"
        raise RsvError(
            f"no chain of transforms from {source} to {target} (known: {known}); "
            "give --plus-config with the calibration or choose another --reference-frame"
        )
    out = np.tile(np.eye(4), (n, 1, 1))
    ok = np.ones(n, dtype=bool)
    node = target
    while node != source:
        parent, name, inverse = prev[node]
        if name in static:
            m = np.broadcast_to(static[name], (n, 4, 4))
            good = np.ones(n, dtype=bool)
        else:
            m = per_frame[name]
            good = per_frame_ok[name]
        if inverse:
            m = _safe_inv(m, good)
        out = out @ m  # chain built from the target end: out = T_node<-... @ m
        ok &= good
        node = parent
    return out, ok


def _safe_inv(m: np.ndarray, good: np.ndarray) -> np.ndarray:
    inv = np.tile(np.eye(4), (m.shape[0], 1, 1))
    usable = good & np.all(np.isfinite(m), axis=(1, 2))
    if usable.any():
        inv[usable] = np.linalg.inv(m[usable])
    return inv
