"""`DriverSupervisor`: the can_driver's refusals, command checks, autostart, e-stop, reset, zero
and diagnostic records, without ROS (no rclpy init, no process, no spin).

Stand-ins: `Estop` (the e-stop input's state), `Lines` (the log), `Lifecycle` (the node's
transitions, which call the supervisor as the node's callbacks do), `RecordingDriver` (only the
calls matter); where frames matter, the lock-step rig (`can_fixtures.LockstepDriver`) or the
emulated motors on a virtual bus.
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import math
import re
import time
import types

import can
import pytest
from can_fixtures import EmulatedMotors, FakeClock, LockstepDriver, knee_ankle_maps
from paths import PATIENTS, ROOT

from exo_ros.calibration import load_device_file
from exo_ros.canbus.driver import (
    DriverConfig,
    DriverCounters,
    DriverFault,
    DriverState,
    MotorDriver,
)
from exo_ros.canbus.errors import CanbusError
from exo_ros.canbus.homing import write_shutdown_pose
from exo_ros.canbus.joint_map import JointMotorMap
from exo_ros.canbus.pacing import WritePacer
from exo_ros.canbus.specs import motor_spec
from exo_ros.canbus.supervisor import (
    COMMAND_TOPIC,
    SOURCE_CHECK_PERIOD,
    BusKey,
    DriverSupervisor,
    MotorKey,
    Outcome,
    SupervisorConfig,
    command_age,
    zero_record_target,
)
from exo_ros.device import config_path, validate_device
from exo_ros.diagnostics import DiagRecord, Level
from exo_ros.patient import load_patient_file

KNEE, ANKLE = 1, 2
SET_ZERO = bytes.fromhex("FFFFFFFFFFFFFFFE")
PATIENT = load_patient_file(PATIENTS / "subject2_65kg_170cm.yaml")
JOINTS = ("knee", "ankle")
_channels = itertools.count()


def defaults(**overrides) -> dict:
    """can_driver's declared defaults (its parameter table), with `overrides`."""
    from exo_ros.nodes.can_driver import driver_params

    values = {s.name: s.default for s in driver_params(JOINTS)}
    unknown = set(overrides) - set(values)
    assert not unknown, unknown
    return {**values, **overrides}


class Estop:
    """The e-stop input as the supervisor reads it."""

    def __init__(self, engaged=False, state_known=True, heartbeat_timeout=0.0):
        self.engaged, self.state_known = engaged, state_known
        self.heartbeat_timeout = heartbeat_timeout

    def describe(self) -> str:
        return "pressed by test" if self.engaged else "released"


class Lines:
    """The log: (level, line) in order."""

    def __init__(self):
        self.lines: list[tuple[str, str]] = []

    def info(self, message):
        self.lines.append(("info", message))

    def warning(self, message):
        self.lines.append(("warning", message))

    def error(self, message):
        self.lines.append(("error", message))

    def having(self, text: str) -> list[tuple[str, str]]:
        return [line for line in self.lines if text in line[1]]


class Lifecycle:
    """The node's lifecycle: a transition calls the supervisor as the node's callback does."""

    def __init__(self, state="unconfigured", configure=None, activate=None):
        self.state = state
        self.calls: list[str] = []
        self._configure, self._activate = configure, activate

    def lifecycle_state(self) -> str:
        return self.state

    def trigger_configure(self):
        self.calls.append("configure")
        if self._configure is None or self._configure():
            self.state = "inactive"

    def trigger_activate(self):
        self.calls.append("activate")
        if self._activate is None or self._activate():
            self.state = "active"


class RecordingDriver:
    """Stands in for MotorDriver where only the calls matter."""

    def __init__(self, state=DriverState.CONNECTED, fault=None, fail=None):
        self.state, self.fault, self.fault_detail = state, fault, ""
        self.counters = DriverCounters()
        self.calls: list[tuple] = []
        self._fail = fail or set()

    def _call(self, *call):
        self.calls.append(call)
        if call[0] in self._fail:
            raise CanbusError(f"{call[0]} failed by test")

    def enable(self):
        self._call("enable")

    def disable(self):
        self._call("disable")

    def reset(self):
        self._call("reset")

    def estop(self):
        self._call("estop")

    def zero(self):
        self._call("zero")
        return ["knee", "ankle"]

    def set_command(self, joint, effort, position=None, velocity=None, *, age=None):
        self.calls.append(("set_command", joint, effort, position, velocity, age))
        return True


def wait_until(condition, timeout: float = 5.0) -> None:
    """The emulated motors answer on a thread of their own."""
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.001)


def device_on(channel: str = "unused"):
    """The shipped device on a python-can virtual channel."""
    device = load_device_file(ROOT / "config" / "exoskeleton.yaml")
    return validate_device({**device.to_parameters(), "bus.interface": "virtual",
                            "bus.channel": channel}, "test")


def supervisor(driver=None, *, estop=None, values=None, device=None, patient=PATIENT,
               clock=None, **config):
    """A supervisor with `driver` in place of a configured one (None: unconfigured); the
    defaults but autostart (`defaults()` for the start-up wait).
    """
    log = Lines()
    sup = DriverSupervisor(SupervisorConfig(JOINTS, values or defaults(autostart=False),
                                            **config),
                           device or device_on(), patient, estop or Estop(), log,
                           clock=clock or FakeClock())
    sup.driver = driver
    return sup, log


# ----- lifecycle refusals ---------------------------------------------------------------------

def test_configure_is_refused_while_the_estop_is_engaged():
    sup, log = supervisor(estop=Estop(engaged=True))
    assert sup.configure() is False and sup.driver is None
    assert log.lines == [("error", "configure refused: e-stop pressed by test")]


def test_configure_fails_on_an_inconsistent_pair_before_opening_the_bus():
    sup, log = supervisor(values=defaults(stop_time=1.0, stop_support_time=2.0))
    assert sup.configure() is False and sup.driver is None
    [(level, line)] = log.lines
    assert level == "error" and line.startswith("configure failed: ") and (
        "stop_support_time" in line)


def test_configure_fails_when_the_bus_does_not_open():
    device = validate_device({**device_on().to_parameters(), "bus.interface": "no_such_bus"},
                             "test")
    sup, log = supervisor(device=device)
    assert sup.configure() is False and sup.driver is None
    assert log.lines[0][0] == "error" and log.lines[0][1].startswith("configure failed: ")


@pytest.fixture
def motors():
    channel = f"supervisor-{next(_channels)}"
    device = device_on(channel)
    emulated = EmulatedMotors(channel, {m.can_id: m.spec for m in device.motors.values()})
    emulated.positions.update({KNEE: 0.5, ANKLE: -0.1})
    yield device, emulated
    emulated.close()


def test_configure_checks_the_motors_and_activate_enables_them(motors):
    device, emulated = motors
    sup, log = supervisor(device=device, clock=time.monotonic)
    try:
        assert sup.configure() is True
        assert sup.driver is not None and sup.pacer is not None
        assert log.having("bring-up checks passed")
        # the configured line names every motor, its id, model and firmware
        assert log.having("configured: ") == [(
            "info", f"configured: virtual:{device.bus.channel}, motors knee=id 1 (AK70-10, "
                    "legacy firmware), ankle=id 2 (AK60-6, legacy firmware)")]
        assert sup.activate() is True
        assert sup.driver.state is DriverState.ENABLED
        assert log.lines[-1] == ("info", "active: motor mode on, torque ramping in")
        wait_until(lambda: all(e.motor_mode for e in emulated.emulators.values()))
        sup.deactivate()
        assert sup.driver.state is DriverState.CONNECTED
        wait_until(lambda: not any(e.motor_mode for e in emulated.emulators.values()))
    finally:
        sup.teardown()
    assert sup.driver is None and sup.pacer is None


def test_configure_refuses_a_motor_a_whole_revolution_from_the_last_clean_stop(motors, tmp_path):
    device, _emulated = motors
    pose = tmp_path / "pose.yaml"
    rev = 2 * math.pi / device.motors["knee"].spec.gear_ratio
    write_shutdown_pose(pose, {"knee": 0.5 - rev, "ankle": -0.1})
    sup, log = supervisor(device=device, pose_file=pose, clock=time.monotonic)
    assert sup.configure() is False and sup.driver is None
    assert log.lines[-1][0] == "error" and str(pose) in log.lines[-1][1]


