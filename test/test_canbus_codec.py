"""AK MIT codec: golden bytes, scaling, clamping, quantisation, replies, severities, unwrapping."""

from __future__ import annotations

import math
import pickle

import pytest
from hypothesis import given
from hypothesis import strategies as st

from exo_ros.canbus.ak_mit import (
    EncodedCommand,
    MitCommand,
    MitReply,
    MotorError,
    PositionUnwrapper,
    SpecialFrame,
    decode_command,
    decode_reply,
    encode_command,
    encode_reply,
    error_severity,
    float_to_uint,
    motor_fault,
    parse_special,
    special_frame_data,
    uint_to_float,
)
from exo_ros.canbus.errors import CanbusError, CodecError, MotorFault, Severity
from exo_ros.canbus.specs import MOTOR_SPECS, MotorSpec, motor_spec

AK80_9 = motor_spec("AK80-9")
SPECS = st.sampled_from(sorted(MOTOR_SPECS.values(), key=lambda s: s.model))
FIELDS = ("p_des", "v_des", "kp", "kd", "t_ff")


def _ranges(spec: MotorSpec) -> dict[str, tuple[float, float, int]]:
    return {
        "p_des": (spec.p_min, spec.p_max, 16),
        "v_des": (spec.v_min, spec.v_max, 12),
        "kp": (spec.kp_min, spec.kp_max, 12),
        "kd": (spec.kd_min, spec.kd_max, 12),
        "t_ff": (spec.t_min, spec.t_max, 12),
    }


def _by_hand(x: float, lo: float, hi: float, bits: int) -> int:
    """The manual's formula, written independently: clamp, scale to 2**bits-1, nearest."""
    x = min(hi, max(lo, x))
    return math.floor((x - lo) * (2**bits - 1) / (hi - lo) + 0.5)


def _pack_by_hand(p: int, v: int, kp: int, kd: int, t: int) -> bytes:
    """Bit layout as one 64-bit big-endian word (a different method than the codec's)."""
    word = (p << 48) | (v << 36) | (kp << 24) | (kd << 12) | t
    return word.to_bytes(8, "big")


# ----- special frames ---------------------------------------------------------------------------

@pytest.mark.parametrize(("kind", "hexstr"), [
    (SpecialFrame.ENTER_MOTOR_MODE, "ff ff ff ff ff ff ff fc"),
    (SpecialFrame.EXIT_MOTOR_MODE, "ff ff ff ff ff ff ff fd"),
    (SpecialFrame.SET_ZERO, "ff ff ff ff ff ff ff fe"),
])
def test_special_frames_golden(kind: SpecialFrame, hexstr: str) -> None:
    """The three special frames, byte for byte from the manual."""
    data = special_frame_data(kind)
    assert data == bytes.fromhex(hexstr)
    assert special_frame_data(int(kind)) == data
    assert parse_special(data) is kind
    assert parse_special(bytearray(data)) is kind


def test_special_frame_values_and_non_special() -> None:
    """Codes are the wire values; other payloads are not special."""
    assert (SpecialFrame.ENTER_MOTOR_MODE, SpecialFrame.EXIT_MOTOR_MODE,
            SpecialFrame.SET_ZERO) == (0xFC, 0xFD, 0xFE)
    assert parse_special(b"\xff" * 8) is None
    assert parse_special(b"\xff" * 7) is None
    assert parse_special(b"\xff" * 6 + b"\xfe\xfc") is None
    assert parse_special(b"\xff" * 7 + b"\xfc\x00") is None
    with pytest.raises(CodecError, match=r"^not a special frame code: 251$"):
        special_frame_data(0xFB)


# ----- scalar scaling ---------------------------------------------------------------------------

def test_float_to_uint_edges_and_midpoint() -> None:
    """Ends map to 0 and 2**bits-1; the midpoint 32767.5 rounds to nearest (up)."""
    assert float_to_uint(-12.5, -12.5, 12.5, 16) == 0
    assert float_to_uint(12.5, -12.5, 12.5, 16) == 0xFFFF
    assert float_to_uint(0.0, -12.5, 12.5, 16) == 0x8000
    assert float_to_uint(0.0, -18.0, 18.0, 12) == 0x800
    assert float_to_uint(-12.5 + 0.4 * 25 / 65535, -12.5, 12.5, 16) == 0  # 0.4 LSB: down
    assert float_to_uint(-12.5 + 0.6 * 25 / 65535, -12.5, 12.5, 16) == 1  # 0.6 LSB: up


