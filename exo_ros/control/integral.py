"""A bounded, leaky integral of the tracking error: FOLLOW without a model's static offset.

Why: gravity compensation is only as good as the patient file. A leg 20 % heavier than its
model leaves 0.2·G(q) uncompensated, which the PD law answers with a standing error of about
0.2·G/Kp: 2.9° RMS at the knee with the default Kp = 40 N·m/rad (the feedforward does not see
it: it is not inertia). Stiffer gains would shrink it at the price of a harder device for every
patient; an identified model (`exo_model identify`) removes it, but only after a session. What
is left is a slowly varying torque error (mass, centre of mass, a motor's torque scale, a
cable's pull), and the textbook answer to that is integral action::

    u̇ = −u / T_leak + (Kp / T_i) · e,        |u| ≤ authority,        τ_follow += u

per joint, e = r − q the error to the reference the law tracks (the engagement's blend,
clipped into the range of motion), Kp the stiffness in effect. Why this and not an online
estimate of a gravity scale θ·Ĝ(q): the integral needs no regressor, so it removes every slow
offset the same way, not only one shaped like the model's gravity, and its worst case is a
number of N·m the therapist can read, not a fraction of a model that may itself be wrong. What
it does not remove is the part of a gravity error that changes with the pose faster than T_i
(about ±0.5 N·m at the knee over the default exercise's ±20° with a 20 % error).

* **T_i** (`integral.time`, s): the offset is removed with about this time constant whatever
  Kp is (Ki = Kp / T_i). The loop is then third order, I s³ + Kd s² + Kp s + Ki, stable only
  for Ki < Kd·Kp / I (Routh), i.e. T_i > I / Kd. `ControlCore` applies the rate
  Kp / max(T_i, I / (MAX_INTEGRAL_RATIO·Kd)) with the kd and kp *in effect* (after the
  rate-aware caps) and the largest inertia the joint sees (the knee's with the ankle held,
  `JointSpaceLeg.max_inertia`: the tightest bound): a loop whose damping is cut for a late
  host integrates more slowly instead of ringing, and no damping means no integral
  (`integral_time_warnings` says so).
* **Authority** (`integral.authority.<joint>`, N·m): the most the correction may add to the
  law, either way. A patient pushing steadily against the device meets at most this much more
  than the PD law's resistance, and a wrong sign anywhere could not cost more.
* **Leak** (`integral.leak_time`, s): a correction nobody needs fades with this time constant,
  so a stale one does not outlive its cause; it leaves a residual error of the offset/Kp times
  T_i / T_leak (0.1° at the knee for the defaults and a 20 % error).
* **Anti-windup**: the value is clamped into ±authority at every step (it never stores more
  than it may apply); it is held (nothing integrated) on a joint whose command the safety
  layer changed in the tick just run (saturation, a soft or velocity limit, the slew limit),
  and frozen on both (held, the time base restarted) while the torque ramps in, the master is
  stale or the slave data stale or faulted;
* **Reset** to zero whenever torque was off (every engagement), on every stop (operator,
  e-stop, fault), on every mode change and in every mode but FOLLOW (ASSIST adapts its own
  stiffness to the patient's error, which an integral would hide; GRAVITY is transparent;
  HOLD and MIRROR_GAIT are left as they are).

It does not change what is estimated from the measurements: the participation estimate and
the gravity check at rest subtract the *measured* motor torque from the model's, whatever law
produced it (test_control_integral.py shows both unchanged in closed loop). Scalar math, one
call per tick.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from exo_ros.model.joint_space import JOINT_NAMES

__all__ = [
    "INTEGRAL_TIME_RANGE",
    "LEAK_TIME_RANGE",
    "MAX_AUTHORITY",
    "MAX_INTEGRAL_RATIO",
    "MAX_INTEGRAL_STEP",
    "IntegralSettings",
    "TrackingIntegral",
    "integral_rate",
    "integral_time_warnings",
]

#: Largest authority accepted per joint (knee, ankle), N·m: about a third of the largest
#: gravity torque of a 100 kg patient's shank and foot (knee) and foot (ankle).
MAX_AUTHORITY = (8.0, 2.0)
#: Accepted integral time constants, s.
INTEGRAL_TIME_RANGE = (0.1, 60.0)
#: Accepted leak time constants, s.
LEAK_TIME_RANGE = (1.0, 3600.0)
#: Ki may reach at most this share of the Routh bound Kd·Kp / I (T_i ≥ I / (ratio·Kd)): the
#: margin left for the loop's delay and the sampling.
MAX_INTEGRAL_RATIO = 0.25
#: Longest time step (s) integrated in one tick: a host stall is not a long stretch of error
#: (the safety layer's `MAX_TICK`).
MAX_INTEGRAL_STEP = 0.02


@dataclass(frozen=True, slots=True)
class IntegralSettings:
    """The integral's switch, bound and speeds; per-joint values are (knee, ankle).

    Off by default in the core (its callers choose; exo_controller's parameter table turns it
    on). Defaults: 3 N·m at the knee (a 20 % gravity error of a 65 kg patient needs up to 2.6 N·m,
    a 10° knee error under the default Kp costs 7 N·m) and 0.6 N·m at the ankle (0.4 N·m
    needed); T_i = 1 s (an offset is 86 % gone 2 s after an engagement; 8× the knee's Routh
    bound I / Kd = 0.12 s for a 65 kg patient's largest knee inertia); T_leak = 30 s.
    """

    enabled: bool = False
    authority: tuple[float, float] = (3.0, 0.6)
    integral_time: float = 1.0
    leak_time: float = 30.0

    def __post_init__(self) -> None:
        if not isinstance(self.enabled, bool):
            raise ValueError(f"integral.enabled={self.enabled!r} must be a bool")
        if not (isinstance(self.authority, tuple) and len(self.authority) == 2):
            raise ValueError(f"integral.authority={self.authority!r} must be a (knee, ankle) "
                             "tuple")
        for joint, value, top in zip(JOINT_NAMES, self.authority, MAX_AUTHORITY, strict=True):
            if isinstance(value, bool) or not (isinstance(value, (int, float))
                                               and math.isfinite(value) and 0.0 <= value <= top):
                raise ValueError(f"integral.authority.{joint} {value!r} outside [0, {top:g}] N·m")
        for name, (lo, hi) in (("integral_time", INTEGRAL_TIME_RANGE),
                               ("leak_time", LEAK_TIME_RANGE)):
            value = getattr(self, name)
            if isinstance(value, bool) or not (isinstance(value, (int, float))
                                               and math.isfinite(value) and lo <= value <= hi):
                raise ValueError(f"integral.{name} {value!r} outside [{lo:g}, {hi:g}] s")


def integral_rate(kp: float, kd: float, inertia: float, integral_time: float) -> float:
    """Ki (N·m/(rad·s)) for stiffness `kp` and damping `kd` in effect on `inertia` (kg·m²):
    Kp / T_i, at most `MAX_INTEGRAL_RATIO` · Kd·Kp / I (0 without damping or stiffness).
    """
    if kd <= 0.0:
        return 0.0
    return kp / max(integral_time, inertia / (MAX_INTEGRAL_RATIO * kd))


def integral_time_warnings(kd: Sequence[float], inertia: Sequence[float],
                           integral_time: float) -> list[str]:
    """Why this integral time is faster than these damping gains allow (empty: fine).

    The integral is stable with loop delay only while T_i ≥ I / (MAX_INTEGRAL_RATIO·Kd); the
    controller then integrates at that slower time instead (`integral_rate`), so this is a
    warning that the configured time is not the one in effect, not a refusal.
    """
    out = []
    for name, k, i in zip(JOINT_NAMES, kd, inertia, strict=True):
        slowest = math.inf if k <= 0.0 else i / (MAX_INTEGRAL_RATIO * k)
        if integral_time < slowest:
            out.append(
                f"integral.time {integral_time:g} s on the {name}: with gains.{name}.kd {k:g} "
                f"N·m·s/rad (I = {i:.4f} kg·m²) the integral is stable only with a time ≥ "
                + (f"{slowest:.3g} s, the time it uses" if math.isfinite(slowest)
                   else "∞: no damping, no integral"))
    return out


class TimeBase:
    """The time base of an update that integrates over its ticks (this integral, and ASSIST's
    stiffness adaptation in `exo_ros.control.assist`): the time of the last counted tick, nan
    while there is none.

    A tick with invalid input (a non-finite error or time, the update switched off) and a
    `restart` (a freeze, a reset, an engagement) break it: the next valid tick only starts a
    new one and integrates nothing. A repeated or backward time integrates nothing, and a host
    stall counts as at most `max_step`: a stalled loop is not a long stretch of error.
    """

    __slots__ = ("_last", "max_step")

    def __init__(self, max_step: float) -> None:
        if not (math.isfinite(max_step) and max_step > 0.0):
            raise ValueError(f"max_step {max_step!r} s must be finite and positive")
        self.max_step = max_step
        self._last = math.nan

    def restart(self) -> None:
        """No time base: the next tick starts one (and integrates nothing)."""
        self._last = math.nan

    def step(self, now: float, valid: bool = True) -> float:
        """The tick at `now`: the step to integrate over (s, at most `max_step`), or 0.0 when
        nothing is integrated (invalid input or time, a new time base, a repeated time).
        """
        dt = now - self._last
        if not (valid and math.isfinite(now)):
            self._last = math.nan
            return 0.0
        self._last = now
        if not dt > 0.0:  # the first tick of a time base (dt nan), or a repeated time
            return 0.0
        return dt if dt < self.max_step else self.max_step


class TrackingIntegral:
    """The correction per joint, its one piece of state (see the module docstring)."""

    __slots__ = ("_time", "_value", "settings")

    def __init__(self, settings: IntegralSettings | None = None) -> None:
        self.settings = settings or IntegralSettings()
        self._value = (0.0, 0.0)
        self._time = TimeBase(MAX_INTEGRAL_STEP)  # of the last integrating tick

    @property
    def value(self) -> tuple[float, float]:
        """The correction (knee, ankle) added to the follow law, N·m (within ±authority)."""
        return self._value

    def set_settings(self, settings: IntegralSettings) -> None:
        """New switch, bound or speeds (validated by IntegralSettings): the value is clamped
        into the new authority (zero when disabled).
        """
        if not isinstance(settings, IntegralSettings):
            raise TypeError(f"settings must be IntegralSettings, got {type(settings).__name__}")
        self.settings = settings
        if not settings.enabled:
            self.reset()
            return
        (u0, u1), (a0, a1) = self._value, settings.authority
        self._value = (min(max(u0, -a0), a0), min(max(u1, -a1), a1))

    def reset(self) -> None:
        """Zero, and a new time base (engagement, stop, fault, mode change)."""
        self._value = (0.0, 0.0)
        self._time.restart()

    def freeze(self) -> None:
        """This tick integrates nothing: the value held, the next tick starts a new time base."""
        self._time.restart()

    def update(self, now: float, error: Sequence[float], rate: Sequence[float],
               free: Sequence[bool] = (True, True)) -> tuple[float, float]:
        """One tick at `now` (s) with the tracking error (knee, ankle) in rad and the rate Ki
        (N·m/(rad·s), `integral_rate`); a joint with `free` false (its command limited) holds
        its value. Non-finite input holds both. Returns the value.
        """
        e0, e1 = error
        dt = self._time.step(now, math.isfinite(e0) and math.isfinite(e1)
                             and self.settings.enabled)
        if dt == 0.0:
            return self._value
        s = self.settings
        decay = math.exp(-dt / s.leak_time)
        # The error held over the step: the exact solution of u̇ = −u/T + Ki·e (zero-order hold).
        gain = s.leak_time * (1.0 - decay)
        out = [self._value[0], self._value[1]]
        for j in range(2):
            if not free[j]:
                continue
            top = s.authority[j]
            u = out[j] * decay + rate[j] * error[j] * gain
            out[j] = top if u > top else -top if u < -top else u
        self._value = (out[0], out[1])
        return self._value
