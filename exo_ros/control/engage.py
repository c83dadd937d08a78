"""Engagement: the slave's reference joins the master's smoothly instead of stepping onto it.

When following starts (start-up, HOLD → FOLLOW when master data is fresh again, torque
returning after a fault, an e-stop or stale slave data) the master is usually somewhere else
than the slave: a seated patient's knee hangs at ~90° while the exercise starts at 45°. Fed
straight to the PD law that offset is a reference step: full torque, the shank flung up in a
fraction of a second, and the tracking watchdog counting an error nobody caused.

`EngageBlend` removes the offset over `duration` s (less for offsets under `FULL_OFFSET`) with
a cosine profile::

    r(t)  = r_m(t) + (1 − s(t)) · (q_0 − r_m(0))        s: 0 → 1, zero slope at both ends
    ṙ(t)  = ṙ_m(t) − ṡ(t) · (q_0 − r_m(0))

so the reference starts at the measured pose q_0 with the master's velocity, moves with the
master all along, and is the master exactly after `duration`. While torque is off the blend
keeps re-arming from the live pose (`rearm`), so it restarts from wherever the leg fell; while
the torque ramps in it keeps the whole offset (`postpone`): the stiffness comes up around the
pose the leg is at, and only then does the leg move. (Blending during the ramp would pile
the two up: in the closed-loop test a 45° engagement then lifts the knee as fast as a step.)
Scalar math: one call per control tick.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

#: Longest engagement accepted, s.
MAX_ENGAGE_TIME = 10.0
#: Offsets this large (rad, 20°) or larger take the whole `duration`; smaller ones blend in
#: proportionally less time (same peak speed), so a short master dropout costs no 2 s blend.
FULL_OFFSET = math.radians(20.0)


class EngageBlend:
    """Time-based removal of the slave–master offset; `duration` 0 disables it."""

    __slots__ = ("_blend", "_duration", "_offset", "_started")

    def __init__(self, duration: float) -> None:
        if not (isinstance(duration, (int, float)) and math.isfinite(duration)
                and 0.0 <= duration <= MAX_ENGAGE_TIME):
            raise ValueError(f"engage duration {duration!r} outside [0, {MAX_ENGAGE_TIME:g}] s")
        self._duration = float(duration)
        self._blend = self._duration  # this engagement's duration (≤ duration)
        self._disarm()

    @property
    def duration(self) -> float:
        """Blend duration, s."""
        return self._duration

    def rearm(self, now: float, q_measured: Sequence[float], q_ref: Sequence[float]) -> None:
        """Start (again) at `now` from the measured pose towards the reference `q_ref`.

        A non-finite pose or reference arms nothing: the blend is then already complete and
        the caller's safety layer deals with the non-finite value.
        """
        offset = (q_measured[0] - q_ref[0], q_measured[1] - q_ref[1])
        largest = max(abs(offset[0]), abs(offset[1]))
        if self._duration > 0.0 and math.isfinite(largest) and largest > 0.0:
            self._offset, self._started = offset, now
            self._blend = self._duration * min(1.0, largest / FULL_OFFSET)
        else:
            self._disarm()

    def _disarm(self) -> None:
        """No blend: `progress` is 1 while `_started` is -inf, the reference the master's."""
        self._offset, self._started = (0.0, 0.0), -math.inf

    def postpone(self, now: float) -> None:
        """Keep the whole offset until `now`: the blend starts later (while torque ramps in)."""
        if self._started != -math.inf:
            self._started = now

    def progress(self, now: float) -> float:
        """0 at `rearm`, 1 once the reference is the master's."""
        if self._duration <= 0.0 or now >= self._started + self._blend:
            return 1.0
        return max(0.0, min((now - self._started) / self._blend, 1.0))

    def apply(
        self, now: float, q_ref: Sequence[float], qd_ref: Sequence[float]
    ) -> tuple[tuple[float, float], tuple[float, float]]:
        """(position, velocity) reference at `now` for the master's (q_ref, qd_ref)."""
        x = self.progress(now)
        if x >= 1.0:
            return (q_ref[0], q_ref[1]), (qd_ref[0], qd_ref[1])
        w = math.pi / self._blend
        remaining = 0.5 + 0.5 * math.cos(math.pi * x)  # 1 − s
        rate = 0.5 * w * math.sin(math.pi * x)  # ṡ
        o0, o1 = self._offset
        return ((q_ref[0] + remaining * o0, q_ref[1] + remaining * o1),
                (qd_ref[0] - rate * o0, qd_ref[1] - rate * o1))
