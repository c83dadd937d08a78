"""canbus.driver at its edges: set zero's frames, the config's bounds, the enable ramp, the
clamp and miss counters, an e-stop on a latched fault.

Tests run `MotorDriver` against the emulated motors on a python-can `virtual` bus with a
fake clock, lock-step (the same scheme as test_canbus_driver_safety.py), and decode the frames the
motors received. Frames that need no reply (set zero) are captured with a second `virtual` bus
on the same channel. The driver node's refusals are unit tests of its supervisor
(test_canbus_supervisor.py), the controller's ~/reset of its runtime (test_control_runtime.py):
no rclpy init, no process, no spin.

Driver faults are compared by name (``fault.name == "ESTOP"``): the driver's enum is being
renamed.
"""

from __future__ import annotations

import math

import pytest
from can_fixtures import LockstepDriver
from paths import PATIENTS

from exo_ros.canbus.driver import DriverConfig, DriverState
from exo_ros.patient import load_patient_file

KNEE, ANKLE = 1, 2
KNEE_LIMIT = LockstepDriver.KNEE_LIMIT
SET_ZERO = bytes.fromhex("FFFFFFFFFFFFFFFE")
LIGHT = load_patient_file(PATIENTS / "subject2_65kg_170cm.yaml")


# ----- driver rig ------------------------------------------------------------------------------

class Rig(LockstepDriver):
    """Driver + emulated motors + fake clock + a sniffer bus on the same channel."""

    def __init__(self, config=None, **driver_kwargs):
        super().__init__(sniff=True, config=config, **driver_kwargs)


@pytest.fixture
def rig():
    r = Rig()
    yield r
    r.close()


def zero_torque(cmd):
    return cmd.kp == 0.0 and cmd.kd == 0.0 and abs(cmd.t_ff) < 0.02


# ----- set zero: the frame actually goes out -----------------------------------------------

def test_zero_sends_the_set_zero_frame_to_each_motor(rig):
    rig.sniffed()
    assert rig.driver.zero() == ["knee", "ankle"]
    frames = [(m.arbitration_id, bytes(m.data), m.is_extended_id) for m in rig.sniffed()]
    assert frames == [(KNEE, SET_ZERO, False), (ANKLE, SET_ZERO, False)]
    assert rig.driver.zero("ankle") == ["ankle"]
    assert [(m.arbitration_id, bytes(m.data)) for m in rig.sniffed()] == [(ANKLE, SET_ZERO)]


def test_zero_refused_while_enabled_sends_no_set_zero_frame(rig):
    rig.enable()
    rig.sniffed()
    with pytest.raises(Exception, match="refusing to set zero"):
        rig.driver.zero()
    assert SET_ZERO not in [bytes(m.data) for m in rig.sniffed()]


# ----- DriverConfig: every field's bounds -----------------------------------------------------

@pytest.mark.parametrize(("field", "ok", "bad"), [
    ("reply_timeout", [1e-4, 2.0], [0.0, -0.01, 2.01, math.nan, math.inf]),
    ("command_timeout", [1e-4, 2.0], [0.0, 2.01, math.nan, math.inf]),
    ("startup_timeout", [1e-4, 2.0], [0.0, 2.01, math.nan, math.inf]),
    # 0 would step the torque on at every enable (issue 17): refused.
    ("ramp_time", [0.05, 10.0], [0.0, 0.049, -0.01, 10.01, math.nan, math.inf]),
    ("stop_time", [1e-3, 5.0], [0.0, 5.01, math.nan, math.inf]),
    ("stop_torque_floor", [0.0, 5.0], [-0.01, 5.01, math.nan, math.inf]),
    # The gravity support must fade before the stop ends (stop_time 3 s by default).
    ("stop_support_time", [0.0, 2.99], [-0.01, 3.0, math.nan, math.inf]),
])
def test_driver_config_bounds_of_every_timing_field(field, ok, bad):
    other = {} if field == "stop_support_time" else {"stop_support_time": 0.0}
    for value in ok:
        assert getattr(DriverConfig(**{field: value, **other}), field) == value
    for value in bad:
        with pytest.raises(ValueError, match=field):
            DriverConfig(**{field: value, **other})


