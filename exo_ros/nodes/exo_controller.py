"""`exo_controller`: gravity-compensated master–slave control of the slave leg.

Subscribes /master/joint_states (reference) and /slave/joint_states (measured), publishes
/slave/joint_commands (effort, N·m) at `rate_hz`, /slave/patient_effort (the patient's own
torque, estimated from every slave sample: `exo_ros.control.participation`) and /diagnostics.
The law is τ = f·Ĝ(q) + Kp(q_m − q) + Kd(q̇_m − q̇) [+ model feedforward] (`exo_ros.control`); every
torque then passes the safety layer (`exo_ros.safety`), which no parameter can switch off.
Mode `assist` is follow with the assist-as-needed stiffness (`exo_ros.control.assist`) between
`assist.kp_min.<joint>` and `assist.kp_max.<joint>`; diagnostics then report `assist_kp.<joint>`.
Mode `mirror_gait` follows the master half its gait period ago (`exo_ros.control.gait`), and
holds while its gait is not regular.
The patient's model is built once at start-up; changing patient means restarting the node.

Inputs are checked like the driver's commands (`exo_ros.control.inputs`): a master sample that
is not finite, unstamped or stamped more than `master_check.stamp_tolerance` from now, more
than `master_check.range_margin` outside the patient's range, or faster than
`master_check.max_velocity` / `max_acceleration`, and every master sample while the topic has
two publishers, is refused → `fallback_mode` (the slave's own feedback is still trusted); a
/slave/joint_states sample unstamped or stamped more than `state_timeout` from now is dropped
(counted: `slave_refused_stamps`), and a second publisher of it latches STATE_SOURCE (zero
torque, category 0: which source is the leg is not known). The driver's "can_driver: bus"
status (/diagnostics, published at once on each change) says whether it applies torque: while
it is in a fault or not enabled the controller commands zero, and after its reset or
re-activation it re-engages from the measured pose (never a HOLD target from before).
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable, Mapping
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import SetParametersResult
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from exo_ros.control import ControlGains, Controller, Mode, holding_feasible
from exo_ros.control.assist import (
    ERROR_DEADBAND_RANGE,
    ERROR_GAIN_RANGE,
    FORGETTING_TIME_RANGE,
    AssistSettings,
)
from exo_ros.control.engage import MAX_ENGAGE_TIME
from exo_ros.control.gait import GaitSettings
from exo_ros.control.inputs import (
    MASTER_CHECK_BOUNDS,
    MASTER_CHECK_DEFAULTS,
    MasterBounds,
    MasterInput,
    stamp_problem,
)
from exo_ros.control.law import MAX_KD, MAX_KP, TRACKING_MODES, sampled_damping_warnings
from exo_ros.control.model_check import GravityCheck
from exo_ros.control.participation import (
    DEFAULT_FILTER_TAU,
    FILTER_TAU_RANGE,
    ParticipationEstimator,
)
from exo_ros.control.tick import (
    MAX_STOP_TIME,
    ControlCore,
    ControlSettings,
    JointSample,
    StopCategory,
    TickResult,
)
from exo_ros.control.window import TickTimes, TimedRing
from exo_ros.model.joint_space import JOINT_NAMES
from exo_ros.nodes.common import (
    MASTER_QOS,
    STATE_QOS,
    DeclaredParameters,
    EstopInput,
    ParamSpec,
    declare_device,
    declare_patient,
    estop_params,
    frame_ranges,
    given_parameters,
    publisher_names,
    refuse_sim_time,
    run_node,
    steady_timer,
)
from exo_ros.safety import Fault, SafetyConfig, SafetyLayer, SafetyWarning
from exo_ros.schema import ConfigError

MASTER_TOPIC = "/master/joint_states"
SLAVE_TOPIC = "/slave/joint_states"
#: The driver's status on /diagnostics (can_driver._driver_statuses) the controller follows.
DRIVER_STATUS = "can_driver: bus"
#: Seconds between two counts of an input topic's publishers (as can_driver's command check).
SOURCE_CHECK_PERIOD = 0.05
#: How long the exit path waits for the driver to acknowledge the final zero command, s.
ZERO_ACK_TIMEOUT = 0.2
OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR
MODES = {"off": Mode.OFF, "gravity": Mode.GRAVITY, "follow": Mode.FOLLOW, "hold": Mode.HOLD,
         "assist": Mode.ASSIST, "mirror_gait": Mode.MIRROR_GAIT}
#: The assist-as-needed parameters (`exo_ros.control.assist`), checked together.
ASSIST_PARAMS = (*(f"assist.{bound}.{j}" for bound in ("kp_min", "kp_max") for j in JOINT_NAMES),
                 "assist.forgetting_time", "assist.error_gain", "assist.error_deadband")


def assist_settings_from(values: Mapping[str, Any]) -> AssistSettings:
    """The assist settings from the node's parameter values (`ASSIST_PARAMS`); ValueError
    names what is wrong, e.g. a kp_min above its kp_max.
    """
    def number(name: str) -> float:
        value = values[name]
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{name} {value!r} must be a number")
        return float(value)

    return AssistSettings(
        kp_min=tuple(number(f"assist.kp_min.{j}") for j in JOINT_NAMES),
        kp_max=tuple(number(f"assist.kp_max.{j}") for j in JOINT_NAMES),
        forgetting_time=number("assist.forgetting_time"),
        error_gain=number("assist.error_gain"),
        error_deadband=number("assist.error_deadband"))


def controller_params(kd_check: Callable[[int, float], str] | None = None
                      ) -> list[ParamSpec]:
    """The controller's parameter table; gains and mode may change at run time.

    `kd_check(joint_index, kd)` says why a damping gain is refused (empty: accepted): the node
    passes the sampled-damping rule for its rate and patient.
    """
    b = SafetyConfig.BOUNDS
    master_defaults = MASTER_CHECK_DEFAULTS
    specs = [
        ParamSpec("rate_hz", 500.0, "control rate", (10.0, 2000.0), read_only=True),
        ParamSpec("mode", "follow", "off | gravity (transparent) | follow (master-slave) | "
                  "hold (hold the current pose) | assist (follow with assist-as-needed "
                  "stiffness) | mirror_gait (follow the master half its gait period late; hold "
                  "while its gait is not regular)", choices=tuple(MODES), dynamic=True),
        ParamSpec("gravity_fraction", 1.0, "fraction of the model's gravity torque applied",
                  (0.0, 1.0), dynamic=True),
        ParamSpec("feedforward", False, "add the model's inertial/Coriolis torque of the "
                  "master motion", dynamic=True),
        ParamSpec("fallback_mode", "hold", "mode when master data goes stale: hold | gravity",
                  choices=("hold", "gravity"), read_only=True),
        ParamSpec("master_timeout", 0.1, "s: master data older than this → fallback mode",
                  b["master_timeout"], read_only=True),
        ParamSpec("state_timeout", 0.05, "s: slave data older than this → zero torque; a "
                  "slave sample stamped further than this from now (or unstamped) is dropped",
                  b["state_timeout"], read_only=True),
        ParamSpec("master_check.max_velocity", master_defaults["max_velocity"], "rad/s: a master "
                  "velocity above this (reported, or implied by the position's change) is "
                  "refused → fallback_mode (no leg moves that fast; not the patient's limit)",
                  MASTER_CHECK_BOUNDS["max_velocity"], read_only=True),
        ParamSpec("master_check.max_acceleration", master_defaults["max_acceleration"], "rad/s²: a "
                  "master velocity changing faster than this is refused → fallback_mode",
                  MASTER_CHECK_BOUNDS["max_acceleration"], read_only=True),
        ParamSpec("master_check.range_margin", master_defaults["range_margin"], "rad: a master "
                  "position more than this outside the patient's range is refused → "
                  "fallback_mode", MASTER_CHECK_BOUNDS["range_margin"], read_only=True),
        ParamSpec("master_check.stamp_tolerance", master_defaults["stamp_tolerance"], "s: a master "
                  "sample stamped further than this from now, or unstamped (a replayed bag, a "
                  "wrong clock), is refused → fallback_mode",
                  MASTER_CHECK_BOUNDS["stamp_tolerance"], read_only=True),
        ParamSpec("slew_rate", 100.0, "N·m/s torque slew-rate limit", b["slew_rate"],
                  read_only=True),
        ParamSpec("ramp_time", 1.0, "s ramp-in whenever torque is enabled", b["ramp_time"],
                  read_only=True),
        ParamSpec("engage_time", 2.0, "s over which the reference blends from the slave's pose "
                  "onto the master's when following starts or torque returns (0: step)",
                  (0.0, MAX_ENGAGE_TIME), read_only=True),
        ParamSpec("tracking_time", 0.5, "s the tracking error may exceed its bound before a "
                  "fault", b["tracking_time"], read_only=True),
        ParamSpec("state_lost_time", 1.0, "s: slave data stale this long → latched STATE_LOST "
                  "(a shorter gap only zeroes torque until fresh data)", (0.05, 10.0),
                  read_only=True),
        ParamSpec("stop_time", 3.0, "s: longest category-1 controlled stop (e-stop, tracking "
                  "fault, operator stop) before torque off", (0.1, MAX_STOP_TIME),
                  read_only=True),
        ParamSpec("diagnostics_rate_hz", 2.0, "rate of /diagnostics", (0.1, 50.0),
                  read_only=True),
        ParamSpec("participation.filter_tau", DEFAULT_FILTER_TAU, "s: time constant of the "
                  "first-order low-pass on /slave/patient_effort (the estimate lags by it)",
                  FILTER_TAU_RANGE, dynamic=True),
        *estop_params(),
    ]
    assist = AssistSettings()
    specs += [
        ParamSpec("assist.forgetting_time", assist.forgetting_time, "s: assist mode: with "
                  "no error above the deadband the stiffness decays to kp_min with this time "
                  "constant", FORGETTING_TIME_RANGE, dynamic=True),
        ParamSpec("assist.error_gain", assist.error_gain, "1/(rad·s): assist mode: share of "
                  "kp_max − kp_min added per second per rad of error above the deadband; a "
                  "patient who needs guidance settles at a mean absolute error ≤ error_deadband + "
                  "1/(error_gain·forgetting_time)", ERROR_GAIN_RANGE, dynamic=True),
        ParamSpec("assist.error_deadband", assist.error_deadband, "rad: assist mode: tracking "
                  "error that adds no guidance", ERROR_DEADBAND_RANGE, dynamic=True),
    ]
    gait, gb = GaitSettings(), GaitSettings.BOUNDS
    specs += [
        ParamSpec("mirror_gait.min_period", gait.min_period, "s: shortest master gait period "
                  "mirror_gait accepts as regular", gb["min_period"], read_only=True),
        ParamSpec("mirror_gait.max_period", gait.max_period, "s: longest master gait period "
                  "mirror_gait accepts (sizes its delay line: max_period / 2 of master samples)",
                  gb["max_period"], read_only=True),
        ParamSpec("mirror_gait.tolerance", gait.tolerance, "fraction: the last periods must "
                  "each be within ± this of their median (and no knee crossing later than "
                  "1 + this periods) for a regular gait", gb["tolerance"], read_only=True),
        ParamSpec("mirror_gait.min_amplitude", gait.min_amplitude, "rad: smallest master knee "
                  "amplitude (half its peak-to-trough) of a regular gait", gb["min_amplitude"],
                  read_only=True),
        ParamSpec("mirror_gait.periods", gait.periods, "how many last periods must agree "
                  "(the estimate is their median)", gb["periods"], read_only=True),
    ]
    defaults = ControlGains()
    stop_damping = ControlSettings().stop_damping
    for i, joint in enumerate(JOINT_NAMES):
        specs += [
            ParamSpec(f"gains.{joint}.kp", defaults.kp[i], f"{joint} stiffness, N·m/rad",
                      (0.0, MAX_KP[i]), dynamic=True),
            ParamSpec(f"gains.{joint}.kd", defaults.kd[i], f"{joint} damping, N·m·s/rad; "
                      "refused where kd·dt/I > 0.5 at rate_hz for this patient (it would ring)",
                      (0.0, MAX_KD[i]), dynamic=True,
                      check=None if kd_check is None else
                      (lambda value, i=i: kd_check(i, value))),
            ParamSpec(f"tracking_bound.{joint}", 0.26, f"{joint} tracking error bound, rad",
                      SafetyConfig.TRACKING_BOUND, read_only=True),
            ParamSpec(f"stop_damping.{joint}", stop_damping[i], f"{joint} damping of the "
                      "controlled stop, N·m·s/rad", (0.1, 50.0), read_only=True),
            ParamSpec(f"assist.kp_min.{joint}", assist.kp_min[i], f"{joint} stiffness the "
                      "assist mode decays to when the patient follows, N·m/rad (≤ kp_max)",
                      (0.0, MAX_KP[i]), dynamic=True),
            ParamSpec(f"assist.kp_max.{joint}", assist.kp_max[i], f"{joint} stiffness the "
                      "assist mode starts from and never exceeds, N·m/rad (≥ kp_min; the "
                      "rate-aware cap applies too)", (0.0, MAX_KP[i]), dynamic=True),
        ]
    return specs


def joint_values(msg: JointState) -> tuple[list[float], list[float], list[float],
                                            float | None] | None:
    """A JointState's (position, velocity, effort, stamp s or None) of the knee and ankle by
    name; None when one of them (or its position) is missing.
    """
    position = [math.nan, math.nan]
    velocity = [0.0, 0.0]
    effort = [math.nan, math.nan]
    seen = 0
    for i, name in enumerate(msg.name):
        if name not in JOINT_NAMES or i >= len(msg.position):
            continue
        j = JOINT_NAMES.index(name)
        position[j] = msg.position[i]
        velocity[j] = msg.velocity[i] if i < len(msg.velocity) else 0.0
        effort[j] = msg.effort[i] if i < len(msg.effort) else math.nan
        seen |= 1 << j
    if seen != 3:
        return None
    stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
    return position, velocity, effort, stamp if stamp > 0.0 else None


def take_joints(sample: JointSample, msg: JointState, now: float) -> bool:
    """Store a JointState's knee and ankle by name; a message missing one of them (or its
    position) changes nothing, so it does not refresh the sample's age either.
    """
    values = joint_values(msg)
    if values is None:
        return False
    position, velocity, effort, stamp = values
    sample.set(now, position, velocity, effort, stamp=stamp)
    return True


class ControlPart:
    """The controller's share of a node: parameters, the core, its inputs, outputs and
    diagnostics. A mixin for an rclpy Node: `exo_controller` is this plus its own timer and the
    /slave/joint_states subscription; the composed `exo_slave` runs it in the driver's cycle.

    The host node declares `self.patient` and then `self.params` from a table that contains
    `controller_params` (`_control_model` before, for the rate-aware kd check; `_control_build`
    after). Per tick: `_control_before(now)`, `self.core.step(...)`, `_control_after(now,
    result)`, `_publish_command(result, stamp)`.
    """

    #: The host reads the slave's state from /slave/joint_states (exo_slave: from its bus).
    slave_from_topic = False

    def _control_model(self) -> None:
        """The patient's leg model, its smallest inertia and the loop period (`rate_hz`)."""
        self.leg = self.patient.joint_space_leg()
        ankle = self.patient.limits["ankle"]
        self.inertia = self.leg.min_effective_inertia((ankle.min_position, ankle.max_position))
        self.period = 1.0 / self._declared_rate()

    def _control_build(self, motor_limits: Mapping[str, float]) -> None:
        """Controller, safety layer and core from the declared parameters; the samples, the
        publishers of /slave/joint_commands and /slave/patient_effort, the master's
        subscription and the run-time parameter callbacks.
        """
        p = self.params
        try:
            assist = assist_settings_from(p.values)
        except ValueError as exc:
            raise ConfigError(f"node {self.get_name()}: parameter {exc}") from None
        if not p["state_lost_time"] > p["state_timeout"]:
            raise ConfigError(
                f"node {self.get_name()}: state_lost_time {p['state_lost_time']:g} s must "
                f"exceed state_timeout {p['state_timeout']:g} s (a gap is stale before it is "
                "lost)")
        if not p["mirror_gait.min_period"] < p["mirror_gait.max_period"]:
            raise ConfigError(
                f"node {self.get_name()}: mirror_gait.min_period "
                f"{p['mirror_gait.min_period']:g} s must be below mirror_gait.max_period "
                f"{p['mirror_gait.max_period']:g} s")
        self.controller = Controller(self.leg, self._gains(), self.patient.limits)
        config = SafetyConfig(
            slew_rate=p["slew_rate"], ramp_time=p["ramp_time"],
            tracking_bound=tuple(p[f"tracking_bound.{j}"] for j in JOINT_NAMES),
            tracking_time=p["tracking_time"], master_timeout=p["master_timeout"],
            state_timeout=p["state_timeout"])
        self.safety = SafetyLayer.for_patient(
            self.patient, [motor_limits[j] for j in JOINT_NAMES], config, period=self.period)
        self.core = ControlCore(self.leg, self.controller, self.safety, ControlSettings(
            period=min(self.period, 0.1), fallback_mode=MODES[p["fallback_mode"]],
            engage_time=p["engage_time"], state_lost_time=p["state_lost_time"],
            stop_time=p["stop_time"],
            stop_damping=tuple(p[f"stop_damping.{j}"] for j in JOINT_NAMES),
            gait=GaitSettings(
                min_period=p["mirror_gait.min_period"], max_period=p["mirror_gait.max_period"],
                tolerance=p["mirror_gait.tolerance"],
                min_amplitude=p["mirror_gait.min_amplitude"], periods=p["mirror_gait.periods"])),
            inertia=self.inertia, assist=assist)
        self.core.request_mode(MODES[p["mode"]])
        self.master = JointSample()
        self.slave = JointSample()
        #: The master sample's age when a tick uses it (wall clock − its header stamp, s),
        #: per tick; the diagnostics give p50/p99/max over the last `age_window_s`.
        self.age_window_s = 1.0
        self.master_age_at_use = TimedRing(int(2 * p["rate_hz"] * self.age_window_s) + 16)
        self._master_stamped = False  # the last master sample carried a header stamp
        self._master_timeout = p["master_timeout"]  # read-only
        ranges = tuple((self.patient.limits[j].min_position, self.patient.limits[j].max_position)
                       for j in JOINT_NAMES)
        self.master_input = MasterInput(self.master, MasterBounds(
            ranges=ranges,  # type: ignore[arg-type]
            max_velocity=p["master_check.max_velocity"],
            max_acceleration=p["master_check.max_acceleration"],
            range_margin=p["master_check.range_margin"],
            stamp_tolerance=p["master_check.stamp_tolerance"]), hold_off=self._master_timeout)
        self._master_sources = ""  # the publishers when there is more than one, else ""
        self._inputs_checked = -math.inf  # when the topics' publishers were last counted
        self.slave_refused = 0  # slave samples dropped for their stamp
        self._slave_refusing = False  # the last slave sample was dropped (one log line each)
        #: The driver applies torque, as its "can_driver: bus" status last said (exo_slave:
        #: read from its driver directly); with the reason when it does not.
        self.driver_ok, self.driver_detail = True, ""
        self.estop = False
        self.last_output = None
        self._ticks = TickTimes()
        self._saturation_ticks = [0, 0]
        self.gravity_check = GravityCheck()
        self.participation = ParticipationEstimator(self.leg, p["participation.filter_tau"])
        self._soft_ranges = [(j.soft.soft_lower, j.soft.soft_upper) for j in self.safety.joints]
        self._last_tick = math.nan
        self.params.on_change.append(self._on_params)
        self.add_on_set_parameters_callback(self._check_assist)
        self.cmd_pub = self.create_publisher(JointState, "/slave/joint_commands", STATE_QOS)
        self.patient_effort_pub = self.create_publisher(JointState, "/slave/patient_effort",
                                                        STATE_QOS)
        self.create_subscription(JointState, MASTER_TOPIC, self._on_master, MASTER_QOS)

    def _control_log_start(self) -> None:
        p = self.params
        self.get_logger().info(
            f"patient {self.patient.id} ({self.patient.mass_kg:g} kg, "
            f"{self.patient.height_m:g} m, {self.patient.side} leg), mode {p['mode']}, "
            f"{p['rate_hz']:g} Hz, torque "
            f"limits knee {self.safety.torque_limits[0]:g} / ankle "
            f"{self.safety.torque_limits[1]:g} N·m")

    def _declared_rate(self) -> float:
        """rate_hz as given (its spec, declared with the others, validates the range)."""
        value = given_parameters(self, ("rate_hz",)).get("rate_hz", 500.0)
        return float(value) if isinstance(value, (int, float)) and value > 0 else 500.0

    def _kd_reason(self, joint: int, kd: float) -> str:
        """Why `kd` is refused for this joint at this rate and patient (empty: accepted)."""
        if not isinstance(kd, (int, float)):
            return ""
        kd_all = [0.0, 0.0]
        kd_all[joint] = float(kd)
        return "; ".join(w for w in sampled_damping_warnings(kd_all, self.inertia, self.period)
                         if w.startswith(f"gains.{JOINT_NAMES[joint]}."))

    def _gains(self) -> ControlGains:
        p = self.params
        return ControlGains(
            kp=tuple(p[f"gains.{j}.kp"] for j in JOINT_NAMES),
            kd=tuple(p[f"gains.{j}.kd"] for j in JOINT_NAMES),
            feedforward=p["feedforward"], gravity_fraction=p["gravity_fraction"])

    @property
    def mode(self) -> Mode:
        """The mode in effect (after the fallback)."""
        return self.core.mode

    @property
    def requested_mode(self) -> Mode:
        """The mode the operator asked for."""
        return self.core.requested_mode

    def _check_assist(self, params: list[Parameter]) -> SetParametersResult:
        """A run-time change of the assist bound is checked as a whole (kp_min ≤ kp_max)."""
        proposed = {p.name: p.value for p in params if p.name in ASSIST_PARAMS}
        if not proposed:
            return SetParametersResult(successful=True)
        try:
            assist_settings_from({**self.params.values, **proposed})
        except ValueError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _on_params(self, changed: dict[str, Any]) -> None:
        if "participation.filter_tau" in changed:
            self.participation.filter_tau = changed["participation.filter_tau"]
        self.core.set_gains(self._gains())
        if any(name in ASSIST_PARAMS for name in changed):
            self.core.set_assist(assist_settings_from(self.params.values))
        if "mode" in changed:
            self.core.request_mode(MODES[changed["mode"]])
            self.get_logger().info(f"mode → {changed['mode']}")

    def _clock_s(self) -> float:
        """The node clock's now, s (the clock the publishers stamp with)."""
        return self.get_clock().now().nanoseconds * 1e-9

    def _check_inputs(self, now: float) -> None:
        """One publisher per input topic, checked every `SOURCE_CHECK_PERIOD` s: a second
        master is a fallback (`_master_sources`), a second slave state a latched fault.
        """
        if now - self._inputs_checked < SOURCE_CHECK_PERIOD:
            return
        self._inputs_checked = now
        sources = ""
        if self.count_publishers(MASTER_TOPIC) > 1:
            names = publisher_names(self, MASTER_TOPIC)
            if len(names) > 1:
                sources = f"{len(names)} publishers on {MASTER_TOPIC}: " + ", ".join(names)
        if sources and sources != self._master_sources:
            self.get_logger().error(f"master refused: {sources}; {self.params['fallback_mode']} "
                                    "until one is left")
        elif self._master_sources and not sources:
            self.get_logger().info(f"one publisher on {MASTER_TOPIC} again")
        self._master_sources = sources
        if sources:
            self.master_input.refuse_for(now, sources)
        if self.slave_from_topic:
            self._check_slave_source()

    def _check_slave_source(self) -> None:
        if self.count_publishers(SLAVE_TOPIC) <= 1 or \
                self.safety.faults & Fault.STATE_SOURCE:
            return
        names = publisher_names(self, SLAVE_TOPIC)
        if len(names) > 1:
            self.core.latch(Fault.STATE_SOURCE)
            self.get_logger().error(
                f"FAULT STATE_SOURCE: {len(names)} publishers on {SLAVE_TOPIC}: "
                + ", ".join(names) + " (a second node or a bag replay): which one is the leg "
                "is not known: zero torque (category 0), latched until ~/reset")

    def _on_master(self, msg: JointState) -> None:
        """/master/joint_states through `MasterInput`: a refused sample is the fallback."""
        now = time.monotonic()
        self._check_inputs(now)
        values = joint_values(msg)
        if values is None:
            return
        position, velocity, _, stamp = values
        if self._master_sources:
            self.master_input.refuse_for(now, self._master_sources)
            return
        was_refusing = self.master_input.refusing(now)
        why = self.master_input.offer(now, self._clock_s(), stamp, position, velocity)
        if why and not was_refusing:
            self.get_logger().warning(
                f"master sample refused: {why}: {self.params['fallback_mode']} for at least "
                f"{self._master_timeout:g} s (master_check.*)")
        if not why:
            self._master_stamped = True

    def _publish_participation(self, stamp: Any) -> None:
        """The patient-effort estimate from the slave sample just taken, stamped `stamp` (the
        sample's header stamp; the clock's now when it had none).

        Per slave sample, not per tick: the estimate differentiates the measured samples (a
        tick without a new one has nothing to add, two samples between ticks would merge).
        """
        slave = self.slave
        estimate = self.participation.update(slave.stamp, slave.position, slave.velocity,
                                             slave.effort)
        if estimate is None:
            return
        out = JointState()
        out.header.stamp = stamp if stamp.sec > 0 or stamp.nanosec > 0 else \
            self.get_clock().now().to_msg()
        out.name = list(JOINT_NAMES)
        out.effort = [estimate[0], estimate[1]]
        self.patient_effort_pub.publish(out)

    def _on_estop(self, engaged: bool) -> None:
        if engaged:
            self.get_logger().error(f"E-STOP ({self.estop_input.describe()}): controlled stop, "
                                    "then zero torque, latched until ~/reset")
        self.estop = engaged

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response
                  ) -> Trigger.Response:
        response.success, response.message = self.core.reset(self.estop)
        if response.success:
            self.get_logger().warning(response.message)
        return response

    def _control_before(self, now: float) -> None:
        """Bookkeeping before a tick: its time, and the master sample's age at use."""
        self._ticks.add(now)
        if self._master_stamped and self.master.age(now) <= self._master_timeout and \
                self.master.finite:
            # master_leg stamps with the system clock: this is the age at the moment of use (a
            # sample the master watchdog refuses is not used: a lost link is a fallback, not
            # an age)
            self.master_age_at_use.add(now, time.time() - self.master.stamp)

    def _control_after(self, now: float, result: TickResult) -> None:
        """After a tick: its log lines, the gravity-model check, the saturation counts."""
        out = result.safety
        self.last_output = out
        for event in result.events:
            self._log(event.level, event.message)
        self._check_gravity_model(now, out, self.slave.position, self.slave.velocity)
        for j in range(2):
            if out.limited[j] & out.limited[j].SATURATED:
                self._saturation_ticks[j] += 1

    def _publish_command(self, result: TickResult, stamp: Any) -> None:
        """/slave/joint_commands: the tick's torque (the driver's input, or, composed, the
        record of what the cycle commanded).
        """
        msg = JointState()
        msg.header.stamp = stamp
        msg.name = list(JOINT_NAMES)
        msg.effort = [result.torque[0], result.torque[1]]
        self.cmd_pub.publish(msg)

    def _log(self, level: str, message: str) -> None:
        # One call site per severity: rclpy refuses a second severity from the same line.
        log = self.get_logger()
        if level == "error":
            log.error(message)
        elif level == "warning":
            log.warning(message)
        else:
            log.info(message)

    def _check_gravity_model(self, now: float, out: Any, q: tuple[float, float],
                             qd: tuple[float, float]) -> None:
        """Feed the model check while it can hold: full torque on, fresh slave data and both
        joints inside their soft limits (a stop or the soft law would carry part of the leg).
        """
        dt, self._last_tick = now - self._last_tick, now
        fresh = self.slave.age(now) <= self.params["state_timeout"]
        inside = all(lo < v < hi for v, (lo, hi) in zip(q, self._soft_ranges, strict=True))
        if not (out.torque_on and out.ramp >= 1.0 and fresh and inside and dt == dt):
            self.gravity_check.interrupt()
            return
        self.gravity_check.update(dt, qd, self.slave.effort, self.leg.gravity_torque(*q))

    def _control_statuses(self, now: float) -> list[DiagnosticStatus]:
        """The controller's diagnostics: control, torque, model (the e-stop's is the host's)."""
        out = self.last_output
        ticks, longest = self._ticks.window(now, 1.0)
        status = DiagnosticStatus(name="exo_controller: control", hardware_id="exo_controller")
        level, message = OK, f"mode {self.mode.name.lower()}"
        if out is not None:
            refused = self.master_input.refusing(now)
            if out.faults:
                level, message = ERROR, f"FAULT {out.faults.name}: zero torque; ~/reset to clear"
            elif out.warnings & SafetyWarning.STATE_TIMEOUT:
                level, message = ERROR, "slave data stale: zero torque"
            elif not self.driver_ok:
                level, message = ERROR, (f"driver {self.driver_detail}: zero torque; "
                                         "re-engages from the measured pose once it is back")
            elif refused and self.core.fallback_active:
                level, message = WARN, (f"master refused ({self.master_input.reason}): "
                                        f"{self.mode.name.lower()}")
            elif out.warnings & SafetyWarning.MASTER_TIMEOUT or self.core.fallback_active:
                level, message = WARN, f"master data stale: {self.mode.name.lower()}"
            elif self.core.gait_fallback:
                level, message = WARN, (f"master gait not regular "
                                        f"({self.core.gait.estimator.irregular(now)}): hold")
            elif self.estop:
                level, message = ERROR, "e-stop"
            if self.core.stopping == StopCategory.CONTROLLED:
                level, message = ERROR, message + "; controlled stop in progress"
        status.level, status.message = level, message
        values = {
            "mode": self.mode.name.lower(), "requested_mode": self.requested_mode.name.lower(),
            "stop": self.core.stopping.name.lower(),
            "applied_kp": ", ".join(f"{k:.3g}" for k in self.controller.applied_kp),
            "applied_kd": ", ".join(f"{k:.3g}" for k in self.controller.applied_kd),
            "period_estimate_ms": f"{self.core.period_estimate * 1e3:.2f}",
            "faults": out.faults.name if out and out.faults else "none",
            "warnings": out.warnings.name if out and out.warnings else "none",
            "ramp": f"{out.ramp:.2f}" if out else "0",
            "engage": f"{self.core.engage.progress(now):.2f}" if self.mode in TRACKING_MODES
            else "n/a",
            "rate_hz": f"{ticks:.0f}",
            "max_period_ms": f"{longest * 1e3:.2f}" if longest == longest else "n/a",
            "master_age_ms": f"{min(self.master.age(now), 1e9) * 1e3:.1f}",
            "slave_age_ms": f"{min(self.slave.age(now), 1e9) * 1e3:.1f}",
            "estop": str(self.estop),
            "master_refused": str(self.master_input.refused),
            "master_refused_because": self.master_input.reason or "-",
            "master_publishers": str(self.count_publishers(MASTER_TOPIC)),
            "slave_refused_stamps": str(self.slave_refused),
            "driver": "ok" if self.driver_ok else self.driver_detail,
            **self._master_age_values(now),
            **self._gait_values(now),
        }
        if self.mode == Mode.ASSIST:  # the stiffness the assist mode applies now, N·m/rad
            for name, kp in zip(JOINT_NAMES, self.controller.applied_kp, strict=True):
                values[f"assist_kp.{name}"] = f"{kp:.2f}"
        status.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
        return [status, self._saturation_status(out), self._model_status()]

    def _gait_values(self, now: float) -> dict[str, str]:
        """The master's gait as mirror_gait sees it (estimated in every mode)."""
        gait = self.core.gait.estimator
        why = gait.irregular(now)
        return {"gait_period_s": f"{gait.period:.3f}" if gait.period == gait.period else "n/a",
                "gait_amplitude_deg": f"{math.degrees(gait.amplitude):.1f}"
                if gait.amplitude == gait.amplitude else "n/a",
                "gait_regular": str(not why).lower(), "gait_irregular_because": why or "-"}

    def _master_age_values(self, now: float) -> dict[str, str]:
        """p50/p99/max of the master sample's age at use over the last `age_window_s` (ms):
        what the law actually followed, transport and waiting for the tick included.
        """
        stats = self.master_age_at_use.stats(now, self.age_window_s)
        keys = ("master_age_at_use_p50_ms", "master_age_at_use_p99_ms",
                "master_age_at_use_max_ms")
        if stats is None:
            return {**dict.fromkeys(keys, "n/a"), "master_age_at_use_ticks": "0"}
        return {keys[0]: f"{stats.p50 * 1e3:.2f}", keys[1]: f"{stats.p99 * 1e3:.2f}",
                keys[2]: f"{stats.max * 1e3:.2f}", "master_age_at_use_ticks": str(stats.count)}

    def _saturation_status(self, out: Any) -> DiagnosticStatus:
        """Saturation is reported, not hidden: where the model says a pose cannot be held."""
        status = DiagnosticStatus(name="exo_controller: torque", hardware_id="exo_controller")
        ref = self.master.position if self.mode in TRACKING_MODES else self.slave.position
        lines = []
        level = OK
        if all(math.isfinite(v) for v in ref):
            checks = holding_feasible(self.leg, ref, self.patient.limits,
                                      self.safety.torque_limits)
            for check in checks:
                if not check.ok:
                    level = WARN
                lines.append(check.message())
        saturated = [JOINT_NAMES[j] for j in range(2)
                     if out is not None and out.limited[j] & out.limited[j].SATURATED]
        if saturated:
            level = WARN
            lines.insert(0, "saturated: " + ", ".join(saturated))
        status.level = level
        status.message = "; ".join(lines) if lines else "no reference"
        status.values = [
            KeyValue(key=f"{j}_torque", value=f"{out.torque[i]:.3f}" if out else "0")
            for i, j in enumerate(JOINT_NAMES)
        ] + [
            KeyValue(key=f"{j}_saturated_ticks", value=str(self._saturation_ticks[i]))
            for i, j in enumerate(JOINT_NAMES)
        ] + [
            KeyValue(key=f"{j}_limit", value=f"{self.safety.torque_limits[i]:.2f}")
            for i, j in enumerate(JOINT_NAMES)
        ]
        return status

    def _model_status(self) -> DiagnosticStatus:
        """The gravity model against the motors' torque at rest (field lesson: a wrong mass or
        a missing exoskeleton part makes gravity compensation drift).
        """
        status = DiagnosticStatus(name="exo_controller: model", hardware_id="exo_controller")
        verdict = self.gravity_check.verdict()
        if verdict is None:
            status.level = OK
            status.message = "no rest long enough yet to compare the gravity model"
            return status
        status.level = OK if verdict.ok else WARN
        status.message = verdict.message()
        status.values = [
            KeyValue(key=f"{j}_{what}", value=f"{values[i]:.3f}")
            for i, j in enumerate(JOINT_NAMES)
            for what, values in (("gravity_model", verdict.model),
                                 ("gravity_measured", verdict.measured),
                                 ("gravity_mismatch", verdict.mismatch))
        ] + [KeyValue(key="still_s", value=f"{verdict.still_s:.1f}")]
        return status

    def fault_names(self) -> str:
        """Latched faults as text (for tests and the session runner)."""
        return self.safety.faults.name if self.safety.faults else "none"


