"""Codec of the CubeMars/T-motor AK "MIT mode" CAN protocol: pure functions, no I/O.

Frames are 8 data bytes, big-endian bit packing (see ``docs`` and the AK manual §5.3):

* command: p 16 bit | v 12 | kp 12 | kd 12 | t_ff 12
* reply:   id 8 | p 16 | v 12 | t 12 | temperature 8 | error 8   (DLC 6 firmware stops after t)

Scaling is linear over the spec's range with ``2**bits - 1`` steps. Encoding clamps (never wraps)
and rounds to nearest, so the quantisation error is at most half an LSB; the clamped field names
are returned so the driver can count them. Everything here runs on the 1 kHz path: scalar ints.
"""

from __future__ import annotations

import dataclasses
import enum
import math

from exo_ros.canbus.errors import CodecError, MotorFault, Severity
from exo_ros.canbus.specs import MotorSpec

__all__ = [
    "OVER_TEMPERATURE_CODES",
    "EncodedCommand",
    "MitCommand",
    "MitReply",
    "MotorError",
    "PositionUnwrapper",
    "Severity",
    "SpecialFrame",
    "decode_command",
    "decode_reply",
    "encode_command",
    "encode_reply",
    "error_severity",
    "float_to_uint",
    "motor_fault",
    "parse_special",
    "special_frame_data",
    "uint_to_float",
]

_U16 = 0xFFFF
_U12 = 0xFFF
#: Where the V3 reply's position (int16 × 0.1°) wraps, rad: 32768 × 0.1°.
V3_REPLY_WRAP = math.radians(3276.8)
_SPECIAL_PREFIX = b"\xff" * 7


class SpecialFrame(enum.IntEnum):
    """Last byte of the ``FF``×7 special frames sent to the driver id."""

    ENTER_MOTOR_MODE = 0xFC
    EXIT_MOTOR_MODE = 0xFD
    SET_ZERO = 0xFE


_SPECIAL_DATA = {kind: _SPECIAL_PREFIX + bytes((kind,)) for kind in SpecialFrame}
_SPECIAL_BY_DATA = {data: kind for kind, data in _SPECIAL_DATA.items()}


def special_frame_data(kind: SpecialFrame | int) -> bytes:
    """Return the 8-byte payload of a special frame, e.g. ``FF FF FF FF FF FF FF FC``."""
    try:
        return _SPECIAL_DATA[SpecialFrame(kind)]
    except ValueError:
        raise CodecError(f"not a special frame code: {kind!r}") from None


def parse_special(data: bytes | bytearray) -> SpecialFrame | None:
    """Return which special frame ``data`` is, or None for any other payload."""
    return _SPECIAL_BY_DATA.get(bytes(data))


class MotorError(enum.IntEnum):
    """Error byte (D7) of a DLC-8 reply."""

    NONE = 0
    OVER_TEMPERATURE = 1
    OVER_CURRENT = 2
    OVER_VOLTAGE = 3
    UNDER_VOLTAGE = 4
    ENCODER_FAULT = 5
    PHASE_CURRENT_UNBALANCE = 6


_ERROR_BY_CODE = {int(e): e for e in MotorError}

_SEVERITY: dict[int, Severity] = {
    MotorError.NONE: Severity.OK,
    # The motor itself says it is too hot: a latched fault with zero torque (issue 17), not a
    # warning; the driver's own derating on the reading comes before it.
    MotorError.OVER_TEMPERATURE: Severity.FATAL,
    # Battery sag under load: the motor itself recovers when the voltage does, but the driver
    # latches zero torque on every motor (a check that only warns is no check).
    MotorError.UNDER_VOLTAGE: Severity.NONFATAL,
    # Hardware or sensing is wrong: torque off, explicit recovery.
    MotorError.OVER_CURRENT: Severity.FATAL,
    MotorError.OVER_VOLTAGE: Severity.FATAL,
    MotorError.ENCODER_FAULT: Severity.FATAL,
    MotorError.PHASE_CURRENT_UNBALANCE: Severity.FATAL,
}


