"""Thyroid presence over the last second (paper: "present if the segmentation of all images
received in the last second contain thyroid")."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field


@dataclass
class PresenceWindow:
    """Sliding window of (image time, thyroid present) pairs.

    ``present(t)`` is True only when every frame of the last ``window_s`` contains thyroid.
    Fewer frames than ``min_frames`` (e.g. right after a start or after lost images) count as not
    yet decided and return None.
    """

    window_s: float = 1.0
    min_frames: int = 5
    _frames: deque = field(default_factory=deque)

    def __deepcopy__(self, memo):
        # The (time, flag) pairs are immutable: a copy needs a new deque only.
        return PresenceWindow(self.window_s, self.min_frames, deque(self._frames))

    def add(self, image_time: float, present: bool) -> None:
        if self._frames and image_time <= self._frames[-1][0]:
            return  # the same frame seen again (or out of order): ignore
        self._frames.append((float(image_time), bool(present)))

    def clear(self) -> None:
        self._frames.clear()

    def present(self, now: float) -> bool | None:
        while self._frames and self._frames[0][0] < now - self.window_s:
            self._frames.popleft()
        if len(self._frames) < self.min_frames:
            return None
        return all(flag for _, flag in self._frames)
