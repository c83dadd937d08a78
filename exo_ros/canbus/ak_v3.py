"""Codec of the AK-series V3 ("combined servo/MIT") firmware in MIT mode: pure functions, no I/O.

Motors sold today often ship with V3 firmware, which speaks MIT mode with other framing than the
legacy codec (:mod:`exo_ros.canbus.ak_mit`); reference can-mit-mode.md, "Firmware generations":

* command: extended id ``(8 << 8) | id``; payload kp12 | kd12 | p16 | v12 | t12, big-endian bits
  (D0 kp[11:4]; D1 kp[3:0]<<4 | kd[11:8]; D2 kd[7:0]; D3-D4 p; D5 v[11:4]; D6 v[3:0]<<4 | t[11:8];
  D7 t[7:0]), same linear scaling over the spec's ranges as the legacy codec;
* reply: extended id ``(0x29 << 8) | id`` (the id is in the identifier, not in D0), servo-style
  payload: D0-D1 position int16 × 0.1°; D2-D3 speed int16 (unit disputed, see
  :func:`speed_to_rad_s`); D4-D5 current int16 × 0.01 A; D6 temperature int8 °C; D7 error;
* no enter/exit frames: a zero MIT command enables, a zero-torque command is the "disable";
* set zero ("set origin"): extended id ``(5 << 8) | id``, 8 zero bytes.

The reply's position is not wrapped at ±P_MAX but at the int16 limit (±3276.8°), and its
torque is the current times the spec's nominal torque constant: calibrate with torque_scale.
"""

from __future__ import annotations

import enum
import math

from exo_ros.canbus.ak_mit import EncodedCommand, MitCommand, MitReply
from exo_ros.canbus.errors import CodecError, Severity
from exo_ros.canbus.specs import MotorSpec

__all__ = [
    "COMMAND_MODE",
    "OVER_TEMPERATURE_CODES",
    "REPLY_MODE",
    "REPLY_POSITION_MAX",
    "SET_ORIGIN_DATA",
    "SET_ORIGIN_MODE",
    "V3Error",
    "command_id",
    "decode_command",
    "decode_reply",
    "encode_command",
    "encode_reply",
    "error_severity",
    "motor_id_of",
    "reply_id",
    "set_origin_id",
    "speed_to_rad_s",
]

#: Mode byte in bits 8..15 of the extended identifier.
COMMAND_MODE = 8
SET_ORIGIN_MODE = 5
REPLY_MODE = 0x29
SET_ORIGIN_DATA = bytes(8)

_U16 = 0xFFFF
_U12 = 0xFFF
_DEG = math.pi / 180.0
_POSITION_LSB = 0.1 * _DEG  # rad per count of the reply position
_CURRENT_LSB = 0.01  # A per count
#: Largest position the reply can express before its int16 wraps, rad (3276.7°).
REPLY_POSITION_MAX = 32767 * _POSITION_LSB


def command_id(motor_id: int) -> int:
    """Extended id of an MIT command to ``motor_id``."""
    return (COMMAND_MODE << 8) | motor_id


def set_origin_id(motor_id: int) -> int:
    """Extended id of the set-origin (set zero) frame to ``motor_id``."""
    return (SET_ORIGIN_MODE << 8) | motor_id


def reply_id(motor_id: int) -> int:
    """Extended id the motor ``motor_id`` replies on."""
    return (REPLY_MODE << 8) | motor_id


def motor_id_of(arbitration_id: int, mode: int = REPLY_MODE) -> int | None:
    """The motor id in an extended id of the given mode, or None if the mode differs.

    Example:
        >>> motor_id_of(0x2901), motor_id_of(0x801), motor_id_of(0x801, COMMAND_MODE)
        (1, None, 1)
    """
    if arbitration_id >> 8 != mode:
        return None
    return arbitration_id & 0xFF


class V3Error(enum.IntEnum):
    """Error byte (D7) of a V3 reply."""

    NONE = 0
    MOTOR_OVER_TEMPERATURE = 1
    OVER_CURRENT = 2
    OVER_VOLTAGE = 3
    UNDER_VOLTAGE = 4
    ENCODER_FAULT = 5
    MOSFET_OVER_TEMPERATURE = 6
    MOTOR_LOCKED = 7


