"""AK V3 firmware codec and the per-firmware spec registry: golden bytes built by hand from the
reference tables (can-mit-mode.md, "Firmware generations"), round trips, range ends."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from exo_ros.canbus import ak_v3
from exo_ros.canbus.ak_mit import MitCommand, MitReply
from exo_ros.canbus.ak_mit import encode_command as legacy_encode
from exo_ros.canbus.errors import CodecError, Severity, UnknownModelError
from exo_ros.canbus.specs import FIRMWARE_SPECS, motor_spec

AK80_9_V3 = motor_spec("AK80-9", "v3")  # P ±12.56 rad, V ±65 rad/s, T ±18 N·m, Kp 0..500, Kd 0..5
V3_SPECS = st.sampled_from(sorted((s for (_, fw), s in FIRMWARE_SPECS.items() if fw == "v3"),
                                  key=lambda s: s.model))


# ----- the registry per (model, firmware) --------------------------------------------------------

@pytest.mark.parametrize(("model", "firmware", "p", "v", "t"), [
    ("AK60-6", "legacy", 12.5, 45.0, 15.0),   # manual V1.0.8
    ("AK70-10", "legacy", 12.5, 50.0, 25.0),
    ("AK80-9", "legacy", 12.5, 50.0, 18.0),
    ("AK10-9", "legacy", 12.5, 50.0, 65.0),
    ("AK60-6", "v3", 12.56, 60.0, 12.0),      # reported V3 values
    ("AK80-9", "v3", 12.56, 65.0, 18.0),
    ("AK10-9", "v3", 12.56, 28.0, 54.0),
])
def test_ranges_per_model_and_firmware(model: str, firmware: str, p: float, v: float,
                                       t: float) -> None:
    s = motor_spec(model, firmware)
    assert (s.p_min, s.p_max, s.v_min, s.v_max, s.t_min, s.t_max) == (-p, p, -v, v, -t, t)
    assert s.firmware == firmware


def test_default_firmware_is_legacy() -> None:
    assert motor_spec("AK80-9").firmware == "legacy"
    assert motor_spec("AK80-9").v_max == 50.0


def test_unknown_pair_is_an_error_naming_both() -> None:
    with pytest.raises(UnknownModelError, match=r"AK70-10.*v3"):
        motor_spec("AK70-10", "v3")
    with pytest.raises(UnknownModelError, match=r"firmware 'v4'"):
        motor_spec("AK80-9", "v4")


def test_unknown_pair_with_explicit_ranges_uses_them() -> None:
    s = motor_spec("AK70-10", "v3", p_min=-12.5, p_max=12.5, v_min=-50.0, v_max=50.0,
                   t_min=-25.0, t_max=25.0)
    assert (s.t_max, s.gear_ratio, s.firmware) == (25.0, 10.0, "v3")
    with pytest.raises(UnknownModelError):  # partial ranges are not enough
        motor_spec("AK70-10", "v3", t_min=-25.0, t_max=25.0)


def test_overrides_win_over_the_v3_table() -> None:
    assert motor_spec("AK80-9", "v3", v_min=-30.0, v_max=30.0).v_max == 30.0
    with pytest.raises(ValueError, match="v3_speed_unit"):
        motor_spec("AK80-9", "v3", v3_speed_unit="rpm")


# ----- ids -------------------------------------------------------------------------------------

def test_extended_ids() -> None:
    assert ak_v3.command_id(1) == 0x801  # (8 << 8) | 1
    assert ak_v3.set_origin_id(2) == 0x502  # (5 << 8) | 2
    assert ak_v3.reply_id(1) == 0x2901  # (0x29 << 8) | 1
    assert ak_v3.motor_id_of(0x2902) == 2
    assert ak_v3.motor_id_of(0x802) is None
    assert bytes(8) == ak_v3.SET_ORIGIN_DATA


# ----- command golden bytes ----------------------------------------------------------------------

def test_command_golden_bytes_at_the_range_ends() -> None:
    # kp 500 -> 0xFFF, kd 0 -> 0x000, p +12.56 -> 0xFFFF, v -65 -> 0x000, t +18 -> 0xFFF
    # D0 kp[11:4]=FF; D1 kp[3:0]<<4|kd[11:8]=F0; D2 kd[7:0]=00; D3-D4 p=FF FF;
    # D5 v[11:4]=00; D6 v[3:0]<<4|t[11:8]=0F; D7 t[7:0]=FF
    enc = ak_v3.encode_command(MitCommand(12.56, -65.0, 500.0, 0.0, 18.0), AK80_9_V3)
    assert enc.data == bytes.fromhex("ff f0 00 ff ff 00 0f ff")
    assert enc.clamped == ()
    # The same values in the legacy order (p16 v12 kp12 kd12 t12) are other bytes:
    legacy = legacy_encode(MitCommand(12.56, -65.0, 500.0, 0.0, 18.0), AK80_9_V3).data
    assert legacy == bytes.fromhex("ff ff 00 0f ff 00 0f ff")


def test_command_golden_bytes_mid_range() -> None:
    # kp 100: 100*4095/500 = 819 = 0x333; kd 1.0: 1*4095/5 = 819 = 0x333
    # p -12.56 -> 0x0000; v 13: (13+65)*4095/130 = 2457 = 0x999; t -9: 9*4095/36 = 1023.75 -> 1024
    # = 0x400. D0 33; D1 3<<4|3 = 33; D2 33; D3-D4 00 00; D5 99; D6 9<<4|4 = 94; D7 00
    enc = ak_v3.encode_command(MitCommand(-12.56, 13.0, 100.0, 1.0, -9.0), AK80_9_V3)
    assert enc.data == bytes.fromhex("33 33 33 00 00 99 94 00")
    back = ak_v3.decode_command(enc.data, AK80_9_V3)
    assert (back.kp, back.kd, back.p_des, back.v_des) == pytest.approx((100.0, 1.0, -12.56, 13.0))
    assert back.t_ff == pytest.approx(1024 * 36 / 4095 - 18)


def test_command_clamps_and_names_the_fields() -> None:
    enc = ak_v3.encode_command(MitCommand(100.0, -1e3, 600.0, -1.0, 30.0), AK80_9_V3)
    # p -> FFFF, v -> 000, kp -> FFF, kd -> 000, t -> FFF
    assert enc.data == bytes.fromhex("ff f0 00 ff ff 00 0f ff")
    assert enc.clamped == ("p_des", "v_des", "kp", "kd", "t_ff")
    for i in range(5):
        values = [0.0] * 5
        values[i] = math.nan
        with pytest.raises(CodecError, match=r"^cannot encode NaN$"):
            ak_v3.encode_command(MitCommand(*values), AK80_9_V3)


_V3_FIELDS = ("p_des", "v_des", "kp", "kd", "t_ff")


def _v3_ends(spec) -> dict[str, tuple[float, float, float]]:
    """(min, max, lsb) of each command field."""
    return {"p_des": (spec.p_min, spec.p_max, spec.p_lsb),
            "v_des": (spec.v_min, spec.v_max, spec.v_lsb),
            "kp": (spec.kp_min, spec.kp_max, spec.kp_lsb),
            "kd": (spec.kd_min, spec.kd_max, spec.kd_lsb),
            "t_ff": (spec.t_min, spec.t_max, spec.t_lsb)}


@pytest.mark.parametrize("field", _V3_FIELDS)
def test_command_clamping_exactly_at_the_ends_and_one_step_beyond(field: str) -> None:
    """Each field alone: its max and min are legal (decode exactly, nothing reported); one LSB
    beyond either end, or inf, saturates at that end and names that field, and only it."""
    lo, hi, lsb = _v3_ends(AK80_9_V3)[field]
    base = {"p_des": 0.0, "v_des": 0.0, "kp": 0.0, "kd": 0.0, "t_ff": 0.0}
    for x, expected, clamped in ((hi, hi, ()), (lo, lo, ()), (hi + lsb, hi, (field,)),
                                 (lo - lsb, lo, (field,)), (math.inf, hi, (field,)),
                                 (-math.inf, lo, (field,))):
        enc = ak_v3.encode_command(MitCommand(**{**base, field: x}), AK80_9_V3)
        assert enc.clamped == clamped, x
        assert getattr(ak_v3.decode_command(enc.data, AK80_9_V3), field) == expected


def test_decode_command_scales_gains_over_the_specs_own_range() -> None:
    """Gain ranges that do not start at 0 (kp 10..210, kd 0.5..4.5): D0-D2 carry kp12 | kd12,
    and their codes are measured from the spec's minimum."""
    spec = motor_spec("AK80-9", "v3", kp_min=10.0, kp_max=210.0, kd_min=0.5, kd_max=4.5)
    # kp 0x000, kd 0x000; p 0x0000, v 0x000, t 0x000: every field at its minimum
    low = ak_v3.decode_command(bytes(8), spec)
    assert (low.kp, low.kd, low.p_des, low.v_des, low.t_ff) == (10.0, 0.5, -12.56, -65.0, -18.0)
    # kp 0xFFF, kd 0xFFF: D0 FF, D1 FF, D2 FF; the rest at the minimum
    high = ak_v3.decode_command(bytes.fromhex("ff ff ff 00 00 00 00 00"), spec)
    assert (high.kp, high.kd) == (210.0, 4.5)
    # kp 0x800, kd 0x800: D0 80, D1 0<<4 | 8 = 08, D2 00
    mid = ak_v3.decode_command(bytes.fromhex("80 08 00 00 00 00 00 00"), spec)
    assert mid.kp == pytest.approx(10.0 + 2048 * 200.0 / 4095)
    assert mid.kd == pytest.approx(0.5 + 2048 * 4.0 / 4095)
    enc = ak_v3.encode_command(MitCommand(-12.56, -65.0, 10.0, 0.5, -18.0), spec)
    assert enc.data == bytes(8) and enc.clamped == ()


