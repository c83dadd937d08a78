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

from exo_ros.canbus.ak_mit import (
    MitCommand,
    SpecialFrame,
    decode_reply,
    encode_command,
    error_severity,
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
    "get_protocol",
    "protocol_class",
    "to_message",
]

_STD_ID_MAX = 0x7FF


@dataclasses.dataclass(frozen=True, slots=True)
class Frame:
    """One CAN frame to send; ``expects_reply`` tells the driver whether to wait for feedback."""

    arbitration_id: int
    data: bytes
    is_extended_id: bool = False
    expects_reply: bool = False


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


class AkMitProtocol(MotorProtocol):
    """AK-series MIT mode: commands to the driver id; replies carry the motor id in D0.

    The reply's arbitration id depends on firmware: the mini-cheetah lineage answers on the host
    ("CAN master") id, 0 by default, others answer on their own driver id. Both are accepted by
    default (``accept_driver_id_replies``); a reply on a driver id must also carry that id in D0.

    Example:
        >>> from exo_ros.canbus.specs import motor_spec
        >>> proto = AkMitProtocol({1: motor_spec("AK80-9")})
        >>> proto.enable_frames(1)[0].data.hex(" ")
        'ff ff ff ff ff ff ff fc'
        >>> [(f["can_id"], f["can_mask"]) for f in proto.can_filters()]
        [(0, 2047), (1, 2047)]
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
        self._enable = {i: (self._special(i, SpecialFrame.ENTER_MOTOR_MODE, True),)
                        for i in self._ids}
        self._disable = {i: (self._special(i, SpecialFrame.EXIT_MOTOR_MODE, False),)
                         for i in self._ids}
        self._zero = {i: (self._special(i, SpecialFrame.SET_ZERO, False),) for i in self._ids}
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

    def _frames(self, table: dict[int, tuple[Frame, ...]], motor_id: int) -> tuple[Frame, ...]:
        try:
            return table[motor_id]
        except KeyError:
            self.spec(motor_id)  # raises the descriptive error
            raise

    def enable_frames(self, motor_id: int) -> tuple[Frame, ...]:
        """Enter motor mode; the motor answers with its state."""
        return self._frames(self._enable, motor_id)

    def disable_frames(self, motor_id: int) -> tuple[Frame, ...]:
        """Exit motor mode; the motor goes silent and outputs no torque."""
        return self._frames(self._disable, motor_id)

    def zero_frames(self, motor_id: int) -> tuple[Frame, ...]:
        """Set zero; the firmware is silent for about 0.5-1.5 s afterwards."""
        return self._frames(self._zero, motor_id)

    def state_request_frames(self, motor_id: int) -> tuple[Frame, ...]:
        """Re-sending enter is the only state query MIT mode has."""
        return self._frames(self._enable, motor_id)

    def command_frame(self, motor_id: int, cmd: MitCommand) -> CommandFrame:
        """Encode ``cmd`` with this motor's ranges."""
        enc = encode_command(cmd, self.spec(motor_id))
        return CommandFrame(Frame(motor_id, enc.data, False, True), enc.clamped)

    def parse_feedback(
        self, arbitration_id: int, data: bytes | bytearray, is_extended_id: bool = False
    ) -> Feedback | None:
        """Decode a reply addressed by D0; None for foreign ids, bad lengths or special frames."""
        if is_extended_id or arbitration_id not in self._accepted_ids:
            return None
        n = len(data)
        if n != 8 and n != 6:
            return None
        motor_id = data[0]
        spec = self._specs.get(motor_id)
        if spec is None:
            return None
        if arbitration_id != self._master_id and arbitration_id != motor_id:
            return None  # on a driver id, D0 must name the same motor
        if n == 8 and data[:7] == b"\xff\xff\xff\xff\xff\xff\xff":
            return None  # an echoed special frame, not a reply
        reply = decode_reply(data, spec)
        code = None if reply.error is None else int(reply.error)
        return Feedback(motor_id, reply.position, reply.velocity, reply.torque,
                        reply.temperature_c, code, error_severity(code))

    def can_filters(self, motor_ids: Iterable[int] | None = None) -> list[dict[str, Any]]:
        """Exact-match standard-id filters: the master id, plus driver ids when accepted."""
        ids = self._ids if motor_ids is None else tuple(motor_ids)
        for motor_id in ids:
            self.spec(motor_id)
        wanted = {self._master_id}
        if self._driver_replies:
            wanted.update(ids)
        return [_std_filter(i) for i in sorted(wanted)]


PROTOCOLS: dict[str, tuple[str, str]] = {
    "ak_mit": ("exo_ros.canbus.protocol", "AkMitProtocol"),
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
