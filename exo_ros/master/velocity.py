"""Joint velocity from sampled positions, without amplifying encoder noise, and never stale.

A plain finite difference ``(x_k - x_{k-1}) / dt`` multiplies position noise by ``√2 / dt``
(about 700 at 500 Hz): one encoder LSB becomes a velocity spike. `VelocityEstimator` low-passes
the difference with a first-order filter of cut-off ``f_c`` (time constant ``τ = 1 / (2π f_c)``),
discretised by backward Euler with the *measured* interval, so jittery sample times stay right::

    α = dt / (τ + dt),   v_k = v_{k-1} + α ((x_k - x_{k-1}) / dt - v_{k-1})

For white position noise the estimate's standard deviation is ``α / √(2 - α)`` times the naive
difference's (0.15 for 20 Hz at 500 Hz); a constant velocity is tracked with no steady-state
error and a constant acceleration ``a`` with a velocity lag of ``a τ`` (a time lag of ``τ``,
8 ms at 20 Hz). The position is passed through unfiltered (no lag; quantisation is tiny).

Freshness is part of the estimate: `estimate(now)` is ``valid=False`` when the newest sample is
non-finite, older than ``timeout_s``, or when there is no velocity yet (fewer than two samples
since a restart). A sample after a gap longer than the timeout restarts the filter rather than
differencing across the gap; the second sample after a restart seeds the velocity with the raw
difference.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

__all__ = ["VelocityEstimate", "VelocityEstimator", "VelocityFilterConfig"]


class VelocityEstimate(NamedTuple):
    """Newest position (rad), filtered velocity (rad/s), sample time (s), and whether fresh."""

    position: float
    velocity: float
    stamp: float
    valid: bool


@dataclass(frozen=True, slots=True)
class VelocityFilterConfig:
    """Cut-off of the differentiator (Hz) and how old a sample may be before it is stale (s)."""

    cutoff_hz: float = 20.0
    timeout_s: float = 0.05

    def __post_init__(self) -> None:
        """A zero cut-off would freeze the estimate, a zero timeout would never be fresh."""
        for name in ("cutoff_hz", "timeout_s"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not (
                    math.isfinite(value) and value > 0):
                raise ValueError(f"VelocityFilterConfig.{name} must be a positive finite number, "
                                 f"got {value!r}")

    @property
    def time_constant_s(self) -> float:
        """τ = 1 / (2π f_c), s: also the lag behind a velocity ramp."""
        return 1.0 / (2.0 * math.pi * self.cutoff_hz)


class VelocityEstimator:
    """One joint's position/velocity estimate from timestamped samples (scalar, per tick).

    Times are seconds on any monotonic-enough clock, the same for `update` and `estimate`.

    Example:
        >>> est = VelocityEstimator(VelocityFilterConfig(cutoff_hz=20.0, timeout_s=0.05))
        >>> [est.update(0.002 * k, 0.002 * k) for k in range(3)]
        [True, True, True]
        >>> e = est.estimate(0.004); (round(e.velocity, 6), e.valid)
        (1.0, True)
        >>> est.estimate(0.1).valid  # 96 ms later: stale
        False
    """

    __slots__ = ("_config", "_position", "_stamp", "_tau", "_timeout", "_velocity",
                 "nonfinite", "out_of_order", "restarts", "samples")

    def __init__(self, config: VelocityFilterConfig | None = None) -> None:
        self._config = config or VelocityFilterConfig()
        self._tau = self._config.time_constant_s
        self._timeout = self._config.timeout_s
        self._position = math.nan
        self._velocity = math.nan  # NaN until two samples since the last restart
        self._stamp = -math.inf
        self.samples = 0
        self.nonfinite = 0
        self.out_of_order = 0
        self.restarts = 0

    @property
    def config(self) -> VelocityFilterConfig:
        """Cut-off and timeout."""
        return self._config

    def reset(self) -> None:
        """Forget everything: the next sample starts a new estimate."""
        self._position = math.nan
        self._velocity = math.nan
        self._stamp = -math.inf

    def update(self, position: float, stamp: float) -> bool:
        """Feed one sample; False when it was refused (non-finite, or not newer than the last).

        A non-finite position also invalidates the estimate until the next good sample: the
        joint's true position is then unknown.
        """
        if not (math.isfinite(position) and math.isfinite(stamp)):
            self.nonfinite += 1
            self._position = math.nan
            self._velocity = math.nan
            return False
        last = self._stamp
        dt = stamp - last
        if dt <= 0.0:
            self.out_of_order += 1
            return False
        self.samples += 1
        prev = self._position
        self._stamp = stamp
        self._position = position
        if prev != prev or dt > self._timeout:  # first sample, after NaN or after a gap
            if last != -math.inf:
                self.restarts += 1
            self._velocity = math.nan
            return True
        raw = (position - prev) / dt
        v = self._velocity
        if v != v:
            self._velocity = raw
        else:
            self._velocity = v + dt / (self._tau + dt) * (raw - v)
        return True

    def estimate(self, now: float) -> VelocityEstimate:
        """The estimate at ``now``: ``valid`` only when fresh (age in [-timeout, timeout])."""
        v = self._velocity
        age = now - self._stamp
        valid = v == v and -self._timeout <= age <= self._timeout
        return VelocityEstimate(self._position, v, self._stamp, valid)