@pytest.mark.parametrize(("x", "expected"), [(100.0, 0xFFFF), (-100.0, 0), (math.inf, 0xFFFF),
                                             (-math.inf, 0), (12.5000001, 0xFFFF),
                                             (13.0, 0xFFFF), (-13.0, 0)])
def test_float_to_uint_clamps_never_wraps(x: float, expected: int) -> None:
    """Out of range saturates; a wrap would turn +max into -max."""
    assert float_to_uint(x, -12.5, 12.5, 16) == expected


def test_nan_is_never_encoded() -> None:
    """NaN has no safe meaning on the wire; it is a ValueError (CodecError) saying so."""
    with pytest.raises(ValueError, match=r"^cannot encode NaN$"):
        float_to_uint(math.nan, -1.0, 1.0, 12)
    for field in FIELDS:
        values = dict.fromkeys(FIELDS, 0.0)
        values[field] = math.nan
        with pytest.raises(CodecError, match=r"^cannot encode NaN$"):
            encode_command(MitCommand(**values), AK80_9)


@pytest.mark.parametrize(("x", "expected"), [(math.inf, 0xFFF), (-math.inf, 0)])
def test_infinity_saturates_and_is_reported(x: float, expected: int) -> None:
    """inf is not NaN: it saturates at the end of its sign, and the field is named clamped."""
    assert float_to_uint(x, AK80_9.t_min, AK80_9.t_max, 12) == expected
    for field in FIELDS:
        values = dict.fromkeys(FIELDS, 0.0)
        values[field] = x
        enc = encode_command(MitCommand(**values), AK80_9)
        assert enc.clamped == (field,)
        lo, hi, _ = _ranges(AK80_9)[field]
        assert getattr(decode_command(enc.data, AK80_9), field) == (hi if x > 0 else lo)


def test_uint_to_float_ends_and_width_check() -> None:
    """Decoding is exact at the ends and refuses integers that do not fit."""
    assert uint_to_float(0, -12.5, 12.5, 16) == -12.5
    assert uint_to_float(0xFFFF, -12.5, 12.5, 16) == 12.5
    assert uint_to_float(0xFFF, -1.0, 1.0, 12) == 1.0
    with pytest.raises(CodecError, match=r"^4096 does not fit in 12 bits$"):
        uint_to_float(0x1000, -1.0, 1.0, 12)
    with pytest.raises(CodecError, match=r"^-1 does not fit in 16 bits$"):
        uint_to_float(-1, -1.0, 1.0, 16)


@given(spec=SPECS, field=st.sampled_from(FIELDS), frac=st.floats(0.0, 1.0))
def test_quantisation_error_at_most_half_lsb(spec: MotorSpec, field: str, frac: float) -> None:
    """Round to nearest: any in-range value comes back within half an LSB."""
    lo, hi, bits = _ranges(spec)[field]
    x = lo + frac * (hi - lo)
    lsb = (hi - lo) / (2**bits - 1)
    u = float_to_uint(x, lo, hi, bits)
    assert u == _by_hand(x, lo, hi, bits)
    assert abs(uint_to_float(u, lo, hi, bits) - x) <= 0.5 * lsb * (1 + 1e-9)


@given(spec=SPECS, field=st.sampled_from(FIELDS), x=st.floats(-3.0, 3.0))
def test_encoding_stays_in_width_near_the_range(spec: MotorSpec, field: str, x: float) -> None:
    """Values up to twice the span outside still give 0..2**bits-1 (the saturating ends)."""
    lo, hi, bits = _ranges(spec)[field]
    value = lo + (x + 1.0) / 2.0 * (hi - lo)  # x in [-1, 1] spans the range
    u = float_to_uint(value, lo, hi, bits)
    assert 0 <= u <= 2**bits - 1
    assert u == _by_hand(value, lo, hi, bits)
    data = encode_command(MitCommand(**{f: (value if f == field else 0.0) for f in FIELDS}),
                          spec)
    assert (field in data.clamped) == (not lo <= value <= hi)


