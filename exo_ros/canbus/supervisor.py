"""The can_driver's policy without ROS: what it refuses, what it accepts, what it reports.

`DriverSupervisor` owns a `MotorDriver` between configure and cleanup and decides everything
the node used to decide in its callbacks: the lifecycle refusals (e-stop engaged, a zero set by
~/zero, a lost homing, a failed bring-up check) and their log lines, command validation (array
lengths, the stamp's age: replay and staleness; names, NaN/inf and the limits are the driver's),
the single-publisher rule on the command topic, the autostart's wait and retries, the e-stop's
controlled stop and the fault latching, ~/reset and ~/zero. It answers with plain values:
`Outcome` for a service, booleans for a transition, `exo_ros.diagnostics.DiagRecord`s for
/diagnostics (keys in `BusKey` and `MotorKey`, defined once in
`exo_ros.canbus.diagnostic_keys`; the e-stop's are `exo_ros.diagnostics.EstopKey`), and logs
through any object with `info/warning/error(str)` (rclpy's logger, or a list in a test).

With `autostart` (default true) `ros2 run exo_ros can_driver` alone brings the node to active,
on its first spins (subscriptions live): it waits up to `estop.startup_wait_s` for the e-stop
state and does not start while the e-stop is engaged (or, with the deadman on, silent). A press
seen at any time during the wait or the retries refuses the autostart for good, even if
released since: release it, then `~/reset` or configure/activate. With
`estop.heartbeat_timeout`, silence of the heartbeat source is a press.

`~/zero` (inactive only) sets every motor's zero at the current pose and records it in the
calibration file beside `exoskeleton_file` (as `exo_can zero --pose 0`); without a lab device
file it is refused (use `exo_can zero`), and after it the node refuses to activate until
restarted (it still runs on the old offsets).

The node (`exo_ros.nodes.can_driver`) is the wiring: parameters → `SupervisorConfig`, topics,
services and transitions → calls here, records → `diagnostic_msgs/DiagnosticStatus`; it keeps
the timers (the supervisor says whether the start-up wait and the retry are wanted:
`waiting`, `retrying`).
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, Protocol

from exo_ros.calibration import calibration_path_for, record_zero
from exo_ros.canbus.bus import BusOpenError, open_bus
from exo_ros.canbus.diagnostic_keys import (
    BUS_RECORD,
    ESTOP_RECORD,
    FAULT_NONE,
    BusKey,
    MotorKey,
    motor_record,
)
from exo_ros.canbus.driver import (
    DriverConfig,
    DriverFault,
    DriverState,
    JointReading,
    MotorDriver,
    NewReplies,
)
from exo_ros.canbus.errors import CanbusError
from exo_ros.canbus.homing import homing_problems, read_shutdown_pose, write_shutdown_pose
from exo_ros.canbus.pacing import WritePacer
from exo_ros.canbus.protocol import MotorProtocol, get_protocol
from exo_ros.canbus.selftest import CONFIGURE_CHECKS, SelftestOptions, Verdict, run_selftest
from exo_ros.control.window import TickTimes
from exo_ros.device import Device, config_path
from exo_ros.diagnostics import DiagRecord, Level, values_of
from exo_ros.patient import Patient
from exo_ros.schema import ConfigError

#: The command topic (named in the command-source fault).
COMMAND_TOPIC = "/slave/joint_commands"
#: Seconds between two checks of the command topic's publishers from the command callback.
SOURCE_CHECK_PERIOD = 0.05


@dataclass(frozen=True, slots=True)
class Outcome:
    """A service's answer: accepted or not, and the line the operator reads."""

    ok: bool
    message: str


# ----- what the supervisor talks to ------------------------------------------------------------

class Log(Protocol):
    """Where log lines go (rclpy's logger has these)."""

    def info(self, message: str) -> Any:
        """An info line."""

    def warning(self, message: str) -> Any:
        """A warning line."""

    def error(self, message: str) -> Any:
        """An error line."""