def test_activate_is_refused_while_the_estop_is_engaged():
    driver = RecordingDriver()
    sup, log = supervisor(driver, estop=Estop(engaged=True))
    assert sup.activate() is False
    assert driver.calls == []  # motor mode never entered
    assert log.lines == [("error", "activate refused: e-stop pressed by test")]


def test_activate_is_refused_after_a_zero_until_restarted(tmp_path):
    driver = RecordingDriver()
    sup, log = supervisor(driver)
    sup.zeroed_at = tmp_path / "lab.calibration.yaml"
    assert sup.activate() is False and driver.calls == []
    assert "restart the node" in log.lines[-1][1] and str(sup.zeroed_at) in log.lines[-1][1]


def test_a_failed_enable_exits_motor_mode_again():
    driver = RecordingDriver(fail={"enable"})
    sup, log = supervisor(driver)
    assert sup.activate() is False
    assert driver.calls == [("enable",), ("disable",)]
    assert log.lines == [("error", "activate failed: enable failed by test")]


def test_activate_clears_a_refused_autostart():
    sup, _log = supervisor(RecordingDriver())
    sup.autostart_refused = "e-stop pressed by test"
    assert sup.activate() is True and sup.autostart_refused == ""


# ----- commands -------------------------------------------------------------------------------

@pytest.mark.parametrize("fields", [
    dict(effort=[1.0]),  # 2 names, 1 effort
    dict(effort=[1.0, 2.0, 3.0]),
    dict(effort=[1.0, 2.0], position=[0.5]),
    dict(effort=[1.0, 2.0], velocity=[0.1, 0.2, 0.3]),
])
def test_a_command_with_mismatched_array_lengths_is_rejected_whole(fields):
    driver = RecordingDriver(DriverState.ENABLED)
    sup, _log = supervisor(driver)
    fields = {"position": [], "velocity": [], **fields}
    assert sup.command(JOINTS, age=0.0, **fields) is False
    assert driver.calls == [] and driver.counters.rejected_commands == 1
    # the same message with matching lengths is passed on joint by joint, with its age
    assert sup.command(JOINTS, [1.0, 2.0], [0.5, 0.6], [], age=0.01) is True
    assert driver.calls == [("set_command", "knee", 1.0, 0.5, None, 0.01),
                            ("set_command", "ankle", 2.0, 0.6, None, 0.01)]
    assert driver.counters.rejected_commands == 1


def test_no_command_is_taken_while_unconfigured():
    sup, _log = supervisor(None)
    assert sup.command(JOINTS, [1.0, 2.0], [], [], age=0.0) is False


def test_command_age_from_the_stamp():
    assert command_age(0, 5_000_000_000) == math.inf  # a hand-made message: no stamp
    assert command_age(4_990_000_000, 5_000_000_000) == pytest.approx(0.01)
    assert command_age(5_020_000_000, 5_000_000_000) == pytest.approx(0.02)  # in the future


@pytest.fixture
def rig():
    r = LockstepDriver(sniff=True)
    yield r
    r.close()


def test_stale_nonfinite_and_unknown_commands_reach_no_motor(rig):
    """The driver's own checks behind the supervisor's: a replayed stamp (older than
    command_timeout), no stamp, NaN/inf and an unknown name are counted and not taken."""
    sup, _log = supervisor(rig.driver)
    rig.enable()
    c = rig.driver.counters
    assert not sup.command(JOINTS, [1.0, 1.0], [], [], age=0.051)
    assert not sup.command(JOINTS, [1.0, 1.0], [], [], age=command_age(0, 1))
    assert c.stale_commands == 4
    assert not sup.command(JOINTS, [math.nan, math.inf], [], [], age=0.0)
    assert c.nonfinite_commands == 2
    assert not sup.command(["hip"], [1.0], [], [], age=0.0)
    assert c.unknown_joints == 1 and c.rejected_commands == 7
    assert sup.command(JOINTS, [1.0, 1.0], [], [], age=0.05)  # exactly command_timeout


def test_an_arriving_command_is_written_before_the_next_cycle():
    """Within the frame budget (`WritePacer`) at once; a second one within the period waits
    for the cycle, which writes it."""
    maps = knee_ankle_maps(1, 2)
    channel = f"supervisor-pacing-{next(_channels)}"
    motors = EmulatedMotors(channel, {m.can_id: m.spec for m in maps.values()})
    clock = FakeClock()
    driver = MotorDriver(can.Bus(interface="virtual", channel=channel), maps,
                         config=DriverConfig(ramp_time=0.05), clock=clock)
    try:
        driver.enable()
        clock.advance(0.1)  # past the ramp
        sup, _log = supervisor(driver, clock=clock)
        sup.pacer = WritePacer(0.01)  # fake time: the second command is "early"
        sent = driver.status["knee"].sent
        assert sup.command(JOINTS, [3.0, 0.0], [], [], age=0.0)
        sup.write_on_arrival()
        assert driver.status["knee"].sent == sent + 1  # written at arrival, no cycle
        assert driver.status["knee"].commanded_torque == pytest.approx(3.0)
        assert sup.command(JOINTS, [4.0, 0.0], [], [], age=0.0)
        sup.write_on_arrival()
        assert driver.status["knee"].sent == sent + 1 and sup.pacer.pending
        clock.advance(0.01)
        sup.write_cycle(clock.t)
        assert driver.status["knee"].sent == sent + 2
        assert driver.status["knee"].commanded_torque == pytest.approx(4.0)
    finally:
        driver.close()
        motors.close()


def test_the_cycle_writes_outside_enabled_whatever_the_pacer_says():
    driver = types.SimpleNamespace(state=DriverState.FAULT, writes=0)
    driver.write = lambda: setattr(driver, "writes", driver.writes + 1)
    sup, _log = supervisor(driver)
    sup.pacer = WritePacer(10.0)
    sup.write_cycle(0.0)
    sup.write_on_arrival()  # never at arrival outside ENABLED
    assert driver.writes == 1


def test_the_source_check_runs_at_most_every_period():
    clock = FakeClock()
    sup, _log = supervisor(RecordingDriver(DriverState.ENABLED), clock=clock)
    assert sup.source_check_due() and not sup.source_check_due()
    clock.advance(SOURCE_CHECK_PERIOD / 2)
    assert not sup.source_check_due()
    clock.advance(SOURCE_CHECK_PERIOD / 2)
    assert sup.source_check_due()


def test_a_second_command_publisher_latches_command_source(rig):
    sup, log = supervisor(rig.driver)
    assert not sup.source_check_wanted  # not enabled: no rule
    assert not sup.refuse_command_sources(["a", "b"])
    rig.enable()
    assert sup.source_check_wanted
    assert not sup.refuse_command_sources(["/exo_controller"])
    assert log.lines == []
    assert sup.refuse_command_sources(["/exo_controller", "/ros2bag"])
    assert rig.driver.fault is DriverFault.COMMAND_SOURCE
    detail = f"2 publishers on {COMMAND_TOPIC}: /exo_controller, /ros2bag"
    assert rig.driver.fault_detail == detail
    assert log.lines == [("error", f"FAULT COMMAND_SOURCE: {detail}; all motors at zero torque")]
    assert not sup.source_check_wanted  # latched: not again


# ----- e-stop ---------------------------------------------------------------------------------

@pytest.mark.parametrize(("state", "stops"), [(DriverState.ENABLED, True),
                                              (DriverState.FAULT, True),
                                              (DriverState.CONNECTED, False)])
def test_a_press_stops_an_enabled_or_faulted_driver(state, stops):
    driver = RecordingDriver(state)
    sup, log = supervisor(driver, estop=Estop(engaged=True))
    sup.on_estop(True)
    assert driver.calls == ([("estop",)] if stops else [])
    assert log.lines == [("error", "E-STOP (pressed by test): controlled stop, then zero torque "
                                   "and motor mode off (latched until re-activation)")]


def test_a_release_does_nothing():
    driver = RecordingDriver(DriverState.ENABLED)
    sup, log = supervisor(driver)
    sup.on_estop(False)
    assert driver.calls == [] and log.lines == []