def test_decode_command_rejects_wrong_lengths() -> None:
    for n in (0, 7, 9):
        with pytest.raises(CodecError, match=rf"^V3 command payload must be 8 bytes, got {n}$"):
            ak_v3.decode_command(bytes(n), AK80_9_V3)


@settings(deadline=None)  # pure arithmetic: a deadline only measures the shared host's load
@given(spec=V3_SPECS, data=st.data())
def test_command_round_trip_within_half_an_lsb(spec, data) -> None:
    cmd = MitCommand(
        data.draw(st.floats(spec.p_min, spec.p_max)), data.draw(st.floats(spec.v_min, spec.v_max)),
        data.draw(st.floats(spec.kp_min, spec.kp_max)),
        data.draw(st.floats(spec.kd_min, spec.kd_max)),
        data.draw(st.floats(spec.t_min, spec.t_max)))
    back = ak_v3.decode_command(ak_v3.encode_command(cmd, spec).data, spec)
    eps = 1e-9
    assert abs(back.p_des - cmd.p_des) <= spec.p_lsb / 2 + eps
    assert abs(back.v_des - cmd.v_des) <= spec.v_lsb / 2 + eps
    assert abs(back.kp - cmd.kp) <= spec.kp_lsb / 2 + eps
    assert abs(back.kd - cmd.kd) <= spec.kd_lsb / 2 + eps
    assert abs(back.t_ff - cmd.t_ff) <= spec.t_lsb / 2 + eps


