"""One line of progress on stderr, for terminals and for logs alike.

On a terminal the line is redrawn in place (``\\r``). Anywhere else (a log file, a pipe, CI, a
batch job) redrawing would glue hundreds of updates into one line, so each update is a line of
its own, at most one every ``every_s`` seconds of wall time, and the last update is always
written at :meth:`ProgressLine.close`. ``RSV_PROGRESS_EVERY_S`` overrides ``every_s`` off a
terminal (``0``: every update, as the two-process runners read the scan's clock from it).
"""

from __future__ import annotations

import os
import sys
import time

PROGRESS_EVERY_ENV = "RSV_PROGRESS_EVERY_S"


class ProgressLine:
    def __init__(self, *, enabled: bool = True, every_s: float = 5.0, stream=None):
        self.enabled = enabled
        self.stream = sys.stderr if stream is None else stream
        isatty = getattr(self.stream, "isatty", None)
        self.terminal = bool(isatty and isatty())
        self.every_s = every_s
        if not self.terminal and os.environ.get(PROGRESS_EVERY_ENV):
            try:
                self.every_s = max(0.0, float(os.environ[PROGRESS_EVERY_ENV]))
            except ValueError:
                pass  # not a number: the caller's interval
        self._last_wall: float | None = None
        self._pending: str | None = None
        self._width = 0

    def show(self, text: str) -> None:
        if not self.enabled:
            return
        if self.terminal:
            pad = " " * max(0, self._width - len(text))
            self._width = len(text)
            print(f"\r{text}{pad}", end="", file=self.stream, flush=True)
            self._pending = ""
            return
        now = time.monotonic()
        if self._last_wall is None or now - self._last_wall >= self.every_s:
            print(text, file=self.stream, flush=True)
            self._last_wall, self._pending = now, None
        else:
            self._pending = text

    def break_line(self) -> None:
        """End a redrawn line on a terminal, so that another line can be printed below it."""
        if self.enabled and self.terminal and self._pending is not None:
            print(file=self.stream, flush=True)
            self._pending, self._width = None, 0

    def close(self) -> None:
        """End the line (terminal) or write the last update not yet written (elsewhere)."""
        if not self.enabled:
            return
        if self.terminal:
            if self._pending is not None:
                print(file=self.stream, flush=True)
        elif self._pending:
            print(self._pending, file=self.stream, flush=True)
        self._pending = None
