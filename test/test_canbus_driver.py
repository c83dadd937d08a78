"""MotorDriver against emulated AK motors: real encoded frames.

Each fail-safe rule of the driver is provoked here through the emulator's fault injection. The
motors answer inside the bus's `send` (can_fixtures.InlineMotors) and the driver runs on a fake
clock, so each cycle reads the replies to the previous one and no test waits on the wall clock;
a few tests that are about the bus itself (a real one, its reads, its shutdown) keep python-can's
virtual bus with motors on a thread (EmulatedMotors).
"""

import contextlib
import errno
import itertools
import math
import time

import can
import pytest
from can_fixtures import EmulatedMotors, FakeClock, InlineMotors

from exo_ros.canbus.ak_mit import SpecialFrame, special_frame_data
from exo_ros.canbus.driver import (
    DriverConfig,
    DriverFault,
    DriverState,
    ImplausiblePositionError,
    JointReading,
    MotorDriver,
    NewReplies,
    NoReplyError,
)
from exo_ros.canbus.errors import CanbusError
from exo_ros.canbus.joint_map import JointMotorMap

_channels = itertools.count()


def emulated(channel, maps):
    """The motors of ``maps``, emulated on ``channel``."""
    return EmulatedMotors(channel, {m.can_id: m.spec for m in maps.values()})


@pytest.fixture
def maps():
    return {
        "knee": JointMotorMap.from_model("AK70-10", joint="knee", can_id=1, torque_limit=25.0),
        "ankle": JointMotorMap.from_model("AK60-6", joint="ankle", can_id=2, direction=-1,
                                          torque_limit=15.0),
    }


def inline(maps, config=None, **kwargs):
    """(driver, motors): the motors of ``maps`` answering inside ``send``, on a fake clock.
    The start-up wait is short: an answer is there before ``send`` returns."""
    clock = FakeClock()
    motors = InlineMotors({m.can_id: m.spec for m in maps.values()}, clock)
    driver = MotorDriver(motors, maps, config=config or DriverConfig(startup_timeout=0.05),
                         clock=clock, **kwargs)
    return driver, motors


@pytest.fixture
def rig(maps):
    config = DriverConfig(reply_timeout=0.02, command_timeout=0.05, ramp_time=0.2,
                          startup_timeout=0.05)
    driver, motors = inline(maps, config, effort_limits={"knee": 12.0})
    yield driver, motors
    driver.close()


def run_cycles(driver, seconds, command=None, period=0.002):
    """`seconds` of cycles every `period`, with `command` (joint → effort) set before each: on
    the driver's fake clock (advanced), or on the wall clock (slept) for a real-time one."""
    readings = None
    fake = hasattr(driver.clock, "advance")
    end = (driver.clock.t if fake else time.monotonic()) + seconds
    while (driver.clock.t if fake else time.monotonic()) < end - 1e-9:
        if command:
            for joint, effort in command.items():
                driver.set_command(joint, effort)
        readings = driver.cycle()
        if fake:
            driver.clock.advance(period)
        else:
            time.sleep(period)
    return readings


def test_check_motors_answers(rig):
    driver, motors = rig
    status = driver.check_motors()
    assert all(st.received >= 1 for st in status.values())
    assert not any(e.motor_mode for e in motors.emulators.values())  # left in rest mode
    for can_id in (1, 2):  # a zero command before the exit: nothing held from before
        cmd = motors.last_command(can_id)
        assert (cmd.kp, cmd.kd) == (0.0, 0.0) and abs(cmd.t_ff) < 0.02
        assert motors.frames_to(can_id)[-1] == special_frame_data(SpecialFrame.EXIT_MOTOR_MODE)
    assert driver.counters.send_errors == 0 and driver.fault is None
    assert driver.state is DriverState.CONNECTED


def test_check_motors_names_the_silent_motor(rig):
    driver, motors = rig
    motors.emulators[2].drop_replies = True
    with pytest.raises(NoReplyError, match=r"ankle \(id 2\).*MIT mode and firmware"):
        driver.check_motors()


def ranged(maps, knee=(-0.17, 2.79)):
    """`maps` with a mechanical range on the knee."""
    from dataclasses import replace

    return {**maps, "knee": replace(maps["knee"], position_range=knee)}