# ----- reply golden bytes ------------------------------------------------------------------------

def test_reply_golden_bytes_positive() -> None:
    # D0-D1 0x0384 = 900 -> 90.0°; D2-D3 0x0003 = 3 -> 30 deg/s (deg_s10) = 0.5236 rad/s;
    # D4-D5 0x0064 = 100 -> 1.00 A × Kt 0.819 (nominal 0.091 × 9) = 0.819 N·m; D6 0x19 = 25 °C;
    # D7 0 no error
    r = ak_v3.decode_reply(1, bytes.fromhex("03 84 00 03 00 64 19 00"), AK80_9_V3)
    assert r.motor_id == 1
    assert r.position == pytest.approx(math.radians(90.0))
    assert r.velocity == pytest.approx(math.radians(30.0))
    assert r.torque == pytest.approx(0.819)
    assert r.temperature_c == 25.0
    assert r.error == ak_v3.V3Error.NONE


def test_reply_golden_bytes_negative_and_signed_temperature() -> None:
    # 0xFC7C = -900 -> -90.0°; 0xFFFD = -3 -> -30 deg/s; 0xFF06 = -250 -> -2.50 A × 0.819
    # = -2.0475 N·m; D6 0xFB = -5 °C (signed int8); D7 7 = motor locked
    r = ak_v3.decode_reply(2, bytes.fromhex("fc 7c ff fd ff 06 fb 07"), AK80_9_V3)
    assert r.position == pytest.approx(math.radians(-90.0))
    assert r.velocity == pytest.approx(math.radians(-30.0))
    assert r.torque == pytest.approx(-2.0475)
    assert r.temperature_c == -5.0
    assert r.error is ak_v3.V3Error.MOTOR_LOCKED


