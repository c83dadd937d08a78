"""Gait mirroring: the master knee's gait period estimated online, and a delay line of the
master's samples (no ROS, no numpy; scalar math, bounded memory, one call per control tick).

For walking practice the two legs are half a cycle apart: mode `mirror_gait` replays the master
with a delay of half its gait period. `GaitMirror` combines the two pieces the control core
needs:

* `GaitPeriod`, the period of the master knee, from crossings of a slowly tracked mean with
  hysteresis:

  - the mean m is a low-pass of the knee angle with time constant `max_period`, started at
    the first sample (its periodic ripple shifts every crossing of a cycle alike, so it does not
    bias the period);
  - a *rising* crossing is the knee passing m + h after it was below m − h, a *falling* one the
    reverse, h = `HYSTERESIS_FRACTION` · `min_amplitude` (sensor noise and the small
    loading-response bump of a gait knee cross nothing); its instant is interpolated between
    the two samples around it;
  - every crossing measures one period: the time since the previous crossing in the same
    direction (two measurements per cycle, whatever the shape's asymmetry);
  - the estimate is the median of the last `periods` measurements.

  **Regular** when all of: `periods` measurements since the last restart; each within
  [`min_period`, `max_period`]; each within ± `tolerance` (a fraction) of their median; the
  last excursion's amplitude (half the latest peak-to-trough, updated at every crossing) at
  least `min_amplitude`; and no
  crossing overdue (the latest crossing of each direction at most (1 + `tolerance`) · estimate
  ago: a master that stops is irregular within 1.1 periods). A non-finite sample, or a gap
  between samples longer than `max_gap` (default: half of `min_period`, the shortest
  excursion that could hide in it), restarts the estimate. A shorter gap (a host stall, a
  short master dropout: the core falls back while it lasts) is bridged: the crossing instants
  and the delay line interpolate across it, and a crossing lost in it makes the next period
  disagree, which the rule above catches.

* `DelayLine`, the master's (q, q̇, q̈) at an earlier instant, interpolated linearly between
  the two stored samples around it (`TimedRing` storage, found by bisection: O(log n)); its
  memory holds the longest supported delay (`max_period` / 2) at the loop rate.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar

from exo_ros.control.window import TimedRing

__all__ = ["HYSTERESIS_FRACTION", "DelayLine", "GaitMirror", "GaitPeriod", "GaitSettings",
           "Reference"]

#: Half-width of the hysteresis band around the tracked mean, as a fraction of `min_amplitude`:
#: an excursion that is just big enough still crosses the band, noise well below it does not.
HYSTERESIS_FRACTION = 0.5
#: Gaps between master samples longer than this fraction of `min_period` restart the estimate.
GAP_FRACTION = 0.5
#: The delay line holds this many times the longest delay at the nominal loop period (a loop
#: that ticks a little faster than nominal for a while still finds its sample).
SPAN_MARGIN = 1.25

#: (q, q̇, q̈ or None) per (knee, ankle): a reference for the control law.
Reference = tuple[tuple[float, float], tuple[float, float], tuple[float, float] | None]


@dataclass(frozen=True, slots=True)
class GaitSettings:
    """The estimator's rule (see the module docstring): periods s, amplitude rad."""

    min_period: float = 1.0
    max_period: float = 10.0
    tolerance: float = 0.1
    min_amplitude: float = math.radians(5.0)
    periods: int = 3

    #: Accepted ranges (also the node parameters' ranges).
    BOUNDS: ClassVar[dict[str, tuple[float, float]]] = {
        "min_period": (0.3, 20.0), "max_period": (0.5, 20.0), "tolerance": (0.02, 0.5),
        "min_amplitude": (0.01, 0.5), "periods": (2, 10)}

    def __post_init__(self) -> None:
        for name, (lo, hi) in self.BOUNDS.items():
            value = getattr(self, name)
            kind_ok = isinstance(value, int) if name == "periods" else isinstance(
                value, (int, float))
            if isinstance(value, bool) or not kind_ok or not (
                    math.isfinite(value) and lo <= value <= hi):
                raise ValueError(f"GaitSettings.{name}={value!r} outside [{lo:g}, {hi:g}]")
        if not self.min_period < self.max_period:
            raise ValueError(f"GaitSettings.min_period {self.min_period:g} s must be below "
                             f"max_period {self.max_period:g} s")