def test_driver_after_an_estop_sends_no_torque_whatever_is_commanded(rig):
    """While the ESTOP is latched no command reaches a motor (motor mode off, nothing but
    zero-torque frames); enabling again is refused while it is engaged (`activate`)."""
    sup, _log = supervisor(rig.driver, estop=Estop(engaged=True))
    rig.driver.gains["knee"] = (0.0, 0.0)
    rig.enable()
    rig.run(0.3, knee=8.0, ankle=2.0)
    sup.on_estop(True)
    while rig.driver.state is DriverState.STOPPING:
        rig.step(0.01, knee=8.0, ankle=2.0)
    assert rig.driver.state is DriverState.FAULT and rig.driver.fault is DriverFault.ESTOP
    since = rig.mark()
    rig.run(0.2, knee=8.0, ankle=2.0)
    for can_id in (KNEE, ANKLE):
        commands = rig.motors.commands_to(can_id, since)
        assert all(c.kp == c.kd == 0.0 and abs(c.t_ff) < 0.02 for c in commands)
        assert not rig.motors.emulators[can_id].motor_mode
    assert sup.activate() is False and rig.driver.state is DriverState.FAULT


# ----- reset ----------------------------------------------------------------------------------

def test_reset_after_an_estop_is_refused_even_when_released():
    """The driver's fault is ESTOP, /estop released: ~/reset refuses (re-activation only)."""
    driver = RecordingDriver(DriverState.FAULT, DriverFault.ESTOP)
    sup, _log = supervisor(driver)
    outcome = sup.reset(Lifecycle("active"))
    assert not outcome.ok and "re-activate" in outcome.message
    assert driver.calls == []


def test_reset_is_refused_while_the_estop_is_engaged():
    driver = RecordingDriver(DriverState.FAULT, DriverFault.REPLY_TIMEOUT)
    sup, _log = supervisor(driver, estop=Estop(engaged=True))
    outcome = sup.reset(Lifecycle("active"))
    assert outcome == Outcome(False, "e-stop (pressed by test): release it (every source: "
                                     "exo_estop --release [--source NAME | --all]) and "
                                     "re-activate the node")
    assert driver.calls == []


@pytest.mark.parametrize("driver", [None, RecordingDriver(DriverState.ENABLED)])
def test_reset_without_a_fault_has_nothing_to_reset(driver):
    sup, _log = supervisor(driver)
    assert sup.reset(Lifecycle("active")) == Outcome(False, "nothing to reset")


def test_reset_clears_a_latched_fault():
    driver = RecordingDriver(DriverState.FAULT, DriverFault.REPLY_TIMEOUT)
    sup, log = supervisor(driver)
    assert sup.reset(Lifecycle("active")) == Outcome(True, "fault cleared, torque ramping in")
    assert driver.calls == [("reset",)]
    assert log.lines == [("warning", "fault cleared, torque ramping in")]


def test_a_failed_reset_answers_why():
    driver = RecordingDriver(DriverState.FAULT, DriverFault.REPLY_TIMEOUT, fail={"reset"})
    sup, _log = supervisor(driver)
    assert sup.reset(Lifecycle("active")) == Outcome(False, "reset failed by test")


def test_reset_after_a_refused_autostart_is_the_operators_start():
    estop = Estop(engaged=True)
    sup, log = supervisor(None, estop=estop)
    sup.autostart_refused = "e-stop pressed by test"
    lifecycle = Lifecycle()
    assert sup.reset(lifecycle) == Outcome(False, "e-stop pressed by test: release it first")
    assert lifecycle.calls == []
    estop.engaged = False
    assert sup.reset(lifecycle) == Outcome(True, "started: motor mode on, torque ramping in")
    assert lifecycle.calls == ["configure", "activate"] and sup.autostart_refused == ""
    assert ("warning", "~/reset: starting (autostart was refused by the e-stop)") in log.lines


@pytest.mark.parametrize(("retry", "message"), [(1.0, "start failed (see the log); retrying"),
                                                (0.0, "start failed (see the log)")])
def test_reset_after_a_refused_autostart_that_fails_to_start(retry, message):
    sup, _log = supervisor(None, values=defaults(autostart_retry_s=retry))
    sup.autostart_refused = "e-stop pressed by test"
    assert sup.reset(Lifecycle(configure=lambda: False)) == Outcome(False, message)
    assert sup.retrying is (retry > 0)


# ----- autostart ------------------------------------------------------------------------------

def test_autostart_configures_and_activates():
    sup, _log = supervisor(None)
    lifecycle = Lifecycle()
    sup.autostart(lifecycle)
    assert lifecycle.calls == ["configure", "activate"] and lifecycle.state == "active"
    assert not sup.retrying and not sup.autostart_refused


def test_autostart_is_refused_for_good_while_the_estop_is_engaged():
    estop = Estop(engaged=True)
    sup, log = supervisor(None, estop=estop)
    lifecycle = Lifecycle()
    sup.autostart(lifecycle)
    assert lifecycle.calls == [] and sup.autostart_refused == "e-stop pressed by test"
    assert log.lines == [("error", "autostart refused: e-stop pressed by test; motors left out "
                                   "of motor mode. Release the e-stop, then call ~/reset "
                                   "(std_srvs/Trigger) or configure/activate the lifecycle "
                                   "node")]
    estop.engaged = False
    sup.autostart(lifecycle)  # released since: still refused
    assert lifecycle.calls == []


def autostart_pressed_during(step):
    """An autostart whose e-stop is pressed while the lifecycle's `step` (configure or
    activate) runs: (supervisor, log, lifecycle) after it."""
    estop = Estop()
    sup, log = supervisor(None, estop=estop)

    def press():
        estop.engaged = True
        return True

    lifecycle = Lifecycle(**{step: press})
    sup.autostart(lifecycle)
    return sup, log, lifecycle


def test_a_press_during_configure_refuses_the_activation():
    sup, _log, lifecycle = autostart_pressed_during("configure")
    assert lifecycle.calls == ["configure"] and lifecycle.state == "inactive"
    assert sup.autostart_refused == "e-stop pressed by test"


def test_autostart_retries_while_the_motors_do_not_answer():
    sup, log = supervisor(None, values=defaults(autostart_retry_s=0.5))
    lifecycle = Lifecycle(configure=lambda: False)
    sup.autostart(lifecycle)
    sup.autostart(lifecycle)
    assert sup.retrying and lifecycle.calls == ["configure", "configure"]
    assert log.having("autostart: retrying") == [("warning", "autostart: retrying every 0.5 s")]
    lifecycle._configure = None
    sup.autostart(lifecycle)
    assert lifecycle.state == "active" and not sup.retrying


def test_autostart_gives_up_without_a_retry_period():
    sup, log = supervisor(None, values=defaults(autostart_retry_s=0.0))
    sup.autostart(Lifecycle(configure=lambda: False))
    assert not sup.retrying and log.lines == []


@pytest.mark.parametrize(("retrying", "when"), [(False, "during the start-up wait"),
                                                (True, "while retrying")])
def test_a_press_during_the_wait_or_the_retries_refuses_the_autostart(retrying, when):
    sup, _log = supervisor(None, estop=Estop(engaged=True), values=defaults())
    assert sup.waiting  # autostart defaults to true
    if retrying:
        sup.waiting, sup.retrying = False, True
    sup.on_estop(True)
    assert not sup.waiting and not sup.retrying
    assert sup.autostart_refused == f"e-stop pressed by test {when}"


def test_without_autostart_nothing_waits():
    sup, _log = supervisor(None, values=defaults(autostart=False))
    lifecycle = Lifecycle()
    sup.startup_step(lifecycle)
    assert not sup.waiting and lifecycle.calls == []


def test_the_startup_wait_ends_with_the_first_estop_message():
    clock, estop = FakeClock(), Estop(state_known=False)
    sup, log = supervisor(None, estop=estop, clock=clock, values=defaults())
    lifecycle = Lifecycle()
    sup.startup_step(lifecycle)
    assert sup.waiting and lifecycle.calls == []
    estop.state_known = True
    sup.startup_step(lifecycle)
    assert not sup.waiting and lifecycle.state == "active" and log.lines == []


def test_a_silent_estop_starts_after_the_wait_with_a_warning():
    clock = FakeClock()
    sup, log = supervisor(None, estop=Estop(state_known=False), clock=clock, values=defaults())
    lifecycle = Lifecycle()
    clock.advance(1.99)
    sup.startup_step(lifecycle)
    assert sup.waiting
    clock.advance(0.01)
    sup.startup_step(lifecycle)
    assert not sup.waiting and lifecycle.state == "active"
    assert log.lines == [("warning", "no /estop message within 2 s: starting without an e-stop "
                                     "state (no e-stop publisher yet?)")]