#: Error codes that mean the motor is over temperature (the driver names the fault so).
OVER_TEMPERATURE_CODES = frozenset({int(MotorError.OVER_TEMPERATURE)})


def error_severity(code: int | None) -> Severity:
    """Map a reply error code to a severity; None (DLC 6, not reported) is OK, unknown is FATAL.

    Example:
        >>> error_severity(4).name, error_severity(1).name, error_severity(99).name
        ('NONFATAL', 'FATAL', 'FATAL')
    """
    if code is None:
        return Severity.OK
    return _SEVERITY.get(code, Severity.FATAL)


def motor_fault(motor_id: int, code: int) -> MotorFault:
    """Build the typed exception for a fault code, with a readable description."""
    err = _ERROR_BY_CODE.get(code)
    description = err.name.lower().replace("_", " ") if err is not None else "unknown code"
    return MotorFault(motor_id, code, description)


def float_to_uint(x: float, lo: float, hi: float, bits: int) -> int:
    """Scale ``x`` from ``[lo, hi]`` to ``0 .. 2**bits - 1``, clamping and rounding to nearest.

    NaN is refused (:class:`CodecError`, a ``ValueError``): it has no safe encoding.

    Example:
        >>> float_to_uint(100.0, -12.5, 12.5, 16), float_to_uint(-12.5, -12.5, 12.5, 16)
        (65535, 0)
    """
    top = (1 << bits) - 1
    if x != x:  # NaN; cheaper than math.isnan on the hot path
        raise CodecError("cannot encode NaN")
    if x <= lo:
        return 0
    if x >= hi:
        return top
    return int((x - lo) * top / (hi - lo) + 0.5)


def uint_to_float(u: int, lo: float, hi: float, bits: int) -> float:
    """Inverse scaling of :func:`float_to_uint`; refuses integers wider than ``bits``."""
    top = (1 << bits) - 1
    if not 0 <= u <= top:
        raise CodecError(f"{u} does not fit in {bits} bits")
    return u * (hi - lo) / top + lo


@dataclasses.dataclass(frozen=True, slots=True)
class MitCommand:
    """Impedance target in motor units: ``tau = kp (p_des - p) + kd (v_des - v) + t_ff``."""

    p_des: float  # rad
    v_des: float  # rad/s
    kp: float  # N·m/rad
    kd: float  # N·m·s/rad
    t_ff: float  # N·m


ZERO_COMMAND = MitCommand(0.0, 0.0, 0.0, 0.0, 0.0)
"""Zero gains and zero feed-forward: the motor outputs no torque."""


@dataclasses.dataclass(frozen=True, slots=True)
class EncodedCommand:
    """Command payload plus the names of the fields whose value was changed to fit."""

    data: bytes
    clamped: tuple[str, ...] = ()


def _enc(x: float, lo: float, hi: float, top: int) -> tuple[int, bool]:
    """Clamp-and-round like :func:`float_to_uint`, also telling whether it clamped."""
    if x != x:
        raise CodecError("cannot encode NaN")
    if x < lo:
        return 0, True
    if x > hi:
        return top, True
    return int((x - lo) * top / (hi - lo) + 0.5), False