@pytest.mark.parametrize("knee_position", [2.79 + 0.7, -0.17 - 0.7])  # a 40° zero shift
def test_reading_outside_the_mechanical_range_is_refused_at_start_up(maps, knee_position):
    """A lost zero makes the knee read a pose the frame cannot take: configure and activate
    both refuse with what to do, and the motors are left out of motor mode."""
    driver, motors = inline(ranged(maps))
    motors.positions[1] = knee_position
    try:
        for step in (driver.check_motors, driver.enable):
            with pytest.raises(ImplausiblePositionError, match=(
                    r"knee \(id 1\) reads -?\d+\.\d°, outside the frame's mechanical range "
                    r"-10°..160° .*exo_can zero --id 1")):
                step()
            assert driver.state is not DriverState.ENABLED
            assert not any(e.motor_mode for e in motors.emulators.values())
        motors.positions[1] = 1.0  # re-zeroed: a real pose again
        driver.enable()
        assert driver.state is DriverState.ENABLED
    finally:
        driver.close()


def test_enable_ramps_torque_from_zero(rig):
    driver, motors = rig
    driver.enable()
    assert driver.state is DriverState.ENABLED
    driver.set_command("knee", 10.0)
    driver.cycle()
    first = motors.last_command(1)
    assert first is not None and abs(first.t_ff) < 1.0  # no kick on enable
    run_cycles(driver, 0.4, {"knee": 10.0, "ankle": 2.0})
    assert motors.last_command(1).t_ff == pytest.approx(10.0, abs=0.02)
    # direction −1 applied in the one mapping function
    assert motors.last_command(2).t_ff == pytest.approx(-2.0, abs=0.02)


def test_effort_limited_by_patient_and_device(rig):
    driver, motors = rig
    driver.enable()
    run_cycles(driver, 0.35, {"knee": 40.0, "ankle": -40.0})
    assert motors.last_command(1).t_ff == pytest.approx(12.0, abs=0.02)  # patient max_effort
    assert motors.last_command(2).t_ff == pytest.approx(15.0, abs=0.02)  # device limit, sign −1


def test_command_timeout_gives_zero_torque(rig):
    driver, motors = rig
    driver.enable()
    run_cycles(driver, 0.3, {"knee": 8.0, "ankle": 1.0})
    assert not driver.command_stale
    run_cycles(driver, 0.12)  # nothing fresh for longer than command_timeout
    assert driver.command_stale
    assert driver.counters.command_timeouts >= 1  # one per stale transition (load adds more)
    cmd = motors.last_command(1)
    assert (cmd.t_ff, cmd.kp, cmd.kd) == pytest.approx((0.0, 0.0, 0.0), abs=0.01)
    assert driver.state is DriverState.ENABLED  # not latched: fresh commands resume


def test_enabling_does_not_feed_the_watchdog(rig):
    driver, _motors = rig
    driver.set_command("knee", 8.0)  # arrives before enable
    driver.enable()
    driver.cycle()
    assert driver.command_stale


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_nonfinite_commands_rejected(rig, bad):
    driver, _ = rig
    assert not driver.set_command("knee", bad)
    assert not driver.set_command("knee", 1.0, position=bad)
    assert driver.counters.nonfinite_commands == 2
    assert driver.commands["knee"].effort == 0.0


def test_unknown_joint_rejected(rig):
    driver, _ = rig
    assert not driver.set_command("hip", 1.0)
    assert driver.counters.unknown_joints == 1


def test_reply_timeout_latches_and_zeroes_all(rig):
    driver, motors = rig
    driver.enable()
    run_cycles(driver, 0.3, {"knee": 6.0, "ankle": 1.0})
    motors.emulators[2].drop_replies = True
    run_cycles(driver, 0.3, {"knee": 6.0, "ankle": 1.0})
    assert driver.state is DriverState.FAULT
    assert driver.fault is DriverFault.REPLY_TIMEOUT and "ankle" in driver.fault_detail
    assert motors.last_command(1).t_ff == pytest.approx(0.0, abs=0.01)  # the other motor too
    motors.emulators[2].drop_replies = False
    run_cycles(driver, 0.1, {"knee": 6.0, "ankle": 1.0})
    assert driver.state is DriverState.FAULT  # no silent recovery
    driver.reset()
    assert driver.state is DriverState.ENABLED