@given(spec=SPECS, field=st.sampled_from(FIELDS),
       a=st.floats(allow_nan=False), b=st.floats(allow_nan=False))
def test_encoding_is_monotonic(spec: MotorSpec, field: str, a: float, b: float) -> None:
    """Monotonic over all floats, so no value ever wraps to the other end."""
    lo, hi, bits = _ranges(spec)[field]
    a, b = min(a, b), max(a, b)
    assert float_to_uint(a, lo, hi, bits) <= float_to_uint(b, lo, hi, bits)


# ----- command frames ---------------------------------------------------------------------------

def test_command_golden_all_zero_ak80_9() -> None:
    """p=v=kp=kd=t=0 for AK80-9, worked out from the formula.

    p: 12.5*65535/25 = 32767.5 -> 32768 = 0x8000; v: 50*4095/100 = 2047.5 -> 0x800;
    kp = kd = 0 -> 0; t: 18*4095/36 = 2047.5 -> 0x800. (A truncating encoder, as in some
    firmware examples, would give 0x7FFF/0x7FF; both decode to within half an LSB of 0.)
    """
    expected_ints = (0x8000, 0x800, 0, 0, 0x800)
    assert tuple(_by_hand(0.0, lo, hi, bits) for lo, hi, bits in _ranges(AK80_9).values()) \
        == expected_ints
    enc = encode_command(MitCommand(0.0, 0.0, 0.0, 0.0, 0.0), AK80_9)
    assert enc == EncodedCommand(bytes.fromhex("80 00 80 00 00 00 08 00"), ())
    assert enc.data == _pack_by_hand(*expected_ints)


def test_command_golden_non_trivial_ak80_9() -> None:
    """p=1, v=-2, kp=50, kd=1.5, t=3 for AK80-9, each field by hand.

    p: 13.5*65535/25 = 35388.9 -> 35389 = 0x8A3D; v: 48*4095/100 = 1965.6 -> 1966 = 0x7AE;
    kp: 50*4095/500 = 409.5 -> 410 = 0x19A; kd: 1.5*4095/5 = 1228.5 -> 1229 = 0x4CD;
    t: 21*4095/36 = 2388.75 -> 2389 = 0x955. Packed: 8A3D | 7AE | 19A | 4CD | 955.
    """
    ints = (0x8A3D, 0x7AE, 0x19A, 0x4CD, 0x955)
    values = (1.0, -2.0, 50.0, 1.5, 3.0)
    ranges = list(_ranges(AK80_9).values())
    assert tuple(_by_hand(x, *r) for x, r in zip(values, ranges, strict=True)) == ints
    enc = encode_command(MitCommand(*values), AK80_9)
    assert enc.data == bytes.fromhex("8a 3d 7a e1 9a 4c d9 55")
    assert enc.data == _pack_by_hand(*ints)
    assert enc.clamped == ()


def test_command_golden_other_model() -> None:
    """Ranges come from the spec: the same torque encodes differently on an AK80-64."""
    spec = motor_spec("AK80-64")
    ints = tuple(_by_hand(x, *r) for x, r in zip((-3.0, 4.0, 10.0, 0.2, -50.0),
                                                  _ranges(spec).values(), strict=True))
    enc = encode_command(MitCommand(-3.0, 4.0, 10.0, 0.2, -50.0), spec)
    assert enc.data == _pack_by_hand(*ints)
    assert ints[4] == math.floor(94 * 4095 / 288 + 0.5)


def test_command_clamping_is_reported_and_saturates() -> None:
    """p=+100 decodes to +P_MAX, never to -P_MAX; every clamped field is named."""
    enc = encode_command(MitCommand(100.0, -1e9, 600.0, -1.0, math.inf), AK80_9)
    assert enc.clamped == ("p_des", "v_des", "kp", "kd", "t_ff")
    back = decode_command(enc.data, AK80_9)
    assert back == MitCommand(12.5, -50.0, 500.0, 0.0, 18.0)
    enc = encode_command(MitCommand(-100.0, 0.0, 0.0, 0.0, 0.0), AK80_9)
    assert enc.clamped == ("p_des",)
    assert decode_command(enc.data, AK80_9).p_des == -12.5


