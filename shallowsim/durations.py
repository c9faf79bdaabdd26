"""Durations as people read them on a progress line or in a warning."""
from __future__ import annotations


def hms(seconds: float) -> str:
    """h:mm:ss, or --:-- while the duration is not known yet (NaN or infinite)."""
    if seconds != seconds or seconds == float("inf"):
        return "--:--"
    seconds = int(round(seconds))
    return f"{seconds // 3600:d}:{seconds % 3600 // 60:02d}:{seconds % 60:02d}"
