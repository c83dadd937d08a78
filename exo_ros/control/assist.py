"""Assist-as-needed: the guidance stiffness adapts to what the patient does on their own.

Emken et al. (2007, "Motor adaptation as a greedy optimization of error and effort") model the
human and a robot that assists as needed as K_{n+1} = f·K_n + g·|e_n| per stride: the robot
forgets (f < 1) its assistance while the patient follows and adds some whenever the error is
large. A control loop does not run per stride and its period changes with the host, so
`AssistAdaptation` integrates the continuous-time form per tick, per joint::

    dK/dt = −(K − kp_min) / T  +  g · (kp_max − kp_min) · (|e| − e_db)⁺          K ∈ [lo, hi]

* T (`forgetting_time`, s): with no error above the deadband K decays to kp_min with this time
  constant, exactly at any period: the forgetting is integrated as a factor exp(−dt/T);
* g (`error_gain`, 1/(rad·s)): the share of the therapist's range kp_max − kp_min added per
  second for each radian of error above the deadband (so one value fits knee and ankle);
* e_db (`error_deadband`, rad): the error a patient may make without being helped more;
* e = q_ref − q, the reference the law tracks (clipped into the range of motion).

**Equilibrium** (what the therapist sets the bound with): averaged over the exercise's cycles K
settles where the two terms cancel::

    mean (|e| − e_db)⁺ = (K − kp_min) / (g · T · (kp_max − kp_min))  ≤  1 / (g · T)

so a patient who needs guidance ends with a mean absolute error of at most
``error_bound = e_db + 1 / (g·T)`` (the defaults: 2° + 2° = 4°) as long as kp_max suffices to
get there; a patient who follows within e_db on their own gets kp_min. If even kp_max leaves a
larger error, K stays at kp_max, which is then the follow mode's guidance.

Bounds: lo = min(kp_min, hi), hi = min(kp_max, cap) where cap is the stiffness the loop may apply
at the period it achieves (`ControlCore`'s rate-aware cap, itself below `MAX_KP`): the state never
winds up beyond what can be applied. Damping keeps the damping ratio of the follow gains
(`damping_for`): kd = kd_follow · sqrt(K / kp_follow), at most `MAX_KD` (and the caller's
rate-aware damping cap after that). A tick with a non-finite error, or one the caller freezes
(torque off or ramping, engagement blend, fallback, stop, stale data), holds K and restarts the
time base, so a frozen interval is never integrated afterwards. Scalar math, one call per tick.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from exo_ros.control.integral import TimeBase
from exo_ros.control.law import MAX_KP
from exo_ros.model.joint_space import JOINT_NAMES

__all__ = [
    "ERROR_DEADBAND_RANGE",
    "ERROR_GAIN_RANGE",
    "FORGETTING_TIME_RANGE",
    "MAX_ADAPT_STEP",
    "AssistAdaptation",
    "AssistSettings",
    "damping_for",
]

#: Longest time step (s) credited to the adaptation in one tick: a host stall is not a long
#: stretch of error (the same bound as the controller's period estimate).
MAX_ADAPT_STEP = 0.1
#: Accepted forgetting time constants, s.
FORGETTING_TIME_RANGE = (0.5, 600.0)
#: Accepted error gains, 1/(rad·s).
ERROR_GAIN_RANGE = (0.0, 1000.0)
#: Accepted deadbands, rad (at most the default tracking bound, 15°).
ERROR_DEADBAND_RANGE = (0.0, 0.26)


@dataclass(frozen=True, slots=True)
class AssistSettings:
    """The therapist's bound and the adaptation's speed; per-joint values are (knee, ankle).

    Defaults: kp_max is the follow mode's stiffness (full guidance = follow), kp_min an eighth
    of it at the knee (a 10° error costs 0.9 N·m) and a tenth at the ankle; T = 10 s (Emken's
    per-stride f ≈ 0.9 at a stride a second); 2° free, 2° more before K reaches kp_max.
    """

    kp_min: tuple[float, float] = (5.0, 1.0)
    kp_max: tuple[float, float] = (40.0, 10.0)
    forgetting_time: float = 10.0
    error_gain: float = 2.86  # 1/(rad·s): 1 / (g·T) = 0.035 rad = 2°
    error_deadband: float = 0.035  # rad, 2°

    def __post_init__(self) -> None:
        for name in ("kp_min", "kp_max"):
            values = getattr(self, name)
            if not (isinstance(values, tuple) and len(values) == 2):
                raise ValueError(f"assist.{name}={values!r} must be a (knee, ankle) tuple")
            for joint, value, top in zip(JOINT_NAMES, values, MAX_KP, strict=True):
                if not (isinstance(value, (int, float)) and math.isfinite(value)
                        and 0.0 <= value <= top):
                    raise ValueError(f"assist.{name}.{joint} {value!r} outside [0, {top:g}] "
                                     "N·m/rad (MAX_KP)")
        for joint, lo, hi in zip(JOINT_NAMES, self.kp_min, self.kp_max, strict=True):
            if lo > hi:
                raise ValueError(f"assist.kp_min.{joint} {lo:g} exceeds assist.kp_max.{joint} "
                                 f"{hi:g} N·m/rad: the bound must have kp_min ≤ kp_max")
        for name, (lo, hi) in (("forgetting_time", FORGETTING_TIME_RANGE),
                               ("error_gain", ERROR_GAIN_RANGE),
                               ("error_deadband", ERROR_DEADBAND_RANGE)):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value)
                    and lo <= value <= hi):
                raise ValueError(f"assist.{name} {value!r} outside [{lo:g}, {hi:g}]")

    @property
    def error_bound(self) -> float:
        """Mean absolute error (rad) a patient who needs guidance settles within: e_db + 1/(g·T)
        (inf with g = 0: nothing ever adds guidance).
        """
        g = self.error_gain * self.forgetting_time
        return self.error_deadband + (1.0 / g if g > 0.0 else math.inf)


def damping_for(kp: float, kp_ref: float, kd_ref: float, kd_max: float) -> float:
    """The damping for stiffness `kp` with the damping ratio of (kp_ref, kd_ref): ζ ∝ kd/√kp, so
    kd = kd_ref·√(kp/kp_ref); `kd_ref` itself when kp_ref is 0 (no ratio to keep); ≤ kd_max.
    """
    kd = kd_ref * math.sqrt(kp / kp_ref) if kp_ref > 0.0 else kd_ref
    return kd if kd < kd_max else kd_max


class AssistAdaptation:
    """The adaptive stiffness per joint, its one piece of state (see the module docstring)."""

    __slots__ = ("_kp", "_time", "settings")

    def __init__(self, settings: AssistSettings | None = None) -> None:
        self.settings = settings or AssistSettings()
        self._kp = self.settings.kp_max
        self._time = TimeBase(MAX_ADAPT_STEP)  # of the last adapting tick

    @property
    def kp(self) -> tuple[float, float]:
        """The stiffness (knee, ankle), N·m/rad."""
        return self._kp

    def set_settings(self, settings: AssistSettings) -> None:
        """New bounds or speed (validated by AssistSettings); K is clamped into the new bound."""
        if not isinstance(settings, AssistSettings):
            raise TypeError(f"settings must be AssistSettings, got {type(settings).__name__}")
        self.settings = settings
        (k0, k1), (lo0, lo1), (hi0, hi1) = self._kp, settings.kp_min, settings.kp_max
        self._kp = (min(max(k0, lo0), hi0), min(max(k1, lo1), hi1))

    def restart(self, cap: Sequence[float] = (math.inf, math.inf)) -> None:
        """(Re-)entry: full guidance, kp_max (at most `cap`); the patient earns it down.

        kp_max, not kp_min, because entry is an engagement: the reference blends from wherever
        the leg is onto the master's, and a soft stiffness would let a passive leg lag it into
        the tracking watchdog before the adaptation has had time to rise.
        """
        hi0, hi1 = self.settings.kp_max
        self._kp = (min(hi0, cap[0]), min(hi1, cap[1]))
        self._time.restart()

    def freeze(self) -> None:
        """This tick does not adapt: K held, and the next adapting tick starts a new time base."""
        self._time.restart()

    def update(self, now: float, error: Sequence[float],
               cap: Sequence[float] = (math.inf, math.inf)) -> tuple[float, float]:
        """One adapting tick at `now` (s) with the tracking error (knee, ankle) in rad and the
        largest stiffness the loop may apply (`cap`); returns K. Non-finite input holds K.
        """
        e0, e1 = error
        dt = self._time.step(now, math.isfinite(e0) and math.isfinite(e1))
        if dt == 0.0:
            return self._kp
        s = self.settings
        decay = math.exp(-dt / s.forgetting_time)
        # The error held over the step: the ODE's exact solution for it (zero-order hold), so
        # the equilibrium and the time constant are the stated ones at any period.
        rate = s.error_gain * s.forgetting_time * (1.0 - decay)
        out = [0.0, 0.0]
        for j in range(2):
            lo, hi = s.kp_min[j], s.kp_max[j]
            rise = rate * (hi - lo) * (abs(error[j]) - s.error_deadband)
            if cap[j] < hi:
                hi = cap[j]
            if hi < lo:
                lo = hi
            k = lo + (self._kp[j] - lo) * decay + (rise if rise > 0.0 else 0.0)
            out[j] = hi if k > hi else lo if k < lo else k
        self._kp = (out[0], out[1])
        return self._kp
