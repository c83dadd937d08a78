"""The category-1 controlled stop (IEC 60204-1), once, for the driver and the control tick.

A stop where the motors' own feedback is still trusted (an e-stop, a tracking fault, an operator
stop) lowers the leg under pure damping τ = −c·q̇ — it only removes energy — and never brakes
harder than the torque each joint had when the stop began. It ends with zero torque:

* **at rest** — every joint slower than `REST_SPEED` for `REST_TIME`, and the stop has run at
  least `MIN_STOP_TIME` (a leg held still at the instant of the stop has not started to fall);
* **time limit** — `stop_time` has passed, whatever the leg does;
* **cut** — the feedback is not trusted any more (category 0 at once).

`can_driver` damps on the motor side (kd with kp = 0, `bounded_damping`), `exo_controller`
host-side (`ControlledStop.torque`); both decide here when the stop ends. No ROS, no I/O.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass

__all__ = [
    "MAX_STOP_TIME",
    "MIN_STOP_TIME",
    "REST_SPEED",
    "REST_TIME",
    "ControlledStop",
    "StopConfig",
    "StopPhase",
    "StopStep",
    "bounded_damping",
]

#: Longest controlled stop accepted, s (the leg must be at zero torque within 5 s).
MAX_STOP_TIME = 5.0
#: A joint slower than this (rad/s) counts as at rest for ending a controlled stop early ...
REST_SPEED = 0.05
#: ... once every joint has stayed at rest this long (s) ...
REST_TIME = 0.3
#: ... and never before this much of the stop has passed (s): a leg held still at the instant
#: of the stop has not started to fall yet.
MIN_STOP_TIME = 0.5


class StopPhase(enum.Enum):
    """Where a controlled stop is; every phase but DAMPING is zero torque."""

    IDLE = "idle"  # no stop begun
    DAMPING = "damping"  # category 1: lowered under bounded damping
    AT_REST = "at rest"  # ended early, the leg at rest: zero torque
    TIME_LIMIT = "time limit"  # ended at stop_time: zero torque
    CUT = "cut"  # category 0: the feedback is not trusted any more: zero torque

    @property
    def torque_off(self) -> bool:
        """True when this phase applies no torque at all."""
        return self is not StopPhase.DAMPING


@dataclass(frozen=True, slots=True)
class StopConfig:
    """The longest stop (s): at most `MAX_STOP_TIME`, so that torque is off within it."""

    stop_time: float = 3.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.stop_time) and 0.0 < self.stop_time <= MAX_STOP_TIME):
            raise ValueError(
                f"StopConfig.stop_time={self.stop_time!r} outside (0, {MAX_STOP_TIME:g}] s")


@dataclass(frozen=True, slots=True)
class StopStep:
    """One cycle of a stop: its phase, how long it has run (s; 0 when it is not running or
    already over), and whether every joint has been at rest for `REST_TIME` (also when the
    time limit ended it).
    """

    phase: StopPhase
    elapsed: float
    rested: bool


def bounded_damping(damping: float, speed: float, bound: float) -> float:
    """The damping (N·m·s/rad) a motor-side damper may use at `speed` (rad/s, ≥ 0) so that
    its torque damping·speed stays within `bound` (N·m): `damping` itself if it does, else
    the damping that gives exactly the bound (a bound that is not positive, or not a number,
    allows no damping torque at all).
    """
    bound = max(0.0, bound)
    if damping * speed > bound:
        return bound / speed
    return damping


class ControlledStop:
    """The state of one controlled stop: when it began, the torque bound per joint, and since
    when every joint has been at rest. `begin` starts it, `step` decides once per cycle
    whether it goes on, `torque` is its damping (for a host-side damper). The callers make a
    new one for every stop their own state machine begins.
    """

    def __init__(self, config: StopConfig) -> None:
        self.config = config
        self.phase = StopPhase.IDLE
        #: When the stop began (monotonic s); -inf before the first.
        self.started = -math.inf
        #: Torque bound per joint (N·m): the torque each joint had when the stop began.
        self.bounds: tuple[float, ...] = ()
        self._still_since = math.inf

    def begin(self, now: float, bounds: Sequence[float]) -> bool:
        """Start a stop at `now` that never brakes a joint harder than its `bounds` (N·m; a
        bound that is not a finite number gives that joint no damping torque). Re-triggered
        while one is DAMPING, the running stop keeps its start and bounds: False.
        """
        if self.phase is StopPhase.DAMPING:
            return False
        self.phase = StopPhase.DAMPING
        self.started = now
        self.bounds = tuple(abs(b) if math.isfinite(b) else 0.0 for b in bounds)
        self._still_since = math.inf
        return True

    def step(self, now: float, velocities: Sequence[float], *, supported: bool = False,
             trusted: bool = True) -> StopStep:
        """One cycle at `now` (s) with the joint velocities (rad/s; or speeds, where a caller
        knows better than the reported velocity: a V3 speed unit not verified yet): goes on,
        or ends. A velocity that is not a number is never at rest.

        `supported`: the leg is still held by a gravity support, so being at rest does not
        end the stop (a supported leg at rest falls when the torque goes off).
        `trusted` false: the feedback cannot be trusted any more: cut (category 0).
        """
        if self.phase is not StopPhase.DAMPING:
            return StopStep(self.phase, 0.0, False)
        elapsed = now - self.started
        if not trusted:
            self.phase = StopPhase.CUT
            return StopStep(self.phase, elapsed, False)
        if all(abs(v) < REST_SPEED for v in velocities):
            self._still_since = min(self._still_since, now)
        else:
            self._still_since = math.inf
        rested = now - self._still_since >= REST_TIME
        if elapsed >= MIN_STOP_TIME and rested and not supported:
            self.phase = StopPhase.AT_REST
        elif elapsed >= self.config.stop_time:
            self.phase = StopPhase.TIME_LIMIT
        return StopStep(self.phase, elapsed, rested)

    def torque(self, velocities: Sequence[float], damping: Sequence[float]
               ) -> tuple[float, ...]:
        """The host-side damping torque per joint (N·m) for the measured velocities (rad/s)
        and the damping to apply (N·m·s/rad): −c·q̇ within each joint's bound while DAMPING
        (zero for a velocity that is not a finite number); exactly zero in every other phase.
        """
        if self.phase is not StopPhase.DAMPING:
            return (0.0,) * len(velocities)
        return tuple([max(-b, min(b, -c * v)) if math.isfinite(v) else 0.0
                      for b, c, v in zip(self.bounds, damping, velocities, strict=True)])