def test_reply_error_byte_known_codes_typed_unknown_kept_raw() -> None:
    """Known codes decode to their V3Error; an unknown one keeps its raw value (and is fatal)."""
    head = bytes.fromhex("00 00 00 00 00 00 19")
    for code in range(8):
        assert ak_v3.decode_reply(1, head + bytes((code,)), AK80_9_V3).error is ak_v3.V3Error(code)
    unknown = ak_v3.decode_reply(1, head + b"\x2a", AK80_9_V3).error
    assert unknown == 42 and not isinstance(unknown, ak_v3.V3Error)
    assert ak_v3.error_severity(unknown) is Severity.FATAL


def test_reply_speed_in_electrical_rpm() -> None:
    # erpm10: 0x00BD = 189 -> 1890 ERPM / 21 pole pairs / 9 (gear) = 10 rpm = 1.0472 rad/s
    spec = motor_spec("AK80-9", "v3", v3_speed_unit="erpm10")
    r = ak_v3.decode_reply(1, bytes.fromhex("00 00 00 bd 00 00 19 00"), spec)
    assert r.velocity == pytest.approx(10.0 * 2.0 * math.pi / 60.0)


def test_reply_temperature_offset() -> None:
    spec = motor_spec("AK80-9", "v3", temperature_offset_c=40.0)
    r = ak_v3.decode_reply(1, bytes.fromhex("00 00 00 00 00 00 41 00"), spec)  # 0x41 = 65
    assert r.temperature_c == 25.0


def test_encode_reply_golden_and_range_ends() -> None:
    # The motor side writes the same bytes as the golden reply above.
    reply = MitReply(1, math.radians(90.0), math.radians(30.0), 0.819, 25.0, 0)
    assert ak_v3.encode_reply(reply, AK80_9_V3) == bytes.fromhex("03 84 00 03 00 64 19 00")
    # Beyond the int16 fields they saturate: 0x7FFF / 0x8000; temperature at int8 ends.
    hot = MitReply(1, 100.0, 1e4, 1e4, 300.0, 6)
    assert ak_v3.encode_reply(hot, AK80_9_V3) == bytes.fromhex("7f ff 7f ff 7f ff 7f 06")
    cold = MitReply(1, -100.0, -1e4, -1e4, -300.0, 0)
    assert ak_v3.encode_reply(cold, AK80_9_V3) == bytes.fromhex("80 00 80 00 80 00 80 00")
    # inf saturates like any large value (it used to raise OverflowError)
    inf = MitReply(1, math.inf, math.inf, math.inf, math.inf, 0)
    assert ak_v3.encode_reply(inf, AK80_9_V3) == bytes.fromhex("7f ff 7f ff 7f ff 7f 00")
    ninf = MitReply(1, -math.inf, -math.inf, -math.inf, -math.inf, 0)
    assert ak_v3.encode_reply(ninf, AK80_9_V3) == bytes.fromhex("80 00 80 00 80 00 80 00")
    assert pytest.approx(math.radians(3276.7)) == ak_v3.REPLY_POSITION_MAX
    with pytest.raises(CodecError, match=r"^V3 reply payload must be 8 bytes, got 6$"):
        ak_v3.decode_reply(1, bytes(6), AK80_9_V3)


