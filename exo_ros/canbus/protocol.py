"""Protocol abstraction: frames in, feedback out, chosen by a configuration string.

A node or the driver only sees :class:`MotorProtocol`; a new controller family (ODrive CANSimple,
CANopen CiA 402) is a new module plus one line in :data:`PROTOCOLS`, imported only when chosen so
its optional dependencies never break ``import exo_ros.canbus``. Frames are plain ids and bytes;
:func:`to_message` is the only place that builds a python-can message.
"""

from __future__ import annotations

import abc
import dataclasses
import importlib
from collections.abc import Iterable, Mapping
from typing import TYPE_CHECKING, Any, ClassVar

from exo_ros.canbus import ak_v3
from exo_ros.canbus.ak_mit import (
    ZERO_COMMAND,
    MitCommand,
    SpecialFrame,
    decode_reply,
    encode_command,
    error_severity,
    parse_special,
    special_frame_data,
)
from exo_ros.canbus.errors import Severity, UnknownMotorIdError, UnknownProtocolError
from exo_ros.canbus.specs import MotorSpec

if TYPE_CHECKING:
    import can

__all__ = [
    "PROTOCOLS",
    "VALID_PROTOCOLS",
    "AkMitProtocol",
    "CommandFrame",
    "Feedback",
    "Frame",
    "MotorProtocol",
    "ReplyOrigin",
    "get_protocol",
    "protocol_class",
    "to_message",
]

_STD_ID_MAX = 0x7FF
_EXT_ID_MAX = 0x1FFFFFFF


@dataclasses.dataclass(frozen=True, slots=True)
class Frame:
    """One CAN frame to send; ``expects_reply`` tells the driver whether to wait for feedback.

    ``motor_id`` names the motor the frame is for when the identifier is not simply the motor
    id (V3 firmware: ``(8 << 8) | id``); :attr:`addressee` is what the driver books it under.
    """

    arbitration_id: int
    data: bytes
    is_extended_id: bool = False
    expects_reply: bool = False
    motor_id: int | None = None

    @property
    def addressee(self) -> int:
        """The motor this frame is for."""
        return self.arbitration_id if self.motor_id is None else self.motor_id


@dataclasses.dataclass(frozen=True, slots=True)
class ReplyOrigin:
    """Which firmware profile's reply framing a frame has, and from which motor id."""

    firmware: str  # "legacy" or "v3"
    motor_id: int

    def __str__(self) -> str:
        kind = "V3" if self.firmware == "v3" else "legacy"
        return f"{kind} reply from id {self.motor_id}"


@dataclasses.dataclass(frozen=True, slots=True)
class CommandFrame:
    """A command frame plus the names of fields clamped to fit (for the driver's counters)."""

    frame: Frame
    clamped: tuple[str, ...] = ()


@dataclasses.dataclass(frozen=True, slots=True)
class Feedback:
    """Protocol-neutral motor state, motor units (rad, rad/s, N·m, °C).

    ``error_code`` is the protocol's raw code (None when the protocol/firmware does not report it)
    and ``severity`` its classification, so callers need no protocol knowledge to react.
    """

    motor_id: int
    position: float
    velocity: float
    torque: float
    temperature_c: float | None = None
    error_code: int | None = None
    severity: Severity = Severity.OK


class MotorProtocol(abc.ABC):
    """What the driver needs from a protocol; implementations are pure (no bus, no clock)."""

    name: ClassVar[str]

    @property
    @abc.abstractmethod
    def motor_ids(self) -> tuple[int, ...]:
        """Configured motor ids, sorted."""

    @abc.abstractmethod
    def enable_frames(self, motor_id: int) -> tuple[Frame, ...]:
        """Frames that put ``motor_id`` into torque/impedance control."""

    @abc.abstractmethod
    def disable_frames(self, motor_id: int) -> tuple[Frame, ...]:
        """Frames that take ``motor_id`` out of control (no torque)."""

    @abc.abstractmethod
    def zero_frames(self, motor_id: int) -> tuple[Frame, ...]:
        """Frames that make the current position the motor's zero."""

    @abc.abstractmethod
    def state_request_frames(self, motor_id: int) -> tuple[Frame, ...]:
        """Frames that make ``motor_id`` report its state without changing its output."""

    @abc.abstractmethod
    def command_frame(self, motor_id: int, cmd: MitCommand) -> CommandFrame:
        """Encode one impedance command (motor units) for ``motor_id``."""

    @abc.abstractmethod
    def parse_feedback(
        self, arbitration_id: int, data: bytes | bytearray, is_extended_id: bool = False
    ) -> Feedback | None:
        """Decode a received frame; None for foreign or malformed frames (the caller counts)."""

    @abc.abstractmethod
    def can_filters(self, motor_ids: Iterable[int] | None = None) -> list[dict[str, Any]]:
        """python-can ``can_filters`` that pass this protocol's feedback for ``motor_ids``."""


