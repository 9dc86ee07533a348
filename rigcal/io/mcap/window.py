"""The time window: which depth frames to read, by MCAP log time.

``start`` / ``end`` are both inclusive. A float (or an int below 10**15) is
seconds from the start of the recording (its earliest log time); an int >= 10**15
is an absolute time in nanoseconds since the Unix epoch.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ...errors import InputError
from .container import Container
from .text import seconds_text

ABSOLUTE_NS = 10**15  # window values at or above this are absolute nanoseconds


@dataclass
class Window:
    """A log-time window (``None``: open at that end) and how it reads in messages."""

    lo: int | None  # absolute log time ns, inclusive
    hi: int | None
    text: str

    def contains(self, t: int) -> bool:
        return (self.lo is None or t >= self.lo) and (self.hi is None or t <= self.hi)

    def contains_any(self, times: np.ndarray) -> bool:
        """Whether any of the log times ``times`` is in the window."""
        inside = np.ones(len(times), dtype=bool)
        if self.lo is not None:
            inside &= times >= self.lo
        if self.hi is not None:
            inside &= times <= self.hi
        return bool(inside.any())


def make_window(start, end, rec_start: int | None, path: Path) -> Window:
    """The window of ``start`` / ``end`` (see the module doc) for a recording starting at ``rec_start``."""

    def resolve(value, which: str) -> int | None:
        if value is None:
            return None
        if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
            raise InputError(f"must be a number (seconds, or absolute ns), got {value!r}", file=path, field=which)
        if not np.isfinite(value):
            raise InputError(f"must be finite, got {value}", file=path, field=which)
        if isinstance(value, (int, np.integer)) and value >= ABSOLUTE_NS:
            return int(value)
        if value < 0:
            raise InputError(f"is {value} s: seconds from the recording start cannot be negative", file=path, field=which)
        return int(round(float(value) * 1e9)) + (rec_start or 0)

    lo, hi = resolve(start, "start"), resolve(end, "end")
    if lo is not None and hi is not None and hi < lo:
        raise InputError(f"the time window ends before it starts ({start} > {end})", file=path, field="start/end")

    def show(v, ns) -> str:
        if v is None:
            return "…"
        return seconds_text(ns - (rec_start or 0)) if rec_start is not None else str(v)

    return Window(lo, hi, f"{show(start, lo)}–{show(end, hi)}")


def span_text(box: Container) -> str:
    """How long the recording is, for messages about an empty window."""
    if box.start_ns is None:
        return "the recording has no messages"
    return f"the recording spans 0.00–{seconds_text(box.end_ns - box.start_ns)}"