class ExoControllerNode(ControlPart, Node):
    """Master–slave controller with gravity compensation and the safety layer."""

    #: The slave's state comes from /slave/joint_states (checked for a second publisher).
    slave_from_topic = True

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("exo_controller", **kwargs)
        refuse_sim_time(self)
        device = declare_device(self)
        motor_limits = device.torque_limits()
        self.patient = declare_patient(self, motor_limits, frame_ranges(device))
        self._control_model()
        self.params = DeclaredParameters(self, controller_params(self._kd_reason))
        self._control_build(motor_limits)
        p = self.params
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.create_subscription(JointState, SLAVE_TOPIC, self._on_slave, STATE_QOS)
        self.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 10)
        self.estop_input = EstopInput(self, self._on_estop, p["estop.heartbeat_timeout"],
                                      heartbeat_source=p["estop.heartbeat_source"])
        self.create_service(Trigger, "~/reset", self._on_reset)
        steady_timer(self, self.period, self._tick)
        steady_timer(self, 1.0 / p["diagnostics_rate_hz"], self._publish_diag)
        self._control_log_start()

    def _on_slave(self, msg: JointState) -> None:
        """/slave/joint_states: one publisher (else STATE_SOURCE), stamped within
        state_timeout of now (else dropped and counted: a replayed bag never refreshes it).
        """
        now = time.monotonic()
        self._check_inputs(now)
        values = joint_values(msg)
        if values is None:
            return
        position, velocity, effort, stamp = values
        why = stamp_problem(stamp, self._clock_s(), self.params["state_timeout"])
        if why:
            self.slave_refused += 1
            if not self._slave_refusing:
                self.get_logger().warning(f"slave sample dropped: {why} (state_timeout)")
            self._slave_refusing = True
            return
        self._slave_refusing = False
        self.slave.set(now, position, velocity, effort, stamp=stamp)
        self._publish_participation(msg.header.stamp)

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        """The driver's "can_driver: bus" status: torque is applied only while it is enabled
        without a fault (it publishes every change of its fault at once).
        """
        for status in msg.status:
            if status.name != DRIVER_STATUS:
                continue
            values = {kv.key: kv.value for kv in status.values}
            state, fault = values.get("state", ""), values.get("fault", "none")
            ok = state == "enabled" and fault == "none"
            if ok != self.driver_ok:
                self.get_logger().warning(
                    f"driver: {status.message}: " + ("torque ramps in from the measured pose"
                                                     if ok else "zero torque"))
            self.driver_ok = ok
            self.driver_detail = "" if ok else (f"{state} {fault}" if fault != "none"
                                                else state)

    def _tick(self) -> None:
        now = time.monotonic()
        self._control_before(now)
        # The edge, not the level: a press released before this tick still latches it.
        result = self.core.step(now, self.master, self.slave, self.estop_input.take_engaged(),
                                self.driver_ok)
        self._control_after(now, result)
        self._publish_command(result, self.get_clock().now().to_msg())

    def send_zero(self) -> None:
        """A final zero-torque command (exit path): the driver must not hold the last one."""
        msg = JointState()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.name = list(JOINT_NAMES)
        msg.effort = [0.0, 0.0]
        self.cmd_pub.publish(msg)
        # The process exits next: give the reliable subscribers (the driver) a moment to
        # acknowledge it, or it can die in the send queue and the driver holds the last torque
        # until its command timeout.
        with contextlib.suppress(Exception):  # rclpy may already be shutting down
            self.cmd_pub.wait_for_all_acked(Duration(seconds=ZERO_ACK_TIMEOUT))

    def _publish_diag(self) -> None:
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status.extend(self._control_statuses(time.monotonic()))
        arr.status.append(self.estop_input.status("exo_controller: e-stop"))
        self.diag_pub.publish(arr)


def _degrees(pose: tuple[float, float]) -> str:
    return ", ".join(f"{name} {math.degrees(v):.1f}°" for name, v in zip(JOINT_NAMES, pose,
                                                                          strict=True))


def main(args: list[str] | None = None) -> int:
    """`ros2 run exo_ros exo_controller`."""
    return run_node(ExoControllerNode, args=args,
                    on_exit=lambda node: node.send_zero())  # type: ignore[attr-defined]


if __name__ == "__main__":
    raise SystemExit(main())


__all__ = ["ExoControllerNode", "Fault", "main"]