@pytest.mark.parametrize("kwargs", [
    dict(temperature_soft_c=80.0, temperature_hard_c=80.0),  # soft must be below hard
    dict(temperature_soft_c=90.0),
    dict(temperature_soft_c=math.nan),
    dict(temperature_hard_c=math.nan),
    dict(temperature_startup_min_c=50.0, temperature_startup_max_c=50.0),  # must increase
    dict(temperature_startup_max_c=80.5),  # must end at or below temperature_hard_c
    dict(temperature_startup_min_c=math.nan),
    dict(temperature_startup_min_c=-math.inf),
])
def test_driver_config_temperature_bounds(kwargs):
    with pytest.raises(ValueError, match="temperature"):
        DriverConfig(**kwargs)
    DriverConfig(temperature_startup_max_c=80.0)  # the window may end at the hard limit


@pytest.mark.parametrize("value", [math.inf, math.nan, 500.0])
def test_driver_config_refuses_a_hard_temperature_that_disables_the_fault(value):
    """It accepted inf (only soft < hard was checked): the over-temperature fault could never
    fire for a core user (the node's parameter range hid it)."""
    with pytest.raises(ValueError, match="temperature_hard_c"):
        DriverConfig(temperature_hard_c=value)


# ----- start-up temperature plausibility: the window's edges ----------------------------------

@pytest.mark.parametrize(("reading", "accepted"), [(5.0, True), (50.0, True), (4.0, False),
                                                   (51.0, False)])
def test_startup_temperature_window_edges_are_inclusive(reading, accepted):
    rig = Rig()
    try:
        rig.motors.emulators[KNEE].temperature_override_c = reading  # 1 °C resolution
        if accepted:
            rig.driver.check_motors()
        else:
            with pytest.raises(Exception, match=r"knee \(id 1\): implausible start-up"):
                rig.driver.check_motors()
    finally:
        rig.close()


# ----- impedance gains scaled by the ramp and by thermal derating ----------------------------

def test_motor_side_gains_follow_the_ramp_and_the_derating():
    """kp = 200 N·m/rad, kd = 1 N·m·s/rad, a 0.02 rad position error: the spring (≤ 4 N·m) never
    reaches the 12 N·m limit, so the gains the motor gets are exactly gain × ramp × derate.
    AK70-10 with joint_gear = torque_scale = 1: motor kp, kd = joint kp, kd (12-bit fields,
    kp LSB 500/4095 = 0.12, kd LSB 5/4095 = 0.0012)."""
    rig = Rig(gains={"knee": (200.0, 1.0)})
    try:
        rig.motors.positions[KNEE] = 1.0
        rig.enable()
        t0 = rig.clock.t  # the driver's enable instant (its last clock read)
        ramps, sent = [], []
        for _ in range(12):
            rig.step(0.02, knee=(0.0, 1.02, 0.0), ankle=0.0)
            x = min(1.0, (rig.clock.t - t0) / 0.2)
            ramps.append(0.5 - 0.5 * math.cos(math.pi * x))
            sent.append(rig.motors.last_command(KNEE))
        assert ramps[0] < 0.05 and 0.4 < ramps[4] < 0.6 and ramps[-1] == 1.0  # the whole ramp
        for ramp, cmd in zip(ramps, sent, strict=True):
            assert cmd.kp == pytest.approx(200.0 * ramp, abs=0.2)
            assert cmd.kd == pytest.approx(1.0 * ramp, abs=0.003)
            assert cmd.p_des == pytest.approx(1.02, abs=1e-3) and abs(cmd.t_ff) < 0.02
        rig.motors.emulators[KNEE].temperature_override_c = 70.0  # derate (80 − 70)/(80 − 60)
        rig.run(0.02, knee=(0.0, 1.02, 0.0), ankle=0.0)
        assert rig.driver.status["knee"].derate == pytest.approx(0.5)
        cmd = rig.motors.last_command(KNEE)
        assert cmd.kp == pytest.approx(100.0, abs=0.2) and cmd.kd == pytest.approx(0.5, abs=0.003)
    finally:
        rig.close()


# ----- the driver's enable ramp: values at quarters of ramp_time ------------------------------

