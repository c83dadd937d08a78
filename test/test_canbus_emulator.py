"""Emulated AK driver: state machine, impedance law, quantised replies, fault injection."""

from __future__ import annotations

import math

import pytest

from exo_ros.canbus.ak_mit import (
    MitCommand,
    MotorError,
    PositionUnwrapper,
    SpecialFrame,
    decode_reply,
    encode_command,
    float_to_uint,
    special_frame_data,
    uint_to_float,
)
from exo_ros.canbus.emulator import AkMotorEmulator
from exo_ros.canbus.specs import motor_spec

AK80_9 = motor_spec("AK80-9")
ENTER = special_frame_data(SpecialFrame.ENTER_MOTOR_MODE)
EXIT = special_frame_data(SpecialFrame.EXIT_MOTOR_MODE)
ZERO = special_frame_data(SpecialFrame.SET_ZERO)


def _cmd(p: float = 0.0, v: float = 0.0, kp: float = 0.0, kd: float = 0.0,
         t: float = 0.0) -> bytes:
    return encode_command(MitCommand(p, v, kp, kd, t), AK80_9).data


@pytest.fixture
def emu() -> AkMotorEmulator:
    """A driver with id 3, freshly powered."""
    return AkMotorEmulator(3, AK80_9)


@pytest.fixture
def enabled(emu: AkMotorEmulator) -> AkMotorEmulator:
    """The same driver after ENTER."""
    assert emu.handle(ENTER, 0.0) is not None
    return emu


def test_silent_until_enter(emu: AkMotorEmulator) -> None:
    """A motor not in motor mode answers nothing and outputs nothing."""
    assert emu.handle(_cmd(t=5.0), 0.0) is None
    assert emu.handle(EXIT, 0.0) is None
    assert emu.torque(0.0, 0.0) == 0.0
    assert not emu.motor_mode


def test_enter_replies_with_state(emu: AkMotorEmulator) -> None:
    """ENTER answers with the current state, and re-sending it answers again."""
    emu.set_state(1.0, -2.0, 3.0)
    data = emu.handle(ENTER, 0.0)
    assert data is not None and len(data) == 8
    r = decode_reply(data, AK80_9)
    assert r.motor_id == 3
    assert r.position == pytest.approx(1.0, abs=AK80_9.p_lsb / 2)
    assert r.velocity == pytest.approx(-2.0, abs=AK80_9.v_lsb / 2)
    assert r.torque == pytest.approx(3.0, abs=AK80_9.t_lsb / 2)
    assert r.temperature_c == 25.0
    assert r.error is MotorError.NONE
    emu.set_state(1.5, 0.0, 0.0)
    again = emu.handle(ENTER, 0.01)
    assert again is not None
    assert decode_reply(again, AK80_9).position == pytest.approx(1.5, abs=AK80_9.p_lsb)


def test_reply_quantised_exactly_like_the_codec(enabled: AkMotorEmulator) -> None:
    """Replies carry 16-bit position and 12-bit velocity/torque, nothing finer."""
    p, v, t = 0.123456789, 3.3333, -7.77777
    enabled.set_state(p, v, t)
    r = decode_reply(enabled.handle(ENTER, 0.0) or b"", AK80_9)
    s = AK80_9
    assert r.position == uint_to_float(float_to_uint(p, s.p_min, s.p_max, 16), s.p_min, s.p_max,
                                       16)
    assert r.velocity == uint_to_float(float_to_uint(v, s.v_min, s.v_max, 12), s.v_min, s.v_max,
                                       12)
    assert r.torque == uint_to_float(float_to_uint(t, s.t_min, s.t_max, 12), s.t_min, s.t_max, 12)


def test_command_sets_impedance_target_and_law(enabled: AkMotorEmulator) -> None:
    """tau = kp (p_des - p) + kd (v_des - v) + t_ff, with the quantised target."""
    assert enabled.handle(_cmd(p=1.0, v=0.5, kp=50.0, kd=1.0, t=2.0), 0.0) is not None
    t = enabled.target
    assert (t.p_des, t.v_des, t.kp, t.kd, t.t_ff) == pytest.approx((1.0, 0.5, 50.0, 1.0, 2.0),
                                                                  abs=0.13)
    tau = enabled.torque(0.8, 0.1)
    assert tau == pytest.approx(t.kp * (t.p_des - 0.8) + t.kd * (t.v_des - 0.1) + t.t_ff)
    assert tau == pytest.approx(50 * 0.2 + 1.0 * 0.4 + 2.0, abs=0.05)