class GaitPeriod:
    """Online gait period of one joint angle (the master's knee), and whether it is regular."""

    __slots__ = ("_amplitude", "_count", "_estimate", "_extreme", "_h", "_last_fall",
                 "_last_rise", "_max_gap", "_mean", "_peak", "_periods", "_q_prev",
                 "_reason", "_side", "_t_prev", "_trough", "_why", "restarts", "settings")

    def __init__(self, settings: GaitSettings | None = None,
                 max_gap: float | None = None) -> None:
        """`max_gap` (s): samples further apart than this restart the estimate (default
        `GAP_FRACTION` · min_period).
        """
        self.settings = settings or GaitSettings()
        self._max_gap = GAP_FRACTION * self.settings.min_period if max_gap is None else max_gap
        self._h = HYSTERESIS_FRACTION * self.settings.min_amplitude
        self._periods = [math.nan] * self.settings.periods
        self.restarts = -1  # times the estimate started over (the first start is not one)
        self.reset("the start")

    def reset(self, why: str) -> None:
        """Forget everything measured; `why` (what happened) is said until `periods` new
        measurements are in: "N of 3 periods measured since <why>".
        """
        self.restarts += 1
        self._why = why
        self._count = 0
        self._estimate = math.nan
        self._amplitude = math.nan
        self._mean = math.nan
        self._side = 0  # +1 above the band, -1 below, 0 not yet outside it
        self._extreme = math.nan  # the peak (side +1) or trough (side -1) of this excursion
        self._peak = self._trough = math.nan  # of the last excursions above / below
        self._last_rise = self._last_fall = -math.inf
        self._t_prev = self._q_prev = math.nan
        self._reason = self._count_reason()

    @property
    def period(self) -> float:
        """The median of the last measurements (s); nan before the first one."""
        return self._estimate

    @property
    def amplitude(self) -> float:
        """Half the latest peak-to-trough (rad): a sine's amplitude (the tracked mean's ripple
        does not enter it); nan before both are seen.
        """
        return self._amplitude

    @property
    def mean(self) -> float:
        """The tracked mean the crossings are counted around (rad)."""
        return self._mean

    def update(self, t: float, q: float) -> None:
        """One new sample of the angle `q` (rad) taken at `t` (s, increasing)."""
        if not (math.isfinite(t) and math.isfinite(q)):
            self.reset("a master sample that was not finite")
            return
        dt = t - self._t_prev
        if dt <= 0.0:
            return  # not a new sample
        if dt > self._max_gap:
            self.reset(f"a {dt:.2f} s gap in the master's samples")
        m = self._mean
        if m != m:
            m = q
        else:
            m += (q - m) * dt / (self.settings.max_period + dt)
        self._mean = m
        h = self._h
        side = self._side
        if side >= 0 and q < m - h:
            if side > 0:
                self._crossed(self._instant(t, q, m - h), rising=False)
            self._side, self._extreme = -1, q
        elif side <= 0 and q > m + h:
            if side < 0:
                self._crossed(self._instant(t, q, m + h), rising=True)
            self._side, self._extreme = 1, q
        elif (side > 0 and q > self._extreme) or (side < 0 and q < self._extreme):
            self._extreme = q
        self._t_prev, self._q_prev = t, q

    def _instant(self, t: float, q: float, level: float) -> float:
        """When the angle passed `level` between the previous sample and this one."""
        q0, t0 = self._q_prev, self._t_prev
        if q0 != q0 or q == q0:
            return t
        frac = (level - q0) / (q - q0)
        return t0 + (t - t0) * min(max(frac, 0.0), 1.0)

    def _crossed(self, tc: float, rising: bool) -> None:
        last = self._last_rise if rising else self._last_fall
        # The excursion that just ended: below the band (rising) or above it (falling).
        if rising:
            self._last_rise = tc
            self._trough = self._extreme
        else:
            self._last_fall = tc
            self._peak = self._extreme
        self._amplitude = 0.5 * (self._peak - self._trough)  # nan until both are seen
        if last > -math.inf:
            n = self.settings.periods
            self._periods[self._count % n] = tc - last
            self._count += 1
            self._evaluate()

    def _count_reason(self) -> str:
        n = self.settings.periods
        return f"{min(self._count, n)} of {n} periods measured since {self._why}"

    def _evaluate(self) -> None:
        """The estimate and the sample-based part of the rule: at crossings only."""
        s = self.settings
        values = sorted(self._periods[:min(self._count, s.periods)])
        k = len(values)
        self._estimate = values[k // 2] if k % 2 else 0.5 * (values[k // 2 - 1] + values[k // 2])
        med = self._estimate
        if self._count < s.periods:
            self._reason = self._count_reason()
        elif not (s.min_period <= values[0] and values[-1] <= s.max_period):
            bad = values[0] if values[0] < s.min_period else values[-1]
            self._reason = (f"period {bad:.2f} s outside [{s.min_period:g}, {s.max_period:g}] s")
        elif values[-1] - med > s.tolerance * med or med - values[0] > s.tolerance * med:
            self._reason = (f"periods disagree ({', '.join(f'{p:.2f}' for p in values)} s: "
                            f"more than ±{s.tolerance:.0%} from their median)")
        elif not self._amplitude >= s.min_amplitude:
            self._reason = (f"knee amplitude {math.degrees(self._amplitude):.1f}° below "
                            f"{math.degrees(s.min_amplitude):.1f}°")
        else:
            self._reason = ""

    def irregular(self, now: float) -> str:
        """Why the gait is not regular at `now` (s); empty when it is."""
        if self._reason:
            return self._reason
        overdue = now - min(self._last_rise, self._last_fall)
        if overdue > (1.0 + self.settings.tolerance) * self._estimate:
            return f"no knee crossing for {overdue:.1f} s (period {self._estimate:.2f} s)"
        return ""

    def regular(self, now: float) -> bool:
        """The rule of the module docstring holds at `now`."""
        return not self.irregular(now)


class DelayLine:
    """The master's (knee, ankle) (q, q̇, q̈) samples over the last `span` s, and the value at
    an earlier instant interpolated between the two samples around it.
    """

    __slots__ = ("_ring", "_since", "span")

    def __init__(self, span: float, period: float) -> None:
        """`span`: the longest delay asked for (s); `period`: the loop's (one sample a tick)."""
        if not (math.isfinite(span) and span > 0.0 and math.isfinite(period) and period > 0.0):
            raise ValueError(f"DelayLine span {span!r} s and period {period!r} s must be > 0")
        self.span = span
        self._ring = TimedRing(math.ceil(SPAN_MARGIN * span / period) + 8)
        self._since = -math.inf

    @property
    def capacity(self) -> int:
        """Samples held at most (the memory bound)."""
        return self._ring.capacity

    def add(self, t: float, q: Sequence[float], qd: Sequence[float],
            qdd: Sequence[float] | None) -> None:
        """Store the sample taken at `t` (s, not decreasing); q̈ None: unknown."""
        a0, a1 = (math.nan, math.nan) if qdd is None else (qdd[0], qdd[1])
        self._ring.add(t, (q[0], q[1], qd[0], qd[1], a0, a1))

    def forget(self, before: float) -> None:
        """No interpolation from a sample older than `before` (a restart of the estimate)."""
        self._since = before

    def at(self, t: float) -> Reference | None:
        """The interpolated sample at `t`; None when `t` is outside what is held."""
        found = self._ring.around(t)
        if found is None or found[0] < self._since:
            return None
        t0, v0, t1, v1 = found
        w = (t - t0) / (t1 - t0) if t1 > t0 else 0.0
        u = 1.0 - w
        a0 = u * v0[4] + w * v1[4]
        a1 = u * v0[5] + w * v1[5]
        return ((u * v0[0] + w * v1[0], u * v0[1] + w * v1[1]),
                (u * v0[2] + w * v1[2], u * v0[3] + w * v1[3]),
                (a0, a1) if math.isfinite(a0) and math.isfinite(a1) else None)


class GaitMirror:
    """The master's gait period (from its knee) and its motion delayed by half of it."""

    __slots__ = ("delay_line", "estimator")

    def __init__(self, settings: GaitSettings | None = None, period: float = 0.002,
                 max_gap: float | None = None) -> None:
        """`period`: the loop's nominal period (s), which sizes the delay line's memory."""
        settings = settings or GaitSettings()
        self.estimator = GaitPeriod(settings, max_gap)
        self.delay_line = DelayLine(0.5 * settings.max_period, period)

    def feed(self, t: float, position: Sequence[float], velocity: Sequence[float],
             acceleration: Sequence[float] | None) -> None:
        """One new master sample received at `t` (s, the loop's clock)."""
        before = self.estimator.restarts
        finite = (math.isfinite(position[0]) and math.isfinite(position[1])
                  and math.isfinite(velocity[0]) and math.isfinite(velocity[1]))
        self.estimator.update(t, position[0] if finite else math.nan)
        if self.estimator.restarts != before:
            self.delay_line.forget(t)  # restarted: nothing before this sample is used
        if finite:
            self.delay_line.add(t, position, velocity, acceleration)

    @property
    def delay(self) -> float:
        """Half the estimated period (s); nan while unknown."""
        return 0.5 * self.estimator.period

    def reference(self, now: float) -> tuple[Reference | None, str]:
        """(the master's sample half a period before `now`, "") while the gait is regular,
        else (None, why not).
        """
        why = self.estimator.irregular(now)
        if why:
            return None, why
        ref = self.delay_line.at(now - 0.5 * self.estimator.period)
        if ref is None:
            return None, "not enough master history for the delay"
        return ref, ""