def test_values_exactly_at_range_ends_are_not_clamped() -> None:
    """The ends are legal values, so they must not inflate the clamp counters."""
    enc = encode_command(MitCommand(12.5, -50.0, 0.0, 5.0, -18.0), AK80_9)
    assert enc.clamped == ()


@pytest.mark.parametrize("field", FIELDS)
def test_command_clamping_exactly_at_the_ends_and_one_step_beyond(field: str) -> None:
    """Each field alone (P/V/T and the gains): its max and min are legal (they decode exactly and
    nothing is reported); one LSB beyond either end saturates there and names only that field."""
    lo, hi, _ = _ranges(AK80_9)[field]
    lsb = {"p_des": AK80_9.p_lsb, "v_des": AK80_9.v_lsb, "kp": AK80_9.kp_lsb,
           "kd": AK80_9.kd_lsb, "t_ff": AK80_9.t_lsb}[field]
    for x, expected, clamped in ((hi, hi, ()), (lo, lo, ()), (hi + lsb, hi, (field,)),
                                 (lo - lsb, lo, (field,))):
        enc = encode_command(MitCommand(**{**dict.fromkeys(FIELDS, 0.0), field: x}), AK80_9)
        assert enc.clamped == clamped, x
        assert getattr(decode_command(enc.data, AK80_9), field) == expected


def test_command_cannot_alias_a_special_frame() -> None:
    """All-max fields with t_ff three LSB below max would read as enter/exit/zero."""
    for code in (0xFFC, 0xFFD, 0xFFE):
        t = uint_to_float(code, AK80_9.t_min, AK80_9.t_max, 12)
        enc = encode_command(MitCommand(12.5, 50.0, 500.0, 5.0, t), AK80_9)
        assert parse_special(enc.data) is None
        assert enc.clamped == ("kd",)
        back = decode_command(enc.data, AK80_9)
        assert back.kd == pytest.approx(5.0 - AK80_9.kd_lsb)
        assert back.t_ff == pytest.approx(t)
    t = uint_to_float(0xFFF, AK80_9.t_min, AK80_9.t_max, 12)
    assert encode_command(MitCommand(12.5, 50.0, 500.0, 5.0, t), AK80_9).clamped == ()


@given(spec=SPECS, fracs=st.tuples(*[st.floats(0.0, 1.0)] * 5))
def test_command_round_trip_within_half_lsb(spec: MotorSpec, fracs: tuple[float, ...]) -> None:
    """encode -> decode loses at most half an LSB per field."""
    ranges = _ranges(spec)
    values = {f: lo + fr * (hi - lo) for f, fr, (lo, hi, _) in
              zip(FIELDS, fracs, ranges.values(), strict=True)}
    enc = encode_command(MitCommand(**values), spec)
    assert len(enc.data) == 8
    back = decode_command(enc.data, spec)
    for f, (lo, hi, bits) in ranges.items():
        tol = 0.5 * (hi - lo) / (2**bits - 1) * (1 + 1e-9)
        if f == "kd" and enc.clamped == ("kd",):  # special-frame nudge
            tol = 1.5 * (hi - lo) / (2**bits - 1)
        assert abs(getattr(back, f) - values[f]) <= tol


@pytest.mark.parametrize("model", sorted(MOTOR_SPECS))
def test_command_round_trip_at_edges_within_one_lsb(model: str) -> None:
    """Just inside, at, and just past each end of every field."""
    spec = MOTOR_SPECS[model]
    for f, (lo, hi, bits) in _ranges(spec).items():
        lsb = (hi - lo) / (2**bits - 1)
        for x in (lo, lo + lsb / 3, lo + 0.999 * lsb, hi - lsb / 3, hi, hi + lsb, lo - lsb):
            values = dict.fromkeys(FIELDS, 0.0)
            values[f] = x
            back = getattr(decode_command(encode_command(MitCommand(**values), spec).data, spec),
                           f)
            assert abs(back - min(hi, max(lo, x))) <= lsb