def test_torque_limited_to_spec_range(enabled: AkMotorEmulator) -> None:
    """The firmware never exceeds its torque range, whatever the gains ask."""
    enabled.handle(_cmd(p=0.0, kp=500.0), 0.0)
    assert enabled.torque(-10.0, 0.0) == AK80_9.t_max
    assert enabled.torque(10.0, 0.0) == AK80_9.t_min
    assert enabled.torque(0.01, 0.0) == pytest.approx(-5.0, abs=0.1)


def test_reply_reports_last_output_torque_without_measurement(enabled: AkMotorEmulator) -> None:
    """With no measured torque from the plant, the reply reports what the law produced."""
    enabled.handle(_cmd(t=4.0), 0.0)
    enabled.set_state(0.0, 0.0)
    tau = enabled.torque(0.0, 0.0)
    r = decode_reply(enabled.handle(ENTER, 0.0) or b"", AK80_9)
    assert r.torque == pytest.approx(tau, abs=AK80_9.t_lsb / 2)
    enabled.set_state(0.0, 0.0, measured_torque=-1.0)
    r = decode_reply(enabled.handle(ENTER, 0.0) or b"", AK80_9)
    assert r.torque == pytest.approx(-1.0, abs=AK80_9.t_lsb / 2)


def test_exit_is_silent_and_torque_free(enabled: AkMotorEmulator) -> None:
    """EXIT drops the target and the output; commands are then ignored until ENTER."""
    enabled.handle(_cmd(t=5.0), 0.0)
    assert enabled.torque(0.0, 0.0) != 0.0
    assert enabled.handle(EXIT, 0.1) is None
    assert not enabled.motor_mode
    assert enabled.torque(0.0, 0.0) == 0.0
    assert enabled.target == MitCommand(0.0, 0.0, 0.0, 0.0, 0.0)
    assert enabled.handle(_cmd(t=5.0), 0.2) is None
    assert enabled.torque(0.0, 0.0) == 0.0
    assert enabled.handle(ENTER, 0.3) is not None
    assert enabled.torque(0.0, 0.0) == 0.0  # re-enter does not resurrect the old command


def test_set_zero_shifts_zero_and_silences(enabled: AkMotorEmulator) -> None:
    """After SET_ZERO the current pose reads 0 and the driver ignores frames for 0.5 s."""
    enabled.set_state(3.0, 0.0, 0.0)
    assert enabled.handle(ZERO, 1.0) is None
    assert enabled.zero_position == 3.0
    assert enabled.is_silent(1.49)
    assert enabled.handle(ENTER, 1.2) is None
    assert enabled.handle(_cmd(t=1.0), 1.49) is None
    assert enabled.target.t_ff == pytest.approx(0.0, abs=AK80_9.t_lsb)  # ignored while silent
    data = enabled.handle(ENTER, 1.5)
    assert data is not None
    assert decode_reply(data, AK80_9).position == pytest.approx(0.0, abs=AK80_9.p_lsb)
    enabled.set_state(3.5, 0.0, 0.0)
    assert decode_reply(enabled.handle(ENTER, 1.6) or b"", AK80_9).position == pytest.approx(
        0.5, abs=AK80_9.p_lsb)
    enabled.handle(_cmd(p=0.0, kp=10.0), 1.7)
    assert enabled.torque(3.5, 0.0) == pytest.approx(-5.0, abs=0.1)  # law uses the new zero


def test_zero_silence_is_configurable() -> None:
    """Firmware differs (0.5-1.5 s), so the silence is a parameter."""
    emu = AkMotorEmulator(1, AK80_9, zero_silence_s=1.5)
    emu.handle(ENTER, 0.0)
    emu.handle(ZERO, 0.0)
    assert emu.handle(ENTER, 1.4) is None
    assert emu.handle(ENTER, 1.5) is not None


