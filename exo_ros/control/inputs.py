"""The controller's inputs are checked before they are used, as the driver checks its commands.

No ROS here: `exo_controller` (and the composed `exo_slave`) hands every /master/joint_states
sample to `MasterInput.offer` and every /slave/joint_states sample to `stamp_problem`.

The master is a reference: when it cannot be trusted the controller has a safe thing to do
without it, the configured fallback (HOLD or GRAVITY: the slave's own feedback is still
trusted, a category-1 situation, not a stop). So a master sample is **refused** → fallback when

* it is not finite (NaN/inf position or velocity): a bad sample, not a lost leg;
* it has no header stamp, or its stamp is further than `stamp_tolerance` from the controller's
  clock, past or future (a replayed bag, a publisher with a wrong clock);
* a position is more than `range_margin` outside the patient's range of motion;
* a velocity is above `max_velocity`, or the sample implies one (its position moved further
  since the last plausible sample than `max_velocity` allows, plus `POSITION_SLACK`);
* its velocity changed since the last plausible sample faster than `max_acceleration`
  (plus `VELOCITY_SLACK`): a review case put 1e6 rad/s into the master at the same pose and
  moved the knee torque from −12 to +8 N·m in 0.2 s;
* a second publisher is on the topic (`refuse_for`, decided by the node from the graph).

After a refusal every sample is refused for `hold_off` s (the master timeout), each refusal
extending it: a spoofer interleaved with the real master keeps the fallback on instead of
making the mode flap tick by tick; the master is used again only after `hold_off` s of
plausible samples, through the engagement blend (the mode change re-engages from the pose).

The slave's measurement is the feedback itself: a sample with no stamp or one too old or in the
future is dropped (counted), so that a replayed bag cannot refresh it; stale slave data is then
zero torque as before (`exo_ros.control.tick`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from exo_ros.control.tick import LatestJointState

__all__ = [
    "MASTER_CHECK_BOUNDS",
    "MASTER_CHECK_DEFAULTS",
    "POSITION_SLACK",
    "VELOCITY_SLACK",
    "MasterBounds",
    "MasterInput",
    "stamp_problem",
]

#: Position change allowed beyond max_velocity·dt between two master samples, rad (encoder
#: quantisation and stamp jitter).
POSITION_SLACK = math.radians(2.0)
#: Velocity change allowed beyond max_acceleration·dt between two master samples, rad/s.
VELOCITY_SLACK = 0.5
#: Samples further apart than this (s) are not compared with each other.
COMPARE_GAP = 0.1
#: The default of each MasterBounds bound (the node's parameter defaults).
MASTER_CHECK_DEFAULTS = {"max_velocity": 20.0, "max_acceleration": 1000.0,
                         "range_margin": math.radians(10.0), "stamp_tolerance": 0.5}
#: (lo, hi) of each MasterBounds field, the ranges of the node's parameters.
MASTER_CHECK_BOUNDS = {
    "max_velocity": (1.0, 100.0),
    "max_acceleration": (10.0, 1e5),
    "range_margin": (0.0, 0.5),
    "stamp_tolerance": (0.01, 10.0),
}


@dataclass(frozen=True, slots=True)
class MasterBounds:
    """What a master sample may be. `ranges`: the patient's (knee, ankle) range of motion
    (rad); `range_margin` rad; `max_velocity` rad/s; `max_acceleration` rad/s² (both joints:
    bounds no leg exceeds, not the patient's limits); `stamp_tolerance` s.
    """

    ranges: tuple[tuple[float, float], tuple[float, float]]
    max_velocity: float = MASTER_CHECK_DEFAULTS["max_velocity"]
    max_acceleration: float = MASTER_CHECK_DEFAULTS["max_acceleration"]
    range_margin: float = MASTER_CHECK_DEFAULTS["range_margin"]
    stamp_tolerance: float = MASTER_CHECK_DEFAULTS["stamp_tolerance"]

    def __post_init__(self) -> None:
        for name, (lo, hi) in MASTER_CHECK_BOUNDS.items():
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value)
                    and lo <= value <= hi):
                raise ValueError(f"MasterBounds.{name}={value!r} outside [{lo:g}, {hi:g}]")
        if len(self.ranges) != 2 or not all(
                math.isfinite(lo) and math.isfinite(hi) and lo < hi for lo, hi in self.ranges):
            raise ValueError(f"MasterBounds.ranges={self.ranges!r}: two finite (lo, hi)")


def stamp_problem(stamp: float | None, clock_now: float, tolerance: float) -> str:
    """Why a sample stamped `stamp` (s, None: no stamp) is refused at `clock_now` on the same
    clock, "" when it is not: no stamp, or one further than `tolerance` s from now.
    """
    if stamp is None:
        return "no header stamp"
    age = clock_now - stamp
    if not abs(age) <= tolerance:
        when = f"{age:.3f} s old" if age > 0 else f"{-age:.3f} s in the future"
        return f"stamp {when} (more than {tolerance:g} s: a replayed bag or a wrong clock?)"
    return ""


_JOINTS = ("knee", "ankle")


class MasterInput:
    """The gate between /master/joint_states and the controller's master sample."""

    def __init__(self, sample: LatestJointState, bounds: MasterBounds, hold_off: float) -> None:
        self.sample = sample
        self.bounds = bounds
        self.hold_off = hold_off
        self.refused = 0  # samples refused so far
        self.reason = ""  # why the last one was refused
        self._refused_until = -math.inf
        self._last: tuple[float, tuple[float, float], tuple[float, float]] | None = None

    def refusing(self, now: float) -> bool:
        """Master samples are refused now (a refusal within the last `hold_off` s)."""
        return now < self._refused_until

    def refuse_for(self, now: float, why: str) -> bool:
        """Refuse every sample from `now` for `hold_off` s (a second publisher); True if this
        starts a refusal (for the caller's one log line).
        """
        started = not self.refusing(now)
        self._refuse(now, why)
        return started

    def offer(self, now: float, clock_now: float, stamp: float | None,
              position: Sequence[float], velocity: Sequence[float]) -> str:
        """Check one sample received at monotonic `now` (stamped `stamp` on the clock that
        reads `clock_now`); store it if plausible. Returns why it was refused ("" if it was
        stored, "hold-off" while an earlier refusal holds).
        """
        why = self._problem(clock_now, stamp, position, velocity)
        if why or stamp is None:  # (no stamp is always a problem: "no header stamp")
            self._refuse(now, why)
            return why
        self._last = (stamp, (float(position[0]), float(position[1])),
                      (float(velocity[0]), float(velocity[1])))
        if self.refusing(now):
            return "hold-off"
        self.sample.set(now, position, velocity, stamp=stamp)
        return ""

    def _refuse(self, now: float, why: str) -> None:
        self.refused += 1
        self.reason = why
        self._refused_until = now + self.hold_off
        self.sample.invalidate()

    def _problem(self, clock_now: float, stamp: float | None, position: Sequence[float],
                 velocity: Sequence[float]) -> str:
        b = self.bounds
        values = (*position, *velocity)
        if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in values):
            return "not finite"
        why = stamp_problem(stamp, clock_now, b.stamp_tolerance)
        if why or stamp is None:  # (no stamp is always a problem: "no header stamp")
            return why
        for j, (q, (lo, hi)) in enumerate(zip(position, b.ranges, strict=True)):
            if not lo - b.range_margin <= q <= hi + b.range_margin:
                return (f"{_JOINTS[j]} position {math.degrees(q):.1f}° more than "
                        f"{math.degrees(b.range_margin):.0f}° outside the patient's range "
                        f"{math.degrees(lo):.0f}°..{math.degrees(hi):.0f}°")
        for j, v in enumerate(velocity):
            if abs(v) > b.max_velocity:
                return (f"{_JOINTS[j]} velocity {v:.3g} rad/s above {b.max_velocity:g} rad/s "
                        "(no leg moves that fast)")
        if self._last is None:
            return ""
        last_stamp, last_q, last_v = self._last
        dt = stamp - last_stamp
        if not 0.0 < dt <= COMPARE_GAP:
            return ""
        for j in range(2):
            if abs(position[j] - last_q[j]) > b.max_velocity * dt + POSITION_SLACK:
                jump = math.degrees(position[j] - last_q[j])
                return (f"{_JOINTS[j]} position jumped {jump:+.1f}° in {dt * 1e3:.1f} ms "
                        f"(above {b.max_velocity:g} rad/s)")
            if abs(velocity[j] - last_v[j]) > b.max_acceleration * dt + VELOCITY_SLACK:
                return (f"{_JOINTS[j]} velocity changed {velocity[j] - last_v[j]:+.3g} rad/s in "
                        f"{dt * 1e3:.1f} ms (above {b.max_acceleration:g} rad/s²)")
        return ""