def encode_command(cmd: MitCommand, spec: MotorSpec) -> EncodedCommand:
    """Pack a command into 8 bytes; out-of-range fields are clamped and named in ``clamped``.

    A command whose bytes would equal a special frame (p, v, kp, kd at their maxima and t_ff three
    LSB below) would be read by the driver as enter/exit/zero; kd is then lowered by one LSB and
    reported as clamped.

    Example:
        >>> from exo_ros.canbus.specs import motor_spec
        >>> enc = encode_command(MitCommand(100.0, 0.0, 0.0, 0.0, 0.0), motor_spec("AK80-9"))
        >>> enc.data.hex(" "), enc.clamped
        ('ff ff 80 00 00 00 08 00', ('p_des',))
    """
    p, cp = _enc(cmd.p_des, spec.p_min, spec.p_max, _U16)
    v, cv = _enc(cmd.v_des, spec.v_min, spec.v_max, _U12)
    kp, ckp = _enc(cmd.kp, spec.kp_min, spec.kp_max, _U12)
    kd, ckd = _enc(cmd.kd, spec.kd_min, spec.kd_max, _U12)
    t, ct = _enc(cmd.t_ff, spec.t_min, spec.t_max, _U12)
    if p == _U16 and v == _U12 and kp == _U12 and kd == _U12 and 0xFFC <= t <= 0xFFE:
        kd, ckd = _U12 - 1, True
    data = bytes((
        p >> 8, p & 0xFF,
        v >> 4, ((v & 0xF) << 4) | (kp >> 8), kp & 0xFF,
        kd >> 4, ((kd & 0xF) << 4) | (t >> 8), t & 0xFF,
    ))
    if cp or cv or ckp or ckd or ct:
        names = ("p_des", "v_des", "kp", "kd", "t_ff")
        flags = (cp, cv, ckp, ckd, ct)
        return EncodedCommand(data, tuple(n for n, f in zip(names, flags, strict=True) if f))
    return EncodedCommand(data)


def decode_command(data: bytes | bytearray, spec: MotorSpec) -> MitCommand:
    """Unpack a command payload (emulator, decode tool); special frames are refused."""
    if len(data) != 8:
        raise CodecError(f"command payload must be 8 bytes, got {len(data)}")
    if parse_special(data) is not None:
        raise CodecError(f"payload {bytes(data).hex(' ')} is a special frame, not a command")
    p = (data[0] << 8) | data[1]
    v = (data[2] << 4) | (data[3] >> 4)
    kp = ((data[3] & 0xF) << 8) | data[4]
    kd = (data[5] << 4) | (data[6] >> 4)
    t = ((data[6] & 0xF) << 8) | data[7]
    return MitCommand(
        p * (spec.p_max - spec.p_min) / _U16 + spec.p_min,
        v * (spec.v_max - spec.v_min) / _U12 + spec.v_min,
        kp * (spec.kp_max - spec.kp_min) / _U12 + spec.kp_min,
        kd * (spec.kd_max - spec.kd_min) / _U12 + spec.kd_min,
        t * (spec.t_max - spec.t_min) / _U12 + spec.t_min,
    )


@dataclasses.dataclass(frozen=True, slots=True)
class MitReply:
    """Decoded reply, motor units. ``temperature_c``/``error`` are None on DLC-6 firmware.

    ``error`` is a :class:`MotorError` for known codes and the raw ``int`` for unknown ones (which
    :func:`error_severity` treats as fatal), so no code is ever lost.
    """

    motor_id: int
    position: float  # rad, wrapped at ±p_max
    velocity: float  # rad/s
    torque: float  # N·m, as the firmware estimates it
    temperature_c: float | None = None
    error: MotorError | int | None = None


def encode_reply(reply: MitReply, spec: MotorSpec, dlc: int = 8) -> bytes:
    """Pack a reply (the motor side: emulator, tests); values are clamped to the spec."""
    if dlc not in (6, 8):
        raise CodecError(f"reply DLC must be 6 or 8, got {dlc}")
    if not 0 <= reply.motor_id <= 0xFF:
        raise CodecError(f"reply motor id must fit in one byte, got {reply.motor_id}")
    p = float_to_uint(reply.position, spec.p_min, spec.p_max, 16)
    v = float_to_uint(reply.velocity, spec.v_min, spec.v_max, 12)
    t = float_to_uint(reply.torque, spec.t_min, spec.t_max, 12)
    head = bytes((reply.motor_id, p >> 8, p & 0xFF, v >> 4, ((v & 0xF) << 4) | (t >> 8), t & 0xFF))
    if dlc == 6:
        return head
    temp = 0 if reply.temperature_c is None else reply.temperature_c + spec.temperature_offset_c
    if temp != temp:
        raise CodecError("cannot encode NaN temperature")
    raw_temp = math.floor(min(255, max(0, temp + 0.5)))  # clamp first: ±inf saturates too
    error = 0 if reply.error is None else int(reply.error)
    if not 0 <= error <= 0xFF:
        raise CodecError(f"error code must fit in one byte, got {error}")
    return head + bytes((raw_temp, error))


