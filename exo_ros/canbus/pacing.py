"""When `can_driver` writes a command's frames: as the command arrives, within a frame budget.

In the separate-process arrangement a command that waits for the driver's next cycle waits half
a period on average (the controller's and the driver's timers are not synchronised). Writing it
from the subscription callback removes that wait; the budget keeps the bus at one frame per
motor per cycle period, whatever the publisher does (a faster controller, or the backlog DDS
delivers at once after a stall).

The budget is the generic cell rate algorithm (ITU-T I.371, the leaky bucket as a virtual
schedule): emission interval = the cycle period, tolerance = 3/4 of it. A command arriving up
to 3/4 of a period "early" (arrival jitter) is written at once; over any stretch of time of n
periods there are at most n + 1 such writes. The cycle timer still reads the replies and runs
the watchdogs every period; it writes only what the arrivals did not: a command the budget
held back (within the same budget), or every cycle once no command has been written on
arrival for `takeover` periods (the commands stopped: zero torque once they are stale, as
before).

Scalar, no ROS, no bus: the driver node asks, `MotorDriver.write` writes.
"""

from __future__ import annotations

import math

__all__ = ["WritePacer"]


class WritePacer:
    """Decides, per command arrival and per cycle, whether the frames go out now."""

    def __init__(self, period: float, tolerance: float = 0.75, takeover: float = 1.5) -> None:
        """`period`: the driver's cycle period (s); `tolerance` (how early a write may come,
        for arrival jitter) and `takeover` in periods.
        """
        if not (math.isfinite(period) and period > 0.0):
            raise ValueError(f"WritePacer period={period!r} must be > 0 s")
        if not 0.0 <= tolerance < 1.0 or not takeover >= 1.0:
            raise ValueError("WritePacer: tolerance in [0, 1) and takeover >= 1 period")
        self.period = period
        self._tolerance = tolerance * period
        self._takeover = takeover * period
        self._next = -math.inf  # the virtual schedule's next write time
        self._last_arrival_write = -math.inf
        #: A command accepted but held back by the budget: a cycle writes it.
        self.pending = False

    def _conforms(self, now: float) -> bool:
        return now >= self._next - self._tolerance

    def _take(self, now: float) -> None:
        self._next = max(now, self._next) + self.period
        self.pending = False

    def on_arrival(self, now: float) -> bool:
        """A command was accepted at `now` (s, monotonic): True = write it now (counted)."""
        if not self._conforms(now):
            self.pending = True
            return False
        self._take(now)
        self._last_arrival_write = now
        return True

    def cycle_writes(self, now: float) -> bool:
        """The cycle at `now`: True = write this cycle. Every cycle once no command has been
        written on arrival for `takeover` periods; else only a command held back, when the
        budget allows.
        """
        if now - self._last_arrival_write >= self._takeover or (
                self.pending and self._conforms(now)):
            self._take(now)
            return True
        return False
