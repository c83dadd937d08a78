"""The last stage before the motors: every torque command passes through `SafetyLayer.step`.

It runs after the control law, every tick, and cannot be switched off by parameters: the
configuration only moves thresholds inside bounded ranges. Pipeline per joint::

    desired → saturation ±L (L = min(patient max_effort, motor limit))
            → range-of-motion / velocity bounds [lo, hi]   (`exo_ros.safety.limits`)
            → × ramp factor (0 → 1 over ramp_time after every torque-on)
            → slew-rate limit (|Δτ| ≤ slew·dt per tick)
            → cut into [min(lo, 0), max(hi, 0)]

Adding torque is always rate-limited, and so is a commanded decrease (the slew limit acts both
ways); what is not rate-limited is removing torque for safety: the final cut moves the command
towards zero at once (an outward push stops at once at a hard limit), and a fault gives zero
torque in the same tick. Push-back torque (lo > 0 or hi < 0) builds up at the slew rate.

Which condition does what, and why:

* NONFINITE (NaN/inf in time, measured, reference or desired values) → zero torque, latched:
  nothing computed from such data can be trusted.
* RANGE (measured position more than `range_fault_margin` past a hard limit) → zero, latched:
  a lost or shifted zero makes gravity compensation push the wrong way.
* TRACKING (|reference − measured| > bound for longer than `tracking_time`, checked once the
  ramp is complete) → zero, latched: a jam, a spasm or a motor that cannot hold.
* ESTOP input → zero, latched until `reset()`.
* STATE_LOST (the caller's `state_lost` input: slave data stale for too long) → zero, latched.
* STATE_SOURCE (the caller's `latch`: a second publisher of the slave's state, a replayed bag
  or a spoofer) → zero, latched: the feedback cannot be told from the impostor's.
  The layer's own output is zero for every latched fault; whether the leg is first lowered
  under damping (a category-1 stop, for faults where the feedback is still trusted) is decided
  by its caller, `exo_ros.control.tick.ControlCore`.
* Slave state older than `state_timeout` → zero torque, not latched; with fresh data torque
  comes back through the ramp. Its values are not judged while stale.
* Master data older than `master_timeout` → `fallback` set (warning MASTER_TIMEOUT); the node
  switches the controller to HOLD or GRAVITY. The layer itself keeps limiting as usual.

After any latched fault, and after `reset()`, torque returns only once `enable` has been seen
false and then true again: a reset never starts motion by itself (re-arm, warning REARM).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from enum import IntEnum, IntFlag

from exo_ros.model.joint_space import JOINT_NAMES
from exo_ros.patient import JointLimits, Patient
from exo_ros.safety.limits import (
    REASON_SOFT,
    REASON_VELOCITY,
    SoftLimits,
    effort_bounds,
    references_clipped,
)

__all__ = [
    "MAX_TICK",
    "Fault",
    "JointSafety",
    "Limited",
    "RampShape",
    "SafetyConfig",
    "SafetyLayer",
    "SafetyOutput",
    "SafetyWarning",
    "references_clipped",
]

#: Longest time step (s) credited to the slew limit, the ramp and the timers in one tick: a late
#: tick must not license a large torque step or an early fault.
MAX_TICK = 0.02


class Fault(IntFlag):
    """Latched faults: zero torque until `SafetyLayer.reset()` and a fresh enable."""

    NONE = 0
    NONFINITE = 1
    TRACKING = 2
    ESTOP = 4
    RANGE = 8
    STATE_LOST = 16  # slave data stale for longer than the caller's state_lost_time
    STATE_SOURCE = 32  # the slave's state came from more than one publisher (`latch`)


class SafetyWarning(IntFlag):
    """Conditions reported each tick; not latched."""

    NONE = 0
    MASTER_TIMEOUT = 1  # fallback: the controller should hold or compensate gravity only
    STATE_TIMEOUT = 2  # slave data stale: zero torque until fresh data
    RAMPING = 4  # torque ramp-in in progress
    DISABLED = 8  # torque not requested
    REARM = 16  # faults cleared or just latched: enable must go false, then true
    CLOCK = 32  # time went backwards, repeated, or the tick was later than MAX_TICK


class Limited(IntFlag):
    """Per-joint reasons the output differs from the desired torque."""

    NONE = 0
    SATURATED = 1  # |desired| above the torque limit
    SOFT_LIMIT = REASON_SOFT  # range-of-motion law (soft zone, hard limit)
    VELOCITY = REASON_VELOCITY  # velocity limit
    SLEW = 8  # slew-rate limit


class RampShape(IntEnum):
    """Ramp-in profile: both start at 0 and end at 1; cosine also starts and ends flat."""

    COSINE = 0
    LINEAR = 1


def _finite(value: float) -> bool:
    return isinstance(value, (int, float)) and math.isfinite(value)


def _check_range(owner: str, name: str, value: float, lo: float, hi: float) -> None:
    if not (_finite(value) and lo <= value <= hi):
        raise ValueError(f"{owner}.{name}={value!r} outside [{lo:g}, {hi:g}]")


@dataclass(frozen=True, slots=True)
class JointSafety:
    """Everything the layer needs about one joint: hard limits, soft limits, motor limit (N·m)."""

    limits: JointLimits
    soft: SoftLimits
    motor_torque_limit: float
    #: Smallest inertia the joint sees (kg·m²), for the soft-limit damper's cap at the period
    #: the loop achieves (`SafetyLayer.set_period`); None: no cap beyond `soft`'s own.
    inertia: float | None = None

    def __post_init__(self) -> None:
        if not (_finite(self.motor_torque_limit) and self.motor_torque_limit > 0.0):
            raise ValueError(
                f"JointSafety.motor_torque_limit={self.motor_torque_limit!r} must be positive"
            )
        lim = self.limits
        for name in JointLimits.__slots__:
            if not _finite(getattr(lim, name)):
                raise ValueError(f"JointSafety.limits.{name}={getattr(lim, name)!r} not finite")
        if not (lim.min_position < lim.max_position and lim.max_velocity > 0.0
                and lim.max_effort > 0.0):
            raise ValueError(f"JointSafety.limits={lim!r} inconsistent")
        if not lim.min_position <= self.soft.soft_lower < self.soft.soft_upper <= lim.max_position:
            raise ValueError(
                f"JointSafety.soft=[{self.soft.soft_lower:g}, {self.soft.soft_upper:g}] must lie "
                f"inside the hard limits [{lim.min_position:g}, {lim.max_position:g}]"
            )

    @property
    def torque_limit(self) -> float:
        """The torque no command may exceed: min(patient max_effort, motor limit)."""
        return min(self.limits.max_effort, self.motor_torque_limit)

    @classmethod
    def default(
        cls,
        limits: JointLimits,
        motor_torque_limit: float,
        *,
        inertia: float | None = None,
        period: float | None = None,
    ) -> JointSafety:
        """Soft limits derived from the hard ones (`SoftLimits.from_hard` defaults)."""
        effort = min(limits.max_effort, motor_torque_limit)
        soft = SoftLimits.from_hard(limits, max_effort=effort, inertia=inertia, period=period)
        return cls(limits, soft, motor_torque_limit, inertia)

    def soft_for_period(self, period: float) -> SoftLimits:
        """`soft` with its damper capped for a loop running at `period` s (kd·dt/I ≤ 0.5)."""
        if self.inertia is None:
            return self.soft
        return self.soft.capped_for(self.inertia, period)


@dataclass(frozen=True, slots=True)
class SafetyConfig:
    """Thresholds of the layer; each is bounded so that no value disables a check.

    slew_rate N·m/s, ramp_time s, tracking_bound (knee, ankle) rad, tracking_time s,
    master_timeout and state_timeout s, range_fault_margin rad.
    """

    slew_rate: float = 100.0
    ramp_time: float = 1.0
    ramp_shape: RampShape = RampShape.COSINE
    tracking_bound: tuple[float, float] = (0.26, 0.26)
    tracking_time: float = 0.5
    master_timeout: float = 0.1
    state_timeout: float = 0.02
    range_fault_margin: float = math.radians(10.0)

    #: (lo, hi) allowed for each field.
    BOUNDS = {
        "slew_rate": (1.0, 500.0),
        "ramp_time": (0.1, 10.0),
        "tracking_time": (0.01, 2.0),
        "master_timeout": (0.005, 2.0),
        "state_timeout": (0.002, 0.5),
        "range_fault_margin": (0.01, 0.5),
    }
    TRACKING_BOUND = (0.02, 0.7)

    def __post_init__(self) -> None:
        for name, (lo, hi) in self.BOUNDS.items():
            _check_range("SafetyConfig", name, getattr(self, name), lo, hi)
        if not isinstance(self.ramp_shape, RampShape):
            raise ValueError(f"SafetyConfig.ramp_shape={self.ramp_shape!r} is not a RampShape")
        bound = self.tracking_bound
        if not (isinstance(bound, tuple) and len(bound) == 2):
            raise ValueError(f"SafetyConfig.tracking_bound={bound!r} must be (knee, ankle)")
        for value in bound:
            _check_range("SafetyConfig", "tracking_bound", value, *self.TRACKING_BOUND)


@dataclass(frozen=True, slots=True)
class SafetyOutput:
    """One tick's result: the torques to send and why they are what they are."""

    torque: tuple[float, float]  # N·m, (knee, ankle): always finite, |τ| ≤ torque_limit
    limited: tuple[Limited, Limited]
    faults: Fault
    warnings: SafetyWarning
    ramp: float  # 0..1, the factor applied this tick
    fallback: bool  # master data stale: hold or gravity-only
    torque_on: bool  # False when the output is forced to zero

    def joint_flags(self, joint: str) -> Limited:
        """The flags of one joint by name."""
        return self.limited[JOINT_NAMES.index(joint)]