def test_encode_reply_unreported_temperature_and_error_are_zero_bytes() -> None:
    """None (not reported) is written as raw 0 in D6 and D7, whatever the offset."""
    spec = motor_spec("AK80-9", "v3", temperature_offset_c=40.0)
    raw = ak_v3.encode_reply(MitReply(1, 0.0, 0.0, 0.0, None, None), spec)
    assert raw == bytes(8)
    # A reported temperature is written with the offset added: 25 °C + 40 = 65 = 0x41
    assert ak_v3.encode_reply(MitReply(1, 0.0, 0.0, 0.0, 25.0, 0), spec)[6] == 0x41


def test_encode_reply_int16_ends_exactly_and_one_count_beyond() -> None:
    """Position at ±3276.7° / -3276.8° is the int16's ends; one count (0.1°) beyond saturates;
    half a count rounds to nearest; temperature likewise at 127 / -128 °C."""
    def pos_bytes(deg: float) -> bytes:
        return ak_v3.encode_reply(MitReply(1, math.radians(deg), 0.0, 0.0, 25.0, 0),
                                  AK80_9_V3)[0:2]

    assert pos_bytes(3276.7) == b"\x7f\xff"
    assert pos_bytes(3276.8) == b"\x7f\xff"
    assert pos_bytes(-3276.8) == b"\x80\x00"
    assert pos_bytes(-3276.9) == b"\x80\x00"
    assert pos_bytes(0.04) == b"\x00\x00" and pos_bytes(0.06) == b"\x00\x01"
    assert pos_bytes(-0.04) == b"\x00\x00" and pos_bytes(-0.06) == b"\xff\xff"

    def temp_byte(c: float) -> int:
        return ak_v3.encode_reply(MitReply(1, 0.0, 0.0, 0.0, c, 0), AK80_9_V3)[6]

    assert (temp_byte(127.0), temp_byte(128.0), temp_byte(-128.0), temp_byte(-129.0)) == (
        0x7F, 0x7F, 0x80, 0x80)
    assert (temp_byte(-20.4), temp_byte(-20.6)) == (0xEC, 0xEB)  # -20, -21


def test_encode_reply_error_byte_ends() -> None:
    """0..255 fit in D7 (unknown codes included); 256 and -1 do not."""
    for code in (0, 7, 255):
        assert ak_v3.encode_reply(MitReply(1, 0.0, 0.0, 0.0, 25.0, code), AK80_9_V3)[7] == code
    for code in (256, -1):
        with pytest.raises(CodecError, match=rf"^error code must fit in one byte, got {code}$"):
            ak_v3.encode_reply(MitReply(1, 0.0, 0.0, 0.0, 25.0, code), AK80_9_V3)


@pytest.mark.parametrize("field", ["position", "velocity", "torque", "temperature"])
def test_encode_reply_refuses_nan_naming_the_field(field: str) -> None:
    values = {"position": 0.0, "velocity": 0.0, "torque": 0.0, "temperature": 25.0, field: math.nan}
    reply = MitReply(1, values["position"], values["velocity"], values["torque"],
                     values["temperature"], 0)
    with pytest.raises(CodecError, match=rf"^cannot encode NaN {field}$"):
        ak_v3.encode_reply(reply, AK80_9_V3)


@settings(deadline=None)
@given(spec=V3_SPECS, unit=st.sampled_from(["deg_s10", "erpm10"]), data=st.data())
def test_reply_round_trip_within_half_an_lsb(spec, unit, data) -> None:
    import dataclasses

    spec = dataclasses.replace(spec, v3_speed_unit=unit)
    speed_lsb = ak_v3.speed_lsb(spec)
    p = data.draw(st.floats(-50.0, 50.0))
    v = data.draw(st.floats(-30000 * speed_lsb, 30000 * speed_lsb))
    t = data.draw(st.floats(spec.t_min, spec.t_max))
    back = ak_v3.decode_reply(3, ak_v3.encode_reply(MitReply(3, p, v, t, 30.0, 0), spec), spec)
    assert abs(back.position - p) <= math.radians(0.05) + 1e-9
    assert abs(back.velocity - v) <= speed_lsb / 2 + 1e-9
    assert abs(back.torque - t) <= 0.005 * spec.kt_nm_per_a + 1e-9
    assert back.temperature_c == 30.0


