"""`can_driver`: lifecycle node around `MotorDriver` (the motors of the slave leg).

configure  open the bus (kernel id filters on socketcan) and check every motor answers
activate   enter motor mode, read the state, re-check the homing, ramp torque in from zero
deactivate zero torque, then exit motor mode
cleanup    close the bus            shutdown / SIGINT / SIGTERM / SIGHUP / SIGQUIT / an exception
                                    in any callback or thread: zero torque, exit, close (an
                                    e-stop's controlled stop under way is finished first);
                                    Ctrl-Z refused (`run_node`)

Subscribes /slave/joint_commands (JointState: effort N·m, optional position/velocity for the
motor-side impedance with the configured gains; matched by joint name) and the e-stop:
/estop (Bool, the anonymous source) and /estop/sources (identified, stamped), combined as the
OR of their sources (`exo_ros.nodes.estop_input`); with `estop.heartbeat_timeout`, silence of
the heartbeat source is a press.
A command is written to the bus as it arrives (no wait for the next cycle), at most one
write per motor per cycle period (`exo_ros.canbus.pacing`); the cycle reads the replies,
publishes them on /slave/joint_states at once, runs the watchdogs and writes whatever the
arrivals did not (zero torque once the commands are stale). Publishes /diagnostics.
With `autostart` (default true) `ros2 run exo_ros can_driver` alone brings it to active, on
its first spins (subscriptions live): it waits up to `estop.startup_wait_s` for the e-stop state
and does not start while the e-stop is engaged (or, with the deadman on, silent). A press seen
at any time during the wait or the retries refuses the autostart for good, even if released
since: release it, then `~/reset` or configure/activate.
`~/zero` (inactive only) sets every motor's zero at the current pose and records it in the
calibration file beside `exoskeleton_file` (as `exo_can zero --pose 0`); without a lab device
file it is refused (use `exo_can zero`), and after it the node refuses to activate until
restarted (it still runs on the old offsets).
Every timer runs on the steady clock, and `use_sim_time: true` is refused (start and run time):
a simulated /clock can neither stop the bus cycle and its watchdogs nor stamp its messages.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.time import Time
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from exo_ros.calibration import calibration_path_for, record_zero
from exo_ros.canbus.bus import BusOpenError, open_bus
from exo_ros.canbus.driver import (
    DEFAULT_STOP_DAMPING,
    MIN_RAMP_TIME,
    TEMPERATURE_LOST_DERATE_MAX,
    DriverConfig,
    DriverFault,
    DriverState,
    JointReading,
    MotorDriver,
    NewReplies,
)
from exo_ros.canbus.errors import CanbusError
from exo_ros.canbus.homing import (
    homing_problems,
    pose_path_for,
    read_shutdown_pose,
    write_shutdown_pose,
)
from exo_ros.canbus.pacing import WritePacer
from exo_ros.canbus.protocol import MotorProtocol
from exo_ros.canbus.selftest import CONFIGURE_CHECKS, SelftestOptions, Verdict, run_selftest
from exo_ros.control.window import TickTimes
from exo_ros.device import Device, config_path
from exo_ros.nodes.common import (
    STATE_QOS,
    DeclaredParameters,
    EstopInput,
    ParamSpec,
    declare_device,
    declare_patient,
    estop_params,
    frame_ranges,
    make_executor,
    publisher_names,
    refuse_sim_time,
    run_node,
    steady_timer,
)
from exo_ros.patient import Patient
from exo_ros.schema import ConfigError

OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR
COMMAND_TOPIC = "/slave/joint_commands"
#: Seconds between two checks of the command topic's publishers from the command callback.
SOURCE_CHECK_PERIOD = 0.05


def driver_params(joints: tuple[str, ...]) -> list[ParamSpec]:
    """The driver's parameter table (documentation is the description)."""
    specs = [
        ParamSpec("autostart", True, "configure and activate on start-up", read_only=True),
        ParamSpec("homing.check", True, "with exoskeleton_file: record the pose at every clean "
                  "stop and refuse a configure or activate that reads a whole number of motor "
                  "revolutions away from it (lost zero); false for a simulated plant, whose "
                  "start pose is not the last session's", read_only=True),
        ParamSpec("autostart_retry_s", 1.0, "with autostart: retry a failed configure every this "
                  "many s (motors not powered yet); 0 = give up", (0.0, 60.0), read_only=True),
        ParamSpec("estop.startup_wait_s", 2.0, "with autostart: s to wait for the /estop state "
                  "before starting (pressed, or silent with the deadman on: no start); ends "
                  "with the first message; DDS discovery takes 1-2 s on a loaded host",
                  (0.0, 30.0), read_only=True),
        ParamSpec("rate_hz", 500.0, "bus cycle rate: one command and one reply per motor",
                  (10.0, 1900.0), read_only=True),
        ParamSpec("command_timeout", 0.05, "s without a fresh command → zero torque (WARN)",
                  (0.005, 1.0), read_only=True),
        ParamSpec("reply_timeout", 0.02, "s without a motor reply → ERROR, all motors off",
                  (0.002, 1.0), read_only=True),
        ParamSpec("startup_timeout", 0.5, "s to wait for each motor at configure/activate",
                  (0.05, 2.0), read_only=True),
        ParamSpec("ramp_time", 0.5, "s to ramp torque in after every activation and every "
                  "command gap; 0 is refused (it would step the torque on)",
                  (MIN_RAMP_TIME, 5.0), read_only=True),
        ParamSpec("temperature_soft_c", 60.0, "°C where torque derating starts",
                  (20.0, 120.0), read_only=True),
        ParamSpec("temperature_hard_c", 80.0, "°C where the driver faults",
                  (25.0, 130.0), read_only=True),
        ParamSpec("temperature_lost_derate", 0.5, "torque fraction left to a motor that "
                  "reported its temperature and then replies without it (6-byte replies: no "
                  "temperature, no error code): WARN, latched until re-activation; 0 = zero "
                  "torque", (0.0, TEMPERATURE_LOST_DERATE_MAX), read_only=True),
        ParamSpec("diagnostics_rate_hz", 2.0, "rate of /diagnostics", (0.1, 50.0),
                  read_only=True),
        ParamSpec("temperature_startup_min_c", 5.0, "°C: a motor colder than this at configure "
                  "is refused (room-temperature plausibility: a firmware offset?)",
                  (-20.0, 30.0), read_only=True),
        ParamSpec("temperature_startup_max_c", 50.0, "°C: a motor warmer than this at configure "
                  "is refused (a +40 °C firmware offset, or a motor still hot)",
                  (25.0, 80.0), read_only=True),
        ParamSpec("stop_time", 3.0, "s: longest e-stop controlled stop (motor-side damping) "
                  "before zero torque and exit motor mode", (0.1, 5.0), read_only=True),
        ParamSpec("stop_support_time", 2.0, "s: during the e-stop's stop, the patient model's "
                  "gravity support fades from full to zero over this long (the motors' kd field "
                  "alone lets a knee fall too fast); 0 = pure damping; below stop_time",
                  (0.0, 4.9), read_only=True),
        *estop_params(),
    ]
    for joint in joints:
        specs += [
            ParamSpec(f"gains.{joint}.kp", 0.0, f"{joint} motor-side stiffness, N·m/rad, used "
                      "only with a commanded position", (0.0, 200.0), read_only=True),
            ParamSpec(f"gains.{joint}.kd", 0.0, f"{joint} motor-side damping, N·m·s/rad, used "
                      "only with a commanded position/velocity", (0.0, 5.0), read_only=True),
            ParamSpec(f"stop_damping.{joint}", DEFAULT_STOP_DAMPING.get(joint, 1.0),
                      f"{joint} motor-side damping during the e-stop's controlled stop, "
                      "N·m·s/rad (clipped to what the motor's kd field can carry)",
                      (0.0, 20.0), read_only=True),
        ]
    return specs


