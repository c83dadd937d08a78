"""Run-time check of the V3 reply's speed unit against the derivative of its position.

Public V3 drivers disagree on the unit of the reply's speed field (`ak_v3.speed_lsb`:
``deg_s10`` or ``erpm10``, 14× apart for the AK60-6, 31.5× for the AK80-9/AK10-9). A wrong
unit silently scales what the driver does with the velocity: the e-stop's damping bound
(kd·|v| never above the torque the joint had), its end at rest, the velocity brake. The
position field is not disputed (int16 × 0.1°), so whenever the joint moves far and fast enough
the reported velocity, integrated over the motion, must match the change of position.

`SpeedUnitCheck` is fed every reply (time, joint position, joint velocity) and returns the
ratio ∫v dt / Δp for each window in which the joint travelled at least ``min_travel`` at a mean
speed of at least ``min_speed`` (below it the speed field's quantisation, 0.17 rad/s per count
for ``deg_s10``, dominates) within ``window`` s. A ratio outside 1/``tolerance``..``tolerance``
is a mismatch; the tolerance stays below √14 so that neither wrong unit can pass. Until a
window has been verified, `derived_speed` (the position's derivative over the last
``derivative_span`` s) lets the stop decisions take the larger of the two speeds.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

__all__ = ["SpeedCheckConfig", "SpeedUnitCheck"]


@dataclass(frozen=True)
class SpeedCheckConfig:
    """Thresholds of the check (joint units: rad, rad/s, s)."""

    min_travel: float = 0.15
    min_speed: float = 0.8
    window: float = 0.5
    tolerance: float = 2.5
    derivative_span: float = 0.03

    def __post_init__(self) -> None:
        if not 1.0 < self.tolerance < math.sqrt(14.0):
            raise ValueError(f"tolerance={self.tolerance} must be in (1, √14): the candidate "
                             "units differ 14× at least, neither may pass")
        for name in ("min_travel", "min_speed", "window", "derivative_span"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name}={value} must be > 0")


class SpeedUnitCheck:
    """One joint's comparison of the reported velocity with d(position)/dt."""

    def __init__(self, config: SpeedCheckConfig | None = None) -> None:
        self.config = config or SpeedCheckConfig()
        self.verified = 0  # windows whose ratio matched
        self.last_ratio = math.nan
        self.last_travel = math.nan
        self._recent: deque[tuple[float, float]] = deque()
        self.reset()

    def reset(self) -> None:
        """Forget the motion so far (after an enable, a lost motor, a zero)."""
        self._start: tuple[float, float] | None = None
        self._last: tuple[float, float] | None = None
        self._integral = 0.0
        self._recent.clear()

    def _restart(self, t: float, p: float, v: float) -> None:
        self._start, self._last, self._integral = (t, p), (t, v), 0.0

    def matches(self, ratio: float) -> bool:
        """Whether a window's ratio is within the tolerance of 1."""
        tol = self.config.tolerance
        return 1.0 / tol <= ratio <= tol

    def update(self, t: float, position: float, velocity: float) -> float | None:
        """Feed one reply; the ratio ∫v dt / Δp when a window was evaluated, else None."""
        if not (math.isfinite(t) and math.isfinite(position) and math.isfinite(velocity)):
            self.reset()
            return None
        cfg = self.config
        self._recent.append((t, position))
        while len(self._recent) > 2 and t - self._recent[1][0] >= cfg.derivative_span:
            self._recent.popleft()
        if self._start is None or self._last is None:
            self._restart(t, position, velocity)
            return None
        t_last, v_last = self._last
        if t <= t_last:
            return None
        self._integral += 0.5 * (velocity + v_last) * (t - t_last)
        self._last = (t, velocity)
        t0, p0 = self._start
        travel, elapsed = position - p0, t - t0
        if elapsed > cfg.window:
            self._restart(t, position, velocity)
            return None
        if abs(travel) < cfg.min_travel:
            return None
        ratio = self._integral / travel
        self._restart(t, position, velocity)
        if abs(travel) / elapsed < cfg.min_speed:
            return None
        self.last_ratio, self.last_travel = ratio, travel
        if self.matches(ratio):
            self.verified += 1
        return ratio

    def derived_speed(self) -> float:
        """|d(position)/dt| over the last `derivative_span` s (0 without enough samples)."""
        if len(self._recent) < 2:
            return 0.0
        (t0, p0), (t1, p1) = self._recent[0], self._recent[-1]
        if t1 - t0 < 0.5 * self.config.derivative_span:
            return 0.0
        return abs(p1 - p0) / (t1 - t0)
