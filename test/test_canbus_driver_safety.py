"""MotorDriver's safety rules from the safety review, on emulated motors with a fake clock.

The emulated motors answer inside the bus's `send` (can_fixtures.InlineMotors); `step`
advances the fake clock and runs one driver cycle, so each cycle sees the replies to the
previous one and no assertion depends on wall-clock timing (nor spends any). Every check decodes
the frames the motors received: what the motor would do, not what the driver says it did.
"""

from __future__ import annotations

import errno
import math
import re
import time
from dataclasses import replace

import can
import pytest
from can_fixtures import (
    FakeClock,
    InlineMotors,
    LockstepDriver,
    SetClock,
    knee_ankle_maps,
    shipped_device,
)

from exo_ros.canbus import ak_v3
from exo_ros.canbus.ak_mit import SpecialFrame, special_frame_data
from exo_ros.canbus.driver import (
    EXIT_RETRIES,
    DriverConfig,
    DriverFault,
    DriverState,
    MotorDriver,
    NoReplyError,
)

KNEE, ANKLE = 1, 2
KNEE_LIMIT = LockstepDriver.KNEE_LIMIT  # the patient's, below the device's 25 N·m
KNEE_RANGE = LockstepDriver.KNEE_RANGE  # the patient's knee range, rad
#: Quantisation of the decoded prediction: kp (0.12 N·m/rad per LSB) over ~1 rad, kd, t_ff.
TOL = 0.15


class Rig(LockstepDriver):
    """The lock-step rig with motors that answer inside `send`: no thread to wait for, no
    wall time spent, every cycle the same on any machine."""

    def __init__(self, **kwargs) -> None:
        super().__init__(inline=True, **kwargs)


@pytest.fixture
def rig():
    r = Rig(gains={"knee": (200.0, 1.0)})
    yield r
    r.close()


def predicted(cmd, position, velocity):
    """Torque the motor produces for a decoded command at its measured state (motor units)."""
    return cmd.kp * (cmd.p_des - position) + cmd.kd * (cmd.v_des - velocity) + cmd.t_ff


# ----- 1. the motor-side impedance is bounded like a pure torque command ---------------------

@pytest.mark.parametrize("outside", [KNEE_RANGE[1] + 2.0, KNEE_RANGE[0] - 2.0])
def test_impedance_far_outside_the_range_stays_within_the_torque_limit(rig, outside):
    """kp = 200 and a position 2 rad outside the patient's range: p_des is clipped into the
    range and the torque the motor will produce (from the decoded frame) fits the limit."""
    rig.motors.positions[KNEE] = 1.0
    rig.enable()
    rig.run(0.3, knee=(0.0, outside, 0.0), ankle=0.0)  # ramp complete
    cmd = rig.last(KNEE)
    assert KNEE_RANGE[0] - 1e-3 <= cmd.p_des <= KNEE_RANGE[1] + 1e-3
    assert abs(predicted(cmd, 1.0, 0.0)) <= KNEE_LIMIT + TOL
    assert abs(predicted(cmd, 1.0, 0.0)) > 0.9 * KNEE_LIMIT  # still pushes, at the limit
    assert rig.driver.status["knee"].clamped > 0


def test_impedance_bound_holds_during_the_ramp_and_under_derating(rig):
    rig.motors.positions[KNEE] = 1.0
    rig.enable()
    for _ in range(100):  # every frame of the ramp
        rig.step(knee=(5.0, KNEE_RANGE[1] + 2.0, 0.0), ankle=0.0)
        bound = KNEE_LIMIT * rig.driver.ramp_factor(rig.clock.t)
        assert abs(predicted(rig.last(KNEE), 1.0, 0.0)) <= bound + TOL
    rig.motors.emulators[KNEE].temperature_override_c = 70.0  # derated to half
    rig.run(0.05, knee=(5.0, KNEE_RANGE[1] + 2.0, 0.0), ankle=0.0)
    assert rig.driver.status["knee"].derate == pytest.approx(0.5)
    assert abs(predicted(rig.last(KNEE), 1.0, 0.0)) <= 0.5 * KNEE_LIMIT + TOL


def test_damping_term_and_feed_forward_are_bounded_together(rig):
    """A fast joint with a damping command and a feed-forward in the same direction: the sum
    of the terms the motor computes stays within the limit."""
    rig.driver.gains["knee"] = (0.0, 5.0)
    rig.motors.positions[KNEE] = 1.0
    rig.motors.velocities[KNEE] = -3.0
    rig.enable()
    rig.run(0.3, knee=(10.0, None, 0.0), ankle=0.0)  # damper +15, feed-forward +10
    assert abs(predicted(rig.last(KNEE), 1.0, -3.0)) <= KNEE_LIMIT + TOL


# ----- 6. e-stop: category-1 controlled stop ----------------------------------------------

# ----- the motor's p_des after the codec's clamp (issue 17, item 4) --------------------------

def test_impedance_bound_uses_the_target_the_motor_receives_after_the_codec_clamp():
    """A zero offset near the field's end (11.5 rad of ±12.5, as `exo_can zero --no-set-zero`
    can record): the knee at 1.2 rad is motor 12.7 rad, a target of 1.3 rad is clamped by the
    codec to 12.5 rad, and the motor's spring pulls back. The torque the motor produces from
    the frame it received (its own law, at its own position) stays within the 12 N·m limit;
    predicted from the unclamped target it was +12 N·m and the motor made about -24."""
    maps = knee_ankle_maps(KNEE, ANKLE)
    maps["knee"] = replace(maps["knee"], zero_offset=11.5)
    rig = Rig(maps=maps, gains={"knee": (200.0, 0.0)})
    try:
        rig.motors.positions[KNEE] = 12.4  # joint 0.9 rad
        rig.enable()
        rig.run(0.3, knee=(0.0, 1.3, None), ankle=0.0)
        for motor in (12.55, 12.65, 12.7):  # across the reply's wrap: the driver unwraps it
            rig.motors.positions[KNEE] = motor
            rig.run(0.01, knee=(0.0, 1.3, None), ankle=0.0)
        assert rig.driver.readings()["knee"].position == pytest.approx(1.2, abs=1e-3)
        cmd = rig.last(KNEE)
        assert cmd.p_des == pytest.approx(12.5, abs=1e-3)  # what the codec made of 12.8
        produced = rig.motors.emulators[KNEE].torque(12.7, 0.0)
        assert abs(produced) <= KNEE_LIMIT + TOL, produced
        assert produced == pytest.approx(rig.driver.status["knee"].commanded_torque, abs=TOL)
    finally:
        rig.close()


def test_the_codec_clamped_target_is_mapped_back_through_the_joint_gear():
    """An external reduction of 2 (motor rad per joint rad) and the zero offset near the
    field's end: a target of 0.6 rad is motor 12.7 rad, clamped to 12.5, so the motor holds
    joint 0.5 rad; from the knee at 0.45 rad the spring (kp 200 N·m/rad at the joint) gives
    200 × 0.05 = 10 N·m, within the 12 N·m limit: nothing else is lowered."""
    maps = knee_ankle_maps(KNEE, ANKLE)
    maps["knee"] = replace(maps["knee"], zero_offset=11.5, joint_gear=2.0)
    rig = Rig(maps=maps, gains={"knee": (200.0, 0.0)})
    try:
        rig.motors.positions[KNEE] = 11.5 + 2.0 * 0.45
        rig.enable()
        rig.run(0.3, knee=(0.0, 0.6, None), ankle=0.0)
        assert rig.driver.readings()["knee"].position == pytest.approx(0.45, abs=1e-3)
        assert rig.driver.status["knee"].commanded_torque == pytest.approx(10.0, abs=0.05)
        assert rig.last(KNEE).p_des == pytest.approx(12.5, abs=1e-3)
    finally:
        rig.close()


# ----- the hard range from the driver's own measurement (issue 17, item 5) -------------------

@pytest.fixture
def ranged_rig():
    """The knee (0..120°) and the ankle (direction -1, -0.5..0.3 rad) with hard ranges."""
    r = Rig(gains={"knee": (200.0, 1.0), "ankle": (0.0, 0.5)},
            position_limits={"knee": KNEE_RANGE, "ankle": (-0.5, 0.3)})
    yield r
    r.close()


@pytest.mark.parametrize(("joint", "motor_position", "outward"), [
    ("knee", KNEE_RANGE[1] + 0.1, 8.0),  # past full flexion, pushed to flex further
    ("knee", KNEE_RANGE[0] - 0.1, -8.0),  # past full extension, pushed to extend further
    ("ankle", -0.4, 3.0),  # direction -1: joint 0.4 rad, past 0.3, pushed further up
])
def test_torque_pushing_a_joint_further_past_its_hard_range_is_cut(
        ranged_rig, joint, motor_position, outward):
    """Whatever the controller commands (a spoofed state made it ask): at or beyond its hard
    range the frame carries no torque outward, torque back inward goes through, and the cut
    is counted."""
    rig = ranged_rig
    can_id = rig.maps[joint].can_id
    rig.motors.positions[can_id] = motor_position
    rig.enable()
    other = "ankle" if joint == "knee" else "knee"
    rig.run(0.3, **{joint: outward, other: 0.0})
    assert rig.last(can_id).t_ff == pytest.approx(0.0, abs=0.02)
    st = rig.driver.status[joint]
    assert st.range_cuts > 0 and st.range_cut_active
    assert any(n.startswith(f"{joint} measured at ") and "torque pushing it further out is "
               "cut" in n for n in rig.driver.take_notices())
    rig.run(0.05, **{joint: -outward, other: 0.0})  # back inward: allowed
    inward = rig.maps[joint].direction * -outward
    assert rig.last(can_id).t_ff == pytest.approx(inward, abs=0.05)
    assert not st.range_cut_active


def test_impedance_terms_pushing_past_the_hard_range_are_cut(ranged_rig):
    """Knee 0.1 rad past full flexion and moving inward; an impedance command that asks for
    a target past the range, an outward velocity and an outward feed-forward: the motor's
    law at its measured state gives no outward torque (the spring toward the range end
    only)."""
    rig = ranged_rig
    beyond = KNEE_RANGE[1] + 0.1
    rig.motors.positions[KNEE] = beyond
    rig.motors.velocities[KNEE] = -0.5
    rig.enable()
    rig.run(0.3, knee=(5.0, KNEE_RANGE[1] + 1.0, 3.0), ankle=0.0)
    cmd = rig.last(KNEE)
    assert predicted(cmd, beyond, -0.5) <= TOL
    assert cmd.t_ff == pytest.approx(0.0, abs=0.02) and cmd.kd == pytest.approx(0.0, abs=1e-3)
    assert predicted(cmd, beyond, -0.5) < -1.0  # the spring still pulls it back in
    assert rig.driver.status["knee"].range_cuts > 0


def test_only_the_term_pushing_outward_is_cut(ranged_rig):
    """Past full flexion, an inward feed-forward with an outward velocity command: the
    damper toward it is cut (kd 0), the inward torque goes through."""
    rig = ranged_rig
    rig.motors.positions[KNEE] = KNEE_RANGE[1] + 0.1
    rig.motors.velocities[KNEE] = -0.5
    rig.enable()
    rig.run(0.3, knee=(-2.0, None, 3.0), ankle=0.0)
    cmd = rig.last(KNEE)
    assert cmd.kd == 0.0 and cmd.kp == 0.0
    assert cmd.t_ff == pytest.approx(-2.0, abs=0.02)
    assert rig.driver.status["knee"].range_cut_active


def held_then_estop(rig, knee_velocity, knee_effort=8.0):
    rig.driver.gains["knee"] = (0.0, 0.0)
    rig.motors.positions[KNEE] = 0.5
    rig.enable()
    rig.run(0.3, knee=knee_effort, ankle=1.0)
    rig.motors.velocities[KNEE] = knee_velocity
    rig.step(knee=knee_effort, ankle=1.0)  # the driver reads the new velocity
    rig.driver.estop()
    rig.settle()
    assert rig.driver.state is DriverState.STOPPING
    assert rig.driver.fault is DriverFault.ESTOP
    assert rig.driver.fault_detail == "e-stop pressed: controlled stop"


def test_estop_damps_with_kp_zero_and_no_feed_forward(rig):
    held_then_estop(rig, knee_velocity=2.0)
    since = rig.mark()
    rig.run(0.1, knee=8.0, ankle=1.0)  # commands are ignored while stopping
    knee, ankle = rig.motors.commands_to(KNEE, since), rig.motors.commands_to(ANKLE, since)
    assert len(knee) >= 40 and len(ankle) >= 40
    for cmd in knee + ankle:
        assert cmd.kp == 0.0 and cmd.kd > 0.0 and abs(cmd.t_ff) < 0.02
        assert cmd.v_des == pytest.approx(0.0, abs=0.02)
    # The stop only removes energy: kd·|v| (v as measured, through the 12-bit velocity
    # field) never exceeds the 8 N·m the knee had.
    speed = abs(rig.driver.status["knee"].velocity)
    assert speed == pytest.approx(2.0, abs=0.03)
    assert max(cmd.kd * speed for cmd in knee) <= 8.0 + 0.01
    assert max(cmd.kd for cmd in knee) == pytest.approx(8.0 / speed, abs=0.01)
    assert rig.motors.emulators[KNEE].motor_mode