@pytest.mark.parametrize(("code", "severity"), [
    (None, Severity.OK), (0, Severity.OK), (1, Severity.FATAL), (2, Severity.FATAL),
    (3, Severity.FATAL), (4, Severity.NONFATAL), (5, Severity.FATAL), (6, Severity.FATAL),
    (7, Severity.FATAL), (8, Severity.FATAL), (255, Severity.FATAL), (-1, Severity.FATAL),
])
def test_error_severity_table(code, severity) -> None:
    """The table per code, typed or raw; anything unknown is the worst case."""
    assert ak_v3.error_severity(code) is severity
    if code is not None and 0 <= code <= 7:
        assert ak_v3.error_severity(ak_v3.V3Error(code)) is severity


def test_over_temperature_codes_are_motor_and_mosfet() -> None:
    assert frozenset({1, 6}) == ak_v3.OVER_TEMPERATURE_CODES
    assert (int(ak_v3.V3Error.MOSFET_OVER_TEMPERATURE), int(ak_v3.V3Error.MOTOR_LOCKED)) == (6, 7)


def test_error_severities() -> None:
    sev = ak_v3.error_severity
    assert sev(0) is Severity.OK and sev(None) is Severity.OK
    assert sev(4) is Severity.NONFATAL
    # 1 motor over-temperature: a latched fault, not a warning (issue 17)
    for code in (1, 2, 3, 5, 6, 7, 8, 0xFF):  # 6 MOSFET over-temperature, 7 motor locked
        assert sev(code) is Severity.FATAL


# ----- protocol: a profile per motor -------------------------------------------------------------

from exo_ros.canbus.ak_mit import ZERO_COMMAND, special_frame_data  # noqa: E402
from exo_ros.canbus.emulator import AkMotorEmulator  # noqa: E402
from exo_ros.canbus.protocol import AkMitProtocol, ReplyOrigin  # noqa: E402

LEGACY_80_9 = motor_spec("AK80-9")
ENTER = special_frame_data(0xFC)


def _mixed() -> AkMitProtocol:
    return AkMitProtocol({1: LEGACY_80_9, 2: AK80_9_V3})


def test_frames_follow_each_motors_firmware() -> None:
    proto = _mixed()
    (legacy_enable,), (v3_enable,) = proto.enable_frames(1), proto.enable_frames(2)
    assert (legacy_enable.arbitration_id, legacy_enable.is_extended_id) == (1, False)
    assert legacy_enable.data == ENTER
    # V3: enable = a zero MIT command on (8 << 8) | 2, answered
    assert (v3_enable.arbitration_id, v3_enable.is_extended_id) == (0x802, True)
    assert v3_enable.data == ak_v3.encode_command(ZERO_COMMAND, AK80_9_V3).data
    assert v3_enable.expects_reply and v3_enable.addressee == 2
    (v3_disable,) = proto.disable_frames(2)  # zero torque, no special frame
    assert (v3_disable.arbitration_id, v3_disable.data) == (0x802, v3_enable.data)
    (v3_zero,) = proto.zero_frames(2)
    assert (v3_zero.arbitration_id, v3_zero.is_extended_id, v3_zero.data) == (0x502, True,
                                                                             bytes(8))
    cmd = proto.command_frame(2, MitCommand(-12.56, 13.0, 100.0, 1.0, -9.0)).frame
    assert cmd.data == bytes.fromhex("33 33 33 00 00 99 94 00")  # golden bytes above
    assert proto.command_frame(1, ZERO_COMMAND).frame.arbitration_id == 1