def driver_config(p: Mapping[str, Any]) -> DriverConfig:
    """The driver's timing and thermal limits from its parameter values (ValueError names an
    inconsistent pair, e.g. stop_support_time not below stop_time).
    """
    return DriverConfig(
        reply_timeout=p["reply_timeout"], command_timeout=p["command_timeout"],
        ramp_time=p["ramp_time"], temperature_soft_c=p["temperature_soft_c"],
        temperature_hard_c=p["temperature_hard_c"], startup_timeout=p["startup_timeout"],
        temperature_startup_min_c=p["temperature_startup_min_c"],
        temperature_startup_max_c=p["temperature_startup_max_c"],
        stop_time=p["stop_time"], stop_support_time=p["stop_support_time"],
        temperature_lost_derate=p["temperature_lost_derate"])


class CanDriverNode(LifecycleNode):
    """The slave leg's motors as a ROS 2 lifecycle node."""

    NODE_NAME = "can_driver"
    #: Commands come from /slave/joint_commands (the composed exo_slave computes its own).
    commands_from_topic = True

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(self.NODE_NAME, **kwargs)
        refuse_sim_time(self)
        self.device: Device = declare_device(self)
        self.patient: Patient | None = self._declare_patient()
        self.params = DeclaredParameters(self, self._parameter_specs())
        # The last-clean-shutdown pose beside the device file (only when it is known).
        device_file = self.get_parameter("exoskeleton_file").value
        self.pose_file = (pose_path_for(device_file) if device_file
                          and self.params["homing.check"] else None)
        self.driver: MotorDriver | None = None
        self._pacer: WritePacer | None = None  # send-on-arrival budget (while configured)
        self._new_replies = NewReplies()
        self._timer = None
        # From the start: the e-stop's state is reported while unconfigured too.
        self._diag_timer = steady_timer(self, 1.0 / self.params["diagnostics_rate_hz"],
                                        self._publish_diag)
        self._states_pub = None
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self._cycle_times = TickTimes()
        self._last_cycle = math.nan
        self._max_period = 0.0
        if self.commands_from_topic:
            self.create_subscription(JointState, COMMAND_TOPIC, self._on_command_arrival,
                                     STATE_QOS)
        # Silent from the start: the start-up wait decides (no message in it = refuse).
        self.estop_input = EstopInput(self, self._on_estop,
                                      self.params["estop.heartbeat_timeout"],
                                      first_message_grace=self.params["estop.startup_wait_s"],
                                      heartbeat_source=self.params["estop.heartbeat_source"])
        self.create_service(Trigger, "~/zero", self._on_zero)
        self.create_service(Trigger, "~/reset", self._on_reset)
        self._retry_timer = None
        self._zeroed_at: Path | None = None  # ~/zero recorded a zero here: restart to use it
        self._source_checked = -math.inf
        self._startup_timer = None
        self.autostart_refused = ""  # why the e-stop stopped the autostart ("" = it did not)
        if self.params["autostart"]:
            # Not here: before the first spin no /estop message can have arrived.
            wait = self.params["estop.startup_wait_s"]
            self._startup_deadline = time.monotonic() + wait
            self._startup_timer = steady_timer(self, 0.02, self._startup_step)
            self.get_logger().info(f"waiting up to {wait:g} s for the /estop state before "
                                   "starting")

    def _declare_patient(self) -> Patient | None:
        """The patient file, optional here: without one the device's torque limits apply."""
        try:
            return declare_patient(self, self.device.torque_limits(), frame_ranges(self.device))
        except ConfigError as exc:
            if "no patient given" not in str(exc):
                raise
            self.get_logger().warning("no patient file: torques limited by the device only")
            return None

    def _parameter_specs(self) -> list[ParamSpec]:
        """This node's parameter table (the composed exo_slave declares a union)."""
        return driver_params(self.device.joints)

    def _driver_values(self) -> Mapping[str, Any]:
        """The driver's parameter values by their `driver_params` names."""
        return self.params.values

    @property
    def estop_engaged(self) -> bool:
        """The e-stop is pressed (or its heartbeat is lost)."""
        return self.estop_input.engaged

    def lifecycle_state(self) -> str:
        """The current lifecycle state label (unconfigured, inactive, active, ...)."""
        return self._state_machine.current_state[1]

    @property
    def startup_pending(self) -> bool:
        """The autostart still waits for the e-stop state (its first step has not run)."""
        return self._startup_timer is not None

    def complete_startup(self, timeout: float = 30.0) -> str:
        """Spin this node alone until the autostart has run; the lifecycle state after it.

        For in-process sessions (exo_sim, benches) that need the driver started before they
        build the other nodes.
        """
        executor = make_executor(False, self.context)
        executor.add_node(self)
        try:
            deadline = time.monotonic() + timeout
            while self.startup_pending and time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.05)
        finally:
            executor.remove_node(self)
        return self.lifecycle_state()

    def _startup_step(self) -> None:
        """Polled on the first spins: start once the e-stop state is known or the wait ends."""
        estop = self.estop_input
        if not estop.state_known and time.monotonic() < self._startup_deadline:
            return
        self._end_startup_wait()
        wait = self.params["estop.startup_wait_s"]
        if not estop.state_known:
            if estop.heartbeat_timeout > 0.0:
                self._refuse_autostart(f"no e-stop heartbeat within {wait:g} s (deadman on: "
                                       "silence is a press; is exo_estop --heartbeat running?)")
                return
            self.get_logger().warning(f"no /estop message within {wait:g} s: starting without "
                                      "an e-stop state (no e-stop publisher yet?)")
        self._autostart()

    def _end_startup_wait(self) -> None:
        if self._startup_timer is not None:
            self.destroy_timer(self._startup_timer)
            self._startup_timer = None

    def _refuse_autostart(self, why: str) -> None:
        """The e-stop stops the autostart for good: only an operator starts it again."""
        self._end_startup_wait()
        if self._retry_timer is not None:
            self.destroy_timer(self._retry_timer)
            self._retry_timer = None
        self.autostart_refused = why
        self.get_logger().error(
            f"autostart refused: {why}; motors left out of motor mode. Release the e-stop, "
            "then call ~/reset (std_srvs/Trigger) or configure/activate the lifecycle node")

    def _autostart(self) -> None:
        """Configure and activate; with autostart_retry_s, keep trying until the motors answer,
        unless the e-stop is engaged: that refusal is final (`_refuse_autostart`). A refused
        autostart (a press seen during the wait or the retries) never runs again by itself.
        """
        if self.autostart_refused:
            return
        if self.estop_engaged:
            self._refuse_autostart(f"e-stop {self.estop_input.describe()}")
            return
        if self.lifecycle_state() == "unconfigured":
            self.trigger_configure()
        if self.lifecycle_state() == "inactive" and not self.estop_engaged:
            self.trigger_activate()
        if self.estop_engaged and self.lifecycle_state() != "active":
            self._refuse_autostart(f"e-stop {self.estop_input.describe()}")
            return
        retry = self.params["autostart_retry_s"]
        if self.lifecycle_state() == "active" or retry <= 0.0:
            if self._retry_timer is not None:
                self.destroy_timer(self._retry_timer)
                self._retry_timer = None
            return
        if self._retry_timer is None:
            self.get_logger().warning(f"autostart: retrying every {retry:g} s")
            self._retry_timer = steady_timer(self, retry, self._autostart)

    # ----- lifecycle ------------------------------------------------------------------------

    def _gravity_support(self) -> Callable[[Mapping[str, float]], dict[str, float]] | None:
        """The e-stop's gravity support: the patient model's holding torque by joint (None
        without a patient file: the stop is pure damping, and the log says so).
        """
        if self.patient is None:
            self.get_logger().warning("no patient file: the e-stop's controlled stop is pure "
                                      "damping (no gravity support)")
            return None
        return self.patient.joint_space_leg().gravity_by_joint

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Open the bus and check every motor answers (→ inactive, or stay unconfigured).

        Refused while the e-stop is engaged: the check enters motor mode.
        """
        if self.estop_engaged:
            self.get_logger().error(f"configure refused: e-stop {self.estop_input.describe()}")
            return TransitionCallbackReturn.FAILURE
        p = self._driver_values()
        bus_cfg = self.device.bus
        try:
            config = driver_config(p)
            limits = ({j: lim.max_effort for j, lim in self.patient.limits.items()}
                      if self.patient else None)
            positions = ({j: (lim.min_position, lim.max_position)
                          for j, lim in self.patient.limits.items()} if self.patient else None)
            stop_damping = {j: p[f"stop_damping.{j}"] for j in self.device.joints}
            gains = {j: (p[f"gains.{j}.kp"], p[f"gains.{j}.kd"]) for j in self.device.joints}
            from exo_ros.canbus.protocol import get_protocol

            protocol = get_protocol(self.device.protocol,
                                    {m.can_id: m.spec for m in self.device.motors.values()})
            bus = open_bus(bus_cfg.interface, bus_cfg.channel, bus_cfg.bitrate,
                           can_filters=protocol.can_filters())
        except (BusOpenError, ValueError, CanbusError) as exc:
            self.get_logger().error(f"configure failed: {exc}")
            return TransitionCallbackReturn.FAILURE
        self.driver = MotorDriver(bus, self.device.motors, protocol=protocol, config=config,
                                  effort_limits=limits, gains=gains, position_limits=positions,
                                  stop_damping=stop_damping, gravity=self._gravity_support())
        for joint, kd in self.driver.stop_damping.items():
            if kd < stop_damping[joint]:
                self.get_logger().warning(
                    f"stop_damping.{joint}: {stop_damping[joint]:g} N·m·s/rad is more than the "
                    f"motor's kd field can carry: the e-stop damps with {kd:g}")
        for joint, m in self.device.motors.items():
            if not m.temperature_reported:
                self.get_logger().warning(
                    f"{joint} (id {m.can_id}): motors.{joint}.temperature: none: this motor's "
                    "temperature is not read, NO over-temperature protection or derating")
        try:
            self.driver.check_motors()
            self._check_homing()
            self._bring_up_checks(protocol)
        except CanbusError as exc:
            self.get_logger().error(f"configure failed: {exc}")
            self.driver.close()
            self.driver = None
            return TransitionCallbackReturn.FAILURE
        self._states_pub = self.create_publisher(JointState, "/slave/joint_states", STATE_QOS)
        self._pacer = WritePacer(1.0 / p["rate_hz"])
        self._timer = steady_timer(self, 1.0 / p["rate_hz"], self._on_cycle)
        self.get_logger().info(
            f"configured: {bus_cfg.interface}:{bus_cfg.channel}, motors "
            + ", ".join(f"{j}=id {m.can_id} ({m.spec.model}, {m.spec.firmware} firmware)"
                        for j, m in self.device.motors.items()))
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Enter motor mode and ramp in (→ active); refused while the e-stop is engaged."""
        if self.estop_engaged:
            self.get_logger().error(f"activate refused: e-stop {self.estop_input.describe()}")
            return TransitionCallbackReturn.FAILURE
        assert self.driver is not None
        if self._zeroed_at is not None:
            self.get_logger().error(
                f"activate refused: a zero was set by ~/zero and recorded in {self._zeroed_at}; "
                "this process still uses the old zero offsets: restart the node")
            return TransitionCallbackReturn.FAILURE
        try:
            self.driver.enable()
            self._check_homing()  # at every activate: a motor may have lost a turn meanwhile
        except CanbusError as exc:
            self.get_logger().error(f"activate failed: {exc}")
            self.driver.disable()
            return TransitionCallbackReturn.FAILURE
        self.autostart_refused = ""
        self.get_logger().info("active: motor mode on, torque ramping in")
        self._publish_diag()
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Zero torque, exit motor mode (→ inactive)."""
        if self.driver is not None:
            self._record_shutdown_pose()
            self.driver.disable()
            self._publish_diag()
        self.get_logger().info("inactive: zero torque, motor mode off")
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Close the bus (→ unconfigured)."""
        self._teardown()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Zero torque, exit motor mode, close the bus (→ finalized)."""
        self._teardown()
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        """An exception in a transition: make the motors safe first."""
        self._teardown()
        return TransitionCallbackReturn.SUCCESS

    def _teardown(self) -> None:
        if self._timer is not None:
            self.destroy_timer(self._timer)
        self._timer = None
        if self._states_pub is not None:
            self.destroy_publisher(self._states_pub)
            self._states_pub = None
        if self.driver is not None:
            self._record_shutdown_pose()
            self.driver.close()
            self.driver = None
        self._pacer = None
        self._new_replies = NewReplies()

    def _check_homing(self) -> None:
        """Refuse a joint that reads whole motor revolutions away from the last clean
        shutdown's pose: a lost zero inside the frame's range (exo_ros.canbus.homing).
        """
        if self.pose_file is None or self.driver is None:
            return
        stored = read_shutdown_pose(self.pose_file)
        if stored is None:
            return
        measured = {j: st.position for j, st in self.driver.status.items()}
        gears = {j: m.spec.gear_ratio * m.joint_gear for j, m in self.device.motors.items()}
        problems = homing_problems(stored, measured, gears)
        if problems:
            p = problems[0]
            raise CanbusError(f"{p.message} ({self.pose_file}); "
                              f"{p.recovery(self.device.motors[p.joint].can_id)}")

    def _bring_up_checks(self, protocol: MotorProtocol) -> None:
        """The bring-up self-test's checks that need no operator and no torque (exo_ros.canbus.
        selftest.CONFIGURE_CHECKS): the same code as `exo_can selftest`. A reply slower than
        half the reply_timeout would trip the driver's watchdog in use: that is the limit here.
        Raises CanbusError naming every failed check and what to do.
        """
        p = self.params
        options = SelftestOptions(
            reply_timeout_s=p["startup_timeout"], latency_samples=5,
            max_latency_ms=0.5e3 * p["reply_timeout"],
            temperature_min_c=p["temperature_startup_min_c"],
            temperature_max_c=p["temperature_startup_max_c"])
        results = run_selftest(self.driver.bus, self.device.motors, protocol, options,
                               checks=CONFIGURE_CHECKS)
        failed = [r for r in results if r.verdict is Verdict.FAIL]
        if failed:
            raise CanbusError("bring-up check failed: " + "; ".join(
                f"{r.joint} (id {r.motor_id}) {r.check}: {r.measured}"
                + (f" -> {r.action}" if r.action else "") for r in failed))
        latency = [r for r in results if r.check == "reply latency" and r.value is not None]
        self.get_logger().info(
            "bring-up checks passed (" + ", ".join(CONFIGURE_CHECKS) + "); reply latency "
            + ", ".join(f"{r.joint} {r.value:.1f} ms" for r in latency))

    def _record_shutdown_pose(self) -> None:
        """At a clean stop (no fault, every motor answering) write the pose for the next
        start-up's homing check; a failure to write is logged, never raised (we are stopping).
        """
        driver = self.driver
        if self.pose_file is None or driver is None or driver.fault is not None:
            return
        readings = driver.readings()
        if not readings or not all(r.fresh and math.isfinite(r.position)
                                   for r in readings.values()):
            return
        try:
            write_shutdown_pose(self.pose_file, {j: r.position for j, r in readings.items()})
        except (OSError, ValueError) as exc:
            self.get_logger().warning(f"shutdown pose not recorded in {self.pose_file}: {exc}")

    def safe_stop(self) -> None:
        """Every exit path (a stop signal, an exception anywhere): finish the e-stop's
        controlled stop if one is under way (category 1: up to stop_time), record the pose of
        a clean stop for the next start-up's homing check, then zero torque and exit motor
        mode on every motor, even after rclpy shut down and whatever the steps before raised.
        """
        driver = self.driver
        if driver is None:
            return
        try:
            if driver.stopping:
                left = max(driver.config.stop_time - driver.stop_elapsed(), 0.0)
                self.get_logger().warning(
                    f"stop requested during the e-stop's controlled stop: finishing it (up to "
                    f"{left:.1f} s more) before zero torque and motor mode off")
                driver.finish_stop(1.0 / self._driver_values()["rate_hz"])
            self._record_shutdown_pose()
        finally:
            driver.close()

    # ----- callbacks ------------------------------------------------------------------------

    def _on_command_arrival(self, msg: JointState) -> None:
        """/slave/joint_commands: take the command, and write it to the bus at once while
        enabled and the frame budget allows (`WritePacer`); else the next cycle writes it.
        """
        driver, pacer = self.driver, self._pacer
        if self._on_command(msg) and driver is not None and pacer is not None and (
                driver.state is DriverState.ENABLED and pacer.on_arrival(time.monotonic())):
            driver.write()

    def _on_command(self, msg: JointState) -> bool:
        """Take a command message joint by joint; True if the driver accepted any of it."""
        driver = self.driver
        if driver is None:
            return False
        now = time.monotonic()
        if now - self._source_checked >= SOURCE_CHECK_PERIOD:
            self._source_checked = now
            self._check_command_source()
        n = len(msg.name)
        if len(msg.effort) != n or len(msg.position) not in (0, n) or len(msg.velocity) not in (
                0, n):
            driver.counters.rejected_commands += 1
            return False
        # A replayed bag carries old stamps, a hand-made message none: both are refused.
        stamp = Time.from_msg(msg.header.stamp, clock_type=self.get_clock().clock_type)
        age = (math.inf if stamp.nanoseconds == 0
               else abs((self.get_clock().now() - stamp).nanoseconds) * 1e-9)
        accepted = False
        for i, joint in enumerate(msg.name):
            accepted |= driver.set_command(
                joint, msg.effort[i],
                msg.position[i] if msg.position else None,
                msg.velocity[i] if msg.velocity else None, age=age)
        return accepted

    def _check_command_source(self) -> None:
        """One publisher only on the command topic: a second node or a `ros2 bag play` is a
        fault (zero torque, latched), naming every publisher's node.
        """
        driver = self.driver
        if driver is None or driver.state is not DriverState.ENABLED or (
                not self.commands_from_topic):
            return
        if self.count_publishers(COMMAND_TOPIC) <= 1:
            return
        names = publisher_names(self, COMMAND_TOPIC)
        if len(names) <= 1:
            return
        detail = f"{len(names)} publishers on {COMMAND_TOPIC}: " + ", ".join(names)
        driver.refuse_commands(DriverFault.COMMAND_SOURCE, detail)
        self.get_logger().error(f"FAULT COMMAND_SOURCE: {detail}; all motors at zero torque")
        self._publish_diag()

    def _on_estop(self, engaged: bool) -> None:
        """A press (any source's press edge, or the deadman): the driver's controlled stop; a
        press seen while the autostart waits or retries refuses it for good.
        """
        if not engaged:
            return
        if self._startup_timer is not None or self._retry_timer is not None:
            # A later release must not let the start-up wait or the retries start it.
            when = "while retrying" if self._retry_timer is not None else \
                "during the start-up wait"
            self._refuse_autostart(f"e-stop {self.estop_input.describe()} {when}")
        self.get_logger().error(f"E-STOP ({self.estop_input.describe()}): controlled stop, "
                                "then zero torque and motor mode off (latched until "
                                "re-activation)")
        if self.driver is not None and self.driver.state in (DriverState.ENABLED,
                                                             DriverState.FAULT):
            self.driver.estop()

    def _zero_record_target(self) -> Path | None:
        """Where ~/zero records the homing: `calibration_file`, else beside `exoskeleton_file`
        (what the next start-up reads); None for the shipped device file (a template).
        """
        explicit = self.get_parameter("calibration_file").value
        if explicit:
            return Path(explicit)
        device_file = self.get_parameter("exoskeleton_file").value
        if not device_file:
            return None
        with contextlib.suppress(ConfigError):
            if Path(device_file).resolve() == config_path("exoskeleton.yaml").resolve():
                return None  # the shipped template: no tool writes beside it
        return calibration_path_for(device_file)

    def _on_zero(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        """Set every motor's zero at the current pose (joint 0) and record it as `exo_can zero
        --pose 0` does (exo_ros.calibration.record_zero); refused without a lab device file,
        whose calibration record the next start-up applies. The offsets this process uses are
        the old ones: it refuses to activate until restarted.
        """
        state = self.lifecycle_state()
        if state != "inactive" or self.driver is None:
            response.success = False
            response.message = f"zero is only allowed when inactive (now {state})"
            return response
        target = self._zero_record_target()
        if target is None:
            response.success = False
            response.message = (
                "zero refused: no lab exoskeleton_file (the shipped device file is a template), "
                "so the zero would not be recorded and the next start-up would not use it; run "
                "exo_can zero --exoskeleton LAB_FILE --id ID, or start this node with "
                "exoskeleton_file:=LAB_FILE")
            self.get_logger().error(response.message)
            return response
        try:
            joints = self.driver.zero()
            lines = [line for joint in joints for line in record_zero(
                self.device, joint, target, pose_file=self.pose_file)]
        except (CanbusError, ConfigError, OSError) as exc:
            response.success, response.message = False, f"zero failed: {exc}"
            self.get_logger().error(response.message)
            return response
        self._zeroed_at = target
        response.success = True
        response.message = ("zero set on " + ", ".join(joints) + " (motors silent ~1 s); "
                            + "; ".join(lines) + "; restart the node to use it")
        self.get_logger().warning(response.message)
        return response

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response
                  ) -> Trigger.Response:
        driver = self.driver
        if self.autostart_refused and self.lifecycle_state() != "active":
            return self._restart(response)
        if driver is None or driver.state is not DriverState.FAULT:
            response.success = False
            response.message = "nothing to reset"
            return response
        if self.estop_engaged or (driver.fault is not None and driver.fault.name == "ESTOP"):
            response.success = False
            response.message = (f"e-stop ({self.estop_input.describe()}): release it (every "
                                "source: exo_estop --release [--source NAME | --all]) and "
                                "re-activate the node")
            return response
        try:
            driver.reset()
        except CanbusError as exc:
            response.success, response.message = False, str(exc)
            return response
        response.success, response.message = True, "fault cleared, torque ramping in"
        self.get_logger().warning(response.message)
        self._publish_diag()  # the controller ramps in from the measured pose on this
        return response

    def _restart(self, response: Trigger.Response) -> Trigger.Response:
        """~/reset after the e-stop refused the autostart: the operator's start."""
        if self.estop_engaged:
            response.success = False
            response.message = f"e-stop {self.estop_input.describe()}: release it first"
            return response
        self.get_logger().warning("~/reset: starting (autostart was refused by the e-stop)")
        self.autostart_refused = ""
        self._autostart()
        response.success = self.lifecycle_state() == "active"
        response.message = ("started: motor mode on, torque ramping in" if response.success
                            else "start failed (see the log); retrying"
                            if self._retry_timer is not None else "start failed (see the log)")
        return response

    def _on_cycle(self) -> None:
        """The bus cycle: read the replies and publish them at once, run the watchdogs, and
        write what the commands' arrival did not (`WritePacer.cycle_writes`).
        """
        driver = self.driver
        if driver is None:
            return
        now = self._note_cycle()
        before = driver.fault
        readings = driver.read()
        self._publish_states(self._new_replies.take(driver, readings),
                             self.get_clock().now().to_msg())
        if driver.state is not DriverState.ENABLED or self._pacer is None or (
                self._pacer.cycle_writes(now)):
            driver.write()
        self._log_new_fault(before)

    def _note_cycle(self) -> float:
        """A cycle starts now (monotonic s): for the rate and longest-period diagnostics."""
        now = time.monotonic()
        if self._last_cycle == self._last_cycle:
            self._max_period = max(self._max_period, now - self._last_cycle)
        self._last_cycle = now
        self._cycle_times.add(now)
        return now

    def _log_new_fault(self, before: DriverFault | None) -> None:
        driver = self.driver
        if driver is not None:
            for notice in driver.take_notices():
                self.get_logger().warning(notice)
        if driver is not None and driver.fault is not None and before is None:
            self.get_logger().error(f"FAULT {driver.fault.name}: {driver.fault_detail}; all "
                                    "motors at zero torque")
            self._publish_diag()  # at once: the controller re-engages after it (DRIVER_STATUS)

    def _publish_states(self, fresh: Sequence[tuple[str, JointReading]], stamp: Any) -> None:
        """/slave/joint_states: only the joints with a reply since the last message (an old
        reading never goes out with a new stamp: after exit motor mode the motors are silent
        and so is this topic).
        """
        if fresh and self._states_pub is not None:
            msg = JointState()
            msg.header.stamp = stamp
            msg.name = [j for j, _ in fresh]
            msg.position = [r.position for _, r in fresh]
            msg.velocity = [r.velocity for _, r in fresh]
            msg.effort = [r.effort for _, r in fresh]
            self._states_pub.publish(msg)

    def _publish_diag(self) -> None:
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status.extend(self._driver_statuses())
        self._diag_pub.publish(arr)

    def _driver_statuses(self) -> list[DiagnosticStatus]:
        """The driver's diagnostics: bus, e-stop, one per motor (unconfigured: the e-stop)."""
        driver = self.driver
        if driver is None:
            return [self.estop_input.status("can_driver: e-stop")]
        self._check_command_source()
        now = time.monotonic()
        rate = self._cycle_times.window(now, 1.0)[0] / 1.0
        c = driver.counters
        level = OK
        message = driver.state.value
        if driver.state is DriverState.STOPPING:
            level, message = ERROR, (f"STOPPING {driver.fault.name}: controlled stop, motor-side "
                                     f"damping for {driver.stop_elapsed():.1f} s of "
                                     f"{driver.config.stop_time:g} s")
        elif driver.state is DriverState.FAULT:
            level, message = ERROR, f"FAULT {driver.fault.name}: {driver.fault_detail}"
        elif driver.state is DriverState.ENABLED and driver.command_stale:
            level, message = WARN, "no fresh command: zero torque"
        bus = DiagnosticStatus(level=level, name="can_driver: bus", message=message,
                               hardware_id=f"{self.device.bus.interface}:{self.device.bus.channel}")
        bus.values = _kv(
            state=driver.state.value, fault=driver.fault.name if driver.fault else "none",
            bus_load=f"{driver.bus_load(self.device.bus.bitrate):.3f}",
            cycle_rate_hz=f"{rate:.1f}", max_cycle_period_ms=f"{self._max_period * 1e3:.2f}",
            foreign_frames=c.foreign_frames, rejected_commands=c.rejected_commands,
            nonfinite_commands=c.nonfinite_commands, unknown_joints=c.unknown_joints,
            command_timeouts=c.command_timeouts, stale_commands=c.stale_commands,
            send_errors=c.send_errors, exit_retries_exhausted=c.exit_retries_exhausted,
            command_publishers=self.count_publishers(COMMAND_TOPIC),
            stopping=driver.stopping, estop=self.estop_engaged)
        self._max_period = 0.0
        statuses = [bus, self.estop_input.status("can_driver: e-stop")]
        for joint, st in driver.status.items():
            age = st.reply_age(now)
            lvl, msg = OK, "ok"
            if driver.state is DriverState.ENABLED and age > driver.config.reply_timeout:
                lvl, msg = ERROR, "no reply"
            elif st.severity.value >= 2:
                lvl, msg = ERROR, f"error code {st.error_code}"
            elif st.temperature_c is None and not driver.motors[joint].temperature_reported:
                lvl, msg = WARN, "temperature not reported: no thermal protection"
            elif st.range_cut_active:
                lvl, msg = WARN, "at or beyond its hard range: outward torque cut"
            elif st.temperature_lost:
                lvl, msg = WARN, (f"temperature no longer reported (last {st.temperature_c:.0f} "
                                  "°C): torque derated to "
                                  f"{min(st.derate, driver.config.temperature_lost_derate):.0%}")
            elif st.derate < 1.0 or st.severity.value == 1:
                lvl, msg = WARN, f"hot: torque derated to {st.derate:.0%}"
            status = DiagnosticStatus(level=lvl, name=f"can_driver: {joint} motor",
                                      message=msg, hardware_id=f"can id {st.can_id}")
            status.values = _kv(
                temperature_c="n/a" if st.temperature_c is None else f"{st.temperature_c:.1f}"
                + (" (last known)" if st.temperature_lost else ""),
                temperature_lost_replies=st.temperature_lost_replies,
                error_code="n/a" if st.error_code is None else st.error_code,
                reply_age_ms="inf" if math.isinf(age) else f"{age * 1e3:.1f}",
                frames_sent=st.sent, frames_received=st.received, replies_missed=st.missed,
                commands_clamped=st.clamped, range_cuts=st.range_cuts,
                v3_speed_unit_verified="n/a" if st.speed_verified is None else (
                    st.speed_verified),
                derate=f"{st.derate:.2f}",
                exit_owed=st.exit_owed,
                position=f"{st.position:.4f}", effort=f"{st.effort:.3f}")
            statuses.append(status)
        return statuses


def _kv(**values: Any) -> list[KeyValue]:
    return [KeyValue(key=k, value=str(v)) for k, v in values.items()]


def main(args: list[str] | None = None) -> int:
    """`ros2 run exo_ros can_driver`."""
    return run_node(CanDriverNode, args=args,
                    on_exit=lambda node: node.safe_stop())  # type: ignore[attr-defined]


if __name__ == "__main__":
    raise SystemExit(main())