def test_a_silent_deadman_refuses_the_autostart():
    clock = FakeClock()
    sup, _log = supervisor(None, estop=Estop(state_known=False, heartbeat_timeout=0.5),
                           clock=clock, values=defaults())
    clock.advance(2.0)
    lifecycle = Lifecycle()
    sup.startup_step(lifecycle)
    assert lifecycle.calls == [] and sup.autostart_refused.startswith(
        "no e-stop heartbeat within 2 s (deadman on")


# ----- zero -----------------------------------------------------------------------------------

@pytest.mark.parametrize(("state", "sent"), [("inactive", True), ("active", False),
                                              ("unconfigured", False)])
def test_zero_sends_the_frame_only_when_inactive(rig, state, sent, tmp_path):
    record = tmp_path / "lab.calibration.yaml"
    device = types.SimpleNamespace(motors=rig.maps, protocol="ak_mit")
    sup, _log = supervisor(rig.driver, device=device, zero_target=record)
    rig.sniffed()
    outcome = sup.zero(state)
    ids = [m.arbitration_id for m in rig.sniffed() if bytes(m.data) == SET_ZERO]
    assert outcome.ok is sent
    assert ids == ([KNEE, ANKLE] if sent else [])
    assert record.exists() is sent  # a zero set is a zero recorded
    assert sup.zeroed_at == (record if sent else None)
    if not sent:
        assert outcome.message == f"zero is only allowed when inactive (now {state})"
    else:
        assert outcome.message.startswith("zero set on knee, ankle (motors silent ~1 s); ")
        assert outcome.message.endswith("; restart the node to use it")


def test_zero_without_a_record_target_is_refused_and_sends_nothing():
    driver = RecordingDriver()
    sup, log = supervisor(driver, zero_target=None)
    outcome = sup.zero("inactive")
    assert not outcome.ok and "exo_can zero --exoskeleton LAB_FILE" in outcome.message
    assert driver.calls == [] and log.lines == [("error", outcome.message)]


def test_a_failed_zero_answers_why(tmp_path):
    driver = RecordingDriver(fail={"zero"})
    sup, log = supervisor(driver, zero_target=tmp_path / "c.yaml")
    assert sup.zero("inactive") == Outcome(False, "zero failed: zero failed by test")
    assert sup.zeroed_at is None and log.lines[-1][0] == "error"


def test_zero_record_target(tmp_path):
    lab = tmp_path / "lab.yaml"
    assert zero_record_target(str(tmp_path / "c.yaml"), str(lab)) == tmp_path / "c.yaml"
    assert zero_record_target("", "") is None
    assert zero_record_target("", str(config_path("exoskeleton.yaml"))) is None  # template
    assert zero_record_target("", str(lab)) == tmp_path / "lab.calibration.yaml"


# ----- faults, the safe stop ------------------------------------------------------------------

def test_a_new_fault_is_logged_once_with_the_notices(rig):
    sup, log = supervisor(rig.driver)
    rig.enable()
    assert not sup.log_new_fault(None)
    rig.driver.refuse_commands(DriverFault.COMMAND_SOURCE, "two publishers")
    assert sup.log_new_fault(None)
    assert log.lines[-1] == ("error", "FAULT COMMAND_SOURCE: two publishers; all motors at zero "
                                      "torque")
    assert not sup.log_new_fault(rig.driver.fault)  # already latched before this cycle


@pytest.mark.parametrize(("elapsed", "left"), [(0.0, "0.2"), (0.1, "0.1")])
def test_safe_stop_finishes_the_estop_stop_then_closes(elapsed, left):
    """A stop asked for during the e-stop's controlled stop (category 1), at its start or half
    way through: the damping frames go on until the stop's end (only what is left of it), then
    zero torque and motor mode off, and the bus is closed."""
    rig = LockstepDriver(config=DriverConfig(reply_timeout=0.02, command_timeout=0.05,
                                             ramp_time=0.2, startup_timeout=0.5,
                                             stop_time=0.2, stop_support_time=0.0))
    try:
        sup, log = supervisor(rig.driver, values=defaults(rate_hz=500.0))
        rig.enable()
        rig.run(0.3, knee=4.0, ankle=0.0)
        sup.on_estop(True)
        if elapsed:
            rig.run(elapsed, dt=0.01, knee=4.0, ankle=0.0)
        assert rig.driver.stopping
        since = rig.mark()
        sup.safe_stop()
        assert rig.driver.state is DriverState.CLOSED
        assert log.lines[-1] == ("warning", "stop requested during the e-stop's controlled "
                                            f"stop: finishing it (up to {left} s more) before "
                                            "zero torque and motor mode off")
        wait_until(lambda: not any(e.motor_mode for e in rig.motors.emulators.values()))
        damping = [c for c in rig.motors.commands_to(KNEE, since) if c.kd > 0.0]
        assert len(damping) > 10  # cycled at 500 Hz through the stop, not cut at once
    finally:
        rig.close()


def test_safe_stop_without_a_stop_under_way_closes_at_once(rig):
    sup, log = supervisor(rig.driver)
    rig.enable()
    sup.safe_stop()
    assert rig.driver.state is DriverState.CLOSED and log.lines == []
    sup, _log = supervisor(None)
    sup.safe_stop()  # unconfigured: nothing to stop


# ----- records --------------------------------------------------------------------------------

def test_unconfigured_the_records_are_the_estop_alone():
    sup, _log = supervisor(None)
    estop = DiagRecord(Level.OK, "can_driver: e-stop", "released")
    assert sup.records(0, estop) == [estop]


def _bus(sup, publishers=1):
    records = sup.records(publishers, DiagRecord(Level.OK, "e", "released"))
    assert [r.name for r in records] == ["can_driver: bus", "e", "can_driver: knee motor",
                                         "can_driver: ankle motor"]
    return records


def test_the_bus_record_through_the_driver_states(rig):
    sup, _log = supervisor(rig.driver, device=types.SimpleNamespace(
        bus=types.SimpleNamespace(interface="virtual", channel="ch", bitrate=1_000_000)))
    bus = _bus(sup)[0]
    assert (bus.level, bus.message, bus.hardware_id) == (Level.OK, "connected", "virtual:ch")
    assert [k for k, _ in bus.values] == [k.value for k in BusKey]
    assert bus.value(BusKey.FAULT) == "none" and bus.value(BusKey.COMMAND_PUBLISHERS) == "1"
    assert bus.value(BusKey.ESTOP) == "False" and bus.value(BusKey.STOPPING) == "False"
    rig.enable()
    rig.run(0.06)  # no command for longer than command_timeout
    bus = _bus(sup)[0]
    assert (bus.level, bus.message) == (Level.WARN, "no fresh command: zero torque")
    assert bus.value(BusKey.STATE) == "enabled"
    rig.run(0.1, knee=1.0, ankle=0.0)
    assert _bus(sup)[0].level == Level.OK
    rig.driver.estop()
    bus = _bus(sup)[0]
    assert bus.level == Level.ERROR and bus.message.startswith(
        "STOPPING ESTOP: controlled stop, motor-side damping for ")
    assert bus.value(BusKey.STOPPING) == "True"
    rig.driver.refuse_commands(DriverFault.COMMAND_SOURCE, "x")
    bus = _bus(sup)[0]
    assert (bus.level, bus.value(BusKey.FAULT)) == (Level.ERROR, "ESTOP")
    assert bus.message.startswith("FAULT ESTOP: e-stop pressed: controlled stop; cut by "
                                  "COMMAND_SOURCE: x")


def test_the_longest_cycle_period_is_the_longest_since_the_last_records(rig):
    clock = FakeClock()
    sup, _log = supervisor(rig.driver, clock=clock)
    for dt in (0.0, 0.002, 0.007, 0.002):
        clock.advance(dt)
        sup.note_cycle()
    bus = _bus(sup)[0]
    assert bus.value(BusKey.MAX_CYCLE_PERIOD_MS) == "7.00"  # 7 ms and the fake clock's 1 µs
    assert bus.value(BusKey.CYCLE_RATE_HZ) == "4.0"
    assert _bus(sup)[0].value(BusKey.MAX_CYCLE_PERIOD_MS) == "0.00"