def test_an_estop_during_the_controlled_stop_changes_nothing(rig):
    held_then_estop(rig, knee_velocity=2.0)
    assert rig.driver.stopping
    before = rig.last(KNEE)
    rig.driver.estop()
    rig.settle()
    assert rig.driver.stopping and rig.driver.fault_detail == "e-stop pressed: controlled stop"
    assert rig.last(KNEE) == before


def test_estop_of_a_leg_at_rest_still_damps_a_fall(rig):
    """No torque when stopped, then the leg starts to fall: the floor (2 N·m) still damps."""
    held_then_estop(rig, knee_velocity=0.0, knee_effort=0.0)
    rig.motors.velocities[KNEE] = 1.0
    rig.run(0.05)
    cmd = rig.last(KNEE)
    speed = abs(rig.driver.status["knee"].velocity)
    assert cmd.kp == 0.0 and cmd.kd * speed == pytest.approx(2.0, abs=0.01)


def test_estop_ends_within_stop_time_with_zero_torque_and_exit(rig):
    held_then_estop(rig, knee_velocity=0.5)  # never at rest
    start = rig.clock.t
    while rig.driver.state is DriverState.STOPPING:
        rig.step(0.01)
        assert rig.clock.t - start <= rig.driver.config.stop_time + 0.02
    assert rig.clock.t - start >= rig.driver.config.stop_time - 0.02
    assert rig.driver.state is DriverState.FAULT and rig.driver.fault is DriverFault.ESTOP
    cmd = rig.last(KNEE)
    assert (cmd.kp, cmd.kd) == (0.0, 0.0) and abs(cmd.t_ff) < 0.02
    assert not any(e.motor_mode for e in rig.motors.emulators.values())
    rig.driver.disable()
    rig.enable()
    assert rig.driver.state is DriverState.ENABLED and rig.driver.fault is None


def test_estop_of_a_leg_at_rest_does_not_end_at_once(rig):
    held_then_estop(rig, knee_velocity=0.0)
    start = rig.clock.t
    rig.run(0.45)
    assert rig.driver.state is DriverState.STOPPING  # gravity may be about to move it
    while rig.driver.state is DriverState.STOPPING:
        rig.step(0.01)
    assert rig.clock.t - start < 1.0  # at rest throughout: ends soon after the minimum
    assert not rig.motors.emulators[KNEE].motor_mode


def joint_torque(rig, joint, cmd):
    """A motor command's feed-forward in joint units (N·m)."""
    m = rig.maps[joint]
    return m.direction * m.joint_gear * m.torque_scale * cmd.t_ff


@pytest.mark.parametrize("held", [6.0, 20.0, math.nan],
                         ids=["supported", "capped_at_the_torque_it_had", "nan_model"])
def test_estop_gravity_support_fades_and_stays_bounded(held):
    """With a gravity model the stop adds its holding torque as t_ff, fading linearly to zero
    over stop_support_time (2 s), never above the torque the joint had when the stop began
    (8 N·m here); a model that gives NaN gives no support; the stop ends only once the support
    has faded, however still the leg is."""
    rig = Rig(gravity=lambda q: {"knee": held, "ankle": 0.0})
    try:
        held_then_estop(rig, knee_velocity=0.0)
        start = rig.clock.t
        seen = []
        while rig.driver.state is DriverState.STOPPING:
            rig.step(0.01)
            seen.append((rig.clock.t - start, joint_torque(rig, "knee", rig.last(KNEE)),
                         rig.last(KNEE)))
        elapsed = rig.clock.t - start
        assert elapsed >= rig.driver.config.stop_support_time - 0.02  # not dropped supported
        for t, support, cmd in seen[:-1]:
            fade = max(0.0, 1.0 - t / rig.driver.config.stop_support_time)
            expected = 0.0 if math.isnan(held) else min(8.0, held * fade)
            assert support == pytest.approx(expected, abs=0.05), t
            assert cmd.kp == 0.0
        assert abs(seen[-1][1]) < 0.02  # then zero torque and exit
        assert not rig.motors.emulators[KNEE].motor_mode
    finally:
        rig.driver.close()


def test_estop_support_and_damping_together_stay_within_the_limit():
    """A falling leg: support + kd·|v| never exceed the joint's limit (12 N·m)."""
    rig = Rig(gravity=lambda q: {"knee": 8.0, "ankle": 0.0})
    try:
        held_then_estop(rig, knee_velocity=3.0, knee_effort=8.0)
        m = rig.maps["knee"]
        for _ in range(50):
            rig.step()
            cmd = rig.last(KNEE)
            speed = abs(rig.driver.status["knee"].velocity)  # what this cycle's command used
            kd = cmd.kd * m.joint_gear * m.joint_gear * m.torque_scale
            assert speed > 2.9 and cmd.kp == 0.0
            assert abs(joint_torque(rig, "knee", cmd)) + kd * speed <= KNEE_LIMIT + 0.05
    finally:
        rig.driver.close()


@pytest.mark.parametrize("fault", ["reply_timeout", "error_code"])
def test_category_0_fault_during_the_stop_cuts_it_within_one_cycle(rig, fault):
    held_then_estop(rig, knee_velocity=2.0)
    rig.run(0.05)
    if fault == "reply_timeout":
        rig.motors.emulators[ANKLE].drop_replies = True
    else:
        rig.motors.emulators[ANKLE].error_code = 5  # encoder fault
    for _ in range(100):
        since = rig.mark()
        rig.step()
        if rig.driver.state is not DriverState.STOPPING:
            break
    assert rig.driver.state is DriverState.FAULT and rig.driver.fault is DriverFault.ESTOP
    assert "cut by " + ("REPLY_TIMEOUT" if fault == "reply_timeout" else "MOTOR_ERROR") in (
        rig.driver.fault_detail)
    # The cycle that saw the fault sent zero torque (then exit) to every motor, no damping.
    for can_id in (KNEE, ANKLE):
        sent = rig.motors.commands_to(can_id, since)
        assert sent and all((c.kp, c.kd) == (0.0, 0.0) and abs(c.t_ff) < 0.02 for c in sent)
    since = rig.mark()
    rig.run(0.05)
    assert not rig.motors.commands_to(KNEE, since)  # motor mode off: nothing more
    assert not rig.motors.emulators[KNEE].motor_mode


# ----- 3. under-voltage gives zero torque ----------------------------------------------------

def test_under_voltage_zeroes_every_motor_latched(rig):
    rig.driver.gains["knee"] = (0.0, 0.0)
    rig.enable()
    rig.run(0.3, knee=8.0, ankle=2.0)
    assert rig.last(KNEE).t_ff == pytest.approx(8.0, abs=0.02)
    rig.motors.emulators[KNEE].error_code = 4  # under-voltage
    rig.run(0.01, knee=8.0, ankle=2.0)
    assert rig.driver.fault is DriverFault.MOTOR_ERROR
    assert "knee (id 1) error code 4 (under voltage)" in rig.driver.fault_detail
    since = rig.mark()
    rig.motors.emulators[KNEE].error_code = 0  # the voltage recovers: still latched
    rig.run(0.05, knee=8.0, ankle=2.0)
    for can_id in (KNEE, ANKLE):
        sent = rig.motors.commands_to(can_id, since)
        assert len(sent) >= 20
        assert all((c.kp, c.kd) == (0.0, 0.0) and abs(c.t_ff) < 0.02 for c in sent)
    assert rig.driver.state is DriverState.FAULT
    rig.driver.reset()
    assert rig.driver.state is DriverState.ENABLED


# ----- 5. a failed reset stays in FAULT; a lost exit is resent ------------------------------

def test_failed_reset_stays_in_fault(rig):
    rig.enable()
    rig.run(0.05, knee=3.0, ankle=0.0)
    rig.motors.emulators[ANKLE].drop_replies = True
    rig.run(0.05, knee=3.0, ankle=0.0)
    assert rig.driver.fault is DriverFault.REPLY_TIMEOUT
    detail = rig.driver.fault_detail
    with pytest.raises(NoReplyError):
        rig.driver.reset()
    assert rig.driver.state is DriverState.FAULT
    assert rig.driver.fault is DriverFault.REPLY_TIMEOUT
    assert rig.driver.fault_detail == (
        f"{detail}; reset failed: enable failed: no reply from ankle")
    rig.settle()
    since = rig.mark()
    rig.run(0.02, knee=3.0, ankle=0.0)
    assert rig.driver.state is DriverState.FAULT
    assert not rig.motors.commands_to(KNEE, since)  # out of motor mode: nothing sent
    rig.motors.emulators[ANKLE].drop_replies = False
    rig.driver.reset()
    assert rig.driver.state is DriverState.ENABLED and rig.driver.fault is None


def test_a_failed_reset_without_a_fault_latches_one():
    """A reset while enabled (no fault) that fails: latched as a lost motor, the reason alone
    in the detail, motors out of motor mode and left alone."""
    r = Rig()
    try:
        r.enable()
        r.run(0.05, knee=3.0, ankle=0.0)
        r.motors.emulators[ANKLE].drop_replies = True
        with pytest.raises(NoReplyError):
            r.driver.reset()
        assert r.driver.state is DriverState.FAULT
        assert r.driver.fault is DriverFault.REPLY_TIMEOUT
        assert r.driver.fault_detail == "reset failed: enable failed: no reply from ankle"
        r.settle()
        since = r.mark()
        r.run(0.02, knee=3.0, ankle=0.0)
        assert not r.motors.commands_to(KNEE, since)
        assert not any(e.motor_mode for e in r.motors.emulators.values())
    finally:
        r.close()


def test_reset_outside_a_fault_or_a_session_does_nothing(rig):
    rig.driver.reset()  # connected, never enabled
    assert rig.driver.state is DriverState.CONNECTED
    assert not any(e.motor_mode for e in rig.motors.emulators.values())


def test_refused_commands_latch_zero_torque_in_motor_mode(rig):
    """A second command source (the node's check): the fault it names is latched with its
    detail, every motor gets zero torque and stays in motor mode, still read."""
    rig.driver.gains["knee"] = (0.0, 0.0)
    rig.enable()
    rig.run(0.3, knee=8.0, ankle=2.0)
    rig.driver.refuse_commands(DriverFault.COMMAND_SOURCE, "two publishers on /slave/effort")
    assert rig.driver.state is DriverState.FAULT
    assert rig.driver.fault is DriverFault.COMMAND_SOURCE
    assert rig.driver.fault_detail == "two publishers on /slave/effort"
    # What the status tells of the motors: zero torque commanded (it was 8 N·m).
    assert [st.commanded_torque for st in rig.driver.status.values()] == [0.0, 0.0]
    received = rig.driver.status["knee"].received
    since = rig.mark()
    rig.run(0.05, knee=8.0, ankle=2.0)
    for can_id in (KNEE, ANKLE):
        sent = rig.motors.commands_to(can_id, since)
        assert len(sent) >= 20
        assert all((c.kp, c.kd) == (0.0, 0.0) and abs(c.t_ff) < 0.02 for c in sent)
    assert all(e.motor_mode for e in rig.motors.emulators.values())
    assert rig.driver.status["knee"].received > received + 20
    rig.driver.disable()
    assert rig.driver.state is DriverState.CONNECTED and rig.driver.fault is None
    rig.settle()
    assert not any(e.motor_mode for e in rig.motors.emulators.values())
    rig.driver.close()
    rig.driver.disable()  # after close: stays closed
    assert rig.driver.state is DriverState.CLOSED


class WrappedBus(can.BusABC):
    """A bus in front of `inner` that passes everything through; subclasses make sends fail."""

    def __init__(self, inner, failures=0, channel="wrapped"):
        super().__init__(channel=channel)
        self.inner = inner
        self.failures = failures

    def send(self, msg, timeout=None):
        self.inner.send(msg, timeout)

    def _recv_internal(self, timeout):
        return self.inner.recv(timeout), True

    def shutdown(self):
        self.inner.shutdown()
        super().shutdown()


class LosesExits(WrappedBus):
    """A bus whose sends of exit-motor-mode fail `failures` times (ENOBUFS-like)."""

    def __init__(self, inner, failures=0):
        super().__init__(inner, failures, channel="loses-exits")

    def send(self, msg, timeout=None):
        if self.failures and bytes(msg.data) == special_frame_data(SpecialFrame.EXIT_MOTOR_MODE):
            self.failures -= 1
            raise can.CanOperationError("Failed to transmit: No buffer space available")
        self.inner.send(msg, timeout)