def test_host_stall_is_not_a_lost_motor(rig):
    """MIT motors answer commands only: a pause of the host's own loop (GC, scheduler) longer
    than reply_timeout must not read as a silent motor."""
    driver, _ = rig
    driver.enable()
    run_cycles(driver, 0.2, {"knee": 3.0, "ankle": 0.0})
    driver.clock.advance(3 * driver.config.reply_timeout)  # the host stalls; nothing was sent
    run_cycles(driver, 0.1, {"knee": 3.0, "ankle": 0.0})
    assert driver.state is DriverState.ENABLED and driver.fault is None


def test_fatal_error_code_exits_motor_mode(rig):
    driver, motors = rig
    driver.enable()
    run_cycles(driver, 0.1, {"knee": 3.0, "ankle": 0.0})
    motors.emulators[1].error_code = 2  # over-current
    run_cycles(driver, 0.05, {"knee": 3.0, "ankle": 0.0})
    assert driver.fault is DriverFault.MOTOR_ERROR
    assert not motors.emulators[1].motor_mode and not motors.emulators[2].motor_mode


def test_under_voltage_latches_zero_torque_in_motor_mode(rig):
    """Under-voltage (code 4) is not fatal for the motor, but no check may only warn: zero
    torque on every motor, latched; motor mode kept so the motors are still read
    (test_canbus_driver_safety.py decodes the frames)."""
    driver, motors = rig
    driver.enable()
    motors.emulators[1].error_code = 4
    run_cycles(driver, 0.05, {"knee": 3.0, "ankle": 0.0})
    assert driver.state is DriverState.FAULT and driver.fault is DriverFault.MOTOR_ERROR
    assert "error code 4 (under voltage)" in driver.fault_detail
    assert motors.emulators[1].motor_mode


def test_temperature_derates_then_faults(rig):
    driver, motors = rig
    driver.enable()
    motors.emulators[1].temperature_override_c = 70.0  # halfway between 60 and 80
    run_cycles(driver, 0.35, {"knee": 10.0, "ankle": 0.0})
    # The torque limit (12 N·m for this patient) is derated to half: 10 N·m asked, 6 given.
    assert motors.last_command(1).t_ff == pytest.approx(6.0, abs=0.1)
    motors.emulators[1].temperature_override_c = 85.0
    run_cycles(driver, 0.05, {"knee": 10.0, "ankle": 0.0})
    assert driver.fault is DriverFault.OVER_TEMPERATURE


def test_estop_latched_until_reenabled(rig):
    driver, motors = rig
    driver.enable()
    run_cycles(driver, 0.1, {"knee": 5.0, "ankle": 0.0})
    driver.estop()  # a controlled stop first (test_canbus_driver_safety.py), then exit
    assert driver.fault is DriverFault.ESTOP and driver.state is DriverState.STOPPING
    run_cycles(driver, 0.7, {"knee": 5.0, "ankle": 0.0})  # at rest: ends after 0.5..0.8 s
    assert not motors.emulators[1].motor_mode
    run_cycles(driver, 0.05, {"knee": 5.0, "ankle": 0.0})
    assert driver.state is DriverState.FAULT
    driver.disable()
    driver.enable()
    assert driver.state is DriverState.ENABLED and driver.fault is None


def test_foreign_and_malformed_frames_counted(rig, maps):
    driver, motors = rig
    driver.enable()
    for msg in (
        can.Message(arbitration_id=0x123, data=b"\x01\x02"),
        can.Message(arbitration_id=0, data=b"\x01\x02\x03"),  # our reply id, wrong DLC
        can.Message(arbitration_id=0, data=b"\x09" + bytes(7)),  # unknown motor in D0
        can.Message(arbitration_id=0x18FF0001, data=bytes(8), is_extended_id=True),
    ):
        motors.inject(msg)
    driver.cycle()
    assert driver.counters.foreign_frames >= 4
    assert driver.state is DriverState.ENABLED