def test_the_motor_records(rig):
    sup, _log = supervisor(rig.driver)
    rig.enable()
    rig.run(0.05, knee=1.0, ankle=0.0)
    knee = _bus(sup)[2]
    assert (knee.level, knee.message, knee.hardware_id) == (Level.OK, "ok", "can id 1")
    assert [k for k, _ in knee.values] == [k.value for k in MotorKey]
    rig.motors.emulators[KNEE].temperature_override_c = 70.0
    rig.run(0.02, knee=1.0, ankle=0.0)
    knee = _bus(sup)[2]
    assert (knee.level, knee.message) == (Level.WARN, "hot: torque derated to 50%")
    assert knee.value(MotorKey.DERATE) == "0.50" and knee.value(MotorKey.TEMPERATURE_C) == "70.0"
    rig.motors.emulators[ANKLE].error_code = 4
    rig.run(0.01, knee=1.0, ankle=0.0)
    ankle = _bus(sup)[3]
    assert (ankle.level, ankle.message) == (Level.ERROR, "error code 4")


def test_a_silent_motor_record_says_no_reply(rig):
    sup, _log = supervisor(rig.driver, clock=rig.clock)
    rig.enable()
    rig.run(0.01, knee=1.0, ankle=0.0)
    rig.motors.emulators[ANKLE].drop_replies = True
    rig.run(0.01, knee=1.0, ankle=0.0)  # 10 ms: below the 20 ms reply_timeout, no fault
    rig.clock.advance(0.03)
    ankle = _bus(sup)[3]
    assert (ankle.level, ankle.message) == (Level.ERROR, "no reply")


def test_the_config_is_a_snapshot_of_the_values():
    values = defaults()
    config = SupervisorConfig(JOINTS, values)
    values["rate_hz"] = 10.0
    assert config["rate_hz"] == 500.0 and config.period == pytest.approx(0.002)
    with pytest.raises(TypeError):
        config.values["rate_hz"] = 10.0  # type: ignore[index]
    assert config.gains() == {"knee": (0.0, 0.0), "ankle": (0.0, 0.0)}
    assert set(config.stop_damping()) == set(JOINTS)
    options = config.selftest_options()
    assert options.max_latency_ms == pytest.approx(10.0)  # half the 20 ms reply_timeout


def test_a_motor_past_its_hard_range_record_says_the_outward_torque_is_cut(rig):
    sup, _log = supervisor(rig.driver)
    rig.driver.gains["knee"] = (0.0, 0.0)
    rig.enable()
    rig.motors.positions[KNEE] = LockstepDriver.KNEE_RANGE[1] + 0.1
    rig.run(0.3, knee=5.0, ankle=0.0)  # pushing further out
    knee = _bus(sup)[2]
    assert (knee.level, knee.message) == (Level.WARN,
                                          "at or beyond its hard range: outward torque cut")
    assert int(knee.value(MotorKey.RANGE_CUTS)) > 0


def test_a_motor_that_stops_reporting_its_temperature_is_derated(rig):
    sup, _log = supervisor(rig.driver)
    rig.enable()
    rig.run(0.05, knee=1.0, ankle=0.0)
    rig.motors.emulators[KNEE].reply_dlc = 6  # no temperature, no error byte any more
    rig.run(0.05, knee=1.0, ankle=0.0)
    knee = _bus(sup)[2]
    assert knee.level == Level.WARN and knee.message.startswith(
        "temperature no longer reported (last ")
    assert knee.message.endswith("torque derated to 50%")
    assert knee.value(MotorKey.TEMPERATURE_C).endswith(" (last known)")


def test_a_motor_without_a_temperature_says_it_has_no_thermal_protection():
    maps = knee_ankle_maps()
    maps["ankle"] = dataclasses.replace(maps["ankle"], temperature_reported=False)
    rig = LockstepDriver(maps=maps)
    try:
        rig.motors.emulators[ANKLE].reply_dlc = 6
        sup, _log = supervisor(rig.driver)
        rig.enable()
        rig.run(0.05, knee=1.0, ankle=0.0)
        ankle = _bus(sup)[3]
        assert (ankle.level, ankle.message) == (
            Level.WARN, "temperature not reported: no thermal protection")
        assert ankle.value(MotorKey.TEMPERATURE_C) == "n/a"
    finally:
        rig.close()


def test_configure_refuses_a_motor_reporting_an_error_names_it_and_closes_the_bus(motors):
    """One error line, the last: the failed bring-up check with its joint, id and what to do."""
    device, emulated = motors
    emulated.emulators[KNEE].error_code = 4
    sup, log = supervisor(device=device, clock=time.monotonic)
    assert sup.configure() is False and sup.driver is None and sup.pacer is None
    [line] = [text for level, text in log.lines if level == "error"]
    assert log.lines[-1] == ("error", line)
    assert line.startswith("configure failed: bring-up check failed: knee (id 1) error byte: ")
    assert " -> " in line  # what to do


# ----- from the mutants (issue 23): the paths without a driver, the pose record, the options --

def test_autostart_of_a_configured_node_only_activates_it():
    sup, _log = supervisor(None, values=defaults())
    lifecycle = Lifecycle(state="inactive")
    sup.autostart(lifecycle)
    assert lifecycle.calls == ["activate"] and lifecycle.state == "active" and not sup.retrying


def test_unconfigured_every_step_is_a_no_op():
    sup, log = supervisor(None)
    sup.deactivate()
    sup.teardown()
    sup.write_on_arrival()
    sup.write_cycle(1.0)
    sup.check_homing()
    sup.record_shutdown_pose()
    assert sup.log_new_fault(None) is False
    assert sup.pacer is None and sup.driver is None and log.lines == []


class _Writes(RecordingDriver):
    """A driver whose writes and notices are what the test looks at."""

    def __init__(self, state=DriverState.ENABLED, notices=()):
        super().__init__(state=state)
        self._notices = list(notices)

    def write(self):
        self.calls.append(("write",))

    def take_notices(self):
        notices, self._notices = self._notices, []
        return notices


def test_while_enabled_the_cycle_writes_only_when_the_pacer_says_so():
    driver = _Writes()
    sup, _log = supervisor(driver)
    sup.pacer = types.SimpleNamespace(cycle_writes=lambda now: False, on_arrival=lambda now: False)
    sup.write_cycle(1.0)
    sup.write_on_arrival()
    assert driver.calls == []
    sup.pacer = types.SimpleNamespace(cycle_writes=lambda now: True, on_arrival=lambda now: True)
    sup.write_cycle(1.0)
    sup.write_on_arrival()
    assert driver.calls == [("write",), ("write",)]
    sup.pacer = None  # configured without a pacer: the cycle still writes, arrivals do not
    sup.write_cycle(1.0)
    sup.write_on_arrival()
    assert driver.calls == [("write",)] * 3


def test_the_drivers_notices_are_warnings_without_a_fault():
    driver = _Writes(notices=["knee: telemetry lost", "ankle: telemetry lost"])
    sup, log = supervisor(driver)
    assert sup.log_new_fault(None) is False
    assert log.lines == [("warning", "knee: telemetry lost"), ("warning", "ankle: telemetry lost")]
    assert sup.log_new_fault(None) is False and len(log.lines) == 2  # taken once


def test_the_homing_check_passes_without_a_stored_pose_or_at_the_stored_pose(rig, tmp_path):
    pose = tmp_path / "pose.yaml"
    sup, _log = supervisor(rig.driver, pose_file=pose)
    rig.enable()
    rig.run(0.02, knee=0.0, ankle=0.0)
    sup.check_homing()  # no file yet: nothing to compare
    write_shutdown_pose(pose, {j: st.position for j, st in rig.driver.status.items()})
    sup.check_homing()  # the same pose: no refusal
    rev = 2 * math.pi / rig.driver.motors["knee"].spec.gear_ratio
    write_shutdown_pose(pose, {"knee": rig.driver.status["knee"].position - rev,
                               "ankle": rig.driver.status["ankle"].position})
    with pytest.raises(CanbusError):
        sup.check_homing()


def test_no_pose_is_recorded_before_every_motor_answered(rig, tmp_path):
    pose = tmp_path / "pose.yaml"
    sup, log = supervisor(rig.driver, pose_file=pose)
    sup.teardown()  # connected, never read: no fresh reading
    assert not pose.exists() and log.lines == []


def test_a_pose_that_cannot_be_written_is_a_warning_not_an_error(rig, tmp_path):
    sup, log = supervisor(rig.driver, pose_file=tmp_path)  # a directory: the write fails
    rig.enable()
    rig.run(0.02, knee=0.0, ankle=0.0)
    sup.deactivate()
    [(level, line)] = log.lines
    assert level == "warning" and line.startswith(f"shutdown pose not recorded in {tmp_path}: ")
    assert rig.driver.state is DriverState.CONNECTED  # the stop went on