def test_exit_lost_to_a_send_error_is_resent():
    rig = Rig(bus_wrapper=LosesExits)
    try:
        rig.enable()
        rig.run(0.05, knee=3.0, ankle=0.0)
        rig.driver.bus.failures = 3
        rig.driver.disable()
        rig.settle()
        assert any(e.motor_mode for e in rig.motors.emulators.values())  # the exit was lost
        assert any(st.exit_owed for st in rig.driver.status.values())
        rig.run(0.02)
        assert not any(e.motor_mode for e in rig.motors.emulators.values())
        assert not any(st.exit_owed for st in rig.driver.status.values())
    finally:
        rig.close()


def test_exit_resend_is_bounded():
    rig = Rig(bus_wrapper=LosesExits)
    try:
        rig.enable()
        rig.driver.bus.failures = 10**6
        rig.driver.disable()
        rig.run(0.002 * (EXIT_RETRIES + 5))
        assert not any(st.exit_owed for st in rig.driver.status.values())
        assert rig.driver.counters.exit_retries_exhausted == 2
        attempts = 10**6 - rig.driver.bus.failures
        assert attempts == 2 * (EXIT_RETRIES + 1)
    finally:
        rig.close()


# ----- 4. start-up temperature: room temperature, and a missing reading ---------------------

@pytest.mark.parametrize("reading, accepted", [(25.0, True), (65.0, False), (3.0, False),
                                               (49.0, True), (5.0, True), (50.0, True),
                                               (4.0, False), (51.0, False)])
def test_startup_temperature_is_checked_against_room_temperature(reading, accepted):
    """The window's ends are in it (the reply's temperature is whole degrees)."""
    rig = Rig()
    try:
        rig.motors.emulators[ANKLE].temperature_override_c = reading  # 65 = 25 + a 40 offset
        if accepted:
            rig.driver.check_motors()
        else:
            with pytest.raises(NoReplyError, match=(
                    rf"^ankle \(id 2\): implausible start-up temperature {reading:g} °C, "
                    r"outside the room-temperature window 5..50 °C \(temperature_startup_min_c/"
                    r"max_c\): a firmware temperature offset \(motors.ankle.temperature_offset_c, "
                    r"e.g. 40\), or a motor still hot: let it cool$")):
                rig.driver.check_motors()
    finally:
        rig.close()


def test_startup_temperature_window_is_configurable():
    rig = Rig(config=DriverConfig(temperature_startup_min_c=10.0, temperature_startup_max_c=70.0))
    try:
        rig.motors.emulators[ANKLE].temperature_override_c = 65.0
        rig.driver.check_motors()
    finally:
        rig.close()
    with pytest.raises(ValueError, match="start-up temperature window"):
        DriverConfig(temperature_startup_min_c=30.0, temperature_startup_max_c=20.0)


def test_replies_without_temperature_are_refused_unless_declared():
    rig = Rig()
    try:
        rig.motors.emulators[KNEE].reply_dlc = 6
        for step in (rig.driver.check_motors, rig.driver.enable):
            with pytest.raises(NoReplyError, match=(
                    r"^knee \(id 1\) replies without a temperature \(6-byte replies\): no "
                    r"over-temperature protection is possible\. Use firmware with 8-byte "
                    r"replies, or accept it explicitly with motors\.knee\.temperature: none in "
                    r"the device file$")):
                step()
            assert rig.driver.state is not DriverState.ENABLED
    finally:
        rig.close()
    maps = knee_ankle_maps(KNEE, ANKLE)
    maps["knee"] = replace(maps["knee"], temperature_reported=False)
    rig = Rig(maps=maps)
    try:
        rig.motors.emulators[KNEE].reply_dlc = 6
        rig.driver.check_motors()
        rig.enable()
        assert rig.driver.state is DriverState.ENABLED
    finally:
        rig.close()


def test_a_motor_that_stops_reporting_its_temperature_is_derated_until_reactivated(rig):
    """One 6-byte reply mid-session (no temperature, no error byte): the motor keeps its last
    known temperature, is derated to temperature_lost_derate (0.5) with a notice for the log,
    and stays so when the 8-byte replies come back, until the next enable (issue 17)."""
    rig.enable()
    rig.run(0.3, knee=10.0, ankle=0.0)
    assert rig.last(KNEE).t_ff == pytest.approx(10.0, abs=0.05)
    assert rig.driver.take_notices() == []
    received = rig.driver.status["knee"].received
    rig.motors.emulators[KNEE].reply_dlc = 6
    rig.run(0.05, knee=10.0, ankle=0.0)
    st = rig.driver.status["knee"]
    assert st.temperature_lost and st.temperature_c == pytest.approx(25.0)
    # Every reply read since, but the first (sent before the switch), was a 6-byte one.
    assert st.temperature_lost_replies == st.received - received - 1 > 20
    # What the motor receives: the 12 N·m limit derated to half.
    assert rig.last(KNEE).t_ff == pytest.approx(0.5 * KNEE_LIMIT, abs=0.05)
    (notice,) = rig.driver.take_notices()
    assert notice.startswith("knee (id 1) stopped reporting its temperature and error code "
                             "(last 25 °C): torque derated to 50%")
    rig.motors.emulators[KNEE].reply_dlc = 8
    rig.run(0.05, knee=10.0, ankle=0.0)
    assert rig.last(KNEE).t_ff == pytest.approx(0.5 * KNEE_LIMIT, abs=0.05)  # still latched
    rig.driver.disable()
    rig.enable()
    rig.run(0.3, knee=10.0, ankle=0.0)
    assert rig.last(KNEE).t_ff == pytest.approx(10.0, abs=0.05)
    assert not rig.driver.status["knee"].temperature_lost


def test_temperature_lost_derate_bounds():
    assert DriverConfig(temperature_lost_derate=0.0).temperature_lost_derate == 0.0
    for bad in (0.95, 1.0, -0.1, math.nan):
        with pytest.raises(ValueError, match="temperature_lost_derate"):
            DriverConfig(temperature_lost_derate=bad)


@pytest.mark.parametrize("code", [1])
def test_the_motors_own_over_temperature_flag_is_a_latched_fault(rig, code):
    """Error code 1 (over-temperature) at a reading below the driver's own limits: zero
    torque and exit motor mode, latched OVER_TEMPERATURE (it was a warning)."""
    rig.enable()
    rig.run(0.3, knee=8.0, ankle=0.0)
    rig.motors.emulators[KNEE].error_code = code
    rig.step(knee=8.0, ankle=0.0)
    rig.step(knee=8.0, ankle=0.0)
    assert rig.driver.state is DriverState.FAULT
    assert rig.driver.fault is DriverFault.OVER_TEMPERATURE
    assert "knee (id 1) reports over-temperature (error code 1) at 25 °C" in rig.driver.fault_detail
    assert not rig.motors.emulators[KNEE].motor_mode
    rig.motors.emulators[KNEE].error_code = 0
    rig.run(0.05, knee=8.0, ankle=0.0)
    assert rig.driver.state is DriverState.FAULT  # latched


# ----- 2. stale stamps and the ramp after a command gap -------------------------------------

def test_commands_with_old_or_no_stamp_are_refused(rig):
    d = rig.driver
    assert not d.set_command("knee", 5.0, age=0.5)  # a replayed bag
    assert not d.set_command("knee", 5.0, age=math.inf)  # no stamp
    assert d.counters.stale_commands == 2
    assert d.commands["knee"].effort == 0.0
    assert d.set_command("knee", 5.0, age=0.01)
    assert d.commands["knee"].effort == 5.0


def test_torque_ramps_in_again_after_a_command_gap(rig):
    rig.driver.gains["knee"] = (0.0, 0.0)
    rig.enable()
    rig.run(0.3, knee=10.0, ankle=0.0)
    assert rig.last(KNEE).t_ff == pytest.approx(10.0, abs=0.02)
    rig.run(0.1)  # gap: zero torque
    assert rig.driver.command_stale
    assert abs(rig.last(KNEE).t_ff) < 0.02
    rig.step(knee=10.0, ankle=0.0)
    assert abs(rig.last(KNEE).t_ff) < 1.0  # no step back to 10 N·m
    rig.run(0.1, knee=10.0, ankle=0.0)
    assert 1.0 < rig.last(KNEE).t_ff < 9.0  # half-way through the ramp
    rig.run(0.15, knee=10.0, ankle=0.0)
    assert rig.last(KNEE).t_ff == pytest.approx(10.0, abs=0.02)


# ----- motors that answer inside `send`: the firmware profiles and the V3 speed check --------

def with_speed_unit(maps, joint, unit):
    """`maps` with `joint`'s V3 reply speed read in `unit`."""
    return {**maps, joint: replace(maps[joint], spec=replace(maps[joint].spec,
                                                               v3_speed_unit=unit))}


def inline_rig(motor_firmware, driver_firmware, config=None, motor_maps=None, driver_maps=None,
               clock=None, **kwargs):
    """(driver, motors, clock): the shipped knee and ankle (or `motor_maps`/`driver_maps`),
    the motors speaking `motor_firmware`, the driver configured for `driver_firmware`."""
    clock = clock or FakeClock()
    motor_maps = motor_maps or shipped_device(motor_firmware).motors
    motors = InlineMotors({m.can_id: m.spec for m in motor_maps.values()}, clock)
    driver = MotorDriver(motors, driver_maps or shipped_device(driver_firmware).motors,
                         clock=clock,
                         config=config or DriverConfig(reply_timeout=0.02, ramp_time=0.2,
                                                       startup_timeout=0.05), **kwargs)
    return driver, motors, clock


@pytest.mark.parametrize(("motors_speak", "driver_expects", "kind"), [
    ("v3", "legacy", "V3"), ("legacy", "v3", "legacy")])
def test_motors_in_the_other_firmware_profile_are_named_with_the_setting(
        motors_speak, driver_expects, kind):
    """Both motors answer only in the other profile: start-up and enable name each with the
    setting to change (and nothing is reported silent; joints in name order), and the probe
    leaves them without torque."""
    driver, motors, _ = inline_rig(motors_speak, driver_expects)
    hints = (f"ankle (id 2) answers with {kind} frames; set motors.ankle.firmware: {motors_speak}"
             f"; knee (id 1) answers with {kind} frames; set motors.knee.firmware: {motors_speak}")
    with pytest.raises(NoReplyError) as err:
        driver.check_motors()
    assert str(err.value) == hints
    assert motors.torque_free()
    if motors_speak == "legacy":  # the probe entered motor mode: the release left it again
        assert not any(e.motor_mode for e in motors.emulators.values())
    with pytest.raises(NoReplyError) as err:
        driver.enable()
    assert str(err.value) == f"enable failed: {hints}"
    assert driver.state is DriverState.CONNECTED and motors.torque_free()
    driver.close()


def test_a_motor_in_the_other_profile_and_a_silent_one_are_told_apart():
    driver, motors, _ = inline_rig("v3", "legacy")
    motors.silent.add(2)
    hint = "knee (id 1) answers with V3 frames; set motors.knee.firmware: v3"
    with pytest.raises(NoReplyError) as err:
        driver.check_motors()
    assert str(err.value) == (
        f"{hint}; no reply from ankle (id 2) after enter motor mode within 0.05 s: check power, "
        "wiring, the CAN id, MIT mode and firmware")
    with pytest.raises(NoReplyError) as err:
        driver.enable()
    assert str(err.value) == f"enable failed: {hint}; no reply from ankle"
    assert motors.torque_free()
    driver.close()


def test_silent_motors_in_either_profile_are_reported_silent():
    """Nobody answers in the other profile either: no hint, both named silent."""
    driver, motors, _ = inline_rig("legacy", "legacy")
    motors.silent.update({1, 2})
    with pytest.raises(NoReplyError) as err:
        driver.check_motors()
    assert str(err.value) == (
        "no reply from ankle (id 2), knee (id 1) after enter motor mode within 0.05 s: check "
        "power, wiring, the CAN id, MIT mode and firmware")
    with pytest.raises(NoReplyError) as err:
        driver.enable()
    assert str(err.value) == "enable failed: no reply from ankle, knee"
    driver.close()


def move_knee(driver, motors, clock, speed, seconds, reported=None, dt=0.002):
    """Cycle the driver while the knee moves at `speed` (rad/s, joint = motor here), its
    motor reporting `reported` (default: the true speed); stops early at a fault."""
    for _ in range(round(seconds / dt)):
        clock.advance(dt)
        motors.positions[1] += speed * dt
        motors.velocities[1] = speed if reported is None else reported
        driver.cycle()
        if driver.state is not DriverState.ENABLED:
            return