def test_own_frames_echoed_back_are_not_replies(maps):
    """udp_multicast delivers a sender's own frames: a command must never read as a reply."""
    driver, motors = inline(maps)
    motors.echo = True
    try:
        driver.enable()
        # A command whose first byte is the motor's own id (p_des ≈ −12.4 rad) would parse as
        # a reply from that motor if the echo were not recognised.
        driver.commands["knee"].received_at = driver.clock()
        driver.commands["knee"].position = -12.4
        driver.gains["knee"] = (1.0, 0.0)
        run_cycles(driver, 0.05, {"ankle": 0.0})
        assert driver.counters.echoed_frames > 0
        assert driver.status["knee"].position == pytest.approx(0.0, abs=1e-3)
    finally:
        driver.close()


class FailingBus(can.BusABC):
    """A bus whose send fails like a full SocketCAN queue."""

    def __init__(self):
        super().__init__(channel="failing")

    def send(self, msg, timeout=None):
        raise can.CanOperationError("Failed to transmit: No buffer space available",
                                    error_code=errno.ENOBUFS)

    def _recv_internal(self, timeout):
        return None, False


def test_send_error_is_a_fault_not_a_traceback(maps):
    driver = MotorDriver(FailingBus(), maps, config=DriverConfig(startup_timeout=0.05))
    with pytest.raises(NoReplyError, match="ENOBUFS"):
        driver.enable()
    # A send failure in the middle of a session, with the motors otherwise healthy:
    driver.fault = None
    driver.state = DriverState.ENABLED
    for st in driver.status.values():
        st.last_reply = time.monotonic()
    driver.set_command("knee", 1.0)
    driver.cycle()
    assert driver.fault is DriverFault.BUS_ERROR
    assert "ENOBUFS" in driver.fault_detail
    assert driver.counters.send_errors >= 1
    driver.close()
    driver.close()  # idempotent


def test_zero_refused_while_enabled(rig):
    driver, motors = rig
    driver.enable()
    with pytest.raises(CanbusError, match=r"^refusing to set zero while motors are enabled$"):
        driver.zero()
    driver.disable()
    with pytest.raises(CanbusError, match=r"^unknown joint 'hip'$"):
        driver.zero("hip")
    assert driver.zero("knee") == ["knee"]
    now = driver.clock.t
    # The emulated firmware takes the zero and is silent for a while afterwards.
    assert motors.emulators[1].is_silent(now) and not motors.emulators[2].is_silent(now)
    assert motors.frames_to(1)[-1] == special_frame_data(SpecialFrame.SET_ZERO)
    assert driver.zero() == ["knee", "ankle"]
    assert motors.frames_to(2)[-1] == special_frame_data(SpecialFrame.SET_ZERO)
    assert driver.fault is None and driver.counters.send_errors == 0


def test_close_exits_motor_mode(rig):
    driver, motors = rig
    driver.enable()
    run_cycles(driver, 0.05, {"knee": 2.0, "ankle": 0.0})
    driver.close()
    assert not any(e.motor_mode for e in motors.emulators.values())


def test_readings_report_joint_units(rig, maps):
    driver, motors = rig
    motors.positions[1] = 0.7
    motors.positions[2] = 0.3
    driver.enable()
    readings = run_cycles(driver, 0.05)
    assert readings["knee"].position == pytest.approx(0.7, abs=1e-3)
    assert readings["ankle"].position == pytest.approx(-0.3, abs=1e-3)  # direction −1
    assert readings["knee"].fresh


def test_bus_load_estimate(rig):
    """Load = (frames sent + received in the last second) × bits per frame / bitrate."""
    from exo_ros.canbus.driver import FRAME_BITS

    driver, _ = rig
    driver.enable()
    run_cycles(driver, 0.3, {"knee": 1.0, "ankle": 0.0}, period=0.001)
    frames = sum(st.sent + st.received for st in driver.status.values())
    assert frames > 20
    assert driver.bus_load(1_000_000) == pytest.approx(frames * FRAME_BITS / 1e6, rel=0.05)
    assert driver.bus_load(500_000) == pytest.approx(2 * driver.bus_load(1_000_000), rel=0.05)