def test_decode_command_scales_gains_over_the_specs_own_range() -> None:
    """A spec with gain ranges that do not start at 0 (kp 10..210, kd 0.5..4.5): the field ends
    decode to the spec's ends, and a mid code to 2048/4095 of the span above the minimum."""
    spec = motor_spec("AK80-9", kp_min=10.0, kp_max=210.0, kd_min=0.5, kd_max=4.5)
    low = decode_command(_pack_by_hand(0, 0, 0, 0, 0), spec)
    assert (low.p_des, low.v_des, low.kp, low.kd, low.t_ff) == (-12.5, -50.0, 10.0, 0.5, -18.0)
    high = decode_command(_pack_by_hand(0xFFFF, 0xFFF, 0xFFF, 0xFFF, 0), spec)
    assert (high.p_des, high.v_des, high.kp, high.kd) == (12.5, 50.0, 210.0, 4.5)
    mid = decode_command(_pack_by_hand(0x8000, 0x800, 0x800, 0x800, 0x800), spec)
    assert mid.kp == pytest.approx(10.0 + 2048 * 200.0 / 4095)
    assert mid.kd == pytest.approx(0.5 + 2048 * 4.0 / 4095)
    # And the encoder measures from the same minimum: kp 10 is code 0, not clamped.
    enc = encode_command(MitCommand(0.0, 0.0, 10.0, 0.5, 0.0), spec)
    assert enc.data == _pack_by_hand(0x8000, 0x800, 0, 0, 0x800) and enc.clamped == ()
    assert encode_command(MitCommand(0.0, 0.0, 9.99, 0.5, 0.0), spec).clamped == ("kp",)


def test_decode_command_rejects_bad_payloads() -> None:
    """Wrong lengths and special frames are not commands."""
    with pytest.raises(CodecError, match="8 bytes"):
        decode_command(b"\x00" * 7, AK80_9)
    with pytest.raises(CodecError, match="special"):
        decode_command(special_frame_data(SpecialFrame.SET_ZERO), AK80_9)


# ----- replies ----------------------------------------------------------------------------------

def test_reply_golden_decode() -> None:
    """A reply built by hand: id 2, p 0x1234, v 0xABC, t 0x123, raw temp 65, error 2."""
    spec = motor_spec("AK80-9", temperature_offset_c=40)
    r = decode_reply(bytes.fromhex("02 12 34 ab c1 23 41 02"), spec)
    assert r.motor_id == 2
    assert r.position == pytest.approx(0x1234 * 25 / 65535 - 12.5)
    assert r.velocity == pytest.approx(0xABC * 100 / 4095 - 50)
    assert r.torque == pytest.approx(0x123 * 36 / 4095 - 18)
    assert r.temperature_c == 25.0
    assert r.error is MotorError.OVER_CURRENT


def test_reply_golden_encode() -> None:
    """Encoding puts the id in D0 and the fields in the manual's bit positions."""
    reply = MitReply(1, 0.0, 0.0, 0.0, 25.0, MotorError.NONE)
    assert encode_reply(reply, AK80_9) == bytes.fromhex("01 80 00 80 08 00 19 00")
    assert encode_reply(reply, AK80_9, dlc=6) == bytes.fromhex("01 80 00 80 08 00")


def test_reply_dlc6_has_no_temperature_or_error() -> None:
    """Some firmware stops after torque; that is 'not reported', not 'no error'."""
    r = decode_reply(bytes.fromhex("05 ff ff 00 0f ff"), AK80_9)
    assert (r.motor_id, r.position, r.velocity, r.torque) == (5, 12.5, -50.0, 18.0)
    assert r.temperature_c is None
    assert r.error is None


@pytest.mark.parametrize("length", [0, 1, 5, 7, 9, 64])
def test_reply_wrong_length_raises(length: int) -> None:
    """Only DLC 6 and 8 are replies."""
    with pytest.raises(CodecError, match="6 or 8"):
        decode_reply(b"\x01" * length, AK80_9)
    with pytest.raises(CanbusError):
        decode_reply(b"\x01" * length, AK80_9)