def erpm10_lsb(spec):
    """rad/s per count of a V3 speed field in 10 electrical rpm, by hand."""
    return 10.0 / spec.pole_pairs / spec.gear_ratio * 2.0 * math.pi / 60.0


def test_a_v3_speed_unit_that_does_not_match_the_position_latches_a_fault_naming_it():
    """The knee's motor reports its speed in erpm10, the driver reads deg_s10: within the
    first window of travel the reported speed is R = deg_s10 / erpm10 times d(position)/dt,
    and the next cycle latches V3_SPEED_UNIT (zero torque, motor mode left) with the ratio,
    the setting and the unit the motor looks like."""
    v3 = shipped_device("v3").motors
    driver, motors, clock = inline_rig("v3", "v3", motor_maps=with_speed_unit(
        v3, "knee", "erpm10"), driver_maps=with_speed_unit(v3, "knee", "deg_s10"))
    motors.positions[1] = 0.5
    clock.advance(0.01)
    driver.enable()
    assert driver.status["knee"].speed_verified == 0
    move_knee(driver, motors, clock, speed=2.0, seconds=0.5)
    assert driver.state is DriverState.FAULT and driver.fault is DriverFault.V3_SPEED_UNIT
    expected = math.radians(10.0) / erpm10_lsb(v3["knee"].spec)
    m = re.fullmatch(r"knee \(id 1\) reports (\S+)× the speed its position changes at \(over "
                     r"\+0\.1[5-7] rad\): motors\.knee\.v3_speed_unit is 'deg_s10'; the motor's "
                     r"looks like 'erpm10' \((\S+)× apart\)", driver.fault_detail)
    assert m, driver.fault_detail
    assert float(m[1]) == pytest.approx(expected, rel=0.03)
    assert float(m[2]) == pytest.approx(expected, rel=0.005)  # the units' ratio, exactly
    assert driver.status["knee"].speed_verified == 0
    assert motors.torque_free()
    sent = len(motors.received)
    for _ in range(5):  # released (V3: the zero command is its "exit"): nothing more is sent
        clock.advance(0.002)
        driver.cycle()
    assert len(motors.received) == sent
    driver.close()


def test_a_v3_speed_that_matches_no_unit_latches_the_fault_without_a_hint():
    """A knee that moves while its motor reports no speed at all: no unit explains it."""
    driver, motors, clock = inline_rig("v3", "v3")
    clock.advance(0.01)
    driver.enable()
    move_knee(driver, motors, clock, speed=2.0, seconds=0.5, reported=0.0)
    assert driver.fault is DriverFault.V3_SPEED_UNIT
    assert re.fullmatch(r"knee \(id 1\) reports 0× the speed its position changes at \(over "
                        r"\+0\.1[5-7] rad\): motors\.knee\.v3_speed_unit is 'deg_s10'",
                        driver.fault_detail), driver.fault_detail
    driver.close()


def test_a_matching_v3_speed_unit_is_counted_verified_until_the_next_enable():
    driver, motors, clock = inline_rig("v3", "v3")
    # Before any session the diagnostics show no verified window yet (0, not "n/a").
    assert [st.speed_verified for st in driver.status.values()] == [0, 0]
    clock.advance(0.01)
    driver.enable()
    move_knee(driver, motors, clock, speed=2.0, seconds=0.4)
    assert driver.state is DriverState.ENABLED and driver.fault is None
    st = driver.status["knee"]
    assert st.speed_verified >= 2 and st.speed_mismatch == ""
    assert driver.status["ankle"].speed_verified == 0  # never moved: never checked
    driver.disable()
    driver.enable()
    assert st.speed_verified == 0
    move_knee(driver, motors, clock, speed=-2.0, seconds=0.1)  # 0.15 rad: one window
    assert st.speed_verified == 1 and driver.state is DriverState.ENABLED
    driver.close()


def test_the_speed_check_runs_with_the_thresholds_it_is_given():
    """A check that wants 0.3 rad of travel per window (the default: 0.15): 0.2 rad verify
    nothing yet, 0.4 rad one window."""
    from exo_ros.canbus.speed_check import SpeedCheckConfig

    driver, motors, clock = inline_rig("v3", "v3", speed_check=SpeedCheckConfig(min_travel=0.3))
    try:
        clock.advance(0.01)
        driver.enable()
        move_knee(driver, motors, clock, speed=2.0, seconds=0.1)
        assert driver.status["knee"].speed_verified == 0
        move_knee(driver, motors, clock, speed=2.0, seconds=0.1)
        assert driver.status["knee"].speed_verified == 1
        assert driver.state is DriverState.ENABLED
    finally:
        driver.close()


def test_an_unverified_v3_speed_that_reads_a_moving_leg_as_still_does_not_end_the_stop():
    """A V3 knee moving at 0.5 rad/s (too slow for a check window: its unit is never
    verified) that reports no speed at all: the stop takes the position's derivative, so the
    leg is not at rest and the stop damps on past its earliest end at rest (0.5 s)."""
    driver, motors, clock = inline_rig("v3", "v3")
    try:
        motors.positions[1] = 0.5
        clock.advance(0.01)
        driver.enable()
        move_knee(driver, motors, clock, speed=0.5, seconds=0.1, reported=0.0)
        driver.estop()
        for _ in range(500):  # 1 s of the stop, the knee still sinking at 0.5 rad/s
            clock.advance(0.002)
            motors.positions[1] += 0.5 * 0.002
            driver.cycle()
        assert driver.state is DriverState.STOPPING
        assert driver.status["knee"].speed_verified == 0
        assert motors.emulators[1].target.kd > 0.0  # still damping
    finally:
        driver.close()


def test_legacy_motors_have_no_speed_check():
    driver, motors, clock = inline_rig("legacy", "legacy")
    clock.advance(0.01)
    driver.enable()
    move_knee(driver, motors, clock, speed=2.0, seconds=0.3, reported=0.0)
    assert driver.state is DriverState.ENABLED
    assert driver.status["knee"].speed_verified is None
    driver.close()


class FailsSends(WrappedBus):
    """A bus whose next `failures` sends fail (any frame), like a full SocketCAN queue."""

    def __init__(self, inner, failures=0):
        super().__init__(inner, failures, channel="fails-sends")
        self.error = can.CanOperationError("Failed to transmit: No buffer space available",
                                           error_code=errno.ENOBUFS)

    def send(self, msg, timeout=None):
        if self.failures:
            self.failures -= 1
            raise self.error
        self.inner.send(msg, timeout)


def test_a_send_error_during_the_controlled_stop_cuts_it_and_exits_on_the_next_cycles():
    """The damping frame is lost (ENOBUFS): the stop is cut (category 0), the e-stop stays
    the fault with the cause in its detail, and zero torque and exit reach every motor (resent
    at the end of that cycle and after)."""
    rig = Rig(bus_wrapper=FailsSends, gains={"knee": (200.0, 1.0)})
    try:
        held_then_estop(rig, knee_velocity=2.0)
        rig.driver.bus.failures = 1
        rig.step()
        assert rig.driver.state is DriverState.FAULT and rig.driver.fault is DriverFault.ESTOP
        assert rig.driver.fault_detail == (
            "e-stop pressed: controlled stop; cut by BUS_ERROR: send buffer full (ENOBUFS)")
        rig.run(0.01)
        assert not any(e.motor_mode for e in rig.motors.emulators.values())
        assert not any(st.exit_owed for st in rig.driver.status.values())
        for can_id in (KNEE, ANKLE):
            cmd = rig.last(can_id)
            assert (cmd.kp, cmd.kd) == (0.0, 0.0) and abs(cmd.t_ff) < 0.02
        since = rig.mark()
        rig.run(0.01)
        assert rig.mark() == since  # out of motor mode: left alone, no zero torque spam
    finally:
        rig.close()


def test_the_first_fault_stays_latched_and_an_estop_replaces_it(rig):
    rig.enable()
    rig.run(0.05, knee=3.0, ankle=0.0)
    rig.motors.emulators[KNEE].error_code = 4  # under-voltage: motor mode kept
    rig.run(0.01, knee=3.0, ankle=0.0)
    assert rig.driver.fault is DriverFault.MOTOR_ERROR
    detail = rig.driver.fault_detail
    rig.driver.refuse_commands(DriverFault.COMMAND_SOURCE, "two publishers")
    assert rig.driver.fault is DriverFault.MOTOR_ERROR and rig.driver.fault_detail == detail
    rig.driver.estop()  # in a fault: at once, and the e-stop is what is latched
    assert rig.driver.fault is DriverFault.ESTOP and rig.driver.fault_detail == "e-stop pressed"
    assert rig.driver.state is DriverState.FAULT
    rig.settle()
    assert not any(e.motor_mode for e in rig.motors.emulators.values())


def test_a_fault_outside_a_session_keeps_the_state_but_an_estop_latches(rig):
    rig.driver.refuse_commands(DriverFault.COMMAND_SOURCE, "two publishers")
    assert rig.driver.state is DriverState.CONNECTED
    assert rig.driver.fault is DriverFault.COMMAND_SOURCE
    rig.driver.estop()
    assert rig.driver.state is DriverState.FAULT and rig.driver.fault is DriverFault.ESTOP
    rig.driver.estop()  # twice: the same latch
    assert rig.driver.fault_detail == "e-stop pressed"
    rig.driver.disable()
    rig.enable()
    assert rig.driver.state is DriverState.ENABLED and rig.driver.fault is None


# ----- exact boundaries, on a clock the test sets ---------------------------------------------

#: Powers of two: the times below add up exactly.
EXACT = DriverConfig(reply_timeout=0.03125, command_timeout=0.0625, ramp_time=0.25,
                     startup_timeout=0.05)


@pytest.fixture
def exact():
    """(driver, motors, clock) enabled at t = 10 s on a clock that moves only when told."""
    driver, motors, clock = inline_rig("legacy", "legacy", config=EXACT, clock=SetClock(10.0),
                                       effort_limits={"knee": 12.0})
    driver.enable()
    yield driver, motors, clock
    driver.close()


def test_the_ramp_is_a_half_cosine_from_the_enable(exact):
    driver, _, _ = exact
    half_cosine = {-0.1: 0.0, 0.0: 0.0, 0.0625: (1 - math.sqrt(0.5)) / 2, 0.125: 0.5,
                   0.1875: (1 + math.sqrt(0.5)) / 2, 0.25: 1.0, 0.5: 1.0}
    for after, factor in half_cosine.items():
        assert driver.ramp_factor(10.0 + after) == pytest.approx(factor, abs=1e-12), after


def test_a_command_exactly_command_timeout_old_still_counts(exact):
    driver, motors, clock = exact
    clock.t = 11.0  # ramp done
    assert driver.set_command("knee", 5.0) and driver.set_command("ankle", 0.0)
    clock.t = 11.0 + EXACT.command_timeout
    driver.cycle()
    assert not driver.command_stale
    assert motors.emulators[1].target.t_ff == pytest.approx(5.0, abs=0.02)
    clock.t = 11.0 + EXACT.command_timeout + 1e-6
    driver.cycle()
    assert driver.command_stale and driver.counters.command_timeouts == 1
    assert motors.emulators[1].target.t_ff == pytest.approx(0.0, abs=0.02)


def test_a_command_stamp_exactly_command_timeout_old_is_accepted(exact):
    driver, _, _ = exact
    assert driver.set_command("knee", 2, position=0.5, velocity=-0.25,
                              age=EXACT.command_timeout)
    cmd = driver.commands["knee"]
    assert (cmd.effort, cmd.position, cmd.velocity, cmd.received_at) == (2.0, 0.5, -0.25, 10.0)
    assert isinstance(cmd.effort, float)
    assert not driver.set_command("knee", 3.0, age=EXACT.command_timeout + 1e-9)
    assert driver.counters.stale_commands == 1 and driver.counters.rejected_commands == 1


@pytest.mark.parametrize("bad", [{"effort": "1.0"}, {"effort": None}, {"velocity": math.nan},
                                 {"velocity": math.inf}, {"position": -math.inf},
                                 {"position": "0.5"}])
def test_commands_that_are_not_finite_numbers_are_refused_and_counted(exact, bad):
    driver, _, _ = exact
    command = {"effort": 1.0, "position": 0.5, "velocity": 0.0, **bad}
    assert not driver.set_command("knee", command.pop("effort"), **command)
    assert driver.counters.nonfinite_commands == 1 and driver.counters.rejected_commands == 1
    assert driver.counters.unknown_joints == 0
    assert driver.commands["knee"].received_at == -math.inf  # nothing accepted
    assert not driver.set_command("hip", 1.0)
    assert driver.counters.unknown_joints == 1 and driver.counters.rejected_commands == 2
    assert driver.counters.nonfinite_commands == 1


