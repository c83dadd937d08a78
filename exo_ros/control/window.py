"""A fixed-size ring of timed values and its percentiles over a recent span (no ROS, no numpy).

The loop adds one value per tick (`add`: two list stores and an index step, no allocation
once the ring is full), the diagnostics ask for p50 / p99 / max over the last second
(`stats`: the sort happens there, at a few Hz, outside the loop). The ring holds `capacity`
values; older ones are overwritten, so size it for the highest rate times the span.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class WindowStats:
    """Nearest-rank percentiles of the values in a span, and how many there were."""

    count: int
    p50: float
    p99: float
    max: float


def nearest_rank(ordered: list[float], fraction: float) -> float:
    """The nearest-rank percentile of an ascending list: the smallest value with at least
    `fraction` of the values at or below it (always one of the values, never interpolated).
    """
    if not ordered:
        raise ValueError("no values")
    rank = max(math.ceil(fraction * len(ordered)), 1)
    return ordered[min(rank, len(ordered)) - 1]


class TimedRing:
    """The last `capacity` (time, value) pairs; times must not decrease."""

    __slots__ = ("_next", "_times", "_values", "capacity", "total")

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"capacity {capacity}: at least 1")
        self.capacity = capacity
        self._times = [-math.inf] * capacity
        self._values = [math.nan] * capacity
        self._next = 0
        self.total = 0  # values ever added

    def add(self, t: float, value: float) -> None:
        """Store `value` seen at `t` (the loop's hot path: constant time, no allocation)."""
        i = self._next
        self._times[i] = t
        self._values[i] = value
        self._next = i + 1 if i + 1 < self.capacity else 0
        self.total += 1

    def recent(self, now: float, span: float) -> list[float]:
        """The values with `now − span < t ≤ now`, oldest first."""
        start = self._next
        times = self._times[start:] + self._times[:start]
        values = self._values[start:] + self._values[:start]
        return [v for t, v in zip(times, values, strict=True) if now - span < t <= now]

    def stats(self, now: float, span: float) -> WindowStats | None:
        """p50 / p99 / max of the finite values in the span; None when there is none."""
        ordered = sorted(v for v in self.recent(now, span) if math.isfinite(v))
        if not ordered:
            return None
        return WindowStats(len(ordered), nearest_rank(ordered, 0.50),
                           nearest_rank(ordered, 0.99), ordered[-1])