_ERROR_BY_CODE = {int(e): e for e in V3Error}

_SEVERITY: dict[int, Severity] = {
    V3Error.NONE: Severity.OK,
    # As legacy: the motor's own over-temperature flag is a latched fault (issue 17).
    V3Error.MOTOR_OVER_TEMPERATURE: Severity.FATAL,
    V3Error.UNDER_VOLTAGE: Severity.NONFATAL,
    V3Error.OVER_CURRENT: Severity.FATAL,
    V3Error.OVER_VOLTAGE: Severity.FATAL,
    V3Error.ENCODER_FAULT: Severity.FATAL,
    # The host cannot see the MOSFET temperature, so it cannot derate on it: torque off.
    V3Error.MOSFET_OVER_TEMPERATURE: Severity.FATAL,
    # Stalled against a load (a leg in the device): torque off.
    V3Error.MOTOR_LOCKED: Severity.FATAL,
}


#: Error codes that mean an over temperature (motor or MOSFET).
OVER_TEMPERATURE_CODES = frozenset({int(V3Error.MOTOR_OVER_TEMPERATURE),
                                    int(V3Error.MOSFET_OVER_TEMPERATURE)})


def error_severity(code: int | None) -> Severity:
    """Map a V3 error code to a severity; None is OK, an unknown code is FATAL.

    Example:
        >>> error_severity(6).name, error_severity(4).name, error_severity(9).name
        ('FATAL', 'NONFATAL', 'FATAL')
    """
    if code is None:
        return Severity.OK
    return _SEVERITY.get(code, Severity.FATAL)


def _enc(x: float, lo: float, hi: float, top: int) -> tuple[int, bool]:
    if x != x:
        raise CodecError("cannot encode NaN")
    if x < lo:
        return 0, True
    if x > hi:
        return top, True
    return int((x - lo) * top / (hi - lo) + 0.5), False


def encode_command(cmd: MitCommand, spec: MotorSpec) -> EncodedCommand:
    """Pack an MIT command in the V3 order; out-of-range fields are clamped and named.

    Example:
        >>> from exo_ros.canbus.specs import motor_spec
        >>> encode_command(MitCommand(0.0, 0.0, 0.0, 0.0, 0.0), motor_spec("AK80-9", "v3")
        ...                ).data.hex(" ")
        '00 00 00 7f ff 80 08 00'
    """
    p, cp = _enc(cmd.p_des, spec.p_min, spec.p_max, _U16)
    v, cv = _enc(cmd.v_des, spec.v_min, spec.v_max, _U12)
    kp, ckp = _enc(cmd.kp, spec.kp_min, spec.kp_max, _U12)
    kd, ckd = _enc(cmd.kd, spec.kd_min, spec.kd_max, _U12)
    t, ct = _enc(cmd.t_ff, spec.t_min, spec.t_max, _U12)
    data = bytes((
        kp >> 4, ((kp & 0xF) << 4) | (kd >> 8), kd & 0xFF,
        p >> 8, p & 0xFF,
        v >> 4, ((v & 0xF) << 4) | (t >> 8), t & 0xFF,
    ))
    if cp or cv or ckp or ckd or ct:
        names = ("p_des", "v_des", "kp", "kd", "t_ff")
        flags = (cp, cv, ckp, ckd, ct)
        return EncodedCommand(data, tuple(n for n, f in zip(names, flags, strict=True) if f))
    return EncodedCommand(data)


def decode_command(data: bytes | bytearray, spec: MotorSpec) -> MitCommand:
    """Unpack a V3 command payload (emulator, decode tools)."""
    if len(data) != 8:
        raise CodecError(f"V3 command payload must be 8 bytes, got {len(data)}")
    kp = (data[0] << 4) | (data[1] >> 4)
    kd = ((data[1] & 0xF) << 8) | data[2]
    p = (data[3] << 8) | data[4]
    v = (data[5] << 4) | (data[6] >> 4)
    t = ((data[6] & 0xF) << 8) | data[7]
    return MitCommand(
        p * (spec.p_max - spec.p_min) / _U16 + spec.p_min,
        v * (spec.v_max - spec.v_min) / _U12 + spec.v_min,
        kp * (spec.kp_max - spec.kp_min) / _U12 + spec.kp_min,
        kd * (spec.kd_max - spec.kd_min) / _U12 + spec.kd_min,
        t * (spec.t_max - spec.t_min) / _U12 + spec.t_min,
    )