def test_a_gap_restarts_the_ramp_at_the_first_fresh_command_and_is_counted_once(exact):
    driver, motors, clock = exact
    knee = motors.emulators[1]

    def at(t, command=True):
        clock.t = t
        if command:
            driver.set_command("knee", 8.0)
            driver.set_command("ankle", 0.0)
        driver.cycle()
        return knee.target.t_ff

    assert at(11.0) == pytest.approx(8.0, abs=0.02)
    assert at(11.5, command=False) == pytest.approx(0.0, abs=0.02)  # stale: zero torque
    assert at(11.75, command=False) == pytest.approx(0.0, abs=0.02)
    assert driver.counters.command_timeouts == 1  # one gap, however long
    assert at(12.0) == pytest.approx(0.0, abs=0.02)  # fresh again: the ramp starts over
    assert at(12.0625) == pytest.approx(8.0 * (1 - math.sqrt(0.5)) / 2, abs=0.02)
    assert at(12.125) == pytest.approx(4.0, abs=0.02)
    assert at(12.25) == pytest.approx(8.0, abs=0.02)
    at(12.5, command=False)
    assert driver.counters.command_timeouts == 2


def test_a_joint_without_a_command_gets_zero_torque_the_other_its_own(exact):
    driver, motors, clock = exact
    clock.t = 11.0
    driver.set_command("knee", 8.0)
    driver.cycle()
    assert driver.command_stale  # the ankle has none
    assert motors.emulators[1].target.t_ff == pytest.approx(8.0, abs=0.02)
    ankle = motors.emulators[2].target
    assert (ankle.t_ff, ankle.kp, ankle.kd) == pytest.approx((0.0, 0.0, 0.0), abs=0.02)
    assert driver.status["ankle"].commanded_torque == 0.0
    assert driver.status["ankle"].clamped == 0  # zero torque for want of a command: not a limit
    assert driver.status["knee"].commanded_torque == pytest.approx(8.0)
    assert driver.status["knee"].clamped == 0  # within every limit: nothing counted
    driver.set_command("knee", 30.0)
    driver.cycle()
    assert driver.status["knee"].clamped == 1
    assert motors.emulators[1].target.t_ff == pytest.approx(12.0, abs=0.02)


@pytest.mark.parametrize(("celsius", "derate"), [(75.0, 0.25), (65.0, 0.5), (60.0, 0.5)])
def test_a_hot_motor_that_stops_reporting_keeps_the_lower_derate(rig, celsius, derate):
    """Thermal derate (80 − T) / 20 above 60 °C, and at most temperature_lost_derate (0.5)
    once the temperature is lost: the lower of the two."""
    rig.driver.gains["knee"] = (0.0, 0.0)
    rig.motors.emulators[KNEE].temperature_override_c = 25.0
    rig.enable()
    rig.motors.emulators[KNEE].temperature_override_c = celsius
    rig.run(0.3, knee=10.0, ankle=0.0)
    thermal = min(1.0, (80.0 - celsius) / 20.0)
    assert rig.driver.status["knee"].derate == pytest.approx(thermal)
    rig.motors.emulators[KNEE].reply_dlc = 6
    rig.run(0.02, knee=10.0, ankle=0.0)
    assert rig.driver.status["knee"].temperature_lost
    assert rig.driver.status["knee"].derate == pytest.approx(derate)
    assert rig.last(KNEE).t_ff == pytest.approx(min(10.0, KNEE_LIMIT * derate), abs=0.05)


def test_the_stop_bound_is_the_larger_of_the_commanded_and_the_measured_torque(exact):
    """The knee was commanded 3 N·m but measures 9 (the leg pushes): the stop's damping may
    brake with up to 9 N·m, kd·|v| = 9 at 2 rad/s (its 5 N·m·s/rad cap would give 10)."""
    driver, motors, clock = exact
    clock.t = 11.0
    motors.velocities[1], motors.torques[1] = 2.0, 9.0
    driver.set_command("knee", 3.0)
    driver.set_command("ankle", 0.0)
    driver.cycle()
    clock.t = 11.002
    driver.cycle()  # reads the reply to the command above
    assert driver.status["knee"].effort == pytest.approx(9.0, abs=0.05)
    driver.estop()
    speed = abs(driver.status["knee"].velocity)
    target = motors.emulators[1].target
    assert target.kp == 0.0 and target.kd * speed == pytest.approx(9.0, abs=0.05)


def test_a_silent_motor_latches_just_after_reply_timeout_and_is_counted_missed(exact):
    """Silence is measured from the oldest unanswered command: at exactly reply_timeout it
    is not yet a fault, just after it is (zero torque, motor mode kept: category 0)."""
    driver, motors, clock = exact
    motors.silent.add(2)
    timeout = EXACT.reply_timeout

    def cycle(t):
        clock.t = t
        driver.set_command("knee", 2.0)
        driver.set_command("ankle", 1.0)
        driver.cycle()

    cycle(11.0)  # the ankle's command goes unanswered from here on
    cycle(11.01)
    cycle(11.0 + timeout)
    assert driver.state is DriverState.ENABLED and driver.fault is None
    assert driver.status["ankle"].missed == 2 and driver.status["knee"].missed == 0
    readings = driver.readings(11.0 + 2 * timeout)
    assert readings["knee"].fresh and not readings["ankle"].fresh  # knee replied at 11.03125
    st = driver.status["knee"]
    assert (readings["knee"].position, readings["knee"].velocity, readings["knee"].effort) == (
        st.position, st.velocity, st.effort)
    assert not driver.readings(11.0 + 2 * timeout + 1e-6)["knee"].fresh
    cycle(11.0 + timeout + 1e-6)
    assert driver.state is DriverState.FAULT and driver.fault is DriverFault.REPLY_TIMEOUT
    assert driver.fault_detail == "ankle (id 2) silent for 31 ms"
    # Missed: not the latching cycle, which is in FAULT already.
    assert driver.status["ankle"].missed == 2 and driver.status["knee"].missed == 0
    assert motors.emulators[1].motor_mode
    assert motors.emulators[1].target.t_ff == pytest.approx(0.0, abs=0.02)


class SlowReads(InlineMotors):
    """Inline motors whose every frame read takes `lag` s of the driver's clock (a host that
    stalls while it drains the bus)."""

    lag = 0.0

    def _recv_internal(self, timeout):
        msg, filtered = super()._recv_internal(timeout)
        if msg is not None:
            self.clock.advance(self.lag)
        return msg, filtered


def test_the_replies_a_cycle_read_are_fresh_in_its_readings_however_long_the_read_took():
    """Freshness is judged at the cycle's own time: a reply read in this cycle is the newest
    there is, even when draining the bus took longer than reply_timeout (the host stalled)."""
    clock = SetClock(10.0)
    maps = shipped_device("legacy").motors
    motors = SlowReads({m.can_id: m.spec for m in maps.values()}, clock)
    driver = MotorDriver(motors, maps, clock=clock, config=EXACT)
    try:
        driver.enable()
        clock.t = 11.0
        driver.set_command("knee", 1.0)
        driver.set_command("ankle", 0.0)
        driver.write()
        motors.lag = 2 * EXACT.reply_timeout  # each of the two replies: 62.5 ms to read
        readings = driver.read()
        assert clock.t == 11.0 + 4 * EXACT.reply_timeout
        assert all(r.fresh for r in readings.values())
        assert driver.state is DriverState.ENABLED
        # Judged afterwards, the knee's reply (read first) is older than reply_timeout.
        assert not driver.readings()["knee"].fresh and driver.readings()["ankle"].fresh
    finally:
        driver.close()


def test_a_silent_motor_outside_a_session_is_no_fault(exact):
    driver, motors, clock = exact
    driver.disable()
    motors.silent.add(2)
    for t in (11.0, 12.0):
        clock.t = t
        driver.cycle()
    assert driver.state is DriverState.CONNECTED and driver.fault is None
    assert driver.status["ankle"].missed == 0


@pytest.mark.parametrize(("celsius", "faulted"), [(80.0, True), (79.0, False)])
def test_the_hard_temperature_limit_itself_is_a_fault(exact, celsius, faulted):
    driver, motors, clock = exact
    motors.emulators[1].temperature_override_c = celsius
    for t in (11.0, 11.002):
        clock.t = t
        driver.set_command("knee", 2.0)
        driver.set_command("ankle", 0.0)
        driver.cycle()
    if faulted:
        assert driver.fault is DriverFault.OVER_TEMPERATURE
        assert driver.fault_detail == "knee at 80 °C"
        assert not any(e.motor_mode for e in motors.emulators.values())
    else:
        assert driver.fault is None and driver.status["knee"].derate == pytest.approx(0.05)


@pytest.mark.parametrize(("knee", "ankle", "fault", "detail"), [
    ({"error_code": 1, "temperature_override_c": 90.0}, {}, DriverFault.OVER_TEMPERATURE,
     "knee (id 1) reports over-temperature (error code 1) at 90 °C"),
    ({"error_code": 4, "temperature_override_c": 85.0}, {}, DriverFault.MOTOR_ERROR,
     "knee (id 1) error code 4 (under voltage)"),
    ({}, {"error_code": 3}, DriverFault.MOTOR_ERROR, "ankle (id 2) error code 3 (over voltage)"),
    ({"error_code": 9}, {}, DriverFault.MOTOR_ERROR, "knee (id 1) error code 9 (unknown code)"),
])
def test_which_fault_is_latched_when_several_appear_at_once(exact, knee, ankle, fault, detail):
    """The motor's own over-temperature flag before its other error codes, and those before
    the driver's temperature limit."""
    driver, motors, clock = exact
    for can_id, faults in ((1, knee), (2, ankle)):
        for name, value in faults.items():
            if name == "silent":
                motors.silent.add(can_id)
            else:
                setattr(motors.emulators[can_id], name, value)
    t = 11.0
    while driver.state is DriverState.ENABLED and t < 11.1:
        clock.t = t
        driver.set_command("knee", 2.0)
        driver.set_command("ankle", 0.0)
        driver.cycle()
        t += 0.002
    assert driver.fault is fault
    assert driver.fault_detail == detail


def test_silence_wins_over_an_error_code_seen_in_the_same_cycle(exact):
    """Nothing a silent motor says can be trusted: a lost motor is the fault latched."""
    driver, motors, clock = exact
    motors.silent.add(2)

    def cycle(t):
        clock.t = t
        driver.set_command("knee", 2.0)
        driver.set_command("ankle", 0.0)
        driver.cycle()

    cycle(11.0)
    cycle(11.03)
    motors.emulators[1].error_code = 2  # in the reply to the next command
    cycle(11.031)
    assert driver.fault is None
    cycle(11.04)
    assert driver.fault is DriverFault.REPLY_TIMEOUT
    assert driver.fault_detail == "ankle (id 2) silent for 40 ms"
    assert driver.status["knee"].error_code == 2


# ----- the impedance command, term by term (knee: gear 1, direction +1: joint = motor) --------

def impedance_cycle(driver, motors, clock, t, command, position=1.0, velocity=0.0):
    """Two cycles ending at `t` with the knee measured at (`position`, `velocity`): the
    first one's reply is what the second one's command is computed from. The frame the
    knee's motor got, and whether that second command was counted as limited."""
    motors.positions[1], motors.velocities[1] = position, velocity
    for at in (t - 0.001, t):
        clamped = driver.status["knee"].clamped
        clock.t = at
        driver.set_command("knee", *command)
        driver.set_command("ankle", 0.0)
        driver.cycle()
    return motors.emulators[1].target, driver.status["knee"].clamped - clamped


def test_the_gains_follow_the_ramp_and_the_thermal_derate(exact):
    """kp and kd are scaled by ramp × derate like the torque: half-way through the ramp
    (0.5) at 70 °C (0.5), kp 100 → 25 and kd 2 → 0.5; the spring 25 × 0.05 fits the limit
    12 × 0.25 = 3 N·m, so nothing else is lowered."""
    driver, motors, clock = exact
    driver.gains["knee"] = (100.0, 2.0)
    motors.emulators[1].temperature_override_c = 70.0
    target, limited = impedance_cycle(driver, motors, clock, 10.125, (0.0, 1.05, 0.0))
    assert driver.ramp_factor(10.125) == pytest.approx(0.5)
    assert driver.status["knee"].derate == pytest.approx(0.5)
    assert target.kp == pytest.approx(25.0, abs=0.13) and target.kd == pytest.approx(0.5, abs=0.002)
    assert target.p_des == pytest.approx(1.05, abs=1e-3) and abs(target.t_ff) < 0.02
    assert driver.status["knee"].commanded_torque == pytest.approx(1.25, abs=0.01)
    assert not limited


