"""A progress bar on stderr for long loops (runs, sweeps): drawn on a terminal only."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class Progress:
    """A progress bar on ``stream`` (default stderr) when it is a terminal; silent otherwise.

    Call it as ``progress(done, total)``; it redraws at most every 0.1 s and ends the line when
    ``done == total``. ``unit`` names what is counted (``step``, ``analysis``).
    """

    def __init__(self, label: str, stream: TextIO | None = None, unit: str = "step"):
        self.stream = stream or sys.stderr
        self.enabled = self.stream.isatty()
        self.label = label
        self.unit = unit
        self._last = -1.0
        self._t0 = time.perf_counter()
        self._first: tuple[int, float] | None = None  # (done, time) of the first call

    def __call__(self, done: int, total: int) -> None:
        if not self.enabled:
            return
        frac = done / total if total else 1.0
        now = time.perf_counter()
        if self._first is None:
            self._first = (done, now)
        if done != total and now - self._last < 0.1:
            return
        self._last = now
        width = 30
        bar = "#" * int(frac * width) + "-" * (width - int(frac * width))
        eta = self.eta(done, total, now)
        shown = "    ?" if eta is None else f"{eta:5.1f}s"
        self.stream.write(f"\r{self.label} [{bar}] {frac:6.1%} {self.unit} {done}/{total} eta {shown}")
        if done == total:
            self.stream.write("\n")
        self.stream.flush()

    def eta(self, done: int, total: int, now: float) -> float | None:
        """Seconds left at the rate since the first call (what was done before it, e.g. the
        analyses of a resumed sweep, does not count); None until one item has been done."""
        if self._first is None:
            return None
        d0, t0 = self._first
        if done <= d0 or now <= t0:
            return 0.0 if done >= total else None
        return (total - done) * (now - t0) / (done - d0)