def test_driver_enable_ramp_shape_at_quarters(rig):
    # ramp_time 0.2 s; 10 N·m asked: t_ff = 10 (0.5 − 0.5 cos(πx)) at x = 0, ¼, ½, ¾, 1:
    #   0, 1.4644661, 5, 8.5355339, 10  (t_ff LSB 50/4095 = 0.012 N·m)
    rig.driver.gains["knee"] = (0.0, 0.0)
    rig.enable()
    got = []
    for dt in (0.0, 0.05, 0.05, 0.05, 0.05, 0.05):
        rig.step(dt, knee=10.0, ankle=0.0)
        got.append(rig.motors.last_command(KNEE).t_ff)
    assert got == pytest.approx([0.0, 1.4644661, 5.0, 8.5355339, 10.0, 10.0], abs=0.02)


# ----- counters of MotorStatus --------------------------------------------------------------

def test_clamped_counts_every_limited_command_and_only_those(rig):
    rig.driver.gains["knee"] = (0.0, 0.0)
    rig.enable()
    rig.run(0.3, knee=5.0, ankle=1.0)  # within the limits (the ramp scales limit and command)
    assert rig.driver.status["knee"].clamped == 0 and rig.driver.status["ankle"].clamped == 0
    rig.run(0.02, knee=20.0, ankle=1.0)  # 10 cycles above the 12 N·m limit
    assert rig.driver.status["knee"].clamped == 10
    assert rig.motors.last_command(KNEE).t_ff == pytest.approx(KNEE_LIMIT, abs=0.02)
    rig.run(0.02, knee=(0.0, 3.0, 0.0), ankle=1.0)  # position beyond the range: clipped too
    assert rig.driver.status["knee"].clamped == 20
    rig.run(0.02, knee=5.0, ankle=1.0)
    assert rig.driver.status["knee"].clamped == 20 and rig.driver.status["ankle"].clamped == 0


def test_missed_counts_cycles_without_a_reply(rig):
    rig.enable()
    rig.run(0.02, knee=1.0, ankle=0.0)
    assert rig.driver.status["knee"].missed == 0 and rig.driver.status["ankle"].missed == 0
    rig.motors.emulators[ANKLE].drop_replies = True
    # The first cycle still reads the reply to the previous command; the next 4 get none
    # (5 × 2 ms = 10 ms: below the 20 ms reply_timeout, no fault).
    rig.run(0.01, knee=1.0, ankle=0.0)
    assert rig.driver.state is DriverState.ENABLED
    assert rig.driver.status["ankle"].missed == 4 and rig.driver.status["knee"].missed == 0
    rig.motors.emulators[ANKLE].drop_replies = False
    rig.run(0.01, knee=1.0, ankle=0.0)  # the first of these cycles misses the dropped reply
    assert rig.driver.status["ankle"].missed == 5


# ----- e-stop on top of a latched fault -------------------------------------------------------

@pytest.mark.parametrize("first", ["under_voltage", "reply_timeout"])
def test_driver_estop_on_a_latched_fault_exits_at_once_and_latches_estop(rig, first):
    """A fault that keeps motor mode (zero torque, motors still read), then the e-stop: no
    controlled stop on a faulted bus, motor mode off at once, ESTOP is the latched fault (so
    ~/reset refuses and only re-activation recovers)."""
    rig.driver.gains["knee"] = (0.0, 0.0)
    rig.enable()
    rig.run(0.3, knee=8.0, ankle=2.0)
    if first == "under_voltage":
        rig.motors.emulators[KNEE].error_code = 4
    else:
        rig.motors.emulators[ANKLE].drop_replies = True
    rig.run(0.04, knee=8.0, ankle=2.0)
    assert rig.driver.state is DriverState.FAULT and rig.driver.fault.name != "ESTOP"
    assert rig.motors.emulators[KNEE].motor_mode  # these faults keep motor mode
    since = rig.mark()
    rig.driver.estop()
    rig.settle()
    assert rig.driver.state is DriverState.FAULT and rig.driver.fault.name == "ESTOP"
    rig.run(0.05, knee=8.0, ankle=2.0)
    assert not any(e.motor_mode for e in rig.motors.emulators.values())
    for can_id in (KNEE, ANKLE):
        assert all(zero_torque(c) for c in rig.motors.commands_to(can_id, since))
    assert rig.driver.fault.name == "ESTOP"