def test_a_clean_stop_records_the_pose_and_a_faulted_one_does_not(rig, tmp_path):
    from exo_ros.canbus.homing import read_shutdown_pose

    pose = tmp_path / "pose.yaml"
    sup, _log = supervisor(rig.driver, pose_file=pose)
    rig.enable()
    rig.run(0.02, knee=0.0, ankle=0.0)
    sup.deactivate()
    assert read_shutdown_pose(pose) == pytest.approx(
        {j: st.position for j, st in rig.driver.status.items()})
    pose.unlink()
    rig.enable()
    rig.driver.refuse_commands(DriverFault.COMMAND_SOURCE, "two publishers")
    sup.teardown()
    assert not pose.exists()


def test_the_protocol_options_are_cia402s_watchdogs_only():
    config = SupervisorConfig(JOINTS, defaults(**{"cia402.heartbeat_timeout": 0.2,
                                                  "cia402.host_timeout": 0.3}))
    assert config.protocol_options("ak_mit") == {}
    timing = config.protocol_options("cia402")["timing"]
    assert (timing.drive_heartbeat_timeout_ms, timing.host_timeout_ms) == (200, 300)
    bare = SupervisorConfig(JOINTS, {})  # values without them: the drives' defaults
    timing = bare.protocol_options("cia402")["timing"]
    assert (timing.drive_heartbeat_timeout_ms, timing.host_timeout_ms) == (150, 150)


def test_configure_without_a_patient_and_with_more_damping_than_the_kd_field_says_so(motors):
    device, _emulated = motors
    sup, log = supervisor(device=device, patient=None, clock=time.monotonic,
                          values=defaults(autostart=False, **{"stop_damping.knee": 1000.0}))
    try:
        assert sup.configure() is True
        kd = sup.driver.stop_damping["knee"]
        assert kd < 1000.0
        assert log.having("stop_damping") == [(
            "warning", f"stop_damping.knee: 1000 N·m·s/rad is more than the motor's kd field "
                       f"can carry: the e-stop damps with {kd:g}")]
        assert log.having("no patient file") == [(
            "warning", "no patient file: the e-stop's controlled stop is pure damping (no "
                       "gravity support)")]
        assert sup.driver.gravity is None
    finally:
        sup.teardown()


def test_the_command_topic_and_the_shipped_templates():
    assert COMMAND_TOPIC == "/slave/joint_commands"  # the topic the README names
    assert zero_record_target("", str(config_path("exoskeleton_cia402.yaml"))) is None


def test_the_bring_up_checks_line_names_each_check_and_each_latency(motors):
    device, _emulated = motors
    sup, log = supervisor(device=device, clock=time.monotonic)
    try:
        assert sup.configure() is True
        [(level, line)] = log.having("bring-up checks passed")
        assert level == "info" and line.startswith(
            "bring-up checks passed (answers, reply latency, position in range, temperature, "
            "error byte); reply latency knee ")
        assert re.fullmatch(r".*; reply latency knee \d+\.\d ms, ankle \d+\.\d ms", line)
    finally:
        sup.teardown()


@contextlib.contextmanager
def cia402_drives():
    """The shipped CiA 402 device on a virtual channel of its own, its two drives emulated
    (rated torque 10 N·m) and answering: yields (device, drives)."""
    from exo_ros.sim.cia402_drive import Cia402DriveEmulator, DriveResponder

    channel = f"supervisor-cia402-{next(_channels)}"
    shipped = load_device_file(ROOT / "config" / "exoskeleton_cia402.yaml")
    device = validate_device({**shipped.to_parameters(), "bus.interface": "virtual",
                              "bus.channel": channel}, "test")
    drives = [Cia402DriveEmulator(m.can_id) for m in device.motors.values()]
    for d in drives:
        d.node.sdo[0x6076].raw = round(1000 * device.motors["knee"].spec.rated_torque_nm)
    with DriveResponder(can.Bus(interface="virtual", channel=channel), drives):
        yield device, drives


def test_configure_on_cia402_drives_logs_what_each_drive_reported():
    with cia402_drives() as (device, _drives):
        sup, log = supervisor(device=device, clock=time.monotonic)
        try:
            assert sup.configure() is True, log.lines
            [(level, line)] = log.having("CiA 402 drives configured")
            info = sup.driver.drive_info
            assert level == "info" and line == "CiA 402 drives configured: " + ", ".join(
                f"node {n} (vendor 0x00000000, product 0x00000402, max torque "
                f"{info[n]['max_torque_permille']} ‰ of 10 N·m)" for n in (1, 2))
            assert not log.having("bring-up checks")  # the SDO configuration is the check
        finally:
            sup.teardown()


# ----- from the mutants (issue 23), the second round: what reaches the driver, the boundaries,
# the lines the operator reads, the values published -------------------------------------------

#: Every parameter `driver_config` maps, at a valid value none of the defaults has.
_DRIVER_VALUES = {"reply_timeout": 0.03, "command_timeout": 0.07, "ramp_time": 0.3,
                  "temperature_soft_c": 55.0, "temperature_hard_c": 70.0,
                  "startup_timeout": 0.4, "temperature_startup_min_c": 3.0,
                  "temperature_startup_max_c": 45.0, "stop_time": 2.5,
                  "stop_support_time": 1.5, "temperature_lost_derate": 0.3}


def test_each_driver_parameter_reaches_its_own_driver_config_field():
    config = SupervisorConfig(JOINTS, defaults(**_DRIVER_VALUES))
    assert config.driver_config() == DriverConfig(**_DRIVER_VALUES)
    # the bring-up checks at configure use the same start-up timeout and temperature window
    options = config.selftest_options()
    assert (options.reply_timeout_s, options.temperature_min_c, options.temperature_max_c,
            options.max_latency_ms) == (0.4, 3.0, 45.0, pytest.approx(15.0))


def test_configure_hands_the_parameters_and_the_patients_limits_to_the_driver(motors):
    device, _emulated = motors
    values = defaults(autostart=False, **_DRIVER_VALUES, **{
        "gains.knee.kp": 2.0, "gains.knee.kd": 0.2, "gains.ankle.kp": 1.0,
        "gains.ankle.kd": 0.1, "stop_damping.knee": 0.7, "stop_damping.ankle": 0.4})
    sup, _log = supervisor(device=device, values=values, clock=time.monotonic)
    try:
        assert sup.configure() is True
        driver = sup.driver
        assert driver.config == DriverConfig(**_DRIVER_VALUES)
        assert driver.gains == {"knee": (2.0, 0.2), "ankle": (1.0, 0.1)}
        assert driver.stop_damping == {"knee": 0.7, "ankle": 0.4}
        # the patient's torque limit where it is below the motor's (knee 15 < 25 N·m) and
        # the patient's range of motion
        assert driver.effort_limit == {"knee": 15.0, "ankle": 15.0}
        assert driver.position_limit == {
            j: (PATIENT.limits[j].min_position, PATIENT.limits[j].max_position) for j in JOINTS}
        assert driver.gravity is not None  # the e-stop's stop supports the patient's leg
    finally:
        sup.teardown()


def test_configure_opens_the_devices_bus_at_its_bitrate_and_filters_foreign_frames(
        motors, monkeypatch):
    """The bitrate matters on an adapter that sets it (pcan, slcan); the filters keep other
    nodes' traffic out of the driver (the kernel drops it on socketcan)."""
    from exo_ros.canbus import supervisor as module

    device, _emulated = motors
    opened, real_open_bus = [], module.open_bus

    def open_bus(interface, channel, bitrate=1_000_000, can_filters=None):
        opened.append((interface, channel, bitrate))
        return real_open_bus(interface, channel, bitrate, can_filters=can_filters)

    monkeypatch.setattr(module, "open_bus", open_bus)
    device = dataclasses.replace(device, bus=dataclasses.replace(device.bus, bitrate=500_000))
    sup, _log = supervisor(device=device, clock=time.monotonic)
    other = can.Bus(interface="virtual", channel=device.bus.channel)
    try:
        assert sup.configure() is True
        assert opened == [("virtual", device.bus.channel, 500_000)]
        other.send(can.Message(arbitration_id=0x555, data=bytes(8), is_extended_id=False))
        time.sleep(0.01)
        sup.driver.read()
        assert sup.driver.counters.foreign_frames == 0
    finally:
        other.shutdown()
        sup.teardown()


