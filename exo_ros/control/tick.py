"""One control tick of the slave leg, with no ROS: mode, fallback, engagement, stops, safety.

`ControlCore.step(now, master, slave, estop)` is everything `exo_controller` (and `exo_sim`) does
between reading the latest samples and publishing a command, so every sequencing rule is a plain
unit test:

* **mode** — the requested mode, or the fallback (HOLD or GRAVITY) while the master's data is
  older than `master_timeout` (FOLLOW and MIRROR_GAIT);
* **gait mirroring** — MIRROR_GAIT follows the master as it was half its gait period ago
  (`exo_ros.control.gait`: the period estimated online from the master's knee, fed every tick
  in every mode) exactly as FOLLOW follows the live one; while that gait is not regular the
  mode in effect is HOLD (a warning says why), and mirroring is re-engaged from the measured
  pose once it is regular again;
* **every re-enable starts from the measured pose** — whenever torque is off (start-up, fault,
  e-stop, stale slave data, reset, mode change) the HOLD pose is re-captured from the live pose
  and the FOLLOW engagement re-armed from it, so torque returning never drives the leg back to an
  old pose or steps onto a distant master (`EngageBlend`);
* **stop categories** (IEC 60204-1) — a latched fault where the motors' own feedback is still
  trusted (e-stop, tracking fault) and an operator stop (mode → off, `stop()`) are a *category-1
  controlled stop*: the leg is lowered under pure damping τ = −c·q̇, never above the torque applied
  when the stop began, until it is at rest or `stop_time` has passed, then torque off. Where the
  feedback is not trusted (non-finite data, a position beyond its range: a lost zero, slave data
  stale or lost) the stop is *category 0*: zero torque in the same tick;
* **slave data lost** — stale for longer than `state_lost_time` latches STATE_LOST (a short
  gap only zeroes torque until fresh data, and the torque ramps in again);
* **assist-as-needed** — ASSIST is FOLLOW (same engagement, fallback, stops, ramp) with the
  stiffness of `exo_ros.control.assist`: restarted at kp_max on every (re-)entry, adapted only
  while torque is fully on, the engagement complete and no stop or stale data, else held;
* **the tracking integral** — FOLLOW adds a bounded, leaky integral of its error
  (`exo_ros.control.integral`: a model's static offset, e.g. a wrong mass): reset whenever
  torque was off, on every stop and mode change and outside FOLLOW, integrated only while
  torque is fully on with no stop, fault or stale data, per joint only while the safety layer
  left its command as it was, at a rate capped for the damping in effect;
* **rate-aware gains** — the damping the loop applies (controller kd and the safety layer's
  soft-limit damper) is capped for the period the loop *achieves*, not only the nominal one: a
  loaded host that halves the rate must not turn a stable damper into an oscillator.

Scalar math; one call per tick; not thread-safe (one loop).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import IntEnum

from exo_ros.control.assist import AssistAdaptation, AssistSettings, damping_for
from exo_ros.control.engage import EngageBlend
from exo_ros.control.gait import GaitMirror, GaitSettings, Reference
from exo_ros.control.integral import IntegralSettings, TrackingIntegral, integral_rate
from exo_ros.control.law import (
    MAX_KD,
    MAX_SAMPLED_DAMPING,
    MAX_SAMPLED_STIFFNESS,
    TRACKING_MODES,
    ControlGains,
    Controller,
    Mode,
)
from exo_ros.model.joint_space import JointSpaceLeg
from exo_ros.safety.controlled_stop import (
    MAX_STOP_TIME,
    ControlledStop,
    StopConfig,
    StopPhase,
)
from exo_ros.safety.layer import Fault, Limited, SafetyLayer, SafetyOutput, SafetyWarning

__all__ = [
    "CATEGORY_0_FAULTS",
    "ControlCore",
    "ControlSettings",
    "LatestJointState",
    "StopCategory",
    "TickEvent",
    "TickResult",
]

#: Faults whose data cannot be trusted: immediate torque-off (category 0). Every other latched
#: fault (ESTOP, TRACKING) is lowered under damping first (category 1).
CATEGORY_0_FAULTS = Fault.NONFINITE | Fault.RANGE | Fault.STATE_LOST | Fault.STATE_SOURCE

#: Ticks over which the achieved period is averaged for the rate-aware gain caps.
PERIOD_WINDOW = 20
#: Longest achieved period (s) the caps are computed for.
MAX_PERIOD_ESTIMATE = 0.1
#: References and hold poses are kept this far inside the soft-limit zones (rad, 1°).
REFERENCE_INSET = math.radians(1.0)


class StopCategory(IntEnum):
    """How torque is being removed (IEC 60204-1 stop categories)."""

    NONE = -1  # no stop in progress
    IMMEDIATE = 0  # category 0: torque off at once
    CONTROLLED = 1  # category 1: lowered under damping, then torque off


@dataclass(frozen=True, slots=True)
class ControlSettings:
    """Sequencing parameters (s; damping N·m·s/rad per (knee, ankle)); `gait`: the gait
    mirror's period estimator (`exo_ros.control.gait.GaitSettings`).
    """

    period: float = 0.002
    fallback_mode: Mode = Mode.HOLD
    engage_time: float = 2.0
    state_lost_time: float = 1.0
    stop_time: float = 3.0
    stop_damping: tuple[float, float] = (12.0, 1.0)
    gait: GaitSettings = field(default_factory=GaitSettings)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.period) and 0.0 < self.period <= 0.1):
            raise ValueError(f"ControlSettings.period={self.period!r} outside (0, 0.1] s")
        if self.fallback_mode not in (Mode.HOLD, Mode.GRAVITY):
            raise ValueError(
                f"ControlSettings.fallback_mode={self.fallback_mode!r}: hold | gravity")
        if not (math.isfinite(self.state_lost_time) and 0.05 <= self.state_lost_time <= 10.0):
            raise ValueError(
                f"ControlSettings.state_lost_time={self.state_lost_time!r} outside [0.05, 10] s")
        if not (math.isfinite(self.stop_time) and 0.1 <= self.stop_time <= MAX_STOP_TIME):
            raise ValueError(
                f"ControlSettings.stop_time={self.stop_time!r} outside [0.1, {MAX_STOP_TIME}] s")
        if not isinstance(self.gait, GaitSettings):
            raise ValueError(f"ControlSettings.gait={self.gait!r} must be GaitSettings")
        if len(self.stop_damping) != 2 or not all(
                math.isfinite(c) and 0.0 < c <= 50.0 for c in self.stop_damping):
            raise ValueError(
                f"ControlSettings.stop_damping={self.stop_damping!r}: two values in (0, 50]")


#: Time constant (s) of each of the `ACCELERATION_STAGES` first-order low-passes in cascade
#: on the differentiated velocity that estimate a sample's acceleration. The cascade lags the
#: true acceleration by about their sum (plus, for an encoder master, its velocity filter's
#: τ); a cascade cuts the noise of a differentiated, quantised velocity far more than one
#: filter of the same delay would (its gain falls as f⁻ⁿ above 1/(2πτ)).
ACCELERATION_TAU = 0.01
ACCELERATION_STAGES = 3
#: Samples further apart than this (s) restart the acceleration estimate.
ACCELERATION_GAP = 0.1


class LatestJointState:
    """The latest complete (knee, ankle) sample of a topic and when it arrived (monotonic s).

    `acceleration` is estimated from consecutive velocities and their stamps (the sender's
    clock, so delivery jitter does not enter the derivative), low-passed by a cascade of
    `ACCELERATION_STAGES` first-order filters of `ACCELERATION_TAU` each: JointState carries
    no acceleration, and the model feedforward needs the master's. None until two samples
    close enough in time have arrived (the first derivative then seeds every stage).
    """

    __slots__ = ("_stages", "_stamp", "acceleration", "effort", "position", "received_at",
                 "velocity")
    acceleration: tuple[float, float] | None
    _stages: list[list[float]]  # per stage [knee, ankle]; empty: not seeded

    def __init__(self) -> None:
        self.position = (math.nan, math.nan)
        self.velocity = (math.nan, math.nan)
        self.effort = (math.nan, math.nan)
        self.received_at = -math.inf
        self._stamp = math.nan
        self._forget_acceleration()

    def set(self, now: float, position: Sequence[float], velocity: Sequence[float],
            effort: Sequence[float] | None = None, stamp: float | None = None) -> None:
        """Store one complete sample received at `now`, sent at `stamp` (default: `now`)."""
        stamp = now if stamp is None else stamp
        v0, v1 = float(velocity[0]), float(velocity[1])
        dt = stamp - self._stamp
        if 0.0 < dt <= ACCELERATION_GAP and math.isfinite(v0) and math.isfinite(v1):
            p0, p1 = self.velocity
            raw0, raw1 = (v0 - p0) / dt, (v1 - p1) / dt
            stages = self._stages
            if not math.isfinite(raw0 + raw1):
                # (after a refused velocity, or an overflow): restart rather than carry a NaN
                self._forget_acceleration()
            elif not stages:
                self._stages = [[raw0, raw1] for _ in range(ACCELERATION_STAGES)]
                self.acceleration = (raw0, raw1)
            else:
                k = dt / (ACCELERATION_TAU + dt)
                for stage in stages:
                    raw0 = stage[0] = stage[0] + k * (raw0 - stage[0])
                    raw1 = stage[1] = stage[1] + k * (raw1 - stage[1])
                self.acceleration = (raw0, raw1)
        elif not 0.0 < dt <= ACCELERATION_GAP:
            self._forget_acceleration()
        self._stamp = stamp
        self.position = (float(position[0]), float(position[1]))
        self.velocity = (v0, v1)
        if effort is not None:
            self.effort = (float(effort[0]), float(effort[1]))
        self.received_at = now

    def invalidate(self) -> None:
        """A sample arrived that was refused: the sample is unusable (non-finite)
        until the next one is stored; the stamp and the arrival age stay those of the last
        stored one.
        """
        self.position = (math.nan, math.nan)
        self.velocity = (math.nan, math.nan)
        self._forget_acceleration()

    def _forget_acceleration(self) -> None:
        """No estimate until two close samples again: the next derivative seeds every stage."""
        self.acceleration = None
        self._stages = []

    @property
    def finite(self) -> bool:
        """Position and velocity are finite (a usable sample)."""
        return all(math.isfinite(v) for v in (*self.position, *self.velocity))

    def age(self, now: float) -> float:
        """Seconds since the last complete sample (inf before the first)."""
        return now - self.received_at

    @property
    def stamp(self) -> float:
        """When the last sample was taken, on the sender's clock (its header stamp, s), or its
        receive time `now` when it came without one; nan before the first.
        """
        return self._stamp

    @property
    def seen(self) -> bool:
        """A sample has arrived at least once."""
        return self.received_at > -math.inf


@dataclass(frozen=True, slots=True)
class TickEvent:
    """A transition worth one log line (`level`: info | warning | error)."""

    level: str
    message: str


@dataclass(frozen=True, slots=True)
class TickResult:
    """One tick: the torques to command and why."""

    torque: tuple[float, float]  # N·m, always finite, within the layer's torque limits
    safety: SafetyOutput
    mode: Mode  # the mode in effect (after the fallback)
    q_ref: tuple[float, float] | None  # the position reference tracked (None: no tracking)
    stop: StopCategory
    events: tuple[TickEvent, ...]


def _deg(pose: Sequence[float]) -> str:
    return f"knee {math.degrees(pose[0]):.1f}°, ankle {math.degrees(pose[1]):.1f}°"


class ControlCore:
    """The controller's per-tick sequencing around `Controller` and `SafetyLayer`."""

    def __init__(
        self,
        leg: JointSpaceLeg,
        controller: Controller,
        safety: SafetyLayer,
        settings: ControlSettings | None = None,
        *,
        inertia: tuple[float, float] | None = None,
        assist: AssistSettings | None = None,
        integral: IntegralSettings | None = None,
    ) -> None:
        """`inertia`: the smallest (knee, ankle) inertia the joints see (kg·m²), for the
        rate-aware damping cap; default: the leg's over the patient's ankle range. `assist`:
        the bound and speed of ASSIST's adaptation (default `AssistSettings()`). `integral`:
        FOLLOW's tracking integral (default `IntegralSettings()`: off).
        """
        self.leg = leg
        self.controller = controller
        self.safety = safety
        self.settings = settings or ControlSettings()
        ankle = safety.joints[1].limits
        if inertia is None:
            inertia = leg.min_effective_inertia((ankle.min_position, ankle.max_position))
        self.inertia = inertia
        #: The largest (knee, ankle) inertia the joints see (kg·m²): the integral's rate cap.
        self.integral_inertia = leg.max_inertia((ankle.min_position, ankle.max_position))
        # References stay a little inside the soft zones: on the boundary itself the control
        # law and the soft-limit law would take turns, tick by tick.
        controller.set_reference_range(
            [(j.soft.soft_lower + REFERENCE_INSET, j.soft.soft_upper - REFERENCE_INSET)
             for j in safety.joints])
        self.engage = EngageBlend(self.settings.engage_time)
        self.assist = AssistAdaptation(assist)
        self.integral = TrackingIntegral(integral)
        self._stiffness_cap = (math.inf, math.inf)  # this tick's rate-aware kp cap
        self.requested_mode = Mode.OFF
        self.mode = Mode.OFF
        self.fallback_active = False
        #: The master's gait period and its delayed motion (fed every tick, in every mode).
        self.gait = GaitMirror(self.settings.gait, self.settings.period)
        #: MIRROR_GAIT requested but the gait is not regular: HOLD in effect.
        self.gait_fallback = False
        self._gait_announced = False  # the current mirror request has logged its state
        self._gait_fed = -math.inf
        self._mirror_ref: Reference | None = None
        self._torque_off = True  # torque was off last tick: re-capture/re-arm from the pose
        self._driver_ok = True  # the driver applies torque (ControlCore.step's driver_ok)
        self._enable_latch = True  # False for one tick after reset(): the layer re-arms
        self._stop = StopCategory.NONE
        #: The controlled stop (category 1): its start, torque caps and rest detector; a new
        #: one for every stop begun from none (`_begin_stop`).
        self._stop_config = StopConfig(self.settings.stop_time)
        self._controlled = ControlledStop(self._stop_config)
        self._logged_faults = Fault.NONE
        self._logged_stale = False
        self._last_now = math.nan
        self._period_estimate = self.settings.period
        self.last: TickResult | None = None

    # ----- operator requests ----------------------------------------------------------------

    def request_mode(self, mode: Mode) -> None:
        """The mode the operator wants; OFF from a torque-on mode is a controlled stop."""
        self.requested_mode = Mode(mode)

    def set_gains(self, gains: ControlGains) -> None:
        """New gains (validated by ControlGains)."""
        self.controller.set_gains(gains)

    def set_assist(self, settings: AssistSettings) -> None:
        """New assist bound or speed (validated by AssistSettings); K is kept, clamped into it."""
        self.assist.set_settings(settings)

    def set_integral(self, settings: IntegralSettings) -> None:
        """New integral switch, authority or times (validated by IntegralSettings); the value
        is kept, clamped into the new authority (zero when switched off).
        """
        self.integral.set_settings(settings)

    def reset(self, estop: bool) -> tuple[bool, str]:
        """Clear latched faults (refused while the e-stop is pressed); torque ramps in again."""
        if estop:
            return False, "release /estop first"
        faults = self.safety.faults
        self.safety.reset()
        self._enable_latch = False
        self._end_stop()
        return True, (f"cleared {faults.name}" if faults else "nothing latched") + \
            "; torque ramps in again"

    @property
    def stopping(self) -> StopCategory:
        """The stop in progress (NONE when there is none)."""
        return self._stop

    @property
    def period_estimate(self) -> float:
        """The loop period the damping caps use: the nominal one or the achieved one if longer."""
        return self._period_estimate

    # ----- the tick -------------------------------------------------------------------------

    def latch(self, fault: Fault) -> None:
        """Latch a fault found outside the tick (e.g. STATE_SOURCE: a second publisher of the
        slave's state); the next tick stops by its category and logs it.
        """
        self.safety.latch(fault)

    def step(self, now: float, master: LatestJointState, slave: LatestJointState,
             estop: bool = False, driver_ok: bool = True) -> TickResult:
        """One tick at monotonic time `now` (s) with the latest samples and the e-stop input.

        `driver_ok` false: the driver is not applying torque (a fault that kept motor mode, or
        not enabled): zero torque, not latched, and the hold pose and the engagement follow
        the measured pose, so that after the driver's reset or re-activation the torque ramps
        in from where the leg is, never towards a target captured before the fault.
        """
        events: list[TickEvent] = []
        if driver_ok != self._driver_ok:
            self._driver_ok = driver_ok
            events.append(TickEvent("error", "driver fault or not enabled: zero torque until "
                                    "it is back, then re-engaged from the measured pose")
                          if not driver_ok else
                          TickEvent("info", "driver enabled again: torque ramps in from the "
                                    "measured pose"))
        self._track_period(now)
        if master.received_at != self._gait_fed:
            self._gait_fed = master.received_at
            self.gait.feed(master.received_at, master.position, master.velocity,
                           master.acceleration)
        q, qd = slave.position, slave.velocity
        finite_q = math.isfinite(q[0]) and math.isfinite(q[1])
        mode = self._effective_mode(now, master, events)
        if mode == Mode.OFF and self.mode != Mode.OFF and not self._torque_off \
                and self._stop == StopCategory.NONE and not self.safety.faults:
            what = self._begin_stop(now, StopCategory.CONTROLLED)
            events.append(TickEvent("warning", f"operator stop (mode off): {what}"))
        if mode != self.mode:
            self.mode = mode
            self._torque_off = True  # a new mode starts from the pose, as after torque-off
        if self._torque_off and finite_q:
            # Torque is off: the hold pose and the engagement follow the live pose, so torque
            # returning starts exactly where the leg is (never an old pose, never a step).
            self.controller.set_mode(mode, q if mode == Mode.HOLD else None)
        elif mode == Mode.HOLD and not finite_q:
            mode = Mode.OFF  # nothing measured to hold yet
            self.controller.set_mode(Mode.OFF)
        elif self.controller.mode != mode:
            self.controller.set_mode(mode, q if mode == Mode.HOLD else None)

        q_ref: tuple[float, float] | None = None
        qd_ref = (0.0, 0.0)
        qdd_ref = None
        if mode in TRACKING_MODES:
            if mode == Mode.MIRROR_GAIT:
                # misc (unpacking Reference | None): _effective_mode returns MIRROR_GAIT only
                # with a mirrored reference set (HOLD until the gait is regular).
                q_ref, qd_ref, qdd_ref = self._mirror_ref  # type: ignore[misc]
            else:
                q_ref, qd_ref = master.position, master.velocity
                qdd_ref = master.acceleration
            if self._torque_off:
                self.engage.rearm(now, q, q_ref)
            # The blend moves with the master (r = r_m + (1 − s)·offset), so the master's
            # acceleration is the feedforward's all along: the torque it adds is there from
            # the start instead of stepping in when the blend completes (the blend's own
            # −s̈·offset is left to the PD law, as small as its 2 s cosine makes it).
            q_ref, qd_ref = self.engage.apply(now, q_ref, qd_ref)
        elif mode == Mode.HOLD:
            q_ref = self.controller.hold_pose
        self._cap_damping()
        if mode == Mode.ASSIST:
            if self._torque_off:
                self.assist.restart(self._stiffness_cap)  # (re-)entry: full guidance
            self._apply_assist_gains()
        tau = self.controller.compute(q, qd, q_ref or q, qd_ref, qdd_ref) if finite_q \
            else (0.0, 0.0)
        if mode != Mode.FOLLOW or self._torque_off or self._stop != StopCategory.NONE:
            self.integral.reset()  # every engagement, stop and mode starts without it
        elif self.integral.settings.enabled:
            u0, u1 = self.integral.value
            tau = (tau[0] + u0, tau[1] + u1)
        enable = mode != Mode.OFF and self._enable_latch and self._stop == StopCategory.NONE \
            and driver_ok
        self._enable_latch = True
        state_age = slave.age(now)
        lost = slave.seen and state_age > self.settings.state_lost_time
        out = self.safety.step(
            now, tau, q, qd, q_ref, enable=enable, estop=estop,
            master_age=master.age(now) if mode in TRACKING_MODES else 0.0,
            state_age=state_age, state_lost=lost)
        torque = out.torque
        new_faults = out.faults & ~self._logged_faults
        if new_faults:
            category = StopCategory.IMMEDIATE if new_faults & CATEGORY_0_FAULTS or \
                self._stop == StopCategory.IMMEDIATE else StopCategory.CONTROLLED
            what = self._begin_stop(now, category)
            ref = "none" if q_ref is None else _deg(q_ref)
            events.append(TickEvent(
                "error", f"FAULT {new_faults.name}: {what}, latched until ~/reset (measured "
                f"{_deg(q)}, reference {ref})"))
        self._logged_faults = out.faults
        self._log_stale(out, slave, now, events)
        if self._stop != StopCategory.NONE:
            torque = self._stop_torque(now, out, qd, finite_q, events)
        # Torque off this tick (fault, e-stop, stale data, re-arm, stop): when it returns, the
        # reference starts again from wherever the leg is then, and blends only once the
        # torque has ramped in.
        self._torque_off = out.ramp == 0.0
        if 0.0 < out.ramp < 1.0:
            self.engage.postpone(now)
        if mode == Mode.ASSIST:
            self._adapt(now, out, q, q_ref)
        elif mode == Mode.FOLLOW and q_ref is not None:  # (always set in FOLLOW)
            self._integrate(now, out, q, q_ref)
        result = TickResult(torque, out, mode, q_ref, self._stop, tuple(events))
        self.last = result
        return result

    # ----- pieces ---------------------------------------------------------------------------

    def _track_period(self, now: float) -> None:
        """The period the loop achieves: a running mean over about `PERIOD_WINDOW` ticks (a
        single host stall is the watchdogs' business, a loop that stays slow is this one's),
        never below the nominal period nor above `MAX_PERIOD_ESTIMATE`.
        """
        dt = now - self._last_now
        self._last_now = now
        if not (math.isfinite(dt) and dt > 0.0):
            return
        dt = min(dt, MAX_PERIOD_ESTIMATE)
        est = self._period_estimate + (dt - self._period_estimate) / PERIOD_WINDOW
        self._period_estimate = max(est, self.settings.period)

    def _cap_damping(self) -> None:
        """Controller kd and kp and the layer's soft-limit law, capped for the achieved period."""
        period = self._period_estimate
        self.controller.set_damping_cap(tuple(
            MAX_SAMPLED_DAMPING * i / period for i in self.inertia))
        i0, i1 = self.inertia
        self._stiffness_cap = (MAX_SAMPLED_STIFFNESS * i0 / (period * period),
                               MAX_SAMPLED_STIFFNESS * i1 / (period * period))
        self.controller.set_stiffness_cap(self._stiffness_cap)
        self.safety.set_period(self._period_estimate)

    def _apply_assist_gains(self) -> None:
        """ASSIST's kp and kd for this tick: the adapted stiffness, the damping that keeps the
        follow gains' damping ratio (`damping_for`); the controller caps both for the period.
        """
        k0, k1 = self.assist.kp
        (r0, r1), (d0, d1) = self.controller.gains.kp, self.controller.gains.kd
        self.controller.set_assist_gains(
            (k0, k1), (damping_for(k0, r0, d0, MAX_KD[0]), damping_for(k1, r1, d1, MAX_KD[1])))

    def _adapt(self, now: float, out: SafetyOutput, q: tuple[float, float],
               q_ref: tuple[float, float] | None) -> None:
        """Adapt ASSIST's stiffness on this tick's error, only while it is the law that acts:
        torque fully on (ramp complete), the engagement over, no fault, stop or stale data.
        """
        if (q_ref is None or self._stop != StopCategory.NONE or out.faults or not out.torque_on
                or out.ramp < 1.0 or self.engage.progress(now) < 1.0
                or out.warnings & (SafetyWarning.STATE_TIMEOUT | SafetyWarning.MASTER_TIMEOUT)):
            self.assist.freeze()
            return
        r0, r1 = self.controller.clip_reference(q_ref)
        self.assist.update(now, (r0 - q[0], r1 - q[1]), self._stiffness_cap)

    def _integrate(self, now: float, out: SafetyOutput, q: tuple[float, float],
                   q_ref: tuple[float, float]) -> None:
        """FOLLOW's integral on this tick's error, only while the law acts as computed: torque
        fully on (else held, and reset by the next tick after a stop), per joint only where the
        safety layer left the command as it was (anti-windup).

        Ramp 1 is "fully on": `SafetyLayer.step` gives ramp 0 for a fault, a disable (every
        stop disables) and stale slave data; a stale master is not FOLLOW (the fallback).
        """
        if out.ramp < 1.0:
            self.integral.freeze()
            return
        r0, r1 = self.controller.clip_reference(q_ref)
        (kp0, kp1), (kd0, kd1) = self.controller.applied_kp, self.controller.applied_kd
        i0, i1 = self.integral_inertia
        time = self.integral.settings.integral_time
        self.integral.update(
            now, (r0 - q[0], r1 - q[1]),
            (integral_rate(kp0, kd0, i0, time), integral_rate(kp1, kd1, i1, time)),
            (out.limited[0] == Limited.NONE, out.limited[1] == Limited.NONE))

    def _effective_mode(self, now: float, master: LatestJointState, events: list[TickEvent]
                        ) -> Mode:
        """The requested mode, or the fallback while master data is stale (FOLLOW, ASSIST and
        MIRROR_GAIT), or HOLD while the gait to mirror is not regular.
        """
        want = self.requested_mode
        aged = not master.age(now) <= self.safety.config.master_timeout
        # A refused (non-finite) master sample is a fallback too, not a NONFINITE fault: the
        # slave's own feedback is still trusted (category-1 reasoning).
        stale = aged or not master.finite
        if want in TRACKING_MODES and stale:
            want = self.settings.fallback_mode
            if not self.fallback_active:
                why = "stale" if aged else "not usable (non-finite or refused)"
                events.append(TickEvent(
                    "warning", f"master data {why}: fallback to {want.name.lower()}"))
            self.fallback_active = True
        elif self.fallback_active and (not stale or want not in TRACKING_MODES):
            self.fallback_active = False
            if want in TRACKING_MODES and want != Mode.MIRROR_GAIT:  # mirror says it itself
                events.append(TickEvent("info", "master data fresh again: following"))
        if want == Mode.MIRROR_GAIT:
            return self._mirror_or_hold(now, events)
        self.gait_fallback = self._gait_announced = False
        self._mirror_ref = None
        return want

    def _mirror_or_hold(self, now: float, events: list[TickEvent]) -> Mode:
        """MIRROR_GAIT with the master's delayed sample while its gait is regular, else HOLD."""
        ref, why = self.gait.reference(now)
        self._mirror_ref = ref
        if ref is None:
            if not self.gait_fallback:
                events.append(TickEvent("warning", f"mirror_gait: master gait not regular "
                                                   f"({why}): fallback to hold"))
            self.gait_fallback = self._gait_announced = True
            return Mode.HOLD
        if self.gait_fallback or not self._gait_announced:
            events.append(TickEvent(
                "info", f"mirror_gait: master gait regular (period "
                f"{self.gait.estimator.period:.2f} s): mirroring {self.gait.delay:.2f} s late"))
        self.gait_fallback = False
        self._gait_announced = True
        return Mode.MIRROR_GAIT

    def _begin_stop(self, now: float, category: StopCategory) -> str:
        """Start (or escalate to) a stop of `category`; returns what happens, for the log."""
        if category == StopCategory.CONTROLLED and self._stop == StopCategory.NONE:
            last = self.last.torque if self.last is not None else (0.0, 0.0)
            self._controlled = ControlledStop(self._stop_config)
            self._controlled.begin(now, last)
            self._stop = category
            return (f"controlled stop (category 1: lowered under damping for at most "
                    f"{self.settings.stop_time:g} s, then zero torque)")
        if category == StopCategory.IMMEDIATE:
            cut = self._stop == StopCategory.CONTROLLED
            self._stop = category
            return "zero torque (category 0" + (", controlled stop cut short)" if cut else ")")
        return "zero torque" if self._stop == StopCategory.IMMEDIATE else "controlled stop"

    def _end_stop(self) -> None:
        self._stop = StopCategory.NONE

    def _stop_torque(self, now: float, out: SafetyOutput, qd: tuple[float, float],
                     finite_q: bool, events: list[TickEvent]) -> tuple[float, float]:
        """The stop's torque this tick: pure damping (category 1) or zero (category 0)."""
        if self._stop == StopCategory.IMMEDIATE:
            return 0.0, 0.0  # until reset()
        fresh = not out.warnings & SafetyWarning.STATE_TIMEOUT
        trusted = fresh and finite_q and math.isfinite(qd[0]) and math.isfinite(qd[1])
        step = self._controlled.step(now, qd, trusted=trusted)
        if step.phase is StopPhase.CUT:
            events.append(TickEvent("error", "controlled stop: slave data not trusted any more: "
                                             "torque off now (category 0)"))
            self._stop = StopCategory.IMMEDIATE
        elif step.phase is not StopPhase.DAMPING:
            events.append(TickEvent(
                "warning", f"controlled stop complete after {step.elapsed:.2f} s "
                f"({'at rest' if step.phase is StopPhase.AT_REST else 'time limit'}): torque off"))
            # A fault stays latched (zero torque until reset); an operator stop is over.
            self._stop = StopCategory.IMMEDIATE if out.faults else StopCategory.NONE
        # The stop's damper is a sampled one too: capped for the achieved period.
        c0, c1 = (min(c, MAX_SAMPLED_DAMPING * i / self._period_estimate)
                  for c, i in zip(self.settings.stop_damping, self.inertia, strict=True))
        t0, t1 = self._controlled.torque(qd, (c0, c1))  # exactly zero once it ended
        return t0, t1

    def _log_stale(self, out: SafetyOutput, slave: LatestJointState, now: float,
                   events: list[TickEvent]) -> None:
        # Stale before the first sample is start-up, not news.
        stale = bool(out.warnings & SafetyWarning.STATE_TIMEOUT) and slave.seen
        if stale != self._logged_stale:
            if stale:
                events.append(TickEvent(
                    "error", f"slave data stale ({min(slave.age(now), 1e9) * 1e3:.0f} ms): "
                    "zero torque until it is fresh"))
            else:
                events.append(TickEvent("info", "slave data fresh again: torque ramps in"))
            self._logged_stale = stale