def _bus_is_closed(bus: can.BusABC) -> bool:
    """A shut-down python-can bus refuses to send."""
    try:
        bus.send(can.Message(arbitration_id=0x7FF, data=bytes(8), is_extended_id=False))
    except can.CanOperationError:
        return True
    return False


@pytest.mark.parametrize("body_raises", [False, True])
def test_with_block_stops_the_motors_and_closes_the_bus(maps, body_raises):
    channel = f"driver-test-{next(_channels)}"
    motors = emulated(channel, maps)
    host = can.Bus(interface="virtual", channel=channel)
    try:
        with contextlib.suppress(RuntimeError), MotorDriver(host, maps, config=DriverConfig(
                reply_timeout=0.1, startup_timeout=0.5)) as driver:
            driver.enable()
            run_cycles(driver, 0.05, {"knee": 1.0, "ankle": 0.0})
            if body_raises:
                raise RuntimeError("the caller failed mid-session")
        assert driver.state is DriverState.CLOSED and _bus_is_closed(host)
        time.sleep(0.02)
        assert not any(e.motor_mode for e in motors.emulators.values())
    finally:
        motors.close()


# ----- DriverConfig: every watchdog and limit at and just outside its bounds ------------------

_EPS = 1e-9
#: (settings, what the message says). Each bound at exactly its value is accepted below.
_REFUSED = [
    *[({name: value}, rf"^{name}={value!r} must be in \(0, 2\] s$")
      for name in ("reply_timeout", "command_timeout", "startup_timeout")
      for value in (0.0, -0.01, 2.0 + 1e-6, math.nan, math.inf)],
    *[({"ramp_time": value}, rf"^ramp_time={value!r} must be in \[0.05, 10\] s: 0 would step "
       "the torque on at every enable$") for value in (0.05 - _EPS, 10.0 + 1e-6, math.nan)],
    ({"temperature_soft_c": 20.0 - _EPS},
     r"^temperature_soft_c=19.99.* must be in \[20, 120\] °C$"),
    ({"temperature_soft_c": 120.0 + 1e-6, "temperature_hard_c": 125.0},
     r"^temperature_soft_c=120.0.* must be in \[20, 120\] °C$"),
    ({"temperature_soft_c": math.inf}, r"^temperature_soft_c=inf must be in \[20, 120\] °C$"),
    ({"temperature_hard_c": 25.0 - _EPS, "temperature_soft_c": 20.0},
     r"^temperature_hard_c=24.99.* must be in \[25, 130\] °C$"),
    ({"temperature_hard_c": 130.0 + 1e-6},
     r"^temperature_hard_c=130.0.* must be in \[25, 130\] °C$"),
    ({"temperature_hard_c": math.nan}, r"^temperature_hard_c=nan must be in \[25, 130\] °C$"),
    ({"temperature_soft_c": 80.0}, r"^temperature_soft_c must be below temperature_hard_c$"),
    ({"temperature_startup_min_c": 50.0},
     r"^start-up temperature window 50.0..50.0 °C must be increasing and end at or below "
     r"temperature_hard_c$"),
    ({"temperature_startup_max_c": 80.0 + 1e-6}, r"^start-up temperature window 5.0..80.0"),
    ({"temperature_startup_min_c": math.nan}, r"^start-up temperature window nan..50.0"),
    ({"temperature_startup_min_c": -math.inf}, r"^start-up temperature window -inf..50.0"),
    ({"temperature_startup_max_c": math.nan}, r"^start-up temperature window 5.0..nan"),
    ({"temperature_lost_derate": 0.9 + 1e-6},
     r"^temperature_lost_derate=0.90.* must be in \[0, 0.9\]: a motor whose temperature is no "
     "longer read must not keep its full torque$"),
    ({"temperature_lost_derate": -_EPS}, r"^temperature_lost_derate=-1e-09 must be in \[0, 0.9\]"),
    *[({"stop_time": value}, rf"^stop_time={value!r} must be in \(0, 5\] s$")
      for value in (0.0, 5.0 + 1e-6, math.nan)],
    *[({"stop_torque_floor": value}, rf"^stop_torque_floor={value!r} must be in \[0, 5\] N·m$")
      for value in (-_EPS, 5.0 + 1e-6, math.nan)],
    *[({"stop_support_time": value, "stop_time": 3.0},
       rf"^stop_support_time={value!r} must be in \[0, stop_time=3\) s: the support has to fade "
       "before the stop ends, or the leg is dropped from a held pose$")
      for value in (-_EPS, 3.0, math.inf)],
]