def test_drop_replies(enabled: AkMotorEmulator) -> None:
    """A lost reply: the command still acts, nothing comes back."""
    enabled.drop_replies = True
    assert enabled.handle(_cmd(t=3.0), 0.0) is None
    assert enabled.handle(ENTER, 0.0) is None
    assert enabled.torque(0.0, 0.0) == pytest.approx(3.0, abs=AK80_9.t_lsb)
    enabled.drop_replies = False
    assert enabled.handle(ENTER, 0.0) is not None


def test_freeze_encoder(enabled: AkMotorEmulator) -> None:
    """A frozen encoder reports a stale position, zero velocity, and feeds the law with them."""
    enabled.set_state(1.0, 2.0, 0.0)
    enabled.freeze_encoder = True
    enabled.set_state(2.0, 2.0, 0.0)
    r = decode_reply(enabled.handle(ENTER, 0.0) or b"", AK80_9)
    assert r.position == pytest.approx(1.0, abs=AK80_9.p_lsb)
    assert r.velocity == pytest.approx(0.0, abs=AK80_9.v_lsb)
    enabled.handle(_cmd(p=0.0, kp=10.0, kd=1.0), 0.0)
    assert enabled.torque(2.0, 2.0) == pytest.approx(-10.0, abs=0.1)  # sees p=1, v=0
    enabled.freeze_encoder = False
    enabled.set_state(2.0, 2.0, 0.0)
    assert decode_reply(enabled.handle(ENTER, 0.0) or b"", AK80_9).position == pytest.approx(
        2.0, abs=AK80_9.p_lsb)


def test_temperature_override_and_over_temperature_flag(enabled: AkMotorEmulator) -> None:
    """Above the limit the reply carries error 1; the emulated motor keeps its output: the
    host's latched fault stops it (test_canbus_driver_safety.py)."""
    enabled.temperature_override_c = 70.0
    r = decode_reply(enabled.handle(_cmd(t=2.0), 0.0) or b"", AK80_9)
    assert (r.temperature_c, r.error) == (70.0, MotorError.NONE)
    enabled.temperature_override_c = 85.0
    r = decode_reply(enabled.handle(_cmd(t=2.0), 0.0) or b"", AK80_9)
    assert (r.temperature_c, r.error) == (85.0, MotorError.OVER_TEMPERATURE)
    assert enabled.torque(0.0, 0.0) == pytest.approx(2.0, abs=AK80_9.t_lsb)
    enabled.temperature_override_c = None
    r = decode_reply(enabled.handle(ENTER, 0.0) or b"", AK80_9)
    assert (r.temperature_c, r.error) == (25.0, MotorError.NONE)


def test_temperature_offset_on_the_wire() -> None:
    """Firmware with a +40 offset sends 65 for 25 °C; the spec's offset decodes it back."""
    spec = motor_spec("AK80-9", temperature_offset_c=40)
    emu = AkMotorEmulator(1, spec)
    data = emu.handle(ENTER, 0.0) or b""
    assert data[6] == 65
    assert decode_reply(data, spec).temperature_c == 25.0


def test_thermal_model_first_order() -> None:
    """Constant torque: T -> ambient + rise tau**2, 63 % after one time constant."""
    emu = AkMotorEmulator(1, AK80_9, ambient_c=20.0, thermal_time_constant_s=100.0,
                          thermal_rise_c_per_nm2=0.5, over_temperature_c=200.0)
    emu.handle(ENTER, 0.0)
    emu.set_state(0.0, 0.0, measured_torque=4.0)  # steady state 20 + 0.5 * 16 = 28 °C
    emu.advance(100.0)
    assert emu.temperature_c == pytest.approx(20.0 + 8.0 * (1 - math.exp(-1.0)))
    emu.advance(2000.0)
    assert emu.temperature_c == pytest.approx(28.0, abs=1e-6)
    emu.advance(1000.0)  # time going backwards changes nothing
    assert emu.temperature_c == pytest.approx(28.0, abs=1e-6)
    emu.set_state(0.0, 0.0, measured_torque=0.0)
    emu.advance(2100.0)
    assert emu.temperature_c == pytest.approx(20.0 + 8.0 * math.exp(-1.0))