def _std_filter(can_id: int) -> dict[str, Any]:
    return {"can_id": can_id, "can_mask": _STD_ID_MAX, "extended": False}


def _ext_filter(can_id: int) -> dict[str, Any]:
    return {"can_id": can_id, "can_mask": _EXT_ID_MAX, "extended": True}


class AkMitProtocol(MotorProtocol):
    """AK-series MIT mode, per motor in its firmware's framing (``spec.firmware``).

    ``legacy`` (V1.x/V2.x): standard ids, ``FF…FC``/``FD``/``FE`` special frames, commands to
    the driver id; replies carry the motor id in D0, DLC 8 or 6. The reply's arbitration id
    depends on firmware: the mini-cheetah lineage answers on the host ("CAN master") id, 0 by
    default, others answer on their own driver id. Both are accepted by default
    (``accept_driver_id_replies``); a reply on a driver id must also carry that id in D0.

    ``v3`` (combined servo/MIT firmware, :mod:`exo_ros.canbus.ak_v3`): extended ids, commands on
    ``(8 << 8) | id``, replies on ``(0x29 << 8) | id``; a zero command enables and is the
    "disable" (zero torque), set zero is ``(5 << 8) | id`` with 8 zero bytes.

    :meth:`reply_origin` tells either framing apart whatever the configuration, so a motor that
    answers in the other profile can be named (the driver's no-reply error does).

    Example:
        >>> from exo_ros.canbus.specs import motor_spec
        >>> proto = AkMitProtocol({1: motor_spec("AK80-9"), 2: motor_spec("AK80-9", "v3")})
        >>> proto.enable_frames(1)[0].data.hex(" ")
        'ff ff ff ff ff ff ff fc'
        >>> hex(proto.enable_frames(2)[0].arbitration_id)
        '0x802'
        >>> [(hex(f["can_id"]), f["extended"]) for f in proto.can_filters()]
        [('0x0', False), ('0x1', False), ('0x2', False), ('0x2901', True), ('0x2902', True)]
    """

    name: ClassVar[str] = "ak_mit"

    def __init__(
        self,
        specs: Mapping[int, MotorSpec],
        *,
        master_id: int = 0,
        accept_driver_id_replies: bool = True,
    ) -> None:
        if not specs:
            raise ValueError("AkMitProtocol needs at least one motor id -> MotorSpec")
        for motor_id, spec in specs.items():
            if isinstance(motor_id, bool) or not isinstance(motor_id, int) or not (
                1 <= motor_id <= 0xFF
            ):
                raise ValueError(f"AK motor id must be an int in 1..255 (it is echoed in one "
                                 f"byte), got {motor_id!r}")
            if not isinstance(spec, MotorSpec):
                raise TypeError(f"spec for motor {motor_id} must be a MotorSpec, got {spec!r}")
        if not 0 <= master_id <= _STD_ID_MAX or master_id in specs:
            raise ValueError(f"master_id must be a standard id not used by a motor, got "
                             f"{master_id}")
        self._specs = dict(specs)
        self._ids = tuple(sorted(self._specs))
        self._master_id = master_id
        self._driver_replies = accept_driver_id_replies
        self._v3 = frozenset(i for i, s in self._specs.items() if s.firmware == "v3")
        self._enable = {i: self.probe_frames(i, self.firmware(i)) for i in self._ids}
        self._disable = {i: self.release_frames(i, self.firmware(i))[-1:] for i in self._ids}
        self._zero = {i: (Frame(ak_v3.set_origin_id(i), ak_v3.SET_ORIGIN_DATA, True, False, i)
                          if i in self._v3 else self._special(i, SpecialFrame.SET_ZERO, False),)
                      for i in self._ids}
        accepted = {master_id}
        if accept_driver_id_replies:
            accepted.update(self._ids)
        self._accepted_ids = frozenset(accepted)

    @staticmethod
    def _special(motor_id: int, kind: SpecialFrame, expects_reply: bool) -> Frame:
        return Frame(motor_id, special_frame_data(kind), False, expects_reply)

    @property
    def motor_ids(self) -> tuple[int, ...]:
        """Configured motor ids, sorted."""
        return self._ids

    @property
    def master_id(self) -> int:
        """Host id the firmware replies on (mini-cheetah lineage)."""
        return self._master_id

    def spec(self, motor_id: int) -> MotorSpec:
        """The spec configured for ``motor_id``."""
        try:
            return self._specs[motor_id]
        except KeyError:
            raise UnknownMotorIdError(
                f"motor id {motor_id!r} is not configured; configured ids: {list(self._ids)}"
            ) from None

    def firmware(self, motor_id: int) -> str:
        """The firmware profile configured for ``motor_id`` (``legacy`` or ``v3``)."""
        return self.spec(motor_id).firmware

    def _frames(self, table: Mapping[int, tuple[Frame, ...]], motor_id: int) -> tuple[Frame, ...]:
        try:
            return table[motor_id]
        except KeyError:
            self.spec(motor_id)  # raises the descriptive error
            raise

    def _command(self, motor_id: int, cmd: MitCommand, firmware: str) -> CommandFrame:
        spec = self.spec(motor_id)
        if firmware == "v3":
            enc = ak_v3.encode_command(cmd, spec)
            return CommandFrame(Frame(ak_v3.command_id(motor_id), enc.data, True, True, motor_id),
                                enc.clamped)
        enc = encode_command(cmd, spec)
        return CommandFrame(Frame(motor_id, enc.data, False, True), enc.clamped)

    def probe_frames(self, motor_id: int, firmware: str) -> tuple[Frame, ...]:
        """Frames that make ``motor_id`` answer if it speaks ``firmware``, with no torque.

        Legacy: enter motor mode (the held target is zero after power-up or exit). V3: a zero
        MIT command, which is also how V3 is enabled.
        """
        if firmware == "v3":
            return (self._command(motor_id, ZERO_COMMAND, "v3").frame,)
        return (self._special(motor_id, SpecialFrame.ENTER_MOTOR_MODE, True),)

    def release_frames(self, motor_id: int, firmware: str) -> tuple[Frame, ...]:
        """Frames that leave a motor speaking ``firmware`` without torque: zero, then (legacy)
        exit motor mode. The last one is the profile's "disable".
        """
        zero = self._command(motor_id, ZERO_COMMAND, firmware).frame
        zero = dataclasses.replace(zero, expects_reply=False)
        if firmware == "v3":
            return (zero,)
        return (zero, self._special(motor_id, SpecialFrame.EXIT_MOTOR_MODE, False))

    def enable_frames(self, motor_id: int) -> tuple[Frame, ...]:
        """Legacy: enter motor mode; V3: a zero command. The motor answers with its state."""
        return self._frames(self._enable, motor_id)

    def disable_frames(self, motor_id: int) -> tuple[Frame, ...]:
        """Legacy: exit motor mode (silent, no torque); V3: a zero-torque command."""
        return self._frames(self._disable, motor_id)

    def zero_frames(self, motor_id: int) -> tuple[Frame, ...]:
        """Set zero; the legacy firmware is silent for about 0.5-1.5 s afterwards."""
        return self._frames(self._zero, motor_id)

    def state_request_frames(self, motor_id: int) -> tuple[Frame, ...]:
        """Legacy: re-sending enter is the only state query; V3: a zero command (which also
        sets zero torque: V3 has no pure query).
        """
        return self._frames(self._enable, motor_id)

    def command_frame(self, motor_id: int, cmd: MitCommand) -> CommandFrame:
        """Encode ``cmd`` with this motor's ranges, in its firmware's framing."""
        return self._command(motor_id, cmd, self.firmware(motor_id))

    def parse_feedback(
        self, arbitration_id: int, data: bytes | bytearray, is_extended_id: bool = False
    ) -> Feedback | None:
        """Decode a reply in the framing of the motor it comes from; None for foreign ids, bad
        lengths, special frames, or a reply in the framing the motor is not configured for.
        """
        if is_extended_id:
            motor_id = ak_v3.motor_id_of(arbitration_id)
            if motor_id is None or motor_id not in self._v3 or len(data) != 8:
                return None
            v3 = ak_v3.decode_reply(motor_id, data, self._specs[motor_id])
            code = int(v3.error) if v3.error is not None else None
            return Feedback(motor_id, v3.position, v3.velocity, v3.torque, v3.temperature_c,
                            code, ak_v3.error_severity(code))
        if arbitration_id not in self._accepted_ids:
            return None
        n = len(data)
        if n != 8 and n != 6:
            return None
        motor_id = data[0]
        spec = self._specs.get(motor_id)
        if spec is None or motor_id in self._v3:
            return None
        if arbitration_id != self._master_id and arbitration_id != motor_id:
            return None  # on a driver id, D0 must name the same motor
        if n == 8 and data[:7] == b"\xff\xff\xff\xff\xff\xff\xff":
            return None  # an echoed special frame, not a reply
        reply = decode_reply(data, spec)
        code = None if reply.error is None else int(reply.error)
        return Feedback(motor_id, reply.position, reply.velocity, reply.torque,
                        reply.temperature_c, code, error_severity(code))

    def reply_origin(
        self, arbitration_id: int, data: bytes | bytearray, is_extended_id: bool = False
    ) -> ReplyOrigin | None:
        """Classify a frame as "legacy reply from id N" or "V3 reply from id N", whatever the
        motor is configured for; None when it has neither reply's shape.

        Legacy: a standard frame of 6 or 8 bytes on the master id, or on id N with N in D0, that
        is not a special frame. V3: an extended frame of 8 bytes on ``(0x29 << 8) | N``.
        """
        if is_extended_id:
            motor_id = ak_v3.motor_id_of(arbitration_id)
            if motor_id is None or motor_id == 0 or len(data) != 8:
                return None
            return ReplyOrigin("v3", motor_id)
        n = len(data)
        if (n != 8 and n != 6) or data[0] == 0:
            return None
        if arbitration_id != self._master_id and arbitration_id != data[0]:
            return None
        if n == 8 and parse_special(data) is not None:
            return None
        return ReplyOrigin("legacy", data[0])

    def can_filters(self, motor_ids: Iterable[int] | None = None) -> list[dict[str, Any]]:
        """Exact-match kernel filters for both reply forms of every motor: standard (the master
        id, plus driver ids when accepted) and extended ``(0x29 << 8) | id``.

        Both forms pass for every motor, whatever its configured firmware, so that a motor
        answering in the other profile reaches the host and can be named instead of looking
        silent.
        """
        ids = self._ids if motor_ids is None else tuple(motor_ids)
        for motor_id in ids:
            self.spec(motor_id)
        wanted = {self._master_id}
        if self._driver_replies:
            wanted.update(ids)
        return ([_std_filter(i) for i in sorted(wanted)]
                + [_ext_filter(ak_v3.reply_id(i)) for i in sorted(ids)])


