"""How the MCAP reader words things: durations, shortened lists, natural order of names."""

from __future__ import annotations

from ...rig import natural_key  # noqa: F401  (the readers' one order of camera names)


def seconds_text(ns: float) -> str:
    return f"{ns / 1e9:.2f} s"


def list_text(items, limit: int = 12) -> str:
    """``a, b, c and 4 more``: at most ``limit`` items, comma-separated."""
    items = list(items)
    more = f" and {len(items) - limit} more" if len(items) > limit else ""
    return ", ".join(items[:limit]) + more
