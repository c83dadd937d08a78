"""The classification of bus frames for the `exo_can` bench tool, and its motor id ranges.

A bench tool sees every frame on the bus, not just the replies a driver waits for, so it must tell
host commands, motor replies, special frames and foreign traffic apart from the bytes alone. The
rules live here, without I/O, so `exo_can monitor` and `exo_can decode` agree and tests need no bus.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from collections.abc import Callable, Mapping
from typing import Any

from exo_ros.canbus import ak_v3
from exo_ros.canbus.ak_mit import (
    MitCommand,
    MotorError,
    SpecialFrame,
    decode_command,
    parse_special,
)
from exo_ros.canbus.protocol import AkMitProtocol, Feedback
from exo_ros.canbus.specs import MotorSpec

__all__ = [
    "DecodedFrame",
    "FrameDecoder",
    "FrameKind",
    "MotorInfo",
    "error_name",
    "format_frame",
    "format_ids",
    "frame_to_json",
    "parse_ids",
]

_ID_MIN, _ID_MAX = 1, 0xFF  # the reply echoes the id in one byte (D0)


def parse_ids(text: str) -> list[int]:
    """Parse ``"1-8"``, ``"1,2,5-7"`` into sorted unique motor ids (1..255); ValueError if bad.

    Example:
        >>> parse_ids("5-7,1,2")
        [1, 2, 5, 6, 7]
    """
    ids: set[int] = set()
    for part in text.replace(" ", "").split(","):
        if not part:
            continue
        lo_text, sep, hi_text = part.partition("-")
        try:
            lo = int(lo_text, 0)
            hi = int(hi_text, 0) if sep else lo
        except ValueError:
            raise ValueError(f"bad id range {part!r} (expected e.g. 1-8 or 1,2,5)") from None
        if not _ID_MIN <= lo <= hi <= _ID_MAX:
            raise ValueError(f"bad id range {part!r}: ids are {_ID_MIN}..{_ID_MAX}, low <= high")
        ids.update(range(lo, hi + 1))
    if not ids:
        raise ValueError(f"no motor ids in {text!r}")
    return sorted(ids)


def format_ids(ids: list[int]) -> str:
    """Compact form of sorted ids, the inverse of :func:`parse_ids`.

    Example:
        >>> format_ids([1, 2, 3, 5, 7, 8])
        '1-3, 5, 7-8'
    """
    runs: list[str] = []
    start = prev = None
    for i in [*ids, None]:
        if prev is not None and i == prev + 1:
            prev = i
            continue
        if start is not None:
            runs.append(str(start) if start == prev else f"{start}-{prev}")
        start = prev = i
    return ", ".join(runs)


def error_name(code: int | None, firmware: str = "legacy") -> str:
    """Name of a reply error byte in the firmware's table: ``NONE``, ``UNDER_VOLTAGE``,
    ``UNKNOWN(9)``; ``n/a`` on DLC 6 (the same code means different faults in V3 and legacy).
    """
    if code is None:
        return "n/a"
    try:
        return (ak_v3.V3Error(code) if firmware == "v3" else MotorError(code)).name
    except ValueError:
        return f"UNKNOWN({code})"


@dataclasses.dataclass(frozen=True, slots=True)
class MotorInfo:
    """What the tool knows about a motor id: its joint (None if not in the device file) and spec.

    ``assumed`` marks a spec taken from ``--model`` rather than the device file: velocity and torque
    scaling are then a guess, position (±12.5 rad on every model) and temperature are not.
    """

    joint: str | None
    spec: MotorSpec
    assumed: bool = False

    @property
    def label(self) -> str:
        """``knee(1)``-style label part: the joint, or ``-`` when the id is not configured."""
        return self.joint or "-"

    @property
    def model(self) -> str:
        """Model name, with ``?`` when the spec is assumed."""
        return self.spec.model + ("?" if self.assumed else "")


class FrameKind(str, enum.Enum):
    """What a frame is, as this protocol sees it."""

    SPECIAL = "special"
    COMMAND = "command"
    REPLY = "reply"
    FOREIGN = "foreign"


@dataclasses.dataclass(frozen=True, slots=True)
class DecodedFrame:
    """One classified frame; exactly one of ``special``/``command``/``reply`` is set unless foreign.

    ``motor_id`` is the addressed motor for host frames and D0 for replies; ``note`` says why a
    frame is foreign, or qualifies a decoded one (a reply on the driver id, an unconfigured id).
    """

    kind: FrameKind
    arbitration_id: int
    data: bytes
    is_extended_id: bool = False
    motor_id: int | None = None
    motor: MotorInfo | None = None
    special: SpecialFrame | None = None
    command: MitCommand | None = None
    reply: Feedback | None = None
    note: str = ""

    @property
    def direction(self) -> str | None:
        """``to_motor`` (special, command), ``from_motor`` (reply), None for foreign frames."""
        if self.kind is FrameKind.REPLY:
            return "from_motor"
        if self.kind is FrameKind.FOREIGN:
            return None
        return "to_motor"


class FrameDecoder:
    """Classify frames: special (any id), reply (:meth:`AkMitProtocol.parse_feedback`), command
    (8 bytes to a known motor id), else foreign.

    ``motors`` are the ids with a known spec (the device file); ``fallback`` decodes any other id
    1..255 with that spec, marked as assumed. Firmware that answers on the driver id makes a reply
    (D0 = id) and a command whose p_des is near -12.4 rad look alike on that id; such a frame is
    read as a reply unless the previous frame on that id gets no reply (exit, zero, a reply).

    Example:
        >>> from exo_ros.canbus.specs import motor_spec
        >>> dec = FrameDecoder({1: MotorInfo("knee", motor_spec("AK70-10"))})
        >>> dec.decode(1, bytes.fromhex("fffffffffffffffc")).special.name
        'ENTER_MOTOR_MODE'
        >>> dec.decode(0, bytes.fromhex("0180008008001900")).reply.temperature_c
        25.0
        >>> dec.decode(0x123, bytes(2)).kind.value
        'foreign'
    """

    def __init__(self, motors: Mapping[int, MotorInfo], *, master_id: int = 0,
                 fallback: MotorSpec | None = None) -> None:
        table = {i: m for i, m in motors.items() if i != master_id}
        if fallback is not None:
            for i in range(_ID_MIN, _ID_MAX + 1):
                if i != master_id and i not in table:
                    table[i] = MotorInfo(None, fallback, assumed=True)
        self._motors = table
        self._master_id = master_id
        self._protocol = AkMitProtocol({i: m.spec for i, m in table.items()},
                                       master_id=master_id) if table else None
        self._awaiting: dict[int, bool] = {}

    def motor(self, motor_id: int) -> MotorInfo | None:
        """What is known about ``motor_id``, or None."""
        return self._motors.get(motor_id)

    def decode(self, arbitration_id: int, data: bytes | bytearray, *, is_extended_id: bool = False,
               is_remote: bool = False, is_error: bool = False, is_fd: bool = False
               ) -> DecodedFrame:
        """Classify one frame (see the class docstring for the rules)."""
        data = bytes(data)

        def foreign(note: str) -> DecodedFrame:
            return DecodedFrame(FrameKind.FOREIGN, arbitration_id, data, is_extended_id, note=note)

        if is_error:
            return foreign("error frame")
        if is_remote:
            return foreign("remote frame")
        if is_fd:
            return foreign("CAN FD frame")
        if is_extended_id:
            return self._decode_v3(arbitration_id, data, foreign)
        motor = self._motors.get(arbitration_id)
        if motor is not None and motor.spec.firmware == "v3":
            return foreign(f"standard-id frame to motor {arbitration_id}, which is configured "
                           "firmware v3 (V3 uses extended ids)")
        kind = parse_special(data)
        if kind is not None:
            self._awaiting[arbitration_id] = kind is SpecialFrame.ENTER_MOTOR_MODE
            note = "" if motor is not None else "id not in the device file"
            return DecodedFrame(FrameKind.SPECIAL, arbitration_id, data, False, arbitration_id,
                                motor, special=kind, note=note)
        fb = self._protocol.parse_feedback(arbitration_id, data) if self._protocol else None
        on_driver_id = fb is not None and arbitration_id != self._master_id
        if fb is not None and (not on_driver_id or self._awaiting.get(arbitration_id, True)):
            self._awaiting[fb.motor_id] = False
            return DecodedFrame(FrameKind.REPLY, arbitration_id, data, False, fb.motor_id,
                                self._motors[fb.motor_id], reply=fb,
                                note="on the driver id" if on_driver_id else "")
        if motor is not None and len(data) == 8:
            self._awaiting[arbitration_id] = True
            return DecodedFrame(FrameKind.COMMAND, arbitration_id, data, False, arbitration_id,
                                motor, command=decode_command(data, motor.spec))
        if arbitration_id == self._master_id and len(data) in (6, 8):
            return foreign(f"on the master id, but D0 = {data[0]} is not a configured motor")
        if motor is not None:
            return foreign(f"DLC {len(data)} to motor id {arbitration_id} (commands are 8 bytes)")
        return foreign("id not in the device file")


    def _decode_v3(self, arbitration_id: int, data: bytes,
                   foreign: Callable[[str], DecodedFrame]) -> DecodedFrame:
        """An extended-id frame: a V3 command, reply or set-origin, named after its motor."""
        mode, motor_id = arbitration_id >> 8, arbitration_id & 0xFF
        motor = self._motors.get(motor_id)
        if mode not in (ak_v3.COMMAND_MODE, ak_v3.REPLY_MODE, ak_v3.SET_ORIGIN_MODE) or (
                arbitration_id >> 16):
            return foreign("extended id outside the V3 MIT command/reply/set-origin modes")
        if motor is None:
            return foreign(f"V3 frame for motor id {motor_id}, not in the device file")
        if motor.spec.firmware != "v3":
            return foreign(f"V3 frame for motor {motor_id} ({motor.label}), which is configured "
                           f"legacy: set motors.{motor.label}.firmware: v3 if it runs V3")
        if len(data) != 8:
            return foreign(f"V3 frame with DLC {len(data)} (8 bytes expected)")
        if mode == ak_v3.REPLY_MODE:
            fb = self._protocol.parse_feedback(arbitration_id, data, is_extended_id=True) \
                if self._protocol else None
            if fb is None:
                return foreign("undecodable V3 reply")
            return DecodedFrame(FrameKind.REPLY, arbitration_id, data, True, motor_id, motor,
                                reply=fb)
        if mode == ak_v3.SET_ORIGIN_MODE:
            return DecodedFrame(FrameKind.SPECIAL, arbitration_id, data, True, motor_id, motor,
                                special=SpecialFrame.SET_ZERO, note="V3 set origin")
        return DecodedFrame(FrameKind.COMMAND, arbitration_id, data, True, motor_id, motor,
                            command=ak_v3.decode_command(data, motor.spec))


def format_frame(frame: DecodedFrame, t: float) -> str:
    """One human-readable line: time, id, direction, motor, and the decoded content."""
    arrow = {"to_motor": "->", "from_motor": "<-", None: "??"}[frame.direction]
    ident = (f"{frame.arbitration_id:08X}" if frame.is_extended_id
             else f"{frame.arbitration_id:03X}")
    who = "-"
    if frame.motor_id is not None:
        who = f"{frame.motor.label if frame.motor else '-'}({frame.motor_id})"
    head = f"{t:10.6f}  {ident:>8}  {arrow}  {who:<10}"
    note = f"  ({frame.note})" if frame.note else ""
    if frame.special is not None:
        return f"{head}  {frame.special.name}{note}"
    if frame.command is not None and frame.motor is not None:
        c = frame.command
        return (f"{head}  cmd   p={c.p_des:+.4f} rad ({math.degrees(c.p_des):+.2f}°)"
                f" v={c.v_des:+.3f} kp={c.kp:.2f} kd={c.kd:.3f} t_ff={c.t_ff:+.3f} N·m"
                f" [{frame.motor.model}]{note}")
    if frame.reply is not None and frame.motor is not None:
        r = frame.reply
        temp = "n/a" if r.temperature_c is None else f"{r.temperature_c:g} °C"
        return (f"{head}  reply p={r.position:+.4f} rad ({math.degrees(r.position):+.2f}°)"
                f" v={r.velocity:+.3f} rad/s τ={r.torque:+.3f} N·m T={temp}"
                f" err={error_name(r.error_code, frame.motor.spec.firmware)}"
                f" [{frame.motor.model}]{note}")
    return f"{head}  FOREIGN [{len(frame.data)}] {frame.data.hex(' ')}{note}"


def frame_to_json(frame: DecodedFrame, t: float, timestamp: float | None = None
                  ) -> dict[str, Any]:
    """A JSON-ready dict for one frame (SI units; ``t`` relative, ``timestamp`` as recorded)."""
    out: dict[str, Any] = {
        "t": t, "timestamp": timestamp, "arbitration_id": frame.arbitration_id,
        "extended": frame.is_extended_id, "dlc": len(frame.data), "data": frame.data.hex(),
        "kind": frame.kind.value, "direction": frame.direction, "motor_id": frame.motor_id,
    }
    if frame.motor is not None:
        out.update(joint=frame.motor.joint, model=frame.motor.spec.model,
                   firmware=frame.motor.spec.firmware, model_assumed=frame.motor.assumed)
    if frame.special is not None:
        out["special"] = frame.special.name
    if frame.command is not None:
        out.update(dataclasses.asdict(frame.command))
    if frame.reply is not None:
        r = frame.reply
        out.update(position=r.position, position_deg=math.degrees(r.position),
                   velocity=r.velocity, torque=r.torque, temperature_c=r.temperature_c,
                   error_code=r.error_code,
                   error=error_name(r.error_code, frame.motor.spec.firmware if frame.motor
                                    else "legacy"),
                   severity=r.severity.name)
    if frame.note:
        out["note"] = frame.note
    return out
