"""The controller's runtime, with no ROS: every rule `exo_controller` applies between its topics.

`ControllerRuntime` is built from a frozen `ControllerConfig` (the node's parameters, checked
together) and the patient, and owns what the node used to decide in its callbacks:

* the **inputs** (`exo_ros.control.inputs`): a master sample through `MasterInput` (refused →
  fallback, one log line per refusal), a slave sample unstamped or stamped more than
  `state_timeout` from now dropped and counted, and the topics' publishers counted every
  `SOURCE_CHECK_PERIOD` s through an `InputGraph` port: a second master is a fallback, a second
  slave state a latched STATE_SOURCE (category 0);
* the **driver's state** ("can_driver: bus": torque only while it is enabled without a fault);
* the **e-stop** (its level for `reset`, one log line per press) and **reset** (refused while
  it is pressed: `ControlCore.reset`);
* **run-time changes** of gains, mode, assist bound, the tracking integral and the
  participation filter (a warning when the integral's time is faster than the damping allows:
  the core integrates at the slower stable time, `exo_ros.control.integral`);
* the **tick** (`ControlCore.step`, with the bookkeeping before and after it: the master's age
  at use, the gravity-model check, the saturation counts, the tick's log lines);
* the **diagnostics**: typed records (`exo_ros.diagnostics.DiagRecord`) with the keys of
  `exo_ros.control.diagnostics`.

Log lines go to the `emit(level, message)` port (level: info | warning | error), so a test
reads them as a list. Monotonic `now` is the caller's (s); `clock_now` is the publishers' clock
(the one header stamps are on). Not thread-safe (one executor thread, as the node's callbacks).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from exo_ros.canbus.diagnostic_keys import ENABLED_STATE, FAULT_NONE, BusKey
from exo_ros.control import ControlGains, Controller, Mode, holding_feasible
from exo_ros.control.assist import AssistSettings
from exo_ros.control.diagnostics import (
    CONTROL_STATUS,
    MODEL_STATUS,
    TORQUE_STATUS,
    ControlKey,
    DiagRecord,
    Level,
    assist_kp_key,
    control_record,
    flag,
)
from exo_ros.control.gait import GaitSettings
from exo_ros.control.inputs import MASTER_CHECK_DEFAULTS, MasterBounds, MasterInput, stamp_problem
from exo_ros.control.integral import IntegralSettings, integral_time_warnings
from exo_ros.control.law import TRACKING_MODES, sampled_damping_warnings
from exo_ros.control.model_check import GravityCheck
from exo_ros.control.participation import DEFAULT_FILTER_TAU, ParticipationEstimator
from exo_ros.control.tick import (
    ControlCore,
    ControlSettings,
    LatestJointState,
    StopCategory,
    TickResult,
)
from exo_ros.control.window import TickTimes, TimedRing
from exo_ros.model.joint_space import JOINT_NAMES, JointSpaceLeg
from exo_ros.patient import Patient
from exo_ros.safety import Fault, SafetyConfig, SafetyLayer, SafetyOutput, SafetyWarning
from exo_ros.schema import ConfigError

__all__ = [
    "ASSIST_PARAMS",
    "INTEGRAL_PARAMS",
    "MASTER_TOPIC",
    "MODES",
    "SLAVE_TOPIC",
    "SOURCE_CHECK_PERIOD",
    "ControlModel",
    "ControllerConfig",
    "ControllerRuntime",
    "InputGraph",
    "assist_settings_from",
    "integral_settings_from",
    "joint_values",
]

MASTER_TOPIC = "/master/joint_states"
SLAVE_TOPIC = "/slave/joint_states"
#: Seconds between two counts of an input topic's publishers (as can_driver's command check).
SOURCE_CHECK_PERIOD = 0.05
MODES = {"off": Mode.OFF, "gravity": Mode.GRAVITY, "follow": Mode.FOLLOW, "hold": Mode.HOLD,
         "assist": Mode.ASSIST, "mirror_gait": Mode.MIRROR_GAIT}
#: The assist-as-needed parameters (`exo_ros.control.assist`), checked together.
ASSIST_PARAMS = (*(f"assist.{bound}.{j}" for bound in ("kp_min", "kp_max") for j in JOINT_NAMES),
                 "assist.forgetting_time", "assist.error_gain", "assist.error_deadband")
#: FOLLOW's tracking integral's parameters (`exo_ros.control.integral`).
INTEGRAL_PARAMS = ("integral.enabled", *(f"integral.authority.{j}" for j in JOINT_NAMES),
                   "integral.time", "integral.leak_time")
#: The master sample's age at use is reported over this window, s.
AGE_WINDOW_S = 1.0


def assist_settings_from(values: Mapping[str, Any]) -> AssistSettings:
    """The assist settings from the node's parameter values (`ASSIST_PARAMS`); ValueError
    names what is wrong, e.g. a kp_min above its kp_max.
    """
    def number(name: str) -> float:
        value = values[name]
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{name} {value!r} must be a number")
        return float(value)

    def per_joint(bound: str) -> tuple[float, float]:
        knee, ankle = (number(f"assist.{bound}.{j}") for j in JOINT_NAMES)
        return knee, ankle

    return AssistSettings(
        kp_min=per_joint("kp_min"), kp_max=per_joint("kp_max"),
        forgetting_time=number("assist.forgetting_time"),
        error_gain=number("assist.error_gain"),
        error_deadband=number("assist.error_deadband"))


def integral_settings_from(values: Mapping[str, Any]) -> IntegralSettings:
    """FOLLOW's tracking integral from the node's parameter values (`INTEGRAL_PARAMS`)."""
    knee, ankle = (values[f"integral.authority.{j}"] for j in JOINT_NAMES)
    return IntegralSettings(enabled=values["integral.enabled"], authority=(knee, ankle),
                            integral_time=values["integral.time"],
                            leak_time=values["integral.leak_time"])


def gains_from(values: Mapping[str, Any]) -> ControlGains:
    """The law's gains from the parameter values (`gains.<joint>.kp/kd`, `feedforward`,
    `gravity_fraction`).
    """
    return ControlGains(
        kp=tuple(values[f"gains.{j}.kp"] for j in JOINT_NAMES),
        kd=tuple(values[f"gains.{j}.kd"] for j in JOINT_NAMES),
        feedforward=values["feedforward"], gravity_fraction=values["gravity_fraction"])


def joint_values(names: Sequence[str], position: Sequence[float], velocity: Sequence[float],
                 effort: Sequence[float], stamp: float
                 ) -> tuple[list[float], list[float], list[float], float | None] | None:
    """A JointState's (position, velocity, effort, stamp s or None) of the knee and ankle by
    name (`stamp` ≤ 0: unstamped); None when one of them (or its position) is missing.
    """
    q = [math.nan, math.nan]
    qd = [0.0, 0.0]
    tau = [math.nan, math.nan]
    seen = 0
    for i, name in enumerate(names):
        if name not in JOINT_NAMES or i >= len(position):
            continue
        j = JOINT_NAMES.index(name)
        q[j] = position[i]
        qd[j] = velocity[i] if i < len(velocity) else 0.0
        tau[j] = effort[i] if i < len(effort) else math.nan
        seen |= 1 << j
    if seen != 3:
        return None
    return q, qd, tau, stamp if stamp > 0.0 else None


@dataclass(frozen=True, slots=True)
class ControlModel:
    """What the patient and the rate fix before the parameters are read: the leg model, its
    smallest effective inertia (kg·m², over the ankle's range) and the loop period (s).
    """

    leg: JointSpaceLeg
    inertia: tuple[float, float]
    period: float

    @classmethod
    def for_patient(cls, patient: Patient, rate_hz: float) -> ControlModel:
        """The patient's model at `rate_hz` (Hz, > 0)."""
        leg = patient.joint_space_leg()
        ankle = patient.limits["ankle"]
        inertia = leg.min_effective_inertia((ankle.min_position, ankle.max_position))
        return cls(leg, inertia, 1.0 / rate_hz)

    def kd_reason(self, joint: int, kd: float) -> str:
        """Why `kd` is refused for this joint at this rate and patient (empty: accepted)."""
        if not isinstance(kd, (int, float)):
            return ""
        kd_all = [0.0, 0.0]
        kd_all[joint] = float(kd)
        return "; ".join(w for w in sampled_damping_warnings(kd_all, self.inertia, self.period)
                         if w.startswith(f"gains.{JOINT_NAMES[joint]}."))


@dataclass(frozen=True, slots=True)
class ControllerConfig:
    """The controller's parameters, checked together (the node's table checks each alone).

    `values` keeps the run-time ones (gains, mode, assist, participation) for later changes.
    """

    rate_hz: float
    mode: Mode
    fallback_mode: Mode
    gains: ControlGains
    safety: SafetyConfig
    settings: ControlSettings
    assist: AssistSettings
    master_check: Mapping[str, float]
    filter_tau: float = DEFAULT_FILTER_TAU
    integral: IntegralSettings = field(default_factory=IntegralSettings)
    values: Mapping[str, Any] = field(default_factory=dict)

    @classmethod
    def from_values(cls, values: Mapping[str, Any], node: str = "exo_controller"
                    ) -> ControllerConfig:
        """From the declared parameters' values; ConfigError names the node and the rule."""
        p = values
        try:
            assist = assist_settings_from(p)
            integral = integral_settings_from(p)
        except ValueError as exc:
            raise ConfigError(f"node {node}: parameter {exc}") from None
        if not p["state_lost_time"] > p["state_timeout"]:
            raise ConfigError(
                f"node {node}: state_lost_time {p['state_lost_time']:g} s must "
                f"exceed state_timeout {p['state_timeout']:g} s (a gap is stale before it is "
                "lost)")
        if not p["mirror_gait.min_period"] < p["mirror_gait.max_period"]:
            raise ConfigError(
                f"node {node}: mirror_gait.min_period "
                f"{p['mirror_gait.min_period']:g} s must be below mirror_gait.max_period "
                f"{p['mirror_gait.max_period']:g} s")
        period = 1.0 / p["rate_hz"]
        safety = SafetyConfig(
            slew_rate=p["slew_rate"], ramp_time=p["ramp_time"],
            tracking_bound=tuple(p[f"tracking_bound.{j}"] for j in JOINT_NAMES),
            tracking_time=p["tracking_time"], master_timeout=p["master_timeout"],
            state_timeout=p["state_timeout"])
        settings = ControlSettings(
            period=min(period, 0.1), fallback_mode=MODES[p["fallback_mode"]],
            engage_time=p["engage_time"], state_lost_time=p["state_lost_time"],
            stop_time=p["stop_time"],
            stop_damping=tuple(p[f"stop_damping.{j}"] for j in JOINT_NAMES),
            gait=GaitSettings(
                min_period=p["mirror_gait.min_period"], max_period=p["mirror_gait.max_period"],
                tolerance=p["mirror_gait.tolerance"],
                min_amplitude=p["mirror_gait.min_amplitude"], periods=p["mirror_gait.periods"]))
        master_check = {k: p[f"master_check.{k}"] for k in MASTER_CHECK_DEFAULTS}
        return cls(rate_hz=p["rate_hz"], mode=MODES[p["mode"]],
                   fallback_mode=MODES[p["fallback_mode"]], gains=gains_from(p), safety=safety,
                   settings=settings, assist=assist, master_check=master_check,
                   filter_tau=p["participation.filter_tau"], integral=integral,
                   values=dict(p))


class InputGraph(Protocol):
    """The ROS graph as the input checks see it (the node's `count_publishers` and
    `publisher_names`).
    """

    def count_publishers(self, topic: str) -> int:
        """Publishers of `topic` (cheap)."""
        ...

    def publisher_names(self, topic: str) -> list[str]:
        """The publishing nodes of `topic` (distinct names)."""
        ...


class _NoGraph:
    """One publisher everywhere (unit tests, a host that checks no graph)."""

    def count_publishers(self, topic: str) -> int:
        return 1

    def publisher_names(self, topic: str) -> list[str]:
        return []


Emit = Callable[[str, str], None]


class ControllerRuntime:
    """The controller between its inputs and its outputs (see the module docstring)."""

    def __init__(self, config: ControllerConfig, patient: Patient,
                 motor_limits: Mapping[str, float], model: ControlModel | None = None, *,
                 emit: Emit | None = None, graph: InputGraph | None = None,
                 slave_from_topic: bool = True) -> None:
        """`model`: the patient's at `config.rate_hz` (default: built here); `emit(level,
        message)`: the log (default: none); `graph`: the publishers of the input topics
        (default: one each); `slave_from_topic`: the slave's state comes from /slave/joint_states
        (checked for a second publisher; exo_slave reads it from its bus).
        """
        self.config = config
        self.patient = patient
        self.model = model or ControlModel.for_patient(patient, config.rate_hz)
        self.leg = self.model.leg
        self.emit: Emit = emit or (lambda level, message: None)
        self.graph: InputGraph = graph or _NoGraph()
        self.slave_from_topic = slave_from_topic
        self._values = dict(config.values)
        self.controller = Controller(self.leg, config.gains, patient.limits)
        self.safety = SafetyLayer.for_patient(
            patient, [motor_limits[j] for j in JOINT_NAMES], config.safety,
            period=self.model.period)
        self.core = ControlCore(self.leg, self.controller, self.safety, config.settings,
                                inertia=self.model.inertia, assist=config.assist,
                                integral=config.integral)
        self.core.request_mode(config.mode)
        self.master = LatestJointState()
        self.slave = LatestJointState()
        #: The master sample's age when a tick uses it (wall clock − its header stamp, s),
        #: per tick; the diagnostics give p50/p99/max over the last `age_window_s`.
        self.age_window_s = AGE_WINDOW_S
        self.master_age_at_use = TimedRing(int(2 * config.rate_hz * self.age_window_s) + 16)
        self.master_stamped = False  # the last master sample carried a header stamp
        self.master_timeout = config.safety.master_timeout
        knee, ankle = (patient.limits[j] for j in JOINT_NAMES)
        check = config.master_check
        self.master_input = MasterInput(self.master, MasterBounds(
            ranges=((knee.min_position, knee.max_position),
                    (ankle.min_position, ankle.max_position)),
            max_velocity=check["max_velocity"], max_acceleration=check["max_acceleration"],
            range_margin=check["range_margin"], stamp_tolerance=check["stamp_tolerance"]),
            hold_off=self.master_timeout)
        self._master_sources = ""  # the publishers when there is more than one, else ""
        self._inputs_checked = -math.inf  # when the topics' publishers were last counted
        self.slave_refused = 0  # slave samples dropped for their stamp
        self._slave_refusing = False  # the last slave sample was dropped (one log line each)
        #: The driver applies torque, as its status last said; with the reason when it does not.
        self.driver_ok, self.driver_detail = True, ""
        self.estop = False
        self.last_output: SafetyOutput | None = None
        self._ticks = TickTimes()
        self._saturation_ticks = [0, 0]
        self.gravity_check = GravityCheck()
        self.participation = ParticipationEstimator(self.leg, config.filter_tau)
        self._soft_ranges = [(j.soft.soft_lower, j.soft.soft_upper) for j in self.safety.joints]
        self._last_tick = math.nan
        self._warn_integral()

    # ----- state ----------------------------------------------------------------------------

    @property
    def mode(self) -> Mode:
        """The mode in effect (after the fallback)."""
        return self.core.mode

    @property
    def requested_mode(self) -> Mode:
        """The mode the operator asked for."""
        return self.core.requested_mode

    def fault_names(self) -> str:
        """Latched faults as text (for tests and the session runner)."""
        return str(self.safety.faults.name) if self.safety.faults else "none"

    def start_line(self) -> str:
        """The start-up log line: patient, mode, rate, torque limits."""
        patient, limits = self.patient, self.safety.torque_limits
        return (f"patient {patient.id} ({patient.mass_kg:g} kg, {patient.height_m:g} m, "
                f"{patient.side} leg), mode {self.config.mode.name.lower()}, "
                f"{self.config.rate_hz:g} Hz, torque limits knee {limits[0]:g} / ankle "
                f"{limits[1]:g} N·m")

    # ----- operator requests ----------------------------------------------------------------

    def check_change(self, proposed: Mapping[str, Any]) -> str:
        """Why a run-time change is refused as a whole ("" if it is not): the assist bound
        must keep kp_min ≤ kp_max.
        """
        if not any(name in ASSIST_PARAMS for name in proposed):
            return ""
        try:
            assist_settings_from({**self._values, **proposed})
        except ValueError as exc:
            return str(exc)
        return ""

    def apply_change(self, changed: Mapping[str, Any]) -> None:
        """Accepted run-time changes (each checked by the parameter table, then together by
        `check_change`): gains, mode, assist bound, participation filter.
        """
        self._values.update(changed)
        if "participation.filter_tau" in changed:
            self.participation.filter_tau = changed["participation.filter_tau"]
        self.core.set_gains(gains_from(self._values))
        if any(name in ASSIST_PARAMS for name in changed):
            self.core.set_assist(assist_settings_from(self._values))
        if any(name in INTEGRAL_PARAMS for name in changed):
            self.core.set_integral(integral_settings_from(self._values))
        if any(name in INTEGRAL_PARAMS or name.endswith(".kd") for name in changed):
            self._warn_integral()
        if "mode" in changed:
            self.core.request_mode(MODES[changed["mode"]])
            self.emit("info", f"mode → {changed['mode']}")

    def _warn_integral(self) -> None:
        """A warning per joint where the integral's time is faster than its damping allows
        (the core then integrates at the slower stable time).
        """
        settings = self.core.integral.settings
        if settings.enabled:
            for line in integral_time_warnings(self.controller.gains.kd,
                                               self.core.integral_inertia,
                                               settings.integral_time):
                self.emit("warning", line)

    def on_estop(self, engaged: bool, description: str) -> None:
        """The e-stop's level changed (`description`: its sources, for the log line)."""
        if engaged:
            self.emit("error", f"E-STOP ({description}): controlled stop, then zero torque, "
                               "latched until ~/reset")
        self.estop = engaged

    def reset(self) -> tuple[bool, str]:
        """~/reset: the latched faults cleared, refused while the e-stop is pressed."""
        ok, message = self.core.reset(self.estop)
        if ok:
            self.emit("warning", message)
        return ok, message

    # ----- inputs ---------------------------------------------------------------------------

    def check_sources(self, now: float) -> None:
        """One publisher per input topic, checked every `SOURCE_CHECK_PERIOD` s: a second
        master is a fallback, a second slave state a latched fault.
        """
        if now - self._inputs_checked < SOURCE_CHECK_PERIOD:
            return
        self._inputs_checked = now
        sources = ""
        if self.graph.count_publishers(MASTER_TOPIC) > 1:
            names = self.graph.publisher_names(MASTER_TOPIC)
            if len(names) > 1:
                sources = f"{len(names)} publishers on {MASTER_TOPIC}: " + ", ".join(names)
        fallback = self.config.fallback_mode.name.lower()
        if sources and sources != self._master_sources:
            self.emit("error", f"master refused: {sources}; {fallback} until one is left")
        elif self._master_sources and not sources:
            self.emit("info", f"one publisher on {MASTER_TOPIC} again")
        self._master_sources = sources
        if sources:
            self.master_input.refuse_for(now, sources)
        if self.slave_from_topic:
            self._check_slave_source()

    def _check_slave_source(self) -> None:
        if self.graph.count_publishers(SLAVE_TOPIC) <= 1 or \
                self.safety.faults & Fault.STATE_SOURCE:
            return
        names = self.graph.publisher_names(SLAVE_TOPIC)
        if len(names) > 1:
            self.core.latch(Fault.STATE_SOURCE)
            self.emit("error",
                      f"FAULT STATE_SOURCE: {len(names)} publishers on {SLAVE_TOPIC}: "
                      + ", ".join(names) + " (a second node or a bag replay): which one is the "
                      "leg is not known: zero torque (category 0), latched until ~/reset")

    def offer_master(self, now: float, clock_now: float, position: Sequence[float],
                     velocity: Sequence[float], stamp: float | None) -> str:
        """A /master/joint_states sample through `MasterInput`; returns why it was refused
        ("" if stored): a refused sample is the fallback.
        """
        self.check_sources(now)
        if self._master_sources:
            self.master_input.refuse_for(now, self._master_sources)
            return self._master_sources
        was_refusing = self.master_input.refusing(now)
        why = self.master_input.offer(now, clock_now, stamp, position, velocity)
        if why and not was_refusing:
            self.emit("warning", f"master sample refused: {why}: "
                                 f"{self.config.fallback_mode.name.lower()} for at least "
                                 f"{self.master_timeout:g} s (master_check.*)")
        if not why:
            self.master_stamped = True
        return why

    def offer_slave(self, now: float, clock_now: float, position: Sequence[float],
                    velocity: Sequence[float], effort: Sequence[float], stamp: float | None
                    ) -> bool:
        """A /slave/joint_states sample: stored unless unstamped or stamped more than
        state_timeout from now (then dropped and counted: a replayed bag never refreshes it).
        """
        self.check_sources(now)
        why = stamp_problem(stamp, clock_now, self.config.safety.state_timeout)
        if why:
            self.slave_refused += 1
            if not self._slave_refusing:
                self.emit("warning", f"slave sample dropped: {why} (state_timeout)")
            self._slave_refusing = True
            return False
        self._slave_refusing = False
        self.slave.set(now, position, velocity, effort, stamp=stamp)
        return True

    def participation_estimate(self) -> tuple[float, float] | None:
        """The patient's own torque (N·m) from the slave sample just stored; per slave sample,
        not per tick: the estimate differentiates the measured samples.
        """
        slave = self.slave
        return self.participation.update(slave.stamp, slave.position, slave.velocity,
                                         slave.effort)

    def driver_status(self, message: str, values: Mapping[str, str]) -> None:
        """The driver's "can_driver: bus" status: torque is applied only while it is enabled
        without a fault (it publishes every change of its fault at once).
        """
        state, fault = values.get(BusKey.STATE, ""), values.get(BusKey.FAULT, FAULT_NONE)
        ok = state == ENABLED_STATE and fault == FAULT_NONE
        if ok != self.driver_ok:
            self.emit("warning", f"driver: {message}: " + (
                "torque ramps in from the measured pose" if ok else "zero torque"))
        self.set_driver(ok, "" if ok else (f"{state} {fault}" if fault != FAULT_NONE else state))

    def set_driver(self, ok: bool, detail: str = "") -> None:
        """Whether the driver applies torque, and why not (exo_slave reads its driver)."""
        self.driver_ok, self.driver_detail = ok, detail

    # ----- the tick -------------------------------------------------------------------------

    def tick(self, now: float, wall_now: float, estop_edge: bool) -> TickResult:
        """One tick at monotonic `now` (`wall_now`: the wall clock master_leg stamps with);
        `estop_edge`: the e-stop was engaged since the last tick (the edge, not the level: a
        press released before this tick still latches it).
        """
        self.before_tick(now, wall_now)
        result = self.core.step(now, self.master, self.slave, estop_edge, self.driver_ok)
        self.after_tick(now, result)
        return result

    def before_tick(self, now: float, wall_now: float) -> None:
        """Bookkeeping before a tick: its time, and the master sample's age at use."""
        self._ticks.add(now)
        if self.master_stamped and self.master.age(now) <= self.master_timeout and \
                self.master.finite:
            # master_leg stamps with the system clock: this is the age at the moment of use (a
            # sample the master watchdog refuses is not used: a lost link is a fallback, not
            # an age)
            self.master_age_at_use.add(now, wall_now - self.master.stamp)

    def after_tick(self, now: float, result: TickResult) -> None:
        """After a tick: its log lines, the gravity-model check, the saturation counts."""
        out = result.safety
        self.last_output = out
        for event in result.events:
            self.emit(event.level, event.message)
        self._check_gravity_model(now, out, self.slave.position, self.slave.velocity)
        for j in range(2):
            if out.limited[j] & out.limited[j].SATURATED:
                self._saturation_ticks[j] += 1

    def _check_gravity_model(self, now: float, out: SafetyOutput, q: tuple[float, float],
                             qd: tuple[float, float]) -> None:
        """Feed the model check while it can hold: full torque on, fresh slave data and both
        joints inside their soft limits (a stop or the soft law would carry part of the leg).
        """
        dt, self._last_tick = now - self._last_tick, now
        fresh = self.slave.age(now) <= self.config.safety.state_timeout
        inside = all(lo < v < hi for v, (lo, hi) in zip(q, self._soft_ranges, strict=True))
        if not (out.torque_on and out.ramp >= 1.0 and fresh and inside and dt == dt):
            self.gravity_check.interrupt()
            return
        self.gravity_check.update(dt, qd, self.slave.effort, self.leg.gravity_torque(*q))

    # ----- diagnostics ----------------------------------------------------------------------

    def statuses(self, now: float) -> tuple[DiagRecord, DiagRecord, DiagRecord]:
        """The controller's diagnostics: control, torque, model (the e-stop's is the host's)."""
        return self.control_status(now), self.torque_status(), self.model_status()

    def _headline(self, now: float, out: SafetyOutput | None) -> tuple[Level, str, bool]:
        """The control status's level and message, and whether the master is stale."""
        mode = self.mode.name.lower()
        if out is None:
            return Level.OK, f"mode {mode}", False
        core = self.core
        refused = self.master_input.refusing(now) and core.fallback_active
        stale = bool(out.warnings & SafetyWarning.MASTER_TIMEOUT or core.fallback_active) \
            and not refused
        level, message = Level.OK, f"mode {mode}"
        if out.faults:
            level, message = Level.ERROR, f"FAULT {out.faults.name}: zero torque; ~/reset to clear"
        elif out.warnings & SafetyWarning.STATE_TIMEOUT:
            level, message = Level.ERROR, "slave data stale: zero torque"
        elif not self.driver_ok:
            level, message = Level.ERROR, (f"driver {self.driver_detail}: zero torque; "
                                           "re-engages from the measured pose once it is back")
        elif refused:
            level, message = Level.WARN, f"master refused ({self.master_input.reason}): {mode}"
        elif stale:
            level, message = Level.WARN, f"master data stale: {mode}"
        elif core.gait_fallback:
            level, message = Level.WARN, (f"master gait not regular "
                                          f"({core.gait.estimator.irregular(now)}): hold")
        elif self.estop:
            level, message = Level.ERROR, "e-stop"
        if core.stopping == StopCategory.CONTROLLED:
            level, message = Level.ERROR, message + "; controlled stop in progress"
        return level, message, stale

    def control_status(self, now: float) -> DiagRecord:
        """"exo_controller: control": mode, faults, stops, inputs, the master's age at use."""
        out = self.last_output
        core, k = self.core, ControlKey
        level, message, stale = self._headline(now, out)
        ticks, longest = self._ticks.window(now, 1.0)
        values: dict[str, str] = {
            k.MODE: self.mode.name.lower(), k.REQUESTED_MODE: self.requested_mode.name.lower(),
            k.STOP: core.stopping.name.lower(),
            k.APPLIED_KP: ", ".join(f"{v:.3g}" for v in self.controller.applied_kp),
            k.APPLIED_KD: ", ".join(f"{v:.3g}" for v in self.controller.applied_kd),
            k.INTEGRAL_NM: ", ".join(f"{v:.3f}" for v in core.integral.value),
            k.PERIOD_ESTIMATE_MS: f"{core.period_estimate * 1e3:.2f}",
            k.FAULTS: str(out.faults.name) if out and out.faults else "none",
            k.WARNINGS: str(out.warnings.name) if out and out.warnings else "none",
            k.RAMP: f"{out.ramp:.2f}" if out else "0",
            k.ENGAGE: f"{core.engage.progress(now):.2f}" if self.mode in TRACKING_MODES
            else "n/a",
            k.RATE_HZ: f"{ticks:.0f}",
            k.MAX_PERIOD_MS: f"{longest * 1e3:.2f}" if longest == longest else "n/a",
            k.MASTER_AGE_MS: f"{min(self.master.age(now), 1e9) * 1e3:.1f}",
            k.SLAVE_AGE_MS: f"{min(self.slave.age(now), 1e9) * 1e3:.1f}",
            k.ESTOP: str(self.estop),
            k.MASTER_STALE: flag(stale),
            k.MASTER_REFUSED: str(self.master_input.refused),
            k.MASTER_REFUSED_BECAUSE: self.master_input.reason or "-",
            k.MASTER_PUBLISHERS: str(self.graph.count_publishers(MASTER_TOPIC)),
            k.SLAVE_REFUSED_STAMPS: str(self.slave_refused),
            k.DRIVER: "ok" if self.driver_ok else self.driver_detail,
            **self._master_age_values(now),
            **self._gait_values(now),
        }
        if self.mode == Mode.ASSIST:  # the stiffness the assist mode applies now, N·m/rad
            for name, kp in zip(JOINT_NAMES, self.controller.applied_kp, strict=True):
                values[assist_kp_key(name)] = f"{kp:.2f}"
        return control_record(CONTROL_STATUS, level, message, tuple(values.items()))

    def _gait_values(self, now: float) -> dict[str, str]:
        """The master's gait as mirror_gait sees it (estimated in every mode)."""
        gait = self.core.gait.estimator
        why = gait.irregular(now)
        return {
            ControlKey.GAIT_PERIOD_S: f"{gait.period:.3f}" if gait.period == gait.period
            else "n/a",
            ControlKey.GAIT_AMPLITUDE_DEG: f"{math.degrees(gait.amplitude):.1f}"
            if gait.amplitude == gait.amplitude else "n/a",
            ControlKey.GAIT_REGULAR: flag(not why),
            ControlKey.GAIT_IRREGULAR_BECAUSE: why or "-"}

    def _master_age_values(self, now: float) -> dict[str, str]:
        """p50/p99/max of the master sample's age at use over the last `age_window_s` (ms):
        what the law actually followed, transport and waiting for the tick included.
        """
        stats = self.master_age_at_use.stats(now, self.age_window_s)
        keys = ControlKey.MASTER_AGE_AT_USE
        if stats is None:
            return {**dict.fromkeys(keys, "n/a"), ControlKey.MASTER_AGE_AT_USE_TICKS: "0"}
        return {keys[0]: f"{stats.p50 * 1e3:.2f}", keys[1]: f"{stats.p99 * 1e3:.2f}",
                keys[2]: f"{stats.max * 1e3:.2f}",
                ControlKey.MASTER_AGE_AT_USE_TICKS: str(stats.count)}

    def torque_status(self) -> DiagRecord:
        """Saturation is reported, not hidden: where the model says a pose cannot be held."""
        out = self.last_output
        ref = self.master.position if self.mode in TRACKING_MODES else self.slave.position
        lines = []
        level = Level.OK
        if all(math.isfinite(v) for v in ref):
            for check in holding_feasible(self.leg, ref, self.patient.limits,
                                          self.safety.torque_limits):
                if not check.ok:
                    level = Level.WARN
                lines.append(check.message())
        saturated = [JOINT_NAMES[j] for j in range(2)
                     if out is not None and out.limited[j] & out.limited[j].SATURATED]
        if saturated:
            level = Level.WARN
            lines.insert(0, "saturated: " + ", ".join(saturated))
        values = (
            *((f"{j}_torque", f"{out.torque[i]:.3f}" if out else "0")
              for i, j in enumerate(JOINT_NAMES)),
            *((f"{j}_saturated_ticks", str(self._saturation_ticks[i]))
              for i, j in enumerate(JOINT_NAMES)),
            *((f"{j}_limit", f"{self.safety.torque_limits[i]:.2f}")
              for i, j in enumerate(JOINT_NAMES)))
        return control_record(TORQUE_STATUS, level, "; ".join(lines) if lines else "no reference",
                            values)

    def model_status(self) -> DiagRecord:
        """The gravity model against the motors' torque at rest (field lesson: a wrong mass or
        a missing exoskeleton part makes gravity compensation drift).
        """
        verdict = self.gravity_check.verdict()
        if verdict is None:
            return control_record(MODEL_STATUS, Level.OK,
                                "no rest long enough yet to compare the gravity model")
        values = (
            *((f"{j}_{what}", f"{per_joint[i]:.3f}")
              for i, j in enumerate(JOINT_NAMES)
              for what, per_joint in (("gravity_model", verdict.model),
                                      ("gravity_measured", verdict.measured),
                                      ("gravity_mismatch", verdict.mismatch))),
            ("still_s", f"{verdict.still_s:.1f}"))
        return control_record(MODEL_STATUS, Level.OK if verdict.ok else Level.WARN,
                            verdict.message(), values)
