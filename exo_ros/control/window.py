"""A fixed-size ring of timed values and its percentiles over a recent span (no ROS, no numpy).

The loop adds one value per tick (`add`: two list stores and an index step, no allocation
once the ring is full), the diagnostics ask for p50 / p99 / max over the last second
(`stats`: the sort happens there, at a few Hz, outside the loop). The ring holds `capacity`
values; older ones are overwritten, so size it for the highest rate times the span.
`around(t)` finds the two stored pairs either side of an instant by bisection (the gait mirror's
delay line, `exo_ros.control.gait`, stores tuples of samples and interpolates between them).
`TickTimes` keeps a loop's tick times for its rate and longest period over the last second.
"""

from __future__ import annotations

import bisect
import math
import operator
from dataclasses import dataclass
from typing import Any

#: Slots `around` walks from its previous answer before it bisects instead.
AROUND_WALK = 16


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
    """The last `capacity` (time, value) pairs; times must not decrease.

    Values are floats for `stats`; `add`, `recent` and `around` take any value.
    """

    __slots__ = ("_hint", "_next", "_times", "_values", "capacity", "total")

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"capacity {capacity}: at least 1")
        self.capacity = capacity
        self._times = [-math.inf] * capacity
        self._values = [math.nan] * capacity
        self._next = 0
        self._hint = 0  # the slot `around` found last
        self.total = 0  # values ever added

    def add(self, t: float, value: Any) -> None:
        """Store `value` seen at `t` (the loop's hot path: constant time, no allocation)."""
        i = self._next
        self._times[i] = t
        self._values[i] = value
        self._next = i + 1 if i + 1 < self.capacity else 0
        self.total += 1

    def around(self, t: float) -> tuple[float, Any, float, Any] | None:
        """(t0, v0, t1, v1): the newest stored pair at or before `t` and the one after it
        (the same pair twice when `t` is the newest time); None when `t` lies outside the held
        times. No allocation; a query a few samples after the previous one (a delay line read
        once a tick) walks on from the pair found then, any other one bisects the ring.
        """
        held = self.total if self.total < self.capacity else self.capacity
        if held == 0:
            return None
        cap = self.capacity
        start = self._next if self.total >= cap else 0  # the oldest slot
        newest = self._next - 1 if self._next > 0 else cap - 1
        times = self._times
        if not times[start] <= t <= times[newest]:
            return None
        i = self._hint
        if times[start] <= times[i] <= t:  # still held, and at or before t: walk on
            for _ in range(AROUND_WALK):
                if i == newest:
                    break
                j = i + 1 if i + 1 < cap else 0
                if times[j] > t:
                    break
                i = j
            else:
                if i != newest and times[i + 1 if i + 1 < cap else 0] <= t:
                    i = self._bisect(t, start, held)
        else:
            i = self._bisect(t, start, held)
        self._hint = i
        j = i if i == newest else (i + 1 if i + 1 < cap else 0)
        return times[i], self._values[i], times[j], self._values[j]

    def _bisect(self, t: float, start: int, held: int) -> int:
        """The slot of the last held time at or before `t` (the oldest is, by the caller)."""
        k = start + self._first_after(t, start, held) - 1
        return k - self.capacity if k >= self.capacity else k

    def recent(self, now: float, span: float) -> list[Any]:
        """The values with `now − span < t ≤ now`, oldest first (found by bisection: the
        diagnostics ask for the last second of a ring that may hold several).
        """
        held = self.total if self.total < self.capacity else self.capacity
        if held == 0:
            return []
        cap = self.capacity
        start = self._next if self.total >= cap else 0  # the oldest slot
        a = start + self._first_after(now - span, start, held)
        b = start + self._first_after(now, start, held)
        values = self._values
        if a >= b:
            return []
        if b <= cap:
            return values[a:b]
        if a >= cap:
            return values[a - cap:b - cap]
        return values[a:] + values[:b - cap]

    def _first_after(self, t: float, start: int, held: int) -> int:
        """How many held times, oldest first, are at or before `t`."""
        cap, times = self.capacity, self._times
        lo, hi = 0, held
        while lo < hi:
            mid = (lo + hi) >> 1
            k = start + mid
            if times[k - cap if k >= cap else k] <= t:
                lo = mid + 1
            else:
                hi = mid
        return lo

    def stats(self, now: float, span: float) -> WindowStats | None:
        """p50 / p99 / max of the finite values in the span; None when there is none."""
        ordered = sorted(v for v in self.recent(now, span) if math.isfinite(v))
        if not ordered:
            return None
        return WindowStats(len(ordered), nearest_rank(ordered, 0.50),
                           nearest_rank(ordered, 0.99), ordered[-1])


class TickTimes:
    """A loop's tick times (ascending, monotonic s): how many fell in a recent span and the
    longest period between them, for the diagnostics.

    `add` is the loop's (an append; the oldest half goes once `keep` is exceeded), `window`
    the diagnostics' (a few Hz): it bisects to the span's start instead of scanning the whole
    history, because a scan of thousands of times inside the 1 kHz loop's thread delayed the
    next tick.
    """

    __slots__ = ("_times", "keep")

    def __init__(self, keep: int = 4000) -> None:
        if keep < 2:
            raise ValueError(f"keep {keep}: at least 2")
        self.keep = keep
        self._times: list[float] = []

    def add(self, t: float) -> None:
        """A tick at `t` (not before the previous one)."""
        self._times.append(t)
        if len(self._times) > self.keep:
            del self._times[: self.keep // 2]

    def window(self, now: float, span: float) -> tuple[int, float]:
        """(ticks with now − span ≤ t ≤ now, the longest period between two of them in s;
        NaN with fewer than two).
        """
        times = self._times
        ticks = times[bisect.bisect_left(times, now - span):bisect.bisect_right(times, now)]
        if len(ticks) < 2:
            return len(ticks), math.nan
        return len(ticks), max(map(operator.sub, ticks[1:], ticks[:-1]))