class EstopView(Protocol):
    """The e-stop input as the supervisor reads it (`exo_ros.nodes.estop_input.EstopInput`)."""

    @property
    def engaged(self) -> bool:
        """Any source pressed, or the heartbeat lost."""

    @property
    def state_known(self) -> bool:
        """A message (with the deadman on: a heartbeat) was heard since the start."""

    @property
    def heartbeat_timeout(self) -> float:
        """The deadman's timeout, s (0 = off)."""

    def describe(self) -> str:
        """The state in one line, for logs."""


class Lifecycle(Protocol):
    """The node's lifecycle, which the autostart drives (a rclpy LifecycleNode has these)."""

    def lifecycle_state(self) -> str:
        """The state's label: unconfigured, inactive, active, ..."""

    def trigger_configure(self) -> Any:
        """Configure (runs `DriverSupervisor.configure` through the node's callback)."""

    def trigger_activate(self) -> Any:
        """Activate (runs `DriverSupervisor.activate` through the node's callback)."""


# ----- configuration ---------------------------------------------------------------------------

def zero_record_target(calibration_file: str, exoskeleton_file: str) -> Path | None:
    """Where ~/zero records the homing: `calibration_file`, else beside `exoskeleton_file`
    (what the next start-up reads); None without a device file or for the shipped one (a
    template: no tool writes beside it).
    """
    if calibration_file:
        return Path(calibration_file)
    if not exoskeleton_file:
        return None
    with contextlib.suppress(ConfigError):
        shipped = {config_path(name).resolve()
                   for name in ("exoskeleton.yaml", "exoskeleton_cia402.yaml")}
        if Path(exoskeleton_file).resolve() in shipped:
            return None
    return calibration_path_for(exoskeleton_file)


@dataclass(frozen=True)
class SupervisorConfig:
    """The driver's parameter values (by `driver_params` name), read once at start-up.

    `driver_config` is built at configure, so an inconsistent pair (stop_support_time not
    below stop_time) is a refused configure, as the node has always reported it.
    """

    joints: tuple[str, ...]
    values: Mapping[str, Any]
    pose_file: Path | None = None  # the last clean stop's pose (homing check), None = off
    zero_target: Path | None = None  # where ~/zero records (None: refused)

    def __post_init__(self) -> None:
        object.__setattr__(self, "values", MappingProxyType(dict(self.values)))

    def __getitem__(self, name: str) -> Any:
        return self.values[name]

    def driver_config(self) -> DriverConfig:
        """The driver's timing and thermal limits (ValueError names an inconsistent pair)."""
        return driver_config(self.values)

    def protocol_options(self, protocol: str) -> dict[str, Any]:
        """Keyword arguments of the protocol's constructor: CiA 402's heartbeat watchdogs."""
        if protocol != "cia402":
            return {}
        from exo_ros.canbus.cia402 import Cia402Timing

        return {"timing": Cia402Timing(
            drive_heartbeat_timeout_ms=round(
                1000 * self.values.get("cia402.heartbeat_timeout", 0.15)),
            host_timeout_ms=round(1000 * self.values.get("cia402.host_timeout", 0.15)))}

    @property
    def period(self) -> float:
        """The bus cycle's period, s."""
        return 1.0 / self.values["rate_hz"]

    def gains(self) -> dict[str, tuple[float, float]]:
        """Motor-side (kp, kd) by joint, used with a commanded position."""
        return {j: (self.values[f"gains.{j}.kp"], self.values[f"gains.{j}.kd"])
                for j in self.joints}

    def stop_damping(self) -> dict[str, float]:
        """The e-stop stop's motor-side damping by joint, N·m·s/rad."""
        return {j: self.values[f"stop_damping.{j}"] for j in self.joints}

    def selftest_options(self) -> SelftestOptions:
        """The bring-up checks at configure: a reply slower than half the reply_timeout would
        trip the driver's watchdog in use, so that is the latency limit.
        """
        v = self.values
        return SelftestOptions(
            reply_timeout_s=v["startup_timeout"], latency_samples=5,
            max_latency_ms=0.5e3 * v["reply_timeout"],
            temperature_min_c=v["temperature_startup_min_c"],
            temperature_max_c=v["temperature_startup_max_c"])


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


def command_age(stamp_ns: int, now_ns: int) -> float:
    """A command's age in s from its stamp: a hand-made message (stamp 0) is infinitely old, a
    replayed bag's stamps are old, and a stamp in the future counts by its distance.
    """
    return math.inf if stamp_ns == 0 else abs(now_ns - stamp_ns) * 1e-9


