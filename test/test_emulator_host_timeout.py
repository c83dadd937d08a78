"""The emulated firmware's host-silence timeout ("CAN Timeout (cycles)", 0 = none)."""

from __future__ import annotations

import pytest

from exo_ros.canbus.ak_mit import MitCommand, SpecialFrame, decode_reply, encode_command
from exo_ros.canbus.ak_mit import special_frame_data as special
from exo_ros.canbus.emulator import DEFAULT_CONTROL_CYCLE_S, AkMotorEmulator
from exo_ros.canbus.specs import motor_spec

AK80_9 = motor_spec("AK80-9")
ENTER = special(SpecialFrame.ENTER_MOTOR_MODE)
HOLD = encode_command(MitCommand(0.0, 0.0, 0.0, 0.0, 2.0), AK80_9).data


def holding(cycles: int) -> AkMotorEmulator:
    emu = AkMotorEmulator(1, AK80_9)
    emu.set_host_timeout(cycles, cycle_s=1e-3)  # cycles of 1 ms: easy arithmetic
    assert emu.handle(ENTER, 0.0) is not None
    assert emu.handle(HOLD, 0.0) is not None
    assert emu.torque(0.0, 0.0) == pytest.approx(2.0, abs=AK80_9.t_lsb)
    return emu


def reported_torque(emu: AkMotorEmulator, now: float) -> float:
    return decode_reply(emu.handle(ENTER, now) or b"", AK80_9).torque


def test_default_is_no_timeout_the_last_command_stays():
    emu = AkMotorEmulator(1, AK80_9)
    assert emu.timeout_cycles == 0 and emu.host_timeout_s is None
    emu.handle(ENTER, 0.0)
    emu.handle(HOLD, 0.0)
    emu.torque(0.0, 0.0)
    emu.advance(3600.0)  # an hour of host silence
    assert emu.torque(0.0, 0.0) == pytest.approx(2.0, abs=AK80_9.t_lsb)
    assert reported_torque(emu, 3600.0) == pytest.approx(2.0, abs=AK80_9.t_lsb)


def test_silence_longer_than_the_timeout_zeroes_the_command_in_motor_mode():
    emu = holding(100)  # 100 ms
    emu.advance(0.099)
    assert emu.torque(0.0, 0.0) == pytest.approx(2.0, abs=AK80_9.t_lsb)  # not yet
    assert reported_torque(emu, 0.2) == pytest.approx(0.0, abs=AK80_9.t_lsb)
    assert emu.motor_mode and emu.host_timeouts == 1
    assert emu.torque(0.0, 0.0) == 0.0


def test_every_frame_re_arms_the_timeout():
    emu = holding(100)
    for i in range(1, 20):  # a frame every 50 ms for about a second
        emu.handle(ENTER, 0.05 * i)
    assert emu.torque(0.0, 0.0) == pytest.approx(2.0, abs=AK80_9.t_lsb)
    assert emu.host_timeouts == 0


def test_a_new_command_after_a_timeout_takes_effect():
    emu = holding(100)
    emu.advance(1.0)
    assert emu.torque(0.0, 0.0) == 0.0
    emu.handle(HOLD, 1.0)
    assert emu.torque(0.0, 0.0) == pytest.approx(2.0, abs=AK80_9.t_lsb)


@pytest.mark.parametrize(("cycles", "cycle_s"), [(-1, None), (1.5, None), (True, None),
                                                 (10, 0.0), (10, float("nan"))])
def test_bad_settings_are_refused(cycles, cycle_s):
    with pytest.raises(ValueError):
        AkMotorEmulator(1, AK80_9).set_host_timeout(cycles, cycle_s)


def test_timeout_in_seconds():
    emu = AkMotorEmulator(1, AK80_9)
    emu.set_host_timeout(4000)
    assert emu.host_timeout_s == pytest.approx(4000 * DEFAULT_CONTROL_CYCLE_S)