def test_configure_warns_of_each_motor_without_a_temperature_reading(motors):
    device, emulated = motors
    device = validate_device({**device.to_parameters(), "motors.ankle.temperature": "none"},
                             "test")
    emulated.emulators[ANKLE].reply_dlc = 6
    sup, log = supervisor(device=device, clock=time.monotonic)
    try:
        assert sup.configure() is True, log.lines
        assert log.having("temperature: none") == [(
            "warning", "ankle (id 2): motors.ankle.temperature: none: this motor's temperature "
                       "is not read, NO over-temperature protection or derating")]
    finally:
        sup.teardown()


def test_the_bring_up_check_uses_the_raised_temperature_window(motors):
    """A window widened by its parameters (a cold lab, a warm one) is the bring-up check's
    too, not only the driver's: the motors at 3 °C and at 55 °C start."""
    device, emulated = motors
    emulated.emulators[KNEE].temperature_override_c = 3.0
    emulated.emulators[ANKLE].temperature_override_c = 55.0
    sup, log = supervisor(device=device, clock=time.monotonic, values=defaults(
        autostart=False, temperature_startup_min_c=2.0, temperature_startup_max_c=60.0))
    try:
        assert sup.configure() is True, log.lines
    finally:
        sup.teardown()


def test_a_bring_up_latency_check_failure_names_every_motor_and_its_samples(motors):
    """Slower than half the reply_timeout fails configure: each motor named, with the five
    samples measured and what to do, joined in one line."""
    device, _emulated = motors
    sup, log = supervisor(device=device, clock=time.monotonic,
                          values=defaults(autostart=False, reply_timeout=1e-6))
    assert sup.configure() is False and sup.driver is None
    [line] = [text for level, text in log.lines if level == "error"]
    assert re.fullmatch(
        r"configure failed: bring-up check failed: "
        r"knee \(id 1\) reply latency: median \d+\.\d\d ms, max \d+\.\d\d ms over 5 -> slower "
        r"than 0\.0005 ms: check the bitrate, bus load and the host's CAN adapter; "
        r"ankle \(id 2\) reply latency: median \d+\.\d\d ms, max \d+\.\d\d ms over 5 -> slower "
        r"than 0\.0005 ms: check the bitrate, bus load and the host's CAN adapter", line), line


def test_configure_on_cia402_drives_sets_their_host_timeout():
    with cia402_drives() as (device, drives):
        sup, log = supervisor(device=device, clock=time.monotonic, values=defaults(
            autostart=False, **{"cia402.host_timeout": 0.3}))
        try:
            assert sup.configure() is True, log.lines
            assert [d.node.sdo[0x1016][1].raw & 0xFFFF for d in drives] == [300, 300]
        finally:
            sup.teardown()


def test_the_cia402_watchdogs_to_the_millisecond():
    config = SupervisorConfig(JOINTS, defaults(**{"cia402.heartbeat_timeout": 0.9,
                                                  "cia402.host_timeout": 0.6}))
    timing = config.protocol_options("cia402")["timing"]
    assert (timing.drive_heartbeat_timeout_ms, timing.host_timeout_ms) == (900, 600)


def test_zero_record_target_beside_a_lab_file_when_the_templates_are_not_installed(
        tmp_path, monkeypatch):
    """No shipped config found (an install without its share files): a lab file is still
    recorded beside, not refused with the lookup's error."""
    from exo_ros.canbus import supervisor as module
    from exo_ros.schema import ConfigError

    def missing(name):
        raise ConfigError(f"config file {name} not found")

    monkeypatch.setattr(module, "config_path", missing)
    lab = tmp_path / "lab.yaml"
    assert zero_record_target("", str(lab)) == tmp_path / "lab.calibration.yaml"


def test_an_unconfigured_supervisor_as_made():
    """Straight from the constructor (not the helper, which sets the driver): no driver, no
    records but the e-stop's, no command taken, nothing to reset."""
    estop = DiagRecord(Level.OK, "can_driver: e-stop", "released")
    sup = DriverSupervisor(SupervisorConfig(JOINTS, defaults(autostart=False)), device_on(),
                           PATIENT, Estop(), Lines(), clock=FakeClock())
    assert sup.records(0, estop) == [estop]
    assert sup.command(JOINTS, [1.0, 2.0], [], [], age=0.0) is False
    assert sup.reset(Lifecycle()) == Outcome(False, "nothing to reset")
    assert sup.autostart_refused == ""


def test_read_gives_each_new_reply_once_and_starts_afresh_with_a_new_driver():
    first, second = LockstepDriver(), LockstepDriver()
    try:
        sup, _log = supervisor(first.driver)
        first.enable()
        first.step(knee=1.0, ankle=0.0)
        first.step(knee=1.0, ankle=0.0)
        assert [j for j, _ in sup.read()] == ["knee", "ankle"]
        assert sup.read() == []  # nothing new since
        first.step(knee=1.0, ankle=0.0)
        sup.teardown()
        sup.driver = second.driver  # configured again: its first replies go out
        second.enable()
        second.step(knee=1.0, ankle=0.0)
        assert [j for j, _ in sup.read()] == ["knee", "ankle"]
    finally:
        first.close()
        second.close()


def test_the_startup_wait_ends_at_exactly_startup_wait_s():
    now = [100.0]
    sup, _log = supervisor(None, estop=Estop(state_known=False), clock=lambda: now[0],
                           values=defaults())
    lifecycle = Lifecycle()
    now[0] = 101.5
    sup.startup_step(lifecycle)
    assert sup.waiting and lifecycle.calls == []
    now[0] = 102.0  # 2 s, the default wait
    sup.startup_step(lifecycle)
    assert not sup.waiting and lifecycle.state == "active"


def test_a_silent_deadman_refusal_says_what_to_check():
    clock = FakeClock()
    sup, log = supervisor(None, estop=Estop(state_known=False, heartbeat_timeout=0.5),
                          clock=clock, values=defaults())
    clock.advance(2.0)
    sup.startup_step(Lifecycle())
    assert sup.autostart_refused == ("no e-stop heartbeat within 2 s (deadman on: silence is a "
                                     "press; is exo_estop --heartbeat running?)")
    assert log.lines[-1][1].startswith(f"autostart refused: {sup.autostart_refused}; ")


def test_a_press_just_after_the_activation_is_the_estops_stop_not_a_refused_autostart():
    """Active already: the press is the driver's controlled stop (on_estop); the autostart
    must not say the motors were left out of motor mode, nor refuse a later ~/reset."""
    sup, log, lifecycle = autostart_pressed_during("activate")
    assert lifecycle.state == "active" and sup.autostart_refused == ""
    assert not log.having("autostart refused")


@pytest.mark.parametrize("state", ["unconfigured", "inactive"])
def test_reset_starts_nothing_the_estop_did_not_refuse(state):
    """~/reset is the operator's start only after the e-stop refused the autostart."""
    sup, _log = supervisor(None)
    lifecycle = Lifecycle(state)
    assert sup.reset(lifecycle) == Outcome(False, "nothing to reset")
    assert lifecycle.calls == []


def test_reset_of_an_estop_latched_while_the_wait_was_still_on_is_refused():
    """Activated by hand during the start-up wait, then pressed: the press refuses the
    autostart, but the node is active and its ESTOP needs re-activation, not a start."""
    estop = Estop(engaged=True)
    driver = RecordingDriver(DriverState.ENABLED)
    sup, _log = supervisor(driver, estop=estop, values=defaults())
    assert sup.waiting
    sup.on_estop(True)
    assert sup.autostart_refused and driver.calls == [("estop",)]
    driver.state, driver.fault = DriverState.FAULT, DriverFault.ESTOP
    estop.engaged = False
    lifecycle = Lifecycle("active")
    assert sup.reset(lifecycle) == Outcome(False, "e-stop (released): release it (every "
                                                  "source: exo_estop --release [--source NAME "
                                                  "| --all]) and re-activate the node")
    assert lifecycle.calls == []


def test_the_activate_refusal_after_a_zero_says_to_restart(tmp_path):
    sup, log = supervisor(RecordingDriver())
    sup.zeroed_at = tmp_path / "lab.calibration.yaml"
    assert sup.activate() is False
    assert log.lines == [("error", f"activate refused: a zero was set by ~/zero and recorded in "
                                   f"{sup.zeroed_at}; this process still uses the old zero "
                                   "offsets: restart the node")]