@pytest.mark.parametrize(("p_des", "velocity", "room"), [
    (1.05, -3.0, 7.0),  # spring +5, damper +15: kd keeps 12 − 5
    (0.95, 3.0, 7.0),  # spring −5, damper −15: the same room on the other side
    (1.11, -3.0, 1.0),  # spring +11: 1 N·m left to the damper
    (1.11, -0.5, 1.0),  # the same at a slow speed (|v_des − v| under 1 rad/s)
    (0.89, 0.5, 1.0),  # and on the other side
])
def test_kd_is_lowered_to_the_room_the_spring_leaves(exact, p_des, velocity, room):
    """kp 100, kd 5, limit 12 N·m: spring + damper would exceed it, so kd becomes
    room / |v_des − v| and the sum is exactly the limit; no feed-forward is added."""
    driver, motors, clock = exact
    driver.gains["knee"] = (100.0, 5.0)
    target, limited = impedance_cycle(driver, motors, clock, 11.0, (0.0, p_des, 0.0),
                                      velocity=velocity)
    v = driver.status["knee"].velocity
    assert v == pytest.approx(velocity, abs=0.02)
    assert target.kd * abs(v) == pytest.approx(room, abs=0.05)  # the spring is quantised
    assert abs(target.t_ff) < 0.02
    assert driver.status["knee"].commanded_torque == pytest.approx(math.copysign(12.0, -velocity),
                                                                  abs=0.01)
    assert limited


@pytest.mark.parametrize(("effort", "t_ff"), [(10.0, 7.0), (-10.0, -10.0), (-20.0, -12.0)])
def test_the_feed_forward_gets_what_the_spring_leaves(exact, effort, t_ff):
    """Spring +5 N·m (kp 100, 0.05 rad): the feed-forward is cut to 12 − 5 = 7 on the spring's
    side, and to the patient's ±12 on its own (−10 fits: −5 in all)."""
    driver, motors, clock = exact
    driver.gains["knee"] = (100.0, 0.0)
    target, limited = impedance_cycle(driver, motors, clock, 11.0, (effort, 1.05, None))
    assert target.t_ff == pytest.approx(t_ff, abs=0.02)
    assert bool(limited) is (t_ff != effort)  # counted when the feed-forward was cut
    assert target.kp == pytest.approx(100.0, abs=0.13) and target.kd == 0.0
    assert driver.status["knee"].commanded_torque == pytest.approx(5.0 + t_ff, abs=0.03)


@pytest.mark.parametrize(("effort", "t_ff"), [(-10.0, -6.0), (10.0, 10.0), (-3.0, -3.0)])
def test_the_feed_forward_gets_what_the_damper_leaves(exact, effort, t_ff):
    """kd 2 toward rest at +3 rad/s: the damper gives −6 N·m, so the feed-forward may go
    down to −12 + 6 (and up to its own 12)."""
    driver, motors, clock = exact
    driver.gains["knee"] = (0.0, 2.0)
    target, _ = impedance_cycle(driver, motors, clock, 11.0, (effort, None, 0.0), velocity=3.0)
    damper = 2.0 * -driver.status["knee"].velocity
    assert damper == pytest.approx(-6.0, abs=0.05)
    assert target.t_ff == pytest.approx(t_ff, abs=0.06)
    assert driver.status["knee"].commanded_torque == pytest.approx(damper + target.t_ff, abs=0.03)


@pytest.mark.parametrize(("position", "velocity", "kp", "kd"), [
    (1.05, None, 100.0, 2.0),  # a pose: spring and damping toward rest
    (None, 0.5, 0.0, 2.0),  # a velocity: damping toward it, no spring
    (None, None, 0.0, 0.0),  # a torque only: no impedance at all
])
def test_which_gains_a_command_switches_on(exact, position, velocity, kp, kd):
    driver, motors, clock = exact
    driver.gains["knee"] = (100.0, 2.0)
    target, _ = impedance_cycle(driver, motors, clock, 11.0, (1.0, position, velocity))
    assert target.kp == pytest.approx(kp, abs=0.13) and target.kd == pytest.approx(kd, abs=0.002)
    assert target.v_des == pytest.approx(velocity or 0.0, abs=0.03)
    assert target.p_des == pytest.approx(position or 0.0, abs=1e-3)


def test_a_command_exactly_at_the_limits_is_not_counted_clamped(exact):
    """12 N·m asked at a 12 N·m limit, a pose exactly at the range's end: nothing was
    changed, so nothing is counted; a step outside either is."""
    driver, motors, clock = exact
    hi = driver.position_limit["knee"][1]
    driver.gains["knee"] = (0.0, 0.0)
    target, limited = impedance_cycle(driver, motors, clock, 11.0, (12.0, hi, None))
    assert target.t_ff == pytest.approx(12.0, abs=0.02)
    assert target.p_des == pytest.approx(hi, abs=1e-3)
    assert not limited
    assert impedance_cycle(driver, motors, clock, 11.1, (12.0 + 1e-9, hi, None))[1]
    assert impedance_cycle(driver, motors, clock, 11.2, (12.0, hi + 1e-9, None))[1]
    lo = driver.position_limit["knee"][0]
    target, limited = impedance_cycle(driver, motors, clock, 11.3, (-12.0, lo, None))
    assert target.t_ff == pytest.approx(-12.0, abs=0.02) and not limited
    assert impedance_cycle(driver, motors, clock, 11.4, (-12.0, lo - 1e-9, None))[1]


class ProtocolWithout:
    """A protocol that lacks the wrong-profile probe (`probe_frames`, `reply_origin`) but
    what `keep` names: a framing the driver cannot probe in another profile."""

    def __init__(self, inner, keep=()):
        self._inner, self._keep = inner, keep

    def __getattr__(self, name):
        if name in ("probe_frames", "reply_origin") and name not in self._keep:
            raise AttributeError(name)
        return getattr(self._inner, name)


@pytest.mark.parametrize("keep", [(), ("probe_frames",), ("reply_origin",)])
def test_a_protocol_that_cannot_probe_reports_the_motors_silent(keep):
    """Motors answering in the other profile, and no way to probe it: silent, no hint."""
    from exo_ros.canbus.protocol import get_protocol

    maps = shipped_device("legacy").motors
    protocol = ProtocolWithout(get_protocol("ak_mit", {m.can_id: m.spec
                                                       for m in maps.values()}), keep)
    driver, _, _ = inline_rig("v3", "legacy", protocol=protocol)
    with pytest.raises(NoReplyError) as err:
        driver.check_motors()
    assert str(err.value).startswith("no reply from ankle (id 2), knee (id 1) after enter")
    driver.close()


def errno_only(number):
    """An OSError that carries its errno but prints no number (nor anything else)."""
    exc = OSError()
    exc.errno = number
    return exc


@pytest.mark.parametrize(("error", "detail"), [
    (OSError(errno.ENOBUFS, "No buffer space available"), "send buffer full (ENOBUFS)"),
    (errno_only(errno.ENOBUFS), "send buffer full (ENOBUFS)"),
    (can.CanOperationError("Failed to transmit", error_code=errno.ENOBUFS),
     "send buffer full (ENOBUFS)"),
    (can.CanOperationError("Network is down"), "Network is down"),
])
def test_a_send_error_latches_bus_error_keeping_motor_mode(error, detail):
    """A lost frame mid-session: BUS_ERROR with what failed (a full queue named as such),
    counted; the motors are still in motor mode and get zero torque from the next cycle."""
    rig = Rig(bus_wrapper=FailsSends, gains={"knee": (0.0, 0.0)})
    try:
        rig.enable()
        rig.run(0.3, knee=8.0, ankle=1.0)
        rig.driver.bus.error, rig.driver.bus.failures = error, 1
        rig.step(knee=8.0, ankle=1.0)
        assert rig.driver.state is DriverState.FAULT and rig.driver.fault is DriverFault.BUS_ERROR
        assert rig.driver.fault_detail == detail
        assert rig.driver.counters.send_errors == 1
        rig.driver.bus.failures = 1  # a second lost frame (a zero torque): counted too
        rig.step(knee=8.0, ankle=1.0)
        assert rig.driver.counters.send_errors == 2 and rig.driver.fault_detail == detail
        rig.run(0.01, knee=8.0, ankle=1.0)
        for can_id in (KNEE, ANKLE):
            assert abs(rig.last(can_id).t_ff) < 0.02
        assert all(e.motor_mode for e in rig.motors.emulators.values())
    finally:
        rig.close()


def test_frames_sent_and_replies_received_are_counted_per_motor(exact):
    driver, motors, clock = exact
    assert [(st.sent, st.received) for st in driver.status.values()] == [(1, 1), (1, 1)]
    for t in (11.0, 11.002, 11.004):
        clock.t = t
        driver.set_command("knee", 1.0)
        driver.set_command("ankle", 0.0)
        driver.cycle()
    assert [(st.sent, st.received) for st in driver.status.values()] == [(4, 3), (4, 3)]
    assert driver.poll() == 2  # the replies to the last commands: both ours
    for msg in (can.Message(arbitration_id=0, is_error_frame=True),
                can.Message(arbitration_id=1, is_remote_frame=True, dlc=8),
                can.Message(arbitration_id=0x123, data=bytes(8))):
        motors.inject(msg)
    assert driver.poll() == 0
    assert driver.counters.foreign_frames == 3
    assert [st.received for st in driver.status.values()] == [4, 4]


def test_close_exits_motor_mode_where_it_is_on_and_sends_nothing_otherwise(exact):
    driver, motors, clock = exact
    motors.emulators[1].error_code = 4  # under-voltage: a fault that keeps motor mode
    for t in (11.0, 11.002):
        clock.t = t
        driver.set_command("knee", 1.0)
        driver.set_command("ankle", 0.0)
        driver.cycle()
    assert driver.state is DriverState.FAULT and all(
        e.motor_mode for e in motors.emulators.values())
    driver.close()
    assert not any(e.motor_mode for e in motors.emulators.values())
    sent = len(motors.received)
    driver.close()
    assert len(motors.received) == sent and driver.state is DriverState.CLOSED


def test_close_of_a_connected_driver_sends_nothing():
    driver, motors, _ = inline_rig("legacy", "legacy")
    driver.check_motors()
    sent = len(motors.received)
    driver.close()
    assert len(motors.received) == sent


@pytest.mark.parametrize("lost", [1, 2], ids=["the_knee_alone", "both"])
def test_close_resends_an_exit_still_owed(lost):
    rig = Rig(bus_wrapper=LosesExits)
    try:
        rig.enable()
        rig.run(0.05, knee=3.0, ankle=0.0)
        rig.driver.bus.failures = lost
        rig.driver.disable()  # the first `lost` exits lost (the knee's first): owed
        assert rig.driver.state is DriverState.CONNECTED
        assert [bool(st.exit_owed) for st in rig.driver.status.values()] == [True, lost == 2]
        rig.driver.close()
        rig.settle()
        assert not any(e.motor_mode for e in rig.motors.emulators.values())
    finally:
        rig.motors.close()


class ShutdownFails(FailsSends):
    def shutdown(self):
        super().shutdown()
        raise can.CanOperationError("already closed")


def test_close_survives_a_bus_that_fails_to_shut_down():
    rig = Rig(bus_wrapper=ShutdownFails)
    try:
        rig.enable()
        rig.driver.close()
        assert rig.driver.state is DriverState.CLOSED
    finally:
        rig.motors.close()


def test_error_frames_during_the_probe_are_neither_answers_nor_its_end():
    """An error frame shaped like the silent ankle's V3 reply comes before the knee's real
    one: the knee is still found, the ankle still silent."""
    driver, motors, _ = inline_rig("v3", "legacy")
    motors.silent.add(2)
    motors.noise = [can.Message(arbitration_id=ak_v3.reply_id(2), is_extended_id=True,
                                is_error_frame=True, data=bytes(8))]
    with pytest.raises(NoReplyError) as err:
        driver.check_motors()
    assert str(err.value).startswith(
        "knee (id 1) answers with V3 frames; set motors.knee.firmware: v3; no reply from "
        "ankle (id 2) after enter")
    driver.close()


class RecvFails(InlineMotors):
    """Motors whose bus end cannot be read (the interface went down)."""

    def _recv_internal(self, timeout):
        raise can.CanOperationError("Network is down")


def test_a_bus_that_cannot_be_read_at_start_up_reports_the_motors_silent():
    clock = FakeClock()
    maps = shipped_device("legacy").motors
    motors = RecvFails({m.can_id: m.spec for m in shipped_device("v3").motors.values()}, clock)
    driver = MotorDriver(motors, maps, clock=clock, config=DriverConfig(startup_timeout=0.05))
    with pytest.raises(NoReplyError, match=r"^no reply from ankle \(id 2\), knee \(id 1\) "):
        driver.check_motors()
    driver.close()


def unbounded(maps):
    """`maps` without the frame's position ranges (any reading is plausible)."""
    return {j: replace(m, position_range=(-math.inf, math.inf)) for j, m in maps.items()}