_ZERO = (0.0, 0.0)
_NO_LIMIT = (Limited.NONE, Limited.NONE)


class SafetyLayer:
    """Per-tick torque limiter and fault latch for the two joints (not thread-safe: one loop)."""

    __slots__ = (
        "_armed",
        "_config",
        "_faults",
        "_gravity",
        "_joints",
        "_last_now",
        "_period",
        "_prev",
        "_ramp_elapsed",
        "_soft",
        "_torque_was_on",
        "_track_time",
    )

    def __init__(
        self,
        joints: Sequence[JointSafety] | Mapping[str, JointSafety],
        config: SafetyConfig | None = None,
        gravity: Callable[[float, float], tuple[float, float]] | None = None,
    ) -> None:
        """`gravity(q_knee, q_ankle)` → holding torques centres the soft-limit law on them
        (`exo_ros.safety.limits`); `for_patient` passes the patient model's.
        """
        if isinstance(joints, Mapping):
            joints = [joints[name] for name in JOINT_NAMES]
        joints = tuple(joints)
        if len(joints) != 2 or not all(isinstance(j, JointSafety) for j in joints):
            raise ValueError("SafetyLayer.joints must be (knee, ankle) JointSafety")
        self._joints: tuple[JointSafety, JointSafety] = (joints[0], joints[1])
        self._soft = [joints[0].soft, joints[1].soft]
        self._period = 0.0
        self._config = config or SafetyConfig()
        self._gravity = gravity
        self._faults = Fault.NONE
        self._armed = True
        self._last_now: float | None = None
        self._prev = [0.0, 0.0]
        self._ramp_elapsed = 0.0
        self._torque_was_on = False
        self._track_time = [0.0, 0.0]

    @classmethod
    def for_patient(
        cls,
        patient: Patient,
        motor_torque_limits: Sequence[float],
        config: SafetyConfig | None = None,
        *,
        period: float = 0.002,
    ) -> SafetyLayer:
        """Default soft limits for this patient, with k_velocity capped for the loop `period`.

        The cap uses the smallest effective inertia of each joint over the range of motion (the
        other joint free), so the foot's light inertia sets the ankle's. Consequence: at rest
        the ankle's soft-law bounds are G ± k_v·v_max (≈ 11.5 N·m for 65 kg at 2 ms, 1.1 N·m
        at 20 ms), centred on the model's gravity torque G so that a slow loop still lifts the
        foot (~2 N·m) back into its range.
        """
        ankle = patient.limits["ankle"]
        inertia = patient.joint_space_leg().min_effective_inertia(
            (ankle.min_position, ankle.max_position))
        joints = [
            JointSafety.default(patient.limits[name], motor_torque_limits[i],
                                inertia=inertia[i], period=period)
            for i, name in enumerate(JOINT_NAMES)
        ]
        return cls(joints, config, gravity=patient.joint_space_leg().gravity_torque)

    @property
    def config(self) -> SafetyConfig:
        """The thresholds in use."""
        return self._config

    @property
    def joints(self) -> tuple[JointSafety, JointSafety]:
        """(knee, ankle) limits in use."""
        return self._joints

    @property
    def torque_limits(self) -> tuple[float, float]:
        """(knee, ankle) torque limits, N·m."""
        return self._joints[0].torque_limit, self._joints[1].torque_limit

    @property
    def faults(self) -> Fault:
        """Latched faults."""
        return self._faults

    @property
    def last_torque(self) -> tuple[float, float]:
        """The torque of the last tick (the slew limiter's start)."""
        return self._prev[0], self._prev[1]

    def set_period(self, period: float) -> None:
        """The period (s) the loop achieves: the soft-limit dampers are capped for it.

        Recomputed only when it moved by more than 2 %, so calling it every tick is cheap.
        """
        if not (math.isfinite(period) and period > 0.0) or \
                abs(period - self._period) <= 0.02 * self._period:
            return
        self._period = period
        self._soft = [j.soft_for_period(period) for j in self._joints]

    def reset(self) -> None:
        """Clear latched faults (an active e-stop input latches again on the next tick).

        Torque does not resume until enable has been false and then true again.
        """
        self._faults = Fault.NONE
        self._armed = False
        self._stop()

    def latch(self, fault: Fault) -> None:
        """Latch a fault the caller found outside `step` (STATE_SOURCE): zero torque from the
        next step until `reset()` and a fresh enable.
        """
        if fault and not self._faults:
            self._armed = False
        self._faults |= fault

    def _stop(self) -> None:
        self._prev[0] = self._prev[1] = 0.0
        self._ramp_elapsed = 0.0
        self._torque_was_on = False
        self._track_time[0] = self._track_time[1] = 0.0

    def step(
        self,
        now: float,
        tau: Sequence[float],
        q: Sequence[float],
        qd: Sequence[float],
        q_ref: Sequence[float] | None = None,
        *,
        enable: bool,
        estop: bool = False,
        master_age: float = 0.0,
        state_age: float = 0.0,
        state_lost: bool = False,
    ) -> SafetyOutput:
        """One tick: the torques (N·m) to send for desired `tau` at measured `q`, `qd`.

        `now` in s (any monotonic clock), ages in s. `q_ref` is the position reference the
        controller tracks (None in OFF/GRAVITY modes: no tracking check). An age whose magnitude
        exceeds its timeout (NaN included) counts as stale: a timestamp from the future means the
        clocks disagree. `state_lost` (the caller's long stale-data watchdog) latches
        STATE_LOST. Never raises for float inputs; every outcome is in the returned flags.
        """
        cfg = self._config
        warnings = SafetyWarning.NONE
        tau0, tau1 = tau
        q0, q1 = q
        qd0, qd1 = qd

        # Time: a repeated, backward or late tick is credited 0 … MAX_TICK seconds.
        dt = 0.0
        if _finite(now):
            if self._last_now is not None:
                dt = now - self._last_now
                if not 0.0 < dt <= MAX_TICK:
                    warnings |= SafetyWarning.CLOCK
                    dt = MAX_TICK if dt > MAX_TICK else 0.0
            self._last_now = now
        faults = self._faults
        if estop:
            faults |= Fault.ESTOP
        if state_lost:
            faults |= Fault.STATE_LOST

        state_fresh = abs(state_age) <= cfg.state_timeout  # NaN age → stale
        if not state_fresh:
            warnings |= SafetyWarning.STATE_TIMEOUT
        fallback = not abs(master_age) <= cfg.master_timeout
        if fallback:
            warnings |= SafetyWarning.MASTER_TIMEOUT

        finite = _finite(now) and _finite(tau0) and _finite(tau1)
        if state_fresh:
            finite = finite and _finite(q0) and _finite(q1) and _finite(qd0) and _finite(qd1)
        if q_ref is not None:
            r0, r1 = q_ref
            finite = finite and _finite(r0) and _finite(r1)
        if not finite:
            faults |= Fault.NONFINITE
        elif state_fresh:
            for i, value in ((0, q0), (1, q1)):
                lim = self._joints[i].limits
                m = cfg.range_fault_margin
                if not lim.min_position - m <= value <= lim.max_position + m:
                    faults |= Fault.RANGE

        if faults and not self._faults:
            self._armed = False
        self._faults = faults
        if not enable:
            self._armed = True
            warnings |= SafetyWarning.DISABLED
        elif not self._armed:
            warnings |= SafetyWarning.REARM
        if faults or not enable or not self._armed or not state_fresh:
            return self._off(faults, warnings, fallback)

        # Ramp-in: restarts at 0 on the first torque-on tick after any stop.
        if self._torque_was_on:
            self._ramp_elapsed += dt
        else:
            self._ramp_elapsed = 0.0
            self._torque_was_on = True
        x = self._ramp_elapsed / cfg.ramp_time
        if x >= 1.0:
            ramp = 1.0
        else:
            warnings |= SafetyWarning.RAMPING
            ramp = x if cfg.ramp_shape == RampShape.LINEAR else 0.5 - 0.5 * math.cos(math.pi * x)

        # Tracking: only once the ramp is complete (a ramping controller is meant to lag).
        if q_ref is not None and ramp >= 1.0:
            refs = references_clipped(q_ref, [j.limits for j in self._joints])
            for i, (r, m) in enumerate(((refs[0], q0), (refs[1], q1))):
                if abs(r - m) > cfg.tracking_bound[i]:
                    self._track_time[i] += dt
                    if self._track_time[i] > cfg.tracking_time:
                        faults |= Fault.TRACKING
                else:
                    self._track_time[i] = 0.0
            if faults:
                self._faults = faults
                self._armed = False
                return self._off(faults, warnings, fallback)
        else:
            self._track_time[0] = self._track_time[1] = 0.0

        step_max = cfg.slew_rate * dt
        g0, g1 = (0.0, 0.0) if self._gravity is None else self._gravity(q0, q1)
        out0, f0 = self._joint(0, tau0, q0, qd0, ramp, step_max, g0)
        out1, f1 = self._joint(1, tau1, q1, qd1, ramp, step_max, g1)
        return SafetyOutput((out0, out1), (Limited(f0), Limited(f1)), faults, warnings, ramp,
                            fallback, True)

    def _joint(
        self, i: int, desired: float, q: float, qd: float, ramp: float, step_max: float,
        gravity: float,
    ) -> tuple[float, int]:
        joint = self._joints[i]
        limit = joint.torque_limit
        flags = 0
        target = desired
        if target > limit:
            target, flags = limit, Limited.SATURATED
        elif target < -limit:
            target, flags = -limit, Limited.SATURATED
        lo, hi, why_lo, why_hi = effort_bounds(joint.limits, self._soft[i], q, qd, limit, gravity)
        if target > hi:
            target, flags = hi, flags | why_hi
        elif target < lo:
            target, flags = lo, flags | why_lo
        target *= ramp
        prev = self._prev[i]
        out = target
        if target - prev > step_max:
            out, flags = prev + step_max, flags | Limited.SLEW
        elif target - prev < -step_max:
            out, flags = prev - step_max, flags | Limited.SLEW
        # A safety cut is never rate-limited: outward pushes stop at once.
        cut_hi = hi if hi > 0.0 else 0.0
        cut_lo = lo if lo < 0.0 else 0.0
        if out > cut_hi:
            out = cut_hi
        elif out < cut_lo:
            out = cut_lo
        if not -limit <= out <= limit:  # unreachable by construction; kept as the last guard
            out = 0.0
        self._prev[i] = out
        return out, flags

    def _off(self, faults: Fault, warnings: SafetyWarning, fallback: bool) -> SafetyOutput:
        self._stop()
        return SafetyOutput(_ZERO, _NO_LIMIT, faults, warnings, 0.0, fallback, False)