def test_encode_reply_rejects_bad_arguments() -> None:
    """Bad DLC, id, NaN temperature and error codes are caller bugs."""
    ok = MitReply(1, 0.0, 0.0, 0.0, 25.0, 0)
    with pytest.raises(CodecError, match=r"^reply DLC must be 6 or 8, got 7$"):
        encode_reply(ok, AK80_9, dlc=7)
    with pytest.raises(CodecError, match=r"^reply motor id must fit in one byte, got 256$"):
        encode_reply(MitReply(256, 0.0, 0.0, 0.0), AK80_9)
    with pytest.raises(CodecError, match=r"^cannot encode NaN temperature$"):
        encode_reply(MitReply(1, 0.0, 0.0, 0.0, math.nan), AK80_9)
    with pytest.raises(CodecError, match=r"^error code must fit in one byte, got 300$"):
        encode_reply(MitReply(1, 0.0, 0.0, 0.0, 25.0, 300), AK80_9)
    with pytest.raises(CodecError, match=r"^cannot encode NaN$"):
        encode_reply(MitReply(1, math.nan, 0.0, 0.0), AK80_9)


def test_encode_reply_motor_id_ends() -> None:
    """The reply's first byte is the motor id: 0 and 0xFF fit, 0x100 and -1 do not."""
    assert encode_reply(MitReply(0xFF, 0.0, 0.0, 0.0), AK80_9)[0] == 0xFF
    assert encode_reply(MitReply(0, 0.0, 0.0, 0.0), AK80_9)[0] == 0
    for bad in (0x100, -1):
        with pytest.raises(CodecError, match=f"reply motor id must fit in one byte, got {bad}"):
            encode_reply(MitReply(bad, 0.0, 0.0, 0.0), AK80_9)


def test_encode_reply_error_byte_ends() -> None:
    """The error byte takes 0..255 (unknown codes included); 256 and -1 do not fit."""
    assert encode_reply(MitReply(1, 0.0, 0.0, 0.0, 25.0, 255), AK80_9)[7] == 0xFF
    assert encode_reply(MitReply(1, 0.0, 0.0, 0.0, 25.0, 0), AK80_9)[7] == 0
    for code in (256, -1):
        with pytest.raises(CodecError, match=f"got {code}$"):
            encode_reply(MitReply(1, 0.0, 0.0, 0.0, 25.0, code), AK80_9)


def test_reply_temperature_offset_and_saturation() -> None:
    """The raw byte is °C + offset, clamped to one byte."""
    spec = motor_spec("AK80-9", temperature_offset_c=40)
    raw = encode_reply(MitReply(1, 0.0, 0.0, 0.0, 25.0, 0), spec)
    assert raw[6] == 65
    assert encode_reply(MitReply(1, 0.0, 0.0, 0.0, 500.0, 0), spec)[6] == 255
    assert encode_reply(MitReply(1, 0.0, 0.0, 0.0, -100.0, 0), spec)[6] == 0
    assert encode_reply(MitReply(1, 0.0, 0.0, 0.0, None, None), spec)[6:] == b"\x00\x00"
    # One step past the byte's ends, and inf, saturate too (inf used to raise OverflowError).
    assert encode_reply(MitReply(1, 0.0, 0.0, 0.0, 215.0, 0), spec)[6] == 255
    assert encode_reply(MitReply(1, 0.0, 0.0, 0.0, 216.0, 0), spec)[6] == 255
    assert encode_reply(MitReply(1, 0.0, 0.0, 0.0, -40.0, 0), spec)[6] == 0
    assert encode_reply(MitReply(1, 0.0, 0.0, 0.0, -41.0, 0), spec)[6] == 0
    assert encode_reply(MitReply(1, 0.0, 0.0, 0.0, -39.0, 0), spec)[6] == 1
    assert encode_reply(MitReply(1, 0.0, 0.0, 0.0, math.inf, 0), spec)[6] == 255
    assert encode_reply(MitReply(1, 0.0, 0.0, 0.0, -math.inf, 0), spec)[6] == 0
    # Round to nearest: 24.4 °C + 40 -> 64, 24.6 -> 65
    assert encode_reply(MitReply(1, 0.0, 0.0, 0.0, 24.4, 0), spec)[6] == 64
    assert encode_reply(MitReply(1, 0.0, 0.0, 0.0, 24.6, 0), spec)[6] == 65