def test_an_enable_clears_a_range_cut_the_last_session_left_active():
    """The diagnostics' "range cut active" belongs to a session: a new one has cut nothing
    yet, even when the last one ended in the middle of a cut."""
    maps = unbounded(shipped_device("legacy").motors)
    driver, motors, clock = inline_rig("legacy", "legacy", config=EXACT, clock=SetClock(10.0),
                                       motor_maps=maps, driver_maps=maps,
                                       position_limits={"knee": (0.0, 2.0)})
    try:
        motors.positions[1] = 2.5  # past the knee's 2 rad
        driver.enable()
        for t in (11.0, 11.002):
            clock.t = t
            driver.set_command("knee", 3.0)  # outward: cut
            driver.set_command("ankle", 0.0)
            driver.cycle()
        assert driver.status["knee"].range_cut_active
        driver.disable()
        motors.positions[1] = 1.0
        driver.enable()
        assert not driver.status["knee"].range_cut_active
    finally:
        driver.close()


def test_each_enable_starts_a_new_session():
    """After disable and enable: no fault text left, the position unwrapped from the new
    reply alone (the knee moved across the reply's ±12.5 rad wrap while disabled), the
    range-cut count and its notice start again, and a command gap counts again."""
    maps = unbounded(shipped_device("legacy").motors)
    driver, motors, clock = inline_rig("legacy", "legacy", config=EXACT, clock=SetClock(10.0),
                                       motor_maps=maps, driver_maps=maps,
                                       position_limits={"knee": (0.0, 2.0)})
    motors.positions[1] = 12.4
    driver.enable()
    assert driver.fault_detail == "" and driver.readings()["knee"].position == pytest.approx(
        12.4, abs=1e-3)
    notices = []
    for t in (11.0, 11.002, 11.004):
        clock.t = t
        driver.set_command("knee", 3.0)  # outward, past the knee's 2 rad: cut
        driver.set_command("ankle", 0.0)
        driver.cycle()
        notices.append(len(driver.take_notices()))
    assert notices == [1, 0, 0]  # at the first cut, once
    clock.t = 11.5
    driver.cycle()  # a gap
    assert driver.counters.command_timeouts == 1
    assert driver.status["knee"].range_cuts == 3
    driver.disable()
    motors.positions[1] = -12.4
    clock.t = 12.0
    driver.enable()
    assert driver.readings()["knee"].position == pytest.approx(-12.4, abs=1e-3)
    assert driver.status["knee"].range_cuts == 0 and not driver.command_stale
    clock.t = 12.5
    driver.cycle()  # no command since the enable: stale, a new gap
    assert driver.counters.command_timeouts == 2
    for t in (13.0, 13.002, 13.004):  # after the gap the ramp starts at zero: no cut at 13.0
        clock.t = t
        driver.set_command("knee", -3.0)  # outward past 0 rad now
        driver.set_command("ankle", 0.0)
        driver.cycle()
    assert driver.status["knee"].range_cuts == 2
    (notice,) = driver.take_notices()
    assert notice == ("knee measured at -710.5°, at or beyond its hard range 0.0°..114.6°: "
                      "torque pushing it further out is cut (counted in range_cuts)")
    driver.close()


def test_a_failed_enable_leaves_the_driver_connected_and_the_motors_out_of_motor_mode():
    driver, motors, _ = inline_rig("legacy", "legacy")
    motors.emulators[1].reply_dlc = 6  # no temperature: refused
    with pytest.raises(NoReplyError, match="replies without a temperature"):
        driver.enable()
    assert driver.state is DriverState.CONNECTED
    assert not any(e.motor_mode for e in motors.emulators.values())
    motors.emulators[1].reply_dlc = 8
    motors.silent.add(2)
    with pytest.raises(NoReplyError, match=r"^enable failed: no reply from ankle$"):
        driver.enable()
    assert driver.state is DriverState.CONNECTED
    assert not any(e.motor_mode for e in motors.emulators.values())
    driver.close()


def test_a_second_close_does_nothing_even_with_exits_still_owed():
    """Every frame lost (the interface is down): the first close tries zero torque and the
    exits once and releases the bus; a second close must not try again."""
    rig = Rig(bus_wrapper=FailsSends)
    try:
        rig.enable()
        rig.driver.bus.failures = 10**6
        rig.driver.close()
        tried = 10**6 - rig.driver.bus.failures
        assert tried == 4  # zero and exit, two motors
        assert rig.driver.state is DriverState.CLOSED
        rig.driver.close()
        rig.driver.cycle()  # closed: a cycle sends nothing either
        assert 10**6 - rig.driver.bus.failures == tried
    finally:
        rig.motors.close()


def test_a_reading_exactly_at_the_frames_range_end_is_plausible():
    """The knee's reply position is 16 bits over ±12.5 rad: its range ends exactly at the
    value a reply decodes to are inside; a nanoradian less is outside."""
    from exo_ros.canbus.ak_mit import float_to_uint, uint_to_float

    spec = shipped_device("legacy").motors["knee"].spec
    reading = uint_to_float(float_to_uint(1.3, spec.p_min, spec.p_max, 16), spec.p_min,
                            spec.p_max, 16)
    maps = shipped_device("legacy").motors
    for lo, hi, plausible in ((-0.17, reading, True), (reading, 2.79, True),
                              (-0.17, reading - 1e-9, False), (reading + 1e-9, 2.79, False)):
        driver_maps = {**maps, "knee": replace(maps["knee"], position_range=(lo, hi))}
        driver, motors, _ = inline_rig("legacy", "legacy", driver_maps=driver_maps)
        motors.positions[1] = 1.3
        if plausible:
            driver.check_motors()
        else:
            with pytest.raises(NoReplyError, match=r"^knee \(id 1\) reads 74\.5°, outside"):
                driver.check_motors()
        driver.close()


def test_an_exit_lost_on_the_way_out_of_a_fault_still_ends_the_traffic():
    """A fatal error exits motor mode; one exit is lost to a send error on the way (a second
    fault, BUS_ERROR, that keeps motor mode): the exit is resent, and from then on nothing
    more goes to the motors (no zero torque to motors that left motor mode)."""
    rig = Rig(bus_wrapper=LosesExits)
    try:
        rig.enable()
        rig.run(0.05, knee=3.0, ankle=0.0)
        rig.driver.bus.failures = 1
        rig.motors.emulators[KNEE].error_code = 2  # over-current: fatal
        rig.run(0.02, knee=3.0, ankle=0.0)
        assert rig.driver.fault is DriverFault.MOTOR_ERROR
        assert rig.driver.bus.failures == 0 and rig.driver.counters.send_errors == 1
        assert not any(e.motor_mode for e in rig.motors.emulators.values())
        since = rig.mark()
        rig.run(0.05, knee=3.0, ankle=0.0)
        assert rig.motors.received[since:] == []
    finally:
        rig.close()


@pytest.mark.parametrize(("side", "at_the_end"), [("hi", True), ("hi", False), ("lo", True),
                                                   ("lo", False)])
def test_a_joint_measured_exactly_at_its_hard_range_end_is_cut_outward(side, at_the_end):
    """The range's end set to exactly what the knee's reply decodes to (16 bits over
    ±12.5 rad): at it, torque further out is cut; a nanoradian inside, it goes through."""
    from exo_ros.canbus.ak_mit import float_to_uint, uint_to_float

    spec = shipped_device("legacy").motors["knee"].spec
    p = uint_to_float(float_to_uint(1.3, spec.p_min, spec.p_max, 16), spec.p_min, spec.p_max,
                      16)
    margin = 0.0 if at_the_end else 1e-9
    limits = (0.0, p + margin) if side == "hi" else (p - margin, 2.0)
    outward = 5.0 if side == "hi" else -5.0
    driver, motors, clock = inline_rig("legacy", "legacy", config=EXACT, clock=SetClock(10.0),
                                       position_limits={"knee": limits})
    motors.positions[1] = 1.3
    driver.enable()
    assert driver.readings()["knee"].position == p
    target, limited = impedance_cycle(driver, motors, clock, 11.0, (outward, None, None),
                                      position=1.3)
    assert target.t_ff == pytest.approx(0.0 if at_the_end else outward, abs=0.02)
    assert driver.status["knee"].range_cut_active is at_the_end
    assert bool(limited) is at_the_end  # a cut is counted as a limited command
    driver.close()


def test_past_the_range_small_outward_terms_are_cut_and_a_zero_damper_keeps_its_kd():
    """Past full flexion: half a newton-metre outward is cut too, and so is a damper of
    half a newton-metre outward; a damper that gives nothing (the velocity command equals the
    measured velocity) keeps its kd while the outward feed-forward beside it is cut."""
    from exo_ros.canbus.ak_mit import float_to_uint, uint_to_float

    spec = shipped_device("legacy").motors["knee"].spec
    v = uint_to_float(float_to_uint(0.0, spec.v_min, spec.v_max, 12), spec.v_min, spec.v_max,
                      12)  # what the knee's velocity field reads at rest
    driver, motors, clock = inline_rig("legacy", "legacy", config=EXACT, clock=SetClock(10.0),
                                       position_limits={"knee": (0.0, 1.0)})
    motors.positions[1] = 1.3
    driver.enable()
    driver.gains["knee"] = (0.0, 2.0)
    target, _ = impedance_cycle(driver, motors, clock, 11.0, (0.5, None, None), position=1.3)
    assert abs(target.t_ff) < 0.02 and driver.status["knee"].range_cut_active
    # kd 2 toward 0.25 rad/s faster outward: a 0.5 N·m damper outward, cut.
    target, _ = impedance_cycle(driver, motors, clock, 11.1, (0.0, None, v + 0.25),
                                position=1.3)
    assert target.kd == 0.0 and driver.status["knee"].range_cut_active
    assert driver.status["knee"].velocity == v
    assert driver.status["knee"].commanded_torque == 0.0  # nothing left of the damper
    target, _ = impedance_cycle(driver, motors, clock, 11.2, (1.0, None, v), position=1.3)
    assert abs(target.t_ff) < 0.02 and target.kd == pytest.approx(2.0, abs=0.002)
    driver.close()


def test_at_the_range_end_a_spring_that_holds_it_keeps_its_kp():
    """Measured exactly at the range's end and asked to hold exactly there (a spring of 0,
    inward-only around it): the outward feed-forward is cut, the spring's kp is kept."""
    from exo_ros.canbus.ak_mit import float_to_uint, uint_to_float

    spec = shipped_device("legacy").motors["knee"].spec
    p = uint_to_float(float_to_uint(1.3, spec.p_min, spec.p_max, 16), spec.p_min, spec.p_max,
                      16)
    driver, motors, clock = inline_rig("legacy", "legacy", config=EXACT, clock=SetClock(10.0),
                                       position_limits={"knee": (0.0, p)})
    motors.positions[1] = 1.3
    driver.enable()
    driver.gains["knee"] = (100.0, 0.0)
    target, _ = impedance_cycle(driver, motors, clock, 11.0, (1.0, p, None), position=1.3)
    assert driver.status["knee"].range_cut_active and abs(target.t_ff) < 0.02
    assert target.kp == pytest.approx(100.0, abs=0.13) and target.p_des == pytest.approx(p)
    driver.close()


@pytest.mark.parametrize(("firmware", "fault", "detail"), [
    ("v3", DriverFault.OVER_TEMPERATURE,
     "knee (id 1) reports over-temperature (error code 6) at 25 °C"),  # MOSFET, V3
    ("legacy", DriverFault.MOTOR_ERROR, "knee (id 1) error code 6 (phase current unbalance)"),
])
def test_an_error_code_is_read_in_its_firmware_profile(firmware, fault, detail):
    driver, motors, clock = inline_rig(firmware, firmware, config=EXACT, clock=SetClock(10.0))
    driver.enable()
    motors.emulators[1].error_code = 6
    for t in (11.0, 11.002):
        clock.t = t
        driver.set_command("knee", 1.0)
        driver.set_command("ankle", 0.0)
        driver.cycle()
    assert driver.fault is fault and driver.fault_detail == detail
    driver.close()


def test_every_silent_motor_is_named(exact):
    driver, motors, clock = exact
    motors.silent.update({1, 2})
    for t in (11.0, 11.0625):
        clock.t = t
        driver.cycle()
    assert driver.fault is DriverFault.REPLY_TIMEOUT
    assert driver.fault_detail == "knee (id 1) silent for 62 ms, ankle (id 2) silent for 62 ms"