def test_thermal_model_trips_over_temperature() -> None:
    """Sustained high torque heats the motor past the limit and sets error 1."""
    emu = AkMotorEmulator(1, AK80_9, thermal_time_constant_s=10.0, thermal_rise_c_per_nm2=0.5,
                          over_temperature_c=80.0)
    emu.handle(ENTER, 0.0)
    emu.handle(_cmd(t=18.0), 0.0)
    assert emu.torque(0.0, 0.0) == pytest.approx(18.0)  # reported torque: the law's output
    r = decode_reply(emu.handle(ENTER, 100.0) or b"", AK80_9)  # steady 25 + 162 °C
    assert r.temperature_c is not None and r.temperature_c > 80.0
    assert r.error is MotorError.OVER_TEMPERATURE
    assert emu.model_temperature_c == pytest.approx(25.0 + 0.5 * 18.0**2, abs=0.1)


@pytest.mark.parametrize("code", [2, 3, 5, 6, 9])
def test_fatal_error_reported_and_torque_off(enabled: AkMotorEmulator, code: int) -> None:
    """Like real firmware, a fatal fault cuts the output even with a command held."""
    enabled.handle(_cmd(t=5.0), 0.0)
    enabled.error_code = code
    r = decode_reply(enabled.handle(_cmd(t=5.0), 0.0) or b"", AK80_9)
    assert int(r.error or 0) == code
    assert enabled.torque(0.0, 0.0) == 0.0
    enabled.error_code = 0
    assert enabled.torque(0.0, 0.0) == pytest.approx(5.0, abs=AK80_9.t_lsb)


@pytest.mark.parametrize("code", [1, 4])
def test_non_fatal_error_keeps_torque(enabled: AkMotorEmulator, code: int) -> None:
    """Over-temperature and under-voltage codes are reported; stopping is the host's
    decision (both latch a fault there)."""
    enabled.handle(_cmd(t=5.0), 0.0)
    enabled.error_code = code
    r = decode_reply(enabled.handle(ENTER, 0.0) or b"", AK80_9)
    assert int(r.error or 0) == code
    assert enabled.torque(0.0, 0.0) == pytest.approx(5.0, abs=AK80_9.t_lsb)


def test_reply_dlc_six(enabled: AkMotorEmulator) -> None:
    """Old firmware: six bytes, no temperature or error (even when faulted)."""
    enabled.reply_dlc = 6
    enabled.error_code = 5
    data = enabled.handle(ENTER, 0.0)
    assert data is not None and len(data) == 6
    r = decode_reply(data, AK80_9)
    assert (r.temperature_c, r.error) == (None, None)
    assert enabled.torque(0.0, 0.0) == 0.0


def test_position_wraps_and_unwraps_over_turns(enabled: AkMotorEmulator) -> None:
    """The wire position wraps at ±P_MAX; the unwrapper recovers 3+ turns each way."""
    unwrap = PositionUnwrapper.from_spec(AK80_9)
    truth = [0.9 * k for k in range(100)] + [89.1 - 0.8 * k for k in range(1, 250)]
    for x in truth:
        enabled.set_state(x, 0.0, 0.0)
        r = decode_reply(enabled.handle(ENTER, 0.0) or b"", AK80_9)
        assert AK80_9.p_min <= r.position <= AK80_9.p_max
        assert unwrap.update(r.position) == pytest.approx(x, abs=AK80_9.p_lsb)
    assert unwrap.turns < -3


def test_ignores_malformed_frames_and_routes_by_id(enabled: AkMotorEmulator) -> None:
    """Short frames are dropped; accepts() tells the plant which frames are ours."""
    assert enabled.handle(b"\x00" * 7, 0.0) is None
    assert enabled.accepts(3)
    assert not enabled.accepts(4)
    assert not enabled.accepts(3, is_extended_id=True)
    assert enabled.reply_arbitration_id == 0


def test_constructor_validation() -> None:
    """Impossible settings fail at construction, not mid-simulation."""
    with pytest.raises(ValueError):
        AkMotorEmulator(0, AK80_9)
    with pytest.raises(ValueError):
        AkMotorEmulator(1, AK80_9, reply_dlc=7)
    with pytest.raises(ValueError):
        AkMotorEmulator(1, AK80_9, zero_silence_s=-1.0)
    with pytest.raises(ValueError):
        AkMotorEmulator(1, AK80_9, thermal_time_constant_s=0.0)
    with pytest.raises(ValueError):
        AkMotorEmulator(1, AK80_9, ambient_c=math.nan)