@pytest.mark.parametrize(("settings", "message"), _REFUSED,
                         ids=[",".join(f"{k}={v}" for k, v in s.items()) for s, _ in _REFUSED])
def test_config_refuses_each_setting_just_outside_its_bounds(settings, message):
    with pytest.raises(ValueError, match=message):
        DriverConfig(**settings)


@pytest.mark.parametrize("settings", [
    {"reply_timeout": 2.0, "command_timeout": 2.0, "startup_timeout": 2.0},
    {"reply_timeout": 1e-6, "command_timeout": 1e-6, "startup_timeout": 1e-6},
    {"ramp_time": 0.05}, {"ramp_time": 10.0},
    {"temperature_soft_c": 20.0, "temperature_hard_c": 25.0, "temperature_startup_max_c": 25.0},
    {"temperature_soft_c": 120.0, "temperature_hard_c": 130.0},
    {"temperature_soft_c": 79.9, "temperature_hard_c": 80.0},
    {"temperature_startup_min_c": 49.9, "temperature_startup_max_c": 80.0},
    {"temperature_lost_derate": 0.0}, {"temperature_lost_derate": 0.9},
    {"stop_time": 5.0, "stop_support_time": 4.9}, {"stop_time": 1e-6, "stop_support_time": 0.0},
    {"stop_torque_floor": 0.0}, {"stop_torque_floor": 5.0},
], ids=lambda s: ",".join(f"{k}={v}" for k, v in s.items()))
def test_config_accepts_each_bound_itself(settings):
    config = DriverConfig(**settings)
    assert all(getattr(config, k) == v for k, v in settings.items())


# ----- NewReplies: each reply goes out once, the joints together ------------------------------

def _replies(counts, fresh=True):
    """A driver stand-in with these reply counts, and its readings (all `fresh` or not)."""
    import types

    status = {j: types.SimpleNamespace(received=n) for j, n in counts.items()}
    reading = JointReading(0.1, 0.0, 0.0, fresh)
    return types.SimpleNamespace(status=status), dict.fromkeys(counts, reading)


def test_new_replies_of_every_joint_go_out_at_once_and_only_once():
    driver, readings = _replies({"knee": 1, "ankle": 1})
    new = NewReplies()
    assert [j for j, _ in new.take(driver, readings)] == ["knee", "ankle"]
    assert new.take(driver, readings) == []  # the same replies: nothing
    driver.status["knee"].received = driver.status["ankle"].received = 2
    assert [j for j, _ in new.take(driver, readings)] == ["knee", "ankle"]


def test_new_replies_of_some_joints_are_held_back_once():
    driver, readings = _replies({"knee": 0, "ankle": 0})
    new = NewReplies()
    assert new.take(driver, readings) == []  # nothing yet (a fresh flag alone is not a reply)
    driver.status["knee"].received = 1
    assert new.take(driver, readings) == []  # held: the ankle's reply is on its way
    assert [j for j, _ in new.take(driver, readings)] == ["knee"]  # it was not: as it is
    driver.status["knee"].received = 2
    assert new.take(driver, readings) == []  # held again, once
    driver.status["ankle"].received = 1
    assert [j for j, _ in new.take(driver, readings)] == ["knee", "ankle"]


def test_new_replies_leave_out_joints_that_are_not_fresh():
    driver, readings = _replies({"knee": 1, "ankle": 1})
    readings["ankle"] = JointReading(0.2, 0.0, 0.0, False)
    new = NewReplies()
    assert new.take(driver, readings) == []
    assert new.take(driver, readings) == [("knee", readings["knee"])]
    driver, stale = _replies({"knee": 3, "ankle": 3}, fresh=False)
    assert NewReplies().take(driver, stale) == []


class SetClock:
    """A clock that reads exactly what the test set (bucket and window edges hit exactly)."""

    def __init__(self, t=0.0):
        self.t = t

    def __call__(self):
        return self.t