def test_reply_values_saturate_at_the_field_ends_inf_included() -> None:
    """The motor side clamps p/v/t to the spec: inf is the end of its sign, never a wrap."""
    raw = encode_reply(MitReply(1, math.inf, -math.inf, math.inf, 25.0, 0), AK80_9)
    assert raw == bytes.fromhex("01 ff ff 00 0f ff 19 00")
    r = decode_reply(raw, AK80_9)
    assert (r.position, r.velocity, r.torque) == (12.5, -50.0, 18.0)


def test_reply_unknown_error_code_is_kept_raw() -> None:
    """A code the table does not know must survive decoding, and count as fatal."""
    r = decode_reply(bytes.fromhex("01 80 00 80 08 00 19 2a"), AK80_9)
    assert r.error == 42
    assert not isinstance(r.error, MotorError)
    assert error_severity(r.error) is Severity.FATAL


@given(spec=SPECS, motor_id=st.integers(0, 255), fp=st.floats(0, 1), fv=st.floats(0, 1),
       ft=st.floats(0, 1), temp=st.integers(0, 255), err=st.integers(0, 255),
       dlc=st.sampled_from([6, 8]))
def test_reply_round_trip(spec: MotorSpec, motor_id: int, fp: float, fv: float, ft: float,
                          temp: int, err: int, dlc: int) -> None:
    """encode_reply -> decode_reply keeps id, codes, and each value within half an LSB."""
    p = spec.p_min + fp * (spec.p_max - spec.p_min)
    v = spec.v_min + fv * (spec.v_max - spec.v_min)
    t = spec.t_min + ft * (spec.t_max - spec.t_min)
    r = decode_reply(encode_reply(MitReply(motor_id, p, v, t, float(temp), err), spec, dlc), spec)
    assert r.motor_id == motor_id
    assert abs(r.position - p) <= 0.5 * spec.p_lsb * (1 + 1e-9)
    assert abs(r.velocity - v) <= 0.5 * spec.v_lsb * (1 + 1e-9)
    assert abs(r.torque - t) <= 0.5 * spec.t_lsb * (1 + 1e-9)
    if dlc == 8:
        assert (r.temperature_c, int(r.error or 0)) == (float(temp), err)
    else:
        assert (r.temperature_c, r.error) == (None, None)


# ----- errors and severities --------------------------------------------------------------------

def test_motor_error_codes() -> None:
    """Wire values from the manual."""
    assert [int(e) for e in MotorError] == [0, 1, 2, 3, 4, 5, 6]
    assert MotorError(5) is MotorError.ENCODER_FAULT
    assert MotorError(6) is MotorError.PHASE_CURRENT_UNBALANCE


@pytest.mark.parametrize(("code", "severity"), [
    (None, Severity.OK), (0, Severity.OK), (1, Severity.FATAL), (2, Severity.FATAL),
    (3, Severity.FATAL), (4, Severity.NONFATAL), (5, Severity.FATAL), (6, Severity.FATAL),
    (7, Severity.FATAL), (255, Severity.FATAL), (-1, Severity.FATAL),
])
def test_error_severity_table(code: int | None, severity: Severity) -> None:
    """The documented mapping; anything unknown is treated as the worst case."""
    assert error_severity(code) is severity
    if code is not None and 0 <= code <= 6:
        assert error_severity(MotorError(code)) is severity


def test_severity_is_ordered() -> None:
    """max() over motors gives the worst condition."""
    assert Severity.OK < Severity.WARNING < Severity.NONFATAL < Severity.FATAL
    assert max(error_severity(c) for c in (0, 4)) is Severity.NONFATAL


def test_motor_fault_carries_id_and_code() -> None:
    """The fault code travels with the exception and survives pickling."""
    fault = motor_fault(2, 5)
    assert isinstance(fault, MotorFault)
    assert isinstance(fault, CanbusError)
    assert (fault.motor_id, fault.code) == (2, 5)
    assert "motor 2" in str(fault) and "encoder fault" in str(fault)
    assert str(motor_fault(1, 99)) == "motor 1 reported fault code 99 (unknown code)"
    again = pickle.loads(pickle.dumps(fault))
    assert (again.motor_id, again.code, str(again)) == (2, 5, str(fault))
    with pytest.raises(MotorFault):
        raise fault