PROTOCOLS: dict[str, tuple[str, str]] = {
    "ak_mit": ("exo_ros.canbus.protocol", "AkMitProtocol"),
    "cia402": ("exo_ros.canbus.cia402", "Cia402Protocol"),
}
"""Config string -> (module, class). Add a protocol here; it is imported only when chosen."""

VALID_PROTOCOLS: frozenset[str] = frozenset(PROTOCOLS)


def protocol_class(name: str) -> type[MotorProtocol]:
    """Import and return the protocol class registered as ``name``."""
    try:
        module_name, class_name = PROTOCOLS[name]
    except (KeyError, TypeError):
        raise UnknownProtocolError(
            f"unknown CAN protocol {name!r}; valid protocols: {', '.join(sorted(VALID_PROTOCOLS))}"
        ) from None
    try:
        cls = getattr(importlib.import_module(module_name), class_name)
    except (ImportError, AttributeError) as exc:
        raise UnknownProtocolError(f"CAN protocol {name!r} could not be loaded: {exc}") from exc
    if not (isinstance(cls, type) and issubclass(cls, MotorProtocol)):
        raise UnknownProtocolError(f"CAN protocol {name!r} maps to {cls!r}, not a MotorProtocol")
    return cls


def get_protocol(name: str, /, *args: Any, **kwargs: Any) -> MotorProtocol:
    """Instantiate the protocol registered as ``name`` with the given arguments.

    Example:
        >>> from exo_ros.canbus.specs import motor_spec
        >>> get_protocol("ak_mit", {1: motor_spec("AK80-9")}).name
        'ak_mit'
    """
    return protocol_class(name)(*args, **kwargs)


def to_message(frame: Frame) -> can.Message:
    """Build the python-can message for ``frame`` (python-can is imported only here)."""
    import can  # lazy: keeps the codec importable and fast without python-can

    return can.Message(arbitration_id=frame.arbitration_id, data=frame.data,
                       is_extended_id=frame.is_extended_id)