def test_bus_load_counts_frames_in_tenth_second_buckets_over_one_second(maps):
    """Frames are counted in buckets that start at a frame and last 0.1 s; the load is every
    bucket that started at most 1 s ago (its edge included), × bits per frame / bitrate."""
    from exo_ros.canbus.driver import FRAME_BITS

    clock = SetClock()
    driver = MotorDriver(can.Bus(interface="virtual", channel=f"load-{next(_channels)}"), maps,
                         clock=clock)
    load = {}
    try:
        for t in (0.0, 0.05, 0.1, 1.0):  # set-zero: one frame per motor, no reply expected
            clock.t = t
            driver.zero()
        for t in (1.0, 1.05, 1.5, 2.0, 2.5):
            clock.t = t
            load[t] = driver.bus_load(1_000_000) * 1e6 / FRAME_BITS
        assert driver.bus_load(500_000) == 0.0
        clock.t = 1.0
        assert driver.bus_load(500_000) == pytest.approx(2 * 8 * FRAME_BITS / 1e6)
        clock.t = 1.25  # a frame later than 1 s after the first buckets: they are dropped
        driver.zero()
        assert driver.bus_load(1_000_000) * 1e6 / FRAME_BITS == pytest.approx(4)  # 1.0, 1.25
        clock.t = 100.0  # far later: one bucket, then another 0.5 s on, both counted
        driver.zero()
        clock.t = 100.5
        driver.zero()
        assert driver.bus_load(1_000_000) * 1e6 / FRAME_BITS == pytest.approx(4)
    finally:
        driver.close()
    # 0.0 holds 4 frames (0.05 joins it), 0.1 (exactly 0.1 later) starts a bucket of 2, 1.0
    # another of 2 (the one at 0.0 is exactly 1 s old then: still counted).
    assert load == pytest.approx({1.0: 8, 1.05: 4, 1.5: 2, 2.0: 2, 2.5: 0})


def test_a_bucket_leaves_the_load_window_with_the_frames_it_took_in(maps):
    """Far from t = 0 (a monotonic clock in a long session): a frame 62.5 ms after a bucket
    began joins it, and leaves the one-second window with it, 1 s after the bucket began."""
    from exo_ros.canbus.driver import FRAME_BITS

    clock = SetClock(64.0)
    driver = MotorDriver(_bus(), maps, clock=clock)
    try:
        driver.zero()  # set-zero: one frame per motor, no reply expected
        clock.t = 64.0625
        driver.zero()
        clock.t = 64.96875
        assert driver.bus_load(1_000_000) * 1e6 / FRAME_BITS == pytest.approx(4)
        clock.t = 65.03125  # the bucket began 1.03 s ago: all four frames are out
        assert driver.bus_load(1_000_000) == 0.0
    finally:
        driver.close()


# ----- construction: the limits each joint ends up with ---------------------------------------

def _bus():
    return can.Bus(interface="virtual", channel=f"ctor-{next(_channels)}")


def test_each_joint_gets_the_lower_torque_limit_and_the_patient_or_frame_range(maps):
    from dataclasses import replace

    from exo_ros.canbus.protocol import get_protocol

    maps = {**maps, "knee": replace(maps["knee"], position_range=(-0.17, 2.79))}
    protocol = get_protocol("ak_mit", {m.can_id: m.spec for m in maps.values()})
    driver = MotorDriver(_bus(), maps, protocol=protocol,
                         effort_limits={"knee": 30.0, "ankle": 9.0},
                         position_limits={"ankle": (-0.5, 0.3)})
    try:
        assert driver.protocol is protocol
        assert driver.effort_limit == {"knee": 25.0, "ankle": 9.0}  # device 25, patient 9
        assert driver.position_limit == {"knee": (-0.17, 2.79), "ankle": (-0.5, 0.3)}
        assert driver.gains == {"knee": (0.0, 0.0), "ankle": (0.0, 0.0)}
        # The e-stop's damping: knee 8 N·m·s/rad capped at what the kd field carries (5).
        assert driver.stop_damping == {"knee": 5.0, "ankle": 1.0}
        assert driver.state is DriverState.CONNECTED and driver.fault is None
        # Each motor's status names its joint and id (what the diagnostics report it as).
        assert [(st.joint, st.can_id) for st in driver.status.values()] == [
            ("knee", 1), ("ankle", 2)]
    finally:
        driver.close()
    driver = MotorDriver(_bus(), maps, gains={"knee": (50.0, 1.0)}, stop_damping={"ankle": 0.5})
    try:
        assert driver.effort_limit == {"knee": 25.0, "ankle": 15.0}
        assert driver.position_limit["ankle"] == (-math.inf, math.inf)
        assert driver.gains == {"knee": (50.0, 1.0), "ankle": (0.0, 0.0)}
        assert driver.stop_damping == {"knee": 5.0, "ankle": 0.5}
    finally:
        driver.close()