def decode_reply(data: bytes | bytearray, spec: MotorSpec) -> MitReply:
    """Unpack a DLC-6 or DLC-8 reply; the motor id is D0, not the arbitration id.

    Example:
        >>> from exo_ros.canbus.specs import motor_spec
        >>> decode_reply(bytes.fromhex("01 80 00 80 08 00 19 00"), motor_spec("AK80-9")).error
        <MotorError.NONE: 0>
    """
    n = len(data)
    if n != 8 and n != 6:
        raise CodecError(f"reply payload must be 6 or 8 bytes, got {n}")
    p = (data[1] << 8) | data[2]
    v = (data[3] << 4) | (data[4] >> 4)
    t = ((data[4] & 0xF) << 8) | data[5]
    temperature: float | None = None
    error: MotorError | int | None = None
    if n == 8:
        temperature = data[6] - spec.temperature_offset_c
        error = _ERROR_BY_CODE.get(data[7], data[7])
    return MitReply(
        data[0],
        p * (spec.p_max - spec.p_min) / _U16 + spec.p_min,
        v * (spec.v_max - spec.v_min) / _U12 + spec.v_min,
        t * (spec.t_max - spec.t_min) / _U12 + spec.t_min,
        temperature,
        error,
    )


class PositionUnwrapper:
    """Turn the wrapped position field (period ``p_max - p_min``) into a continuous angle.

    A step between consecutive samples larger than half the period is taken as a wrap, so the
    motor must move less than half a period (12.5 rad for ±12.5) between two replies.

    Example:
        >>> u = PositionUnwrapper(-12.5, 12.5)
        >>> u.update(12.0), u.update(-12.0)
        (12.0, 13.0)
    """

    __slots__ = ("_half", "_last", "_period", "_turns")

    def __init__(self, p_min: float = -12.5, p_max: float = 12.5) -> None:
        if not (math.isfinite(p_min) and math.isfinite(p_max) and p_min < p_max):
            raise ValueError(f"PositionUnwrapper needs finite p_min < p_max, got {p_min}, {p_max}")
        self._period = p_max - p_min
        self._half = 0.5 * self._period
        self._last: float | None = None
        self._turns = 0

    @classmethod
    def from_spec(cls, spec: MotorSpec) -> PositionUnwrapper:
        """Unwrapper for the reported position range of ``spec``.

        Legacy replies wrap at the MIT range (±P_MAX); V3 replies report an int16 of 0.1° and
        wrap at ±3276.8°.
        """
        if spec.firmware == "v3":
            return cls(-V3_REPLY_WRAP, V3_REPLY_WRAP)
        return cls(spec.p_min, spec.p_max)

    @property
    def turns(self) -> int:
        """Number of whole periods added so far (negative when unwrapped below)."""
        return self._turns

    @property
    def period(self) -> float:
        """Wrap period, rad."""
        return self._period

    def update(self, wrapped: float) -> float:
        """Feed the next wrapped sample, get the continuous angle."""
        last = self._last
        if last is not None:
            delta = wrapped - last
            if delta > self._half:
                self._turns -= 1
            elif delta < -self._half:
                self._turns += 1
        self._last = wrapped
        return wrapped + self._turns * self._period

    def reset(self, turns: int = 0) -> None:
        """Forget history (after a zero, a re-enable, or a lost motor)."""
        self._last = None
        self._turns = turns