def test_parse_feedback_per_firmware() -> None:
    proto = _mixed()
    golden = bytes.fromhex("03 84 00 03 00 64 19 00")
    fb = proto.parse_feedback(0x2902, golden, True)
    assert fb is not None and fb.motor_id == 2
    assert fb.position == pytest.approx(math.radians(90.0)) and fb.torque == pytest.approx(0.819)
    assert fb.severity is Severity.OK
    locked = proto.parse_feedback(0x2902, bytes.fromhex("00 00 00 00 00 00 19 07"), True)
    assert locked is not None and (locked.error_code, locked.severity) == (7, Severity.FATAL)
    # A V3 reply from the legacy motor, or a legacy reply from the V3 motor, is not feedback.
    assert proto.parse_feedback(0x2901, golden, True) is None
    legacy_reply = bytes.fromhex("02 80 00 80 08 00 19 00")
    assert proto.parse_feedback(0, legacy_reply) is None
    assert proto.parse_feedback(0x2902, golden[:6], True) is None  # DLC 6 is legacy-only
    assert proto.parse_feedback(0x802, golden, True) is None  # a command id, not a reply
    # Legacy: master id or own id with the id in D0, DLC 8 or 6.
    ours = b"\x01" + legacy_reply[1:]
    for arb, data in ((0, ours), (1, ours), (0, ours[:6]), (1, ours[:6])):
        fb = proto.parse_feedback(arb, data)
        assert fb is not None and fb.motor_id == 1


def test_reply_origin_names_either_framing_whatever_the_config() -> None:
    proto = AkMitProtocol({1: LEGACY_80_9})
    golden = bytes.fromhex("03 84 00 03 00 64 19 00")
    assert proto.reply_origin(0x2901, golden, True) == ReplyOrigin("v3", 1)
    assert str(proto.reply_origin(0x2901, golden, True)) == "V3 reply from id 1"
    legacy = bytes.fromhex("01 80 00 80 08 00 19 00")
    assert str(proto.reply_origin(0, legacy)) == "legacy reply from id 1"
    assert proto.reply_origin(1, legacy[:6]) == ReplyOrigin("legacy", 1)
    # Not replies: our own frames echoed, other ids.
    assert proto.reply_origin(1, ENTER) is None
    assert proto.reply_origin(0x801, golden, True) is None
    assert proto.reply_origin(3, legacy) is None  # id 3 with D0 = 1


# ----- emulator ----------------------------------------------------------------------------------

def test_v3_emulator_answers_v3_frames_only() -> None:
    emu = AkMotorEmulator(2, AK80_9_V3)
    assert emu.accepts(0x802, True) and emu.accepts(0x502, True)
    assert not emu.accepts(2, False) and not emu.accepts(0x2902, True)
    assert (emu.reply_arbitration_id, emu.reply_is_extended_id) == (0x2902, True)
    emu.set_state(math.radians(90.0), math.radians(30.0), 0.819)
    reply = emu.handle(ak_v3.encode_command(ZERO_COMMAND, AK80_9_V3).data, 0.0, 0x802)
    assert reply == bytes.fromhex("03 84 00 03 00 64 19 00")  # the golden reply
    assert emu.motor_mode
    cmd = ak_v3.encode_command(MitCommand(0.0, 0.0, 0.0, 0.0, 5.0), AK80_9_V3).data
    emu.handle(cmd, 0.01, 0x802)
    assert emu.torque(0.0, 0.0) == pytest.approx(5.0, abs=AK80_9_V3.t_lsb)
    emu.error_code = 7  # motor locked: the firmware removes torque
    assert emu.torque(0.0, 0.0) == 0.0
    emu.error_code = 0
    assert emu.handle(bytes(8), 0.02, 0x502) is None  # set origin
    assert emu.zero_position == pytest.approx(math.radians(90.0))


def test_v3_emulator_position_wraps_at_the_int16_field() -> None:
    emu = AkMotorEmulator(1, AK80_9_V3)
    emu.set_state(20.0, 0.0, 0.0)  # beyond the MIT range ±12.56 rad: not wrapped there
    r = ak_v3.decode_reply(1, emu.reply_payload(), AK80_9_V3)
    assert r.position == pytest.approx(20.0, abs=math.radians(0.05))