# ----- position unwrapping ----------------------------------------------------------------------

def _wrap(x: float, lo: float = -12.5, hi: float = 12.5) -> float:
    return (x - lo) % (hi - lo) + lo


def test_unwrapper_several_turns_both_ways() -> None:
    """Sweep over three wraps up and five down; the continuous angle is recovered exactly."""
    u = PositionUnwrapper(-12.5, 12.5)
    truth = [0.37 * k for k in range(300)] + [0.37 * 299 - 0.41 * k for k in range(1, 500)]
    for x in truth:
        assert u.update(_wrap(x)) == pytest.approx(x, abs=1e-9)
    assert u.turns == round((truth[-1] - _wrap(truth[-1])) / 25.0)
    assert u.turns <= -3


def test_unwrapper_crossing_the_boundary() -> None:
    """+P_MAX to -P_MAX is one small step forward, not a 25 rad jump back."""
    u = PositionUnwrapper.from_spec(motor_spec("AK80-9"))
    assert u.period == 25.0
    assert u.update(12.4) == pytest.approx(12.4)
    assert u.update(-12.4) == pytest.approx(12.6)
    assert u.update(12.4) == pytest.approx(12.4)
    assert u.update(12.0) == pytest.approx(12.0)
    assert u.turns == 0


def test_unwrapper_first_sample_and_reset() -> None:
    """The first sample is taken as is; reset forgets history (after zeroing)."""
    u = PositionUnwrapper()
    assert u.update(-12.0) == -12.0
    u.update(12.0)
    assert u.turns == -1
    u.reset()
    assert u.turns == 0
    assert u.update(12.0) == 12.0
    u.reset(turns=2)
    assert u.update(1.0) == pytest.approx(51.0)


def test_unwrapper_jump_of_just_under_half_is_motion() -> None:
    """Only steps larger than half the period count as a wrap."""
    u = PositionUnwrapper(-1.0, 1.0)
    u.update(-0.5)
    assert u.update(0.49) == pytest.approx(0.49)
    assert u.update(-0.52) == pytest.approx(1.48)


def test_unwrapper_step_of_exactly_half_is_motion() -> None:
    """The boundary itself: a step of exactly half the period is not larger, so not a wrap."""
    u = PositionUnwrapper(-1.0, 1.0)
    u.update(-0.5)
    assert u.update(0.5) == 0.5  # delta +1.0 exactly
    assert u.update(-0.5) == -0.5  # delta -1.0 exactly
    assert u.turns == 0
    assert u.update(0.5000001) == pytest.approx(0.5000001 - 2.0)  # just larger: a wrap
    assert u.turns == -1


def test_unwrapper_from_spec_follows_the_specs_range() -> None:
    """Legacy: the spec's own ±P_MAX (here a 95.5 rad override); V3: the int16 of 0.1°."""
    wide = PositionUnwrapper.from_spec(motor_spec("AK80-9", p_min=-95.5, p_max=95.5))
    assert wide.period == 191.0
    assert wide.update(90.0) == 90.0
    assert wide.update(-90.0) == pytest.approx(101.0)  # across +95.5 -> -95.5: forwards
    v3 = PositionUnwrapper.from_spec(motor_spec("AK80-9", "v3"))
    assert v3.period == pytest.approx(math.radians(6553.6))
    assert v3.update(20.0) == 20.0  # beyond ±12.56: no wrap at the MIT range
    assert v3.update(-20.0) == -20.0
    top = math.radians(3276.7)
    v3.reset()
    assert v3.update(top) == top
    assert v3.update(-top) == pytest.approx(top + math.radians(0.2))  # int16 wrap: one count on


def test_unwrapper_rejects_bad_range() -> None:
    """An empty period would loop or divide by zero."""
    with pytest.raises(ValueError, match=r"finite p_min < p_max, got 1.0, 1.0$"):
        PositionUnwrapper(1.0, 1.0)
    with pytest.raises(ValueError, match="finite"):
        PositionUnwrapper(-math.inf, 1.0)