def test_the_homing_check_counts_the_joint_gear_in_a_revolution(tmp_path):
    """Behind a 2:1 joint gear one motor revolution is half the joint angle: refused there."""
    maps = {j: dataclasses.replace(m, joint_gear=2.0) for j, m in knee_ankle_maps().items()}
    rig = LockstepDriver(maps=maps, position_limits={})
    try:
        pose = tmp_path / "pose.yaml"
        sup, _log = supervisor(rig.driver, device=types.SimpleNamespace(motors=maps),
                               pose_file=pose)
        rig.enable()
        rig.run(0.02, knee=0.0, ankle=0.0)
        rev = 2 * math.pi / (maps["knee"].spec.gear_ratio * 2.0)
        write_shutdown_pose(pose, {"knee": rig.driver.status["knee"].position - rev,
                                   "ankle": rig.driver.status["ankle"].position})
        with pytest.raises(CanbusError, match=r"exo_can zero --id 1\)"):
            sup.check_homing()
    finally:
        rig.close()


def test_no_pose_is_recorded_from_readings_older_than_reply_timeout(rig, tmp_path):
    """Each motor answered once, but not within reply_timeout of the stop: not a clean stop's
    pose (the leg may have moved since)."""
    pose = tmp_path / "pose.yaml"
    sup, log = supervisor(rig.driver, pose_file=pose)
    rig.enable()
    rig.run(0.02, knee=0.0, ankle=0.0)
    rig.clock.advance(0.05)  # no cycle: every reading is stale
    sup.deactivate()
    assert not pose.exists() and log.lines == []


def test_the_source_check_is_due_at_exactly_one_period():
    now = [0.0]
    sup, _log = supervisor(RecordingDriver(DriverState.ENABLED), clock=lambda: now[0])
    assert sup.source_check_due()
    now[0] = SOURCE_CHECK_PERIOD
    assert sup.source_check_due()


def test_every_rejected_command_is_counted():
    driver = RecordingDriver(DriverState.ENABLED)
    sup, _log = supervisor(driver)
    for _ in range(3):
        assert sup.command(JOINTS, [1.0], [], [], age=0.0) is False
    assert driver.counters.rejected_commands == 3


def test_a_command_with_velocities_passes_them_on():
    driver = RecordingDriver(DriverState.ENABLED)
    sup, _log = supervisor(driver)
    assert sup.command(JOINTS, [1.0, 2.0], [0.5, 0.6], [0.1, -0.2], age=0.01) is True
    assert driver.calls == [("set_command", "knee", 1.0, 0.5, 0.1, 0.01),
                            ("set_command", "ankle", 2.0, 0.6, -0.2, 0.01)]


def test_a_command_is_taken_when_any_joint_of_it_is(rig):
    """A known joint before an unknown one: the known one is taken (and written on arrival)."""
    sup, _log = supervisor(rig.driver)
    rig.enable()
    assert sup.command(["knee", "hip"], [1.0, 1.0], [], [], age=0.0) is True
    assert rig.driver.counters.unknown_joints == 1


def test_the_zero_refusal_without_a_lab_file_tells_how_to_zero():
    sup, _log = supervisor(RecordingDriver(), zero_target=None)
    assert sup.zero("inactive") == Outcome(False, (
        "zero refused: no lab exoskeleton_file (the shipped device file is a template), so the "
        "zero would not be recorded and the next start-up would not use it; run exo_can zero "
        "--exoskeleton LAB_FILE --id ID, or start this node with exoskeleton_file:=LAB_FILE"))


def test_a_failed_zero_is_logged_with_why(tmp_path):
    sup, log = supervisor(RecordingDriver(fail={"zero"}), zero_target=tmp_path / "c.yaml")
    sup.zero("inactive")
    assert log.lines == [("error", "zero failed: zero failed by test")]


def test_a_zero_drops_the_old_pose_and_says_each_step(rig, tmp_path):
    """The last clean stop's pose was in the old zero: dropped (else the next start-up would
    see a jump), and the answer and the log say so, step by step."""
    from exo_ros.canbus.homing import read_shutdown_pose

    record, pose = tmp_path / "lab.calibration.yaml", tmp_path / "pose.yaml"
    write_shutdown_pose(pose, {"knee": 0.5, "ankle": -0.1})
    device = types.SimpleNamespace(motors=rig.maps, protocol="ak_mit")
    sup, log = supervisor(rig.driver, device=device, zero_target=record, pose_file=pose)
    outcome = sup.zero("inactive")
    assert read_shutdown_pose(pose) is None  # both joints dropped: the file is gone
    recorded = ("recorded in {}: {} zero_offset +0.0000 rad at pose +0° (replaces the device "
                "file's zero_offset at every start-up)")
    assert outcome == Outcome(True, "zero set on knee, ankle (motors silent ~1 s); " + "; ".join([
        f"dropped knee from {pose} (its pose was in the old zero)", recorded.format(record, "knee"),
        f"dropped ankle from {pose} (its pose was in the old zero)",
        recorded.format(record, "ankle")]) + "; restart the node to use it")
    assert log.lines == [("warning", outcome.message)]


def test_the_cycle_rate_counts_the_last_second_only(rig):
    clock = FakeClock()
    sup, _log = supervisor(rig.driver, clock=clock)
    for _ in range(6):  # 0, 0.3, ..., 1.5 s
        sup.note_cycle()
        clock.advance(0.3)
    clock.advance(-0.3)
    assert _bus(sup)[0].value(BusKey.CYCLE_RATE_HZ) == "4.0"  # 0.6, 0.9, 1.2, 1.5 s


def test_a_motor_record_before_its_first_reply(rig):
    """Connected, nothing heard yet: not a motor without thermal protection (it reports its
    temperature), no error code and no reply age yet."""
    sup, _log = supervisor(rig.driver)
    knee = _bus(sup)[2]
    assert (knee.level, knee.message) == (Level.OK, "ok")
    assert knee.value(MotorKey.ERROR_CODE) == "n/a" and knee.value(MotorKey.REPLY_AGE_MS) == "inf"
    assert knee.value(MotorKey.TEMPERATURE_C) == "n/a"
    assert knee.value(MotorKey.V3_SPEED_UNIT_VERIFIED) == "n/a"  # legacy firmware: no check


def test_a_motor_record_after_its_replies(rig):
    sup, _log = supervisor(rig.driver, clock=rig.clock)
    rig.enable()
    rig.run(0.02, knee=1.0, ankle=0.0)
    rig.clock.advance(0.2)  # 200 ms since the last reply
    knee = _bus(sup)[2]
    assert knee.value(MotorKey.ERROR_CODE) == "0"
    assert knee.value(MotorKey.REPLY_AGE_MS) == "200.0"


def test_a_v3_motor_record_says_whether_its_speed_unit_is_verified():
    maps = knee_ankle_maps()
    maps["knee"] = JointMotorMap(spec=motor_spec("AK80-9", "v3"), joint="knee", can_id=1,
                                 torque_limit=18.0, position_range=(-0.17, 2.79))
    rig = LockstepDriver(maps=maps)
    try:
        sup, _log = supervisor(rig.driver)
        knee, ankle = _bus(sup)[2:]
        assert knee.value(MotorKey.V3_SPEED_UNIT_VERIFIED) == "0"  # not yet
        assert ankle.value(MotorKey.V3_SPEED_UNIT_VERIFIED) == "n/a"
    finally:
        rig.close()


def test_a_reply_exactly_reply_timeout_old_is_still_in_time(rig):
    """As the driver's readings count it fresh (age <= reply_timeout): "no reply" only past."""
    now = 0.0
    sup, _log = supervisor(rig.driver, clock=lambda: now)
    rig.enable()
    rig.run(0.02, knee=1.0, ankle=0.0)
    last = rig.driver.status["knee"].last_reply
    now = last + 0.02
    # the timeout the age is exactly (no float age is exactly 0.02 s at this clock reading)
    rig.driver.config = dataclasses.replace(rig.driver.config, reply_timeout=now - last)
    assert rig.driver.readings(now)["knee"].fresh
    assert _bus(sup)[2].message != "no reply"
    now = math.nextafter(now, math.inf)
    assert not rig.driver.readings(now)["knee"].fresh
    assert _bus(sup)[2].message == "no reply"