def test_a_spring_the_codec_rounds_outward_at_the_range_end_is_cut():
    """V3: the reply's position is a multiple of 0.1°, the command's a 16-bit step. The
    knee measured exactly at its range's end (74.1°) and asked to hold there: the target the
    motor receives is rounded 0.18 mrad further out, so even that spring pushes outward and
    is cut (kp 0): the motor's law stays inward-only."""
    from exo_ros.canbus.ak_mit import float_to_uint, uint_to_float

    spec = shipped_device("v3").motors["knee"].spec
    p = ak_v3.decode_reply(1, (741).to_bytes(2, "big") + bytes(6), spec).position
    assert uint_to_float(float_to_uint(p, spec.p_min, spec.p_max, 16), spec.p_min,
                         spec.p_max, 16) > p  # rounded outward
    driver, motors, clock = inline_rig("v3", "v3", config=EXACT, clock=SetClock(10.0),
                                       position_limits={"knee": (0.0, p)})
    motors.positions[1] = p
    driver.enable()
    assert driver.readings()["knee"].position == p
    driver.gains["knee"] = (100.0, 0.0)
    target, _ = impedance_cycle(driver, motors, clock, 11.0, (0.0, p, None), position=p)
    assert driver.status["knee"].range_cut_active
    assert target.kp == 0.0 and abs(target.t_ff) < 0.02
    assert driver.status["knee"].commanded_torque == 0.0
    driver.close()


def test_a_stale_command_ends_a_range_cut_and_the_predicted_torque():
    driver, motors, clock = inline_rig("legacy", "legacy", config=EXACT, clock=SetClock(10.0),
                                       position_limits={"knee": (0.0, 1.0)})
    motors.positions[1] = 1.3
    driver.enable()
    impedance_cycle(driver, motors, clock, 11.0, (3.0, None, None), position=1.3)
    impedance_cycle(driver, motors, clock, 11.01, (-3.0, None, None), position=1.3)
    st = driver.status["knee"]
    assert not st.range_cut_active and st.commanded_torque == pytest.approx(-3.0, abs=0.01)
    impedance_cycle(driver, motors, clock, 11.02, (3.0, None, None), position=1.3)
    assert st.range_cut_active
    clock.t = 11.5
    driver.cycle()  # stale: zero torque, nothing cut
    assert driver.command_stale and not st.range_cut_active and st.commanded_torque == 0.0
    driver.close()


def test_every_refused_command_is_counted_by_its_reason(exact):
    driver, _, _ = exact
    for _ in range(2):
        assert not driver.set_command("hip", 1.0)
        assert not driver.set_command("knee", math.nan)
        assert not driver.set_command("knee", 1.0, age=1.0)
    c = driver.counters
    assert (c.unknown_joints, c.nonfinite_commands, c.stale_commands) == (2, 2, 2)
    assert c.rejected_commands == 6


def test_an_estop_right_after_an_enable_brakes_with_the_floor_alone():
    """No command sent yet: nothing commanded, nothing measured, so the stop's bound is the
    floor (0 here): no damping at all, whatever the last session commanded."""
    config = replace(EXACT, stop_torque_floor=0.0)
    driver, motors, clock = inline_rig("legacy", "legacy", config=config, clock=SetClock(10.0))
    driver.enable()
    for t in (11.0, 11.002):
        clock.t = t
        driver.set_command("knee", 8.0)
        driver.set_command("ankle", 0.0)
        driver.cycle()
    driver.disable()
    motors.velocities[1] = 1.0
    driver.enable()
    driver.estop()
    assert driver.state is DriverState.STOPPING
    assert motors.emulators[1].target.kd == pytest.approx(0.0, abs=0.01)  # the field's zero
    driver.close()


def test_a_supported_stop_of_a_leg_at_rest_ends_the_cycle_its_support_has_faded():
    """At rest throughout, but held by the gravity support: the stop goes on until the
    support has faded (stop_support_time, 2 s), and ends at rest on exactly that cycle; the
    detail says how long it took and why, and nothing more is sent after the exit."""
    clock = SetClock(10.0)
    driver, motors, _ = inline_rig("legacy", "legacy", config=EXACT, clock=clock,
                                   gravity=lambda q: {"knee": 1.5, "ankle": 0.0})
    try:
        driver.enable()
        driver.estop()
        for t in (10.5, 11.0, 11.5, 11.75, 11.96875):
            clock.t = t
            driver.cycle()
            assert driver.state is DriverState.STOPPING, t
        clock.t = 10.0 + EXACT.stop_support_time
        driver.cycle()
        assert driver.state is DriverState.FAULT and driver.fault is DriverFault.ESTOP
        assert driver.fault_detail == (
            "e-stop pressed: controlled stop ended after 2.00 s (at rest)")
        assert motors.torque_free() and not any(e.motor_mode for e in motors.emulators.values())
        sent = len(motors.received)
        for t in (12.25, 12.5):
            clock.t = t
            driver.cycle()
        assert len(motors.received) == sent  # out of motor mode: left alone
    finally:
        driver.close()


def test_a_stop_of_a_moving_leg_ends_at_stop_time_and_says_so():
    clock = SetClock(10.0)
    driver, motors, _ = inline_rig("legacy", "legacy", config=EXACT, clock=clock)
    try:
        driver.enable()
        motors.velocities[1] = 0.5  # never at rest
        driver.estop()
        for t in (11.0, 12.0, 12.96875):
            clock.t = t
            driver.cycle()
            assert driver.state is DriverState.STOPPING, t
        clock.t = 10.0 + EXACT.stop_time
        driver.cycle()
        assert driver.state is DriverState.FAULT and driver.fault is DriverFault.ESTOP
        assert driver.fault_detail == "e-stop pressed: controlled stop ended after 3.00 s"
        assert not any(e.motor_mode for e in motors.emulators.values())
    finally:
        driver.close()


def frame_torque(driver, motors, joint, cmd):
    """The joint torque (N·m) a decoded motor command produces at the motor's reported state."""
    m = driver.motors[joint]
    tau = predicted(cmd, motors.positions[m.can_id], motors.velocities[m.can_id])
    return m.direction * m.joint_gear * m.torque_scale * tau


@pytest.mark.parametrize("support_time", [0.0, 0.5])
def test_the_stop_support_is_the_model_at_the_measured_pose_fading_over_its_time(support_time):
    """The model's holding torque at the measured pose × (1 − t / stop_support_time) as t_ff,
    then none (0 s: none at all); a joint the model says nothing about gets none. The status
    predicts the torque each frame produces (damper + support)."""
    config = replace(EXACT, stop_support_time=support_time)
    clock = SetClock(10.0)
    poses = []

    def model(q):
        poses.append(dict(q))
        return {"knee": 3.0 * math.cos(q["knee"])}  # the ankle: nothing said

    driver, motors, _ = inline_rig("legacy", "legacy", config=config, clock=clock,
                                   gravity=model)
    try:
        motors.positions.update({1: 1.0, 2: 0.25})
        motors.velocities[1] = 0.5  # a moving knee: never at rest
        driver.enable()
        knee, ankle = driver.status["knee"], driver.status["ankle"]
        pose = {"knee": knee.position, "ankle": ankle.position}
        driver.estop()
        for t in (10.0, 10.125, 10.25, 10.375, 10.5, 10.75, 11.0):
            clock.t = t
            if t > 10.0:
                driver.cycle()
            assert driver.state is DriverState.STOPPING
            fade = max(0.0, 1.0 - (t - 10.0) / support_time) if support_time else 0.0
            cmd = motors.emulators[1].target
            t_ff = driver.motors["knee"].direction * driver.motors["knee"].torque_scale * (
                driver.motors["knee"].joint_gear * cmd.t_ff)
            assert t_ff == pytest.approx(fade * 3.0 * math.cos(knee.position), abs=0.02), t
            assert abs(motors.emulators[2].target.t_ff) < 0.02, t
            assert cmd.kd > 0.0 and cmd.kp == 0.0
            assert knee.commanded_torque == pytest.approx(
                frame_torque(driver, motors, "knee", cmd), abs=TOL), t
        # Evaluated at the measured pose while there is support to give (0 s: never).
        assert bool(poses) == (support_time > 0.0)
        assert all(q == pytest.approx(pose) for q in poses)
    finally:
        driver.close()


@pytest.mark.parametrize("error", [ValueError("pose outside the model"),
                                   ZeroDivisionError("singular"), OverflowError("huge")])
def test_a_stop_whose_gravity_model_fails_damps_without_support(error):
    """A model that cannot give the holding torque at the measured pose (ValueError, an
    ArithmeticError) gives no support at all, never a guess: the frames carry the damper
    alone (kp = 0, no t_ff) and the stop goes on as one without a model."""
    clock = SetClock(10.0)

    def model(q):
        raise error

    driver, motors, _ = inline_rig("legacy", "legacy", config=EXACT, clock=clock,
                                   gravity=model)
    try:
        motors.positions.update({1: 1.0, 2: 0.25})
        motors.velocities[1] = 0.5  # a moving knee: damped
        driver.enable()
        driver.estop()
        for t in (10.0, 10.25, 10.5):
            clock.t = t
            if t > 10.0:
                driver.cycle()
            assert driver.state is DriverState.STOPPING, t
            for can_id in (1, 2):
                cmd = motors.emulators[can_id].target
                assert cmd.kp == 0.0 and abs(cmd.t_ff) < 0.02, (t, can_id)
            assert motors.emulators[1].target.kd > 0.0
    finally:
        driver.close()


class FullQueue(FailsSends):
    """A send queue that stays full: each send waits its timeout (at most 0.5 s; forever
    without one), as SocketCAN does, then fails."""

    def send(self, msg, timeout=None):
        if self.failures:
            time.sleep(0.5 if timeout is None else min(timeout, 0.5))
        super().send(msg, timeout)


def test_a_full_send_queue_holds_a_cycle_only_milliseconds():
    rig = Rig(bus_wrapper=FullQueue)
    try:
        rig.enable()
        rig.run(0.05, knee=3.0, ankle=0.0)
        rig.driver.bus.failures = 10**6
        start = time.monotonic()
        rig.driver.set_command("knee", 3.0)
        rig.driver.cycle()
        assert time.monotonic() - start < 0.1
        assert rig.driver.fault is DriverFault.BUS_ERROR
    finally:
        rig.driver.bus.failures = 0
        rig.close()


def test_every_own_frame_read_back_is_counted_as_an_echo_not_a_reply():
    driver, motors, clock = inline_rig("legacy", "legacy", config=EXACT, clock=SetClock(10.0))
    motors.echo = True
    driver.enable()
    for t in (11.0, 11.002, 11.004):
        clock.t = t
        driver.set_command("knee", 1.0)
        driver.set_command("ankle", 0.0)
        driver.cycle()
    assert driver.poll() == 2  # the two replies are ours, the two echoes before them are not
    sent = sum(st.sent for st in driver.status.values())
    assert sent == 8  # enter, then three commands, per motor
    assert driver.counters.echoed_frames == sent and driver.counters.foreign_frames == 0
    assert [st.received for st in driver.status.values()] == [4, 4]
    driver.close()


class LosesOneExit(LosesExits):
    """Exits to `can_id` alone fail, `failures` times."""

    can_id = ANKLE

    def send(self, msg, timeout=None):
        if msg.arbitration_id != self.can_id:
            return self.inner.send(msg, timeout)
        return super().send(msg, timeout)


def test_an_exit_owed_by_the_second_motor_alone_is_resent():
    rig = Rig(bus_wrapper=LosesOneExit)
    try:
        rig.enable()
        rig.run(0.05, knee=3.0, ankle=0.0)
        rig.driver.bus.failures = 1
        rig.driver.disable()
        assert [st.exit_owed for st in rig.driver.status.values()] == [0, EXIT_RETRIES]
        rig.run(0.01)
        assert not any(e.motor_mode for e in rig.motors.emulators.values())
    finally:
        rig.close()


def test_a_motor_whose_replies_sometimes_lack_the_temperature_is_refused():
    """At start-up the knee answers once without and once with its temperature: any reply
    without it is enough to refuse (nothing could protect it while those come)."""
    from exo_ros.canbus.ak_mit import MitReply, encode_reply

    spec = shipped_device("legacy").motors["knee"].spec
    driver, motors, _ = inline_rig("legacy", "legacy")
    six = encode_reply(MitReply(1, 0.0, 0.0, 0.0, 25.0, 0), spec, 6)
    motors.noise = [can.Message(arbitration_id=0, data=six, is_extended_id=False)]
    with pytest.raises(NoReplyError, match=r"^knee \(id 1\) replies without a temperature"):
        driver.check_motors()
    driver.close()


def test_an_error_frame_shaped_like_a_reply_is_not_one(exact):
    driver, motors, _ = exact
    received = driver.status["knee"].received
    motors.inject(can.Message(arbitration_id=0, is_error_frame=True, is_extended_id=False,
                              data=motors.emulators[1].reply_payload()))
    assert driver.poll() == 0
    assert driver.status["knee"].received == received and driver.counters.foreign_frames == 1