def speed_lsb(spec: MotorSpec) -> float:
    """Output speed of one count of the reply's speed field, rad/s, per ``spec.v3_speed_unit``.

    The unit is disputed between public V3 drivers: ``erpm10`` (10 electrical RPM per count,
    divided by pole pairs and gear ratio; epically-powerful's cubemars_v3) or ``deg_s10``
    (10 deg/s per count at the output; a driver citing the AK Module Product Manual V3.0.1, the
    better-sourced one, hence the default). Bring-up must confirm it: compare the reported speed
    with the derivative of the reported position (a factor pole_pairs·gear·6 ≈ 1000 apart).
    """
    if spec.v3_speed_unit == "erpm10":
        return 10.0 / (spec.pole_pairs * spec.gear_ratio) * (2.0 * math.pi / 60.0)
    return 10.0 * _DEG


def speed_to_rad_s(raw: int, spec: MotorSpec) -> float:
    """Reply speed field (signed count) -> output speed, rad/s (see :func:`speed_lsb`)."""
    return raw * speed_lsb(spec)


def _int16(x: float, what: str) -> int:
    if x != x:
        raise CodecError(f"cannot encode NaN {what}")
    # Clamp before floor: floor(±inf) raises OverflowError, and ±inf must saturate too.
    return math.floor(max(-0x8000, min(0x7FFF, x + 0.5)))


def encode_reply(reply: MitReply, spec: MotorSpec) -> bytes:
    """Pack a V3 reply (the motor side: emulator, tests); fields saturate at their int16 ends.

    ``reply.motor_id`` is not in the payload (it is in the identifier, :func:`reply_id`).
    """
    pos = _int16(reply.position / _POSITION_LSB, "position")
    speed = _int16(reply.velocity / speed_lsb(spec), "velocity")
    current = _int16(reply.torque / spec.kt_nm_per_a / _CURRENT_LSB, "torque")
    temp = 0.0 if reply.temperature_c is None else reply.temperature_c + spec.temperature_offset_c
    if temp != temp:
        raise CodecError("cannot encode NaN temperature")
    raw_temp = math.floor(max(-128, min(127, temp + 0.5)))
    error = 0 if reply.error is None else int(reply.error)
    if not 0 <= error <= 0xFF:
        raise CodecError(f"error code must fit in one byte, got {error}")
    return (pos.to_bytes(2, "big", signed=True) + speed.to_bytes(2, "big", signed=True)
            + current.to_bytes(2, "big", signed=True)
            + raw_temp.to_bytes(1, "big", signed=True) + bytes((error,)))


def decode_reply(motor_id: int, data: bytes | bytearray, spec: MotorSpec) -> MitReply:
    """Unpack a V3 reply from ``motor_id`` (taken from the identifier) into motor units.

    Example:
        >>> from exo_ros.canbus.specs import motor_spec
        >>> r = decode_reply(1, bytes.fromhex("03 84 00 00 00 64 19 00"),
        ...                  motor_spec("AK80-9", "v3"))
        >>> round(math.degrees(r.position), 6), round(r.torque, 6), r.temperature_c
        (90.0, 0.819, 25.0)
    """
    if len(data) != 8:
        raise CodecError(f"V3 reply payload must be 8 bytes, got {len(data)}")
    pos = int.from_bytes(data[0:2], "big", signed=True)
    speed = int.from_bytes(data[2:4], "big", signed=True)
    current = int.from_bytes(data[4:6], "big", signed=True)
    temp = int.from_bytes(data[6:7], "big", signed=True)
    return MitReply(
        motor_id,
        pos * _POSITION_LSB,
        speed_to_rad_s(speed, spec),
        current * _CURRENT_LSB * spec.kt_nm_per_a,
        temp - spec.temperature_offset_c,
        _ERROR_BY_CODE.get(data[7], data[7]),
    )