def test_a_joint_with_no_default_stop_damping_gets_one_and_its_gear_widens_the_cap():
    """Joint damping = motor kd × gear² × torque scale: a 3:1 reduction carries 9 × 5."""
    hip = JointMotorMap.from_model("AK70-10", joint="hip", can_id=3, torque_limit=25.0,
                                   joint_gear=3.0)
    driver = MotorDriver(_bus(), {"hip": hip}, stop_damping={"hip": 60.0})
    try:
        assert driver.stop_damping == {"hip": 45.0}
    finally:
        driver.close()
    driver = MotorDriver(_bus(), {"hip": hip})
    try:
        assert driver.stop_damping == {"hip": 1.0}
    finally:
        driver.close()
    # A torque scale of 1.25 (the output is 1.25 × what the firmware reports) widens it too.
    scaled = JointMotorMap.from_model("AK70-10", joint="hip", can_id=3, torque_limit=25.0,
                                      joint_gear=3.0, torque_scale=1.25)
    driver = MotorDriver(_bus(), {"hip": scaled}, stop_damping={"hip": 60.0})
    try:
        assert driver.stop_damping == {"hip": pytest.approx(5.0 * 9.0 * 1.25)}
    finally:
        driver.close()


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"position_limits": {"ankle": (0.3, 0.3)}},
     r"^position limits of ankle must be increasing, got \(0.3, 0.3\)$"),
    ({"position_limits": {"knee": (1.0, -1.0)}},
     r"^position limits of knee must be increasing, got \(1.0, -1.0\)$"),
    ({"stop_damping": {"knee": -0.1}}, r"^stop damping of knee must be >= 0, got -0.1$"),
    ({"stop_damping": {"ankle": math.nan}}, r"^stop damping of ankle must be >= 0, got nan$"),
])
def test_inconsistent_limits_are_refused_at_construction(maps, kwargs, message):
    with pytest.raises(ValueError, match=message):
        MotorDriver(_bus(), maps, **kwargs)


def test_zero_stop_damping_is_allowed(maps):
    driver = MotorDriver(_bus(), maps, stop_damping={"knee": 0.0})
    try:
        assert driver.stop_damping["knee"] == 0.0
    finally:
        driver.close()


def test_the_wrong_profile_probe_waits_at_most_a_fifth_of_a_second(maps):
    """Legacy motors, a driver set for V3 (a real bus, whose reads block): after the
    start-up wait (0.5 s) the probe in the other profile ends as soon as every motor
    answered, and waits at most 0.2 s for one that never does."""
    from can_fixtures import shipped_device

    v3 = shipped_device("v3").motors
    legacy = shipped_device("legacy").motors
    channel = f"driver-probe-{next(_channels)}"
    motors = emulated(channel, legacy)
    driver = MotorDriver(can.Bus(interface="virtual", channel=channel), v3,
                         config=DriverConfig(startup_timeout=0.5))
    try:
        spent = {}
        for silent in (False, True):
            motors.emulators[2].drop_replies = silent
            start = time.monotonic()
            with pytest.raises(NoReplyError, match=r"knee \(id 1\) answers with legacy frames"):
                driver.check_motors()
            spent[silent] = time.monotonic() - start
        assert 0.5 <= spent[False] < 0.65  # all found: no wait past the start-up timeout
        assert 0.7 <= spent[True] < 0.9  # 0.5 s + at most 0.2 s for the ankle
    finally:
        driver.close()
        motors.close()