# ----- the supervisor --------------------------------------------------------------------------

@dataclass
class _CycleStats:
    times: TickTimes = field(default_factory=TickTimes)
    last: float = math.nan
    max_period: float = 0.0


class DriverSupervisor:
    """The driver's policy between the node and `MotorDriver` (see the module docstring)."""

    def __init__(self, config: SupervisorConfig, device: Device, patient: Patient | None,
                 estop: EstopView, log: Log, *,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.config = config
        self.device = device
        self.patient = patient
        self.estop = estop
        self.log = log
        self.clock = clock
        self.driver: MotorDriver | None = None
        self.pacer: WritePacer | None = None  # send-on-arrival budget (while configured)
        self.new_replies = NewReplies()
        self.zeroed_at: Path | None = None  # ~/zero recorded a zero here: restart to use it
        self.autostart_refused = ""  # why the e-stop stopped the autostart ("" = it did not)
        self.waiting = bool(config["autostart"])  # the start-up wait is on
        self.retrying = False  # the autostart's retry is on
        self.startup_deadline = clock() + config["estop.startup_wait_s"]
        self._source_checked = -math.inf
        self._cycles = _CycleStats()

    # ----- autostart ---------------------------------------------------------------------

    def startup_step(self, lifecycle: Lifecycle) -> None:
        """Polled on the first spins: start once the e-stop state is known or the wait ends."""
        estop = self.estop
        if not self.waiting or (not estop.state_known and self.clock() < self.startup_deadline):
            return
        self.waiting = False
        wait = self.config["estop.startup_wait_s"]
        if not estop.state_known:
            if estop.heartbeat_timeout > 0.0:
                self.refuse_autostart(f"no e-stop heartbeat within {wait:g} s (deadman on: "
                                      "silence is a press; is exo_estop --heartbeat running?)")
                return
            self.log.warning(f"no /estop message within {wait:g} s: starting without an "
                             "e-stop state (no e-stop publisher yet?)")
        self.autostart(lifecycle)

    def refuse_autostart(self, why: str) -> None:
        """The e-stop stops the autostart for good: only an operator starts it again."""
        self.waiting = self.retrying = False
        self.autostart_refused = why
        self.log.error(f"autostart refused: {why}; motors left out of motor mode. Release the "
                       "e-stop, then call ~/reset (std_srvs/Trigger) or configure/activate the "
                       "lifecycle node")

    def autostart(self, lifecycle: Lifecycle) -> None:
        """Configure and activate; with autostart_retry_s, keep trying (`retrying`) until the
        motors answer, unless the e-stop is engaged: that refusal is final. A refused autostart
        (a press seen during the wait or the retries) never runs again by itself.
        """
        if self.autostart_refused:
            return
        if self.estop.engaged:
            self.refuse_autostart(f"e-stop {self.estop.describe()}")
            return
        if lifecycle.lifecycle_state() == "unconfigured":
            lifecycle.trigger_configure()
        if lifecycle.lifecycle_state() == "inactive" and not self.estop.engaged:
            lifecycle.trigger_activate()
        if self.estop.engaged and lifecycle.lifecycle_state() != "active":
            self.refuse_autostart(f"e-stop {self.estop.describe()}")
            return
        retry = self.config["autostart_retry_s"]
        if lifecycle.lifecycle_state() == "active" or retry <= 0.0:
            self.retrying = False
            return
        if not self.retrying:
            self.log.warning(f"autostart: retrying every {retry:g} s")
            self.retrying = True

    # ----- lifecycle ---------------------------------------------------------------------

    def _gravity_support(self) -> Callable[[Mapping[str, float]], dict[str, float]] | None:
        """The e-stop's gravity support: the patient model's holding torque by joint (None
        without a patient file: the stop is pure damping, and the log says so).
        """
        if self.patient is None:
            self.log.warning("no patient file: the e-stop's controlled stop is pure damping (no "
                             "gravity support)")
            return None
        return self.patient.joint_space_leg().gravity_by_joint

    def configure(self) -> bool:
        """Open the bus and check every motor answers (True → inactive).

        Refused while the e-stop is engaged: the check enters motor mode.
        """
        if self.estop.engaged:
            self.log.error(f"configure refused: e-stop {self.estop.describe()}")
            return False
        cfg, device = self.config, self.device
        bus_cfg = device.bus
        try:
            config = cfg.driver_config()
            limits = ({j: lim.max_effort for j, lim in self.patient.limits.items()}
                      if self.patient else None)
            positions = ({j: (lim.min_position, lim.max_position)
                          for j, lim in self.patient.limits.items()} if self.patient else None)
            stop_damping = cfg.stop_damping()
            protocol = get_protocol(device.protocol,
                                    {m.can_id: m.spec for m in device.motors.values()},
                                    **cfg.protocol_options(device.protocol))
            bus = open_bus(bus_cfg.interface, bus_cfg.channel, bus_cfg.bitrate,
                           can_filters=protocol.can_filters())
        except (BusOpenError, ValueError, CanbusError) as exc:
            self.log.error(f"configure failed: {exc}")
            return False
        driver = MotorDriver(bus, device.motors, protocol=protocol, config=config,
                             effort_limits=limits, gains=cfg.gains(), position_limits=positions,
                             stop_damping=stop_damping, gravity=self._gravity_support())
        self.driver = driver
        for joint, kd in driver.stop_damping.items():
            if kd < stop_damping[joint]:
                self.log.warning(
                    f"stop_damping.{joint}: {stop_damping[joint]:g} N·m·s/rad is more than the "
                    f"motor's kd field can carry: the e-stop damps with {kd:g}")
        for joint, m in device.motors.items():
            if not m.temperature_reported:
                self.log.warning(
                    f"{joint} (id {m.can_id}): motors.{joint}.temperature: none: this motor's "
                    "temperature is not read, NO over-temperature protection or derating")
        try:
            driver.check_motors()
            self.check_homing()
            if driver.drive_info:
                # CiA 402: configured over SDO, every value written read back, the state read.
                self.log.info("CiA 402 drives configured: " + ", ".join(
                    f"node {n} (vendor 0x{i['vendor_id']:08X}, product 0x{i['product_code']:08X},"
                    f" max torque {i['max_torque_permille']} ‰ of "
                    f"{i['rated_torque_mnm'] / 1000:g} N·m)" for n, i in driver.drive_info.items()))
            else:
                self.bring_up_checks(protocol)
        except CanbusError as exc:
            self.log.error(f"configure failed: {exc}")
            driver.close()
            self.driver = None
            return False
        self.pacer = WritePacer(cfg.period)
        self.log.info(
            f"configured: {bus_cfg.interface}:{bus_cfg.channel}, motors "
            + ", ".join(f"{j}=id {m.can_id} ({m.spec.model}, {m.spec.firmware} firmware)"
                        for j, m in device.motors.items()))
        return True

    def activate(self) -> bool:
        """Enter motor mode and ramp in (True → active); refused while the e-stop is engaged
        and after a ~/zero (this process still has the old offsets).
        """
        if self.estop.engaged:
            self.log.error(f"activate refused: e-stop {self.estop.describe()}")
            return False
        driver = self.driver
        assert driver is not None
        if self.zeroed_at is not None:
            self.log.error(
                f"activate refused: a zero was set by ~/zero and recorded in {self.zeroed_at}; "
                "this process still uses the old zero offsets: restart the node")
            return False
        try:
            driver.enable()
            self.check_homing()  # at every activate: a motor may have lost a turn meanwhile
        except CanbusError as exc:
            self.log.error(f"activate failed: {exc}")
            driver.disable()
            return False
        self.autostart_refused = ""
        self.log.info("active: motor mode on, torque ramping in")
        return True

    def deactivate(self) -> None:
        """Zero torque, exit motor mode (the pose of a clean stop recorded first)."""
        if self.driver is not None:
            self.record_shutdown_pose()
            self.driver.disable()

    def teardown(self) -> None:
        """Zero torque, exit motor mode, close the bus (cleanup, shutdown, error)."""
        if self.driver is not None:
            self.record_shutdown_pose()
            self.driver.close()
            self.driver = None
        self.pacer = None
        self.new_replies = NewReplies()

    def safe_stop(self) -> None:
        """Every exit path (a stop signal, an exception anywhere): finish the e-stop's
        controlled stop if one is under way (category 1: up to stop_time), record the pose of
        a clean stop for the next start-up's homing check, then zero torque and exit motor
        mode on every motor, whatever the steps before raised.
        """
        driver = self.driver
        if driver is None:
            return
        try:
            if driver.stopping:
                left = max(driver.config.stop_time - driver.stop_elapsed(), 0.0)
                self.log.warning(
                    f"stop requested during the e-stop's controlled stop: finishing it (up to "
                    f"{left:.1f} s more) before zero torque and motor mode off")
                driver.finish_stop(self.config.period)
            self.record_shutdown_pose()
        finally:
            driver.close()

    def check_homing(self) -> None:
        """Refuse a joint that reads whole motor revolutions away from the last clean
        shutdown's pose: a lost zero inside the frame's range (exo_ros.canbus.homing).
        """
        pose_file = self.config.pose_file
        if pose_file is None or self.driver is None:
            return
        stored = read_shutdown_pose(pose_file)
        if stored is None:
            return
        measured = {j: st.position for j, st in self.driver.status.items()}
        gears = {j: m.spec.gear_ratio * m.joint_gear for j, m in self.device.motors.items()}
        problems = homing_problems(stored, measured, gears)
        if problems:
            p = problems[0]
            raise CanbusError(f"{p.message} ({pose_file}); "
                              f"{p.recovery(self.device.motors[p.joint].can_id)}")

    def bring_up_checks(self, protocol: MotorProtocol) -> None:
        """The bring-up self-test's checks that need no operator and no torque (exo_ros.canbus.
        selftest.CONFIGURE_CHECKS): the same code as `exo_can selftest`. Raises CanbusError
        naming every failed check and what to do.
        """
        assert self.driver is not None
        results = run_selftest(self.driver.bus, self.device.motors, protocol,
                               self.config.selftest_options(), checks=CONFIGURE_CHECKS)
        failed = [r for r in results if r.verdict is Verdict.FAIL]
        if failed:
            raise CanbusError("bring-up check failed: " + "; ".join(
                f"{r.joint} (id {r.motor_id}) {r.check}: {r.measured}"
                + (f" -> {r.action}" if r.action else "") for r in failed))
        latency = [r for r in results if r.check == "reply latency" and r.value is not None]
        self.log.info(
            "bring-up checks passed (" + ", ".join(CONFIGURE_CHECKS) + "); reply latency "
            + ", ".join(f"{r.joint} {r.value:.1f} ms" for r in latency))

    def record_shutdown_pose(self) -> None:
        """At a clean stop (no fault, every motor answering) write the pose for the next
        start-up's homing check; a failure to write is logged, never raised (we are stopping).
        """
        driver, pose_file = self.driver, self.config.pose_file
        if pose_file is None or driver is None or driver.fault is not None:
            return
        readings = driver.readings()
        if not readings or not all(r.fresh and math.isfinite(r.position)
                                   for r in readings.values()):
            return
        try:
            write_shutdown_pose(pose_file, {j: r.position for j, r in readings.items()})
        except (OSError, ValueError) as exc:
            self.log.warning(f"shutdown pose not recorded in {pose_file}: {exc}")

    # ----- commands ----------------------------------------------------------------------

    def source_check_due(self) -> bool:
        """From the command callback: time to look at the command topic's publishers again
        (every `SOURCE_CHECK_PERIOD`; the check itself asks the ROS graph).
        """
        now = self.clock()
        if now - self._source_checked < SOURCE_CHECK_PERIOD:
            return False
        self._source_checked = now
        return True

    @property
    def source_check_wanted(self) -> bool:
        """The single-publisher rule applies: torque is on (ENABLED)."""
        return self.driver is not None and self.driver.state is DriverState.ENABLED

    def refuse_command_sources(self, publishers: Sequence[str]) -> bool:
        """One publisher only on the command topic: a second node or a `ros2 bag play` is a
        fault (zero torque, latched), naming every publisher's node. True if it faulted.
        """
        driver = self.driver
        if driver is None or driver.state is not DriverState.ENABLED or len(publishers) <= 1:
            return False
        detail = f"{len(publishers)} publishers on {COMMAND_TOPIC}: " + ", ".join(publishers)
        driver.refuse_commands(DriverFault.COMMAND_SOURCE, detail)
        self.log.error(f"FAULT COMMAND_SOURCE: {detail}; all motors at zero torque")
        return True

    def command(self, names: Sequence[str], effort: Sequence[float],
                position: Sequence[float], velocity: Sequence[float], age: float) -> bool:
        """A command message, joint by joint; True if the driver accepted any of it.

        Refused whole (`rejected_commands`) when the arrays do not match the names: effort
        one per name, position and velocity one per name or none. `age` (`command_age`) is
        the driver's to judge (stale, replayed); so are unknown names and non-finite values.
        """
        driver = self.driver
        if driver is None:
            return False
        n = len(names)
        if len(effort) != n or len(position) not in (0, n) or len(velocity) not in (0, n):
            driver.counters.rejected_commands += 1
            return False
        accepted = False
        for i, joint in enumerate(names):
            accepted |= driver.set_command(
                joint, effort[i], position[i] if position else None,
                velocity[i] if velocity else None, age=age)
        return accepted

    # ----- e-stop, reset, zero -----------------------------------------------------------

    def on_estop(self, engaged: bool) -> None:
        """A press (any source's press edge, or the deadman): the driver's controlled stop
        (category 1, latched as ESTOP; at once on a latched fault); a press seen while the
        autostart waits or retries refuses it for good.
        """
        if not engaged:
            return
        if self.waiting or self.retrying:
            # A later release must not let the start-up wait or the retries start it.
            when = "while retrying" if self.retrying else "during the start-up wait"
            self.refuse_autostart(f"e-stop {self.estop.describe()} {when}")
        self.log.error(f"E-STOP ({self.estop.describe()}): controlled stop, then zero torque "
                       "and motor mode off (latched until re-activation)")
        if self.driver is not None and self.driver.state in (DriverState.ENABLED,
                                                             DriverState.FAULT):
            self.driver.estop()

    def reset(self, lifecycle: Lifecycle) -> Outcome:
        """~/reset: the start the e-stop refused, else clear a latched fault (not an ESTOP:
        that one needs deactivate/activate, and nothing while the e-stop is engaged).
        """
        driver = self.driver
        if self.autostart_refused and lifecycle.lifecycle_state() != "active":
            return self._restart(lifecycle)
        if driver is None or driver.state is not DriverState.FAULT:
            return Outcome(False, "nothing to reset")
        if self.estop.engaged or (driver.fault is not None and driver.fault.name == "ESTOP"):
            return Outcome(False, f"e-stop ({self.estop.describe()}): release it (every source: "
                                  "exo_estop --release [--source NAME | --all]) and re-activate "
                                  "the node")
        try:
            driver.reset()
        except CanbusError as exc:
            return Outcome(False, str(exc))
        outcome = Outcome(True, "fault cleared, torque ramping in")
        self.log.warning(outcome.message)
        return outcome

    def _restart(self, lifecycle: Lifecycle) -> Outcome:
        """~/reset after the e-stop refused the autostart: the operator's start."""
        if self.estop.engaged:
            return Outcome(False, f"e-stop {self.estop.describe()}: release it first")
        self.log.warning("~/reset: starting (autostart was refused by the e-stop)")
        self.autostart_refused = ""
        self.autostart(lifecycle)
        ok = lifecycle.lifecycle_state() == "active"
        return Outcome(ok, "started: motor mode on, torque ramping in" if ok
                       else "start failed (see the log); retrying" if self.retrying
                       else "start failed (see the log)")

    def zero(self, lifecycle_state: str) -> Outcome:
        """~/zero: every motor's zero at the current pose (joint 0), recorded as `exo_can zero
        --pose 0` does (exo_ros.calibration.record_zero); only when inactive, refused without
        a lab device file. Afterwards `activate` refuses until a restart.
        """
        driver = self.driver
        if lifecycle_state != "inactive" or driver is None:
            return Outcome(False, f"zero is only allowed when inactive (now {lifecycle_state})")
        target = self.config.zero_target
        if target is None:
            outcome = Outcome(False, (
                "zero refused: no lab exoskeleton_file (the shipped device file is a template), "
                "so the zero would not be recorded and the next start-up would not use it; run "
                "exo_can zero --exoskeleton LAB_FILE --id ID, or start this node with "
                "exoskeleton_file:=LAB_FILE"))
            self.log.error(outcome.message)
            return outcome
        try:
            joints = driver.zero()
            lines = [line for joint in joints for line in record_zero(
                self.device, joint, target, pose_file=self.config.pose_file)]
        except (CanbusError, ConfigError, OSError) as exc:
            outcome = Outcome(False, f"zero failed: {exc}")
            self.log.error(outcome.message)
            return outcome
        self.zeroed_at = target
        outcome = Outcome(True, "zero set on " + ", ".join(joints) + " (motors silent ~1 s); "
                          + "; ".join(lines) + "; restart the node to use it")
        self.log.warning(outcome.message)
        return outcome

    # ----- the cycle ---------------------------------------------------------------------

    def note_cycle(self) -> float:
        """A cycle starts now (monotonic s): for the rate and longest-period diagnostics."""
        now = self.clock()
        stats = self._cycles
        if stats.last == stats.last:
            stats.max_period = max(stats.max_period, now - stats.last)
        stats.last = now
        stats.times.add(now)
        return now

    def read(self) -> list[tuple[str, JointReading]]:
        """The replies since the last cycle, only the joints with a new one (an old reading
        never goes out with a new stamp).
        """
        assert self.driver is not None
        return self.new_replies.take(self.driver, self.driver.read())

    def write_on_arrival(self) -> None:
        """An accepted command goes to the bus at once while enabled and the frame budget
        allows (`WritePacer`); else the next cycle writes it.
        """
        driver, pacer = self.driver, self.pacer
        if driver is not None and pacer is not None and (
                driver.state is DriverState.ENABLED and pacer.on_arrival(self.clock())):
            driver.write()

    def write_cycle(self, now: float) -> None:
        """The cycle's write: what the arrivals did not write (`WritePacer.cycle_writes`), and
        always outside ENABLED (zero torque, the e-stop's stop, exit frames owed).
        """
        driver = self.driver
        if driver is None:
            return
        if driver.state is not DriverState.ENABLED or self.pacer is None or (
                self.pacer.cycle_writes(now)):
            driver.write()

    def log_new_fault(self, before: DriverFault | None) -> bool:
        """Log the driver's notices, and a fault latched since `before`; True on a new fault
        (the node publishes the diagnostics at once: the controller re-engages after it).
        """
        driver = self.driver
        if driver is None:
            return False
        for notice in driver.take_notices():
            self.log.warning(notice)
        if driver.fault is not None and before is None:
            self.log.error(f"FAULT {driver.fault.name}: {driver.fault_detail}; all motors at "
                           "zero torque")
            return True
        return False

    # ----- diagnostics -------------------------------------------------------------------

    def records(self, command_publishers: int, estop: DiagRecord) -> list[DiagRecord]:
        """The driver's records: bus, e-stop, one per motor (unconfigured: the e-stop). Resets
        the longest cycle period (it is the longest since the last records).
        """
        driver = self.driver
        if driver is None:
            return [estop]
        now = self.clock()
        stats = self._cycles
        rate = stats.times.window(now, 1.0)[0] / 1.0
        c = driver.counters
        level, message = Level.OK, driver.state.value
        if driver.state is DriverState.STOPPING:
            assert driver.fault is not None
            level, message = Level.ERROR, (
                f"STOPPING {driver.fault.name}: controlled stop, motor-side damping for "
                f"{driver.stop_elapsed():.1f} s of {driver.config.stop_time:g} s")
        elif driver.state is DriverState.FAULT:
            assert driver.fault is not None
            level, message = Level.ERROR, f"FAULT {driver.fault.name}: {driver.fault_detail}"
        elif driver.state is DriverState.ENABLED and driver.command_stale:
            level, message = Level.WARN, "no fresh command: zero torque"
        bus_cfg = self.device.bus
        bus = DiagRecord(level, BUS_RECORD, message,
                         f"{bus_cfg.interface}:{bus_cfg.channel}", values_of({
            BusKey.STATE: driver.state.value,
            BusKey.FAULT: driver.fault.name if driver.fault else FAULT_NONE,
            BusKey.BUS_LOAD: f"{driver.bus_load(bus_cfg.bitrate):.3f}",
            BusKey.CYCLE_RATE_HZ: f"{rate:.1f}",
            BusKey.MAX_CYCLE_PERIOD_MS: f"{stats.max_period * 1e3:.2f}",
            BusKey.FOREIGN_FRAMES: c.foreign_frames,
            BusKey.REJECTED_COMMANDS: c.rejected_commands,
            BusKey.NONFINITE_COMMANDS: c.nonfinite_commands,
            BusKey.UNKNOWN_JOINTS: c.unknown_joints,
            BusKey.COMMAND_TIMEOUTS: c.command_timeouts,
            BusKey.STALE_COMMANDS: c.stale_commands,
            BusKey.SEND_ERRORS: c.send_errors,
            BusKey.EXIT_RETRIES_EXHAUSTED: c.exit_retries_exhausted,
            BusKey.COMMAND_PUBLISHERS: command_publishers,
            BusKey.STOPPING: driver.stopping,
            BusKey.ESTOP: self.estop.engaged}))
        stats.max_period = 0.0
        return [bus, estop] + [self._motor_record(driver, joint, now)
                               for joint in driver.status]

    def _motor_record(self, driver: MotorDriver, joint: str, now: float) -> DiagRecord:
        st = driver.status[joint]
        age = st.reply_age(now)
        level, message = Level.OK, "ok"
        if driver.state is DriverState.ENABLED and age > driver.config.reply_timeout:
            level, message = Level.ERROR, "no reply"
        elif st.severity.value >= 2:
            level, message = Level.ERROR, f"error code {st.error_code}"
        elif st.temperature_c is None and not driver.motors[joint].temperature_reported:
            level, message = Level.WARN, "temperature not reported: no thermal protection"
        elif st.range_cut_active:
            level, message = Level.WARN, "at or beyond its hard range: outward torque cut"
        elif st.temperature_lost:
            level, message = Level.WARN, (
                f"temperature no longer reported (last {st.temperature_c:.0f} °C): torque "
                f"derated to {min(st.derate, driver.config.temperature_lost_derate):.0%}")
        elif st.derate < 1.0 or st.severity.value == 1:
            level, message = Level.WARN, f"hot: torque derated to {st.derate:.0%}"
        return DiagRecord(level, motor_record(joint), message, f"can id {st.can_id}",
                          values_of({
            MotorKey.TEMPERATURE_C: "n/a" if st.temperature_c is None else
            f"{st.temperature_c:.1f}" + (" (last known)" if st.temperature_lost else ""),
            MotorKey.TEMPERATURE_LOST_REPLIES: st.temperature_lost_replies,
            MotorKey.ERROR_CODE: "n/a" if st.error_code is None else st.error_code,
            MotorKey.REPLY_AGE_MS: "inf" if math.isinf(age) else f"{age * 1e3:.1f}",
            MotorKey.FRAMES_SENT: st.sent, MotorKey.FRAMES_RECEIVED: st.received,
            MotorKey.REPLIES_MISSED: st.missed, MotorKey.COMMANDS_CLAMPED: st.clamped,
            MotorKey.RANGE_CUTS: st.range_cuts,
            MotorKey.V3_SPEED_UNIT_VERIFIED: "n/a" if st.speed_verified is None
            else st.speed_verified,
            MotorKey.DERATE: f"{st.derate:.2f}", MotorKey.EXIT_OWED: st.exit_owed,
            MotorKey.POSITION: f"{st.position:.4f}", MotorKey.EFFORT: f"{st.effort:.3f}"}))


__all__ = [
    "BUS_RECORD",
    "COMMAND_TOPIC",
    "ESTOP_RECORD",
    "SOURCE_CHECK_PERIOD",
    "BusKey",
    "DiagRecord",
    "DriverSupervisor",
    "EstopView",
    "Level",
    "Lifecycle",
    "Log",
    "MotorKey",
    "Outcome",
    "SupervisorConfig",
    "command_age",
    "driver_config",
    "motor_record",
    "zero_record_target",
]
