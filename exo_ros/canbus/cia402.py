"""CiA 402 drives over CANopen: the power state machine, the cyclic PDOs and the scaling.

A second :class:`~exo_ros.canbus.protocol.MotorProtocol` behind the same `MotorDriver`, so every
limit, ramp, watchdog and stop of the AK path applies unchanged. What differs from AK MIT mode:

* the drive's state is read from its statusword (0x6041), never assumed; the controlword
  (0x6040) sent with every command is the next step of the standard sequence toward the wanted
  state (shutdown 0x06 -> switch on 0x07 -> enable operation 0x0F; "disable" is shutdown, which
  takes the power stage off). A fault reset (bit 7) goes out only after
  :meth:`Cia402Protocol.request_fault_reset` (the node's ``~/reset``), once per request;
* the drive runs a torque loop, not an impedance: the host evaluates the MIT law
  ``t_ff + kp (p_des - p) + kd (v_des - v)`` on the latest reading, which is the state the
  driver's limits bounded it on, then clamps it to the drive's max torque (0x6072);
* torques are per mille of the rated torque (0x6076), positions and velocities drive units
  (``counts_per_rad``, ``velocity_units_per_rad_s``);
* the cyclic exchange is RPDO1 (controlword + target torque 0x6071) per drive, then one SYNC;
  each drive answers with TPDO1 (statusword + position 0x6064) and TPDO2 (velocity 0x606C +
  torque 0x6077); the pair is one reply;
* an EMCY, a lost or restarted heartbeat, a statusword in FAULT or one that left OPERATION
  ENABLED are reported by :meth:`Cia402Protocol.drive_faults` / a FATAL feedback, which the
  driver latches like an AK error code.

Configuration over SDO (mode, limits, PDO mapping, heartbeats) is bus I/O and lives in
:mod:`exo_ros.canbus.cia402_link`, on the ``canopen`` package. This module is pure: frames in,
frames out, the time passed in.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import struct
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, ClassVar

from exo_ros.canbus.ak_mit import MitCommand
from exo_ros.canbus.errors import Severity, UnknownMotorIdError
from exo_ros.canbus.protocol import CommandFrame, Feedback, Frame, MotorProtocol
from exo_ros.canbus.specs import MotorSpec

__all__ = [
    "CIA402_MODEL",
    "DEFAULT_EDS",
    "Cia402Protocol",
    "Cia402Spec",
    "Cia402Timing",
    "Command",
    "Mode",
    "State",
    "cia402_spec",
    "next_controlword",
    "state_of",
]

#: The `model` name of a generic CiA 402 drive in a device file.
CIA402_MODEL = "cia402"
#: The shipped generic object dictionary (what the emulator serves and the host configures),
#: under config/ (`exo_ros.device.config_path` finds it installed); DEFAULT_EDS in a checkout.
DEFAULT_EDS_NAME = "eds/generic_cia402.eds"
DEFAULT_EDS = str(Path(__file__).resolve().parent.parent.parent / "config" / DEFAULT_EDS_NAME)

NMT_ID = 0x000
SYNC_ID = 0x080
EMCY_BASE = 0x080
TPDO1_BASE, TPDO2_BASE = 0x180, 0x280
RPDO1_BASE = 0x200
SDO_TX_BASE, SDO_RX_BASE = 0x580, 0x600
HEARTBEAT_BASE = 0x700

_RPDO1 = struct.Struct("<Hh")  # controlword, target torque (per mille)
_TPDO1 = struct.Struct("<Hi")  # statusword, position actual (drive units)
_TPDO2 = struct.Struct("<ih")  # velocity actual (drive units), torque actual (per mille)
_INT16 = 0x7FFF

#: The PDO mapping the host writes and the emulator serves: (index, subindex, bits) per object.
RPDO1_MAP = ((0x6040, 0, 16), (0x6071, 0, 16))
TPDO1_MAP = ((0x6041, 0, 16), (0x6064, 0, 32))
TPDO2_MAP = ((0x606C, 0, 32), (0x6077, 0, 16))


class State(enum.Enum):
    """The power state machine's states (CiA 402), as the statusword reports them."""

    NOT_READY_TO_SWITCH_ON = "not ready to switch on"
    SWITCH_ON_DISABLED = "switch on disabled"
    READY_TO_SWITCH_ON = "ready to switch on"
    SWITCHED_ON = "switched on"
    OPERATION_ENABLED = "operation enabled"
    QUICK_STOP_ACTIVE = "quick stop active"
    FAULT_REACTION_ACTIVE = "fault reaction active"
    FAULT = "fault"
    UNKNOWN = "unknown"


#: (mask, value) of the statusword per state (bits 0-3, 5, 6).
_STATUS_TABLE = (
    (0x4F, 0x00, State.NOT_READY_TO_SWITCH_ON),
    (0x4F, 0x40, State.SWITCH_ON_DISABLED),
    (0x6F, 0x21, State.READY_TO_SWITCH_ON),
    (0x6F, 0x23, State.SWITCHED_ON),
    (0x6F, 0x27, State.OPERATION_ENABLED),
    (0x6F, 0x07, State.QUICK_STOP_ACTIVE),
    (0x4F, 0x0F, State.FAULT_REACTION_ACTIVE),
    (0x4F, 0x08, State.FAULT),
)


def state_of(statusword: int) -> State:
    """The state a statusword reports (UNKNOWN for a combination the standard does not use).

    Example:
        >>> state_of(0x0637), state_of(0x0218)
        (<State.OPERATION_ENABLED: 'operation enabled'>, <State.FAULT: 'fault'>)
    """
    for mask, value, state in _STATUS_TABLE:
        if statusword & mask == value:
            return state
    return State.UNKNOWN


class Command(enum.IntEnum):
    """Controlword commands (bits 7, 3..0); bits 4-6 and 8 (halt) stay 0 in torque modes."""

    DISABLE_VOLTAGE = 0x0000
    QUICK_STOP = 0x0002
    SHUTDOWN = 0x0006
    SWITCH_ON = 0x0007  # also "disable operation" from OPERATION ENABLED
    ENABLE_OPERATION = 0x000F
    FAULT_RESET = 0x0080  # on the rising edge of bit 7


class Mode(enum.IntEnum):
    """Modes of operation (0x6060) this driver uses."""

    PROFILE_TORQUE = 4
    CYCLIC_SYNCHRONOUS_TORQUE = 10


def next_controlword(state: State, *, enable: bool, fault_reset: bool = False) -> Command:
    """The controlword that moves a drive in ``state`` one step toward OPERATION ENABLED
    (``enable``) or toward no torque (otherwise).

    Toward enabled: shutdown from SWITCH ON DISABLED, switch on from READY TO SWITCH ON, enable
    operation from SWITCHED ON (and held there). A drive in FAULT gets fault reset only when
    ``fault_reset`` (an operator's request), else disable voltage (bit 7 low, so that a later
    request is a rising edge). Quick stop active, not ready, fault reaction and unknown states
    get disable voltage: they are left through SWITCH ON DISABLED, never re-enabled directly.
    Toward disabled: shutdown from the three powered states (the power stage goes off),
    disable voltage otherwise.
    """
    if state is State.FAULT:
        return Command.FAULT_RESET if fault_reset else Command.DISABLE_VOLTAGE
    if not enable:
        if state in (State.READY_TO_SWITCH_ON, State.SWITCHED_ON, State.OPERATION_ENABLED):
            return Command.SHUTDOWN
        return Command.DISABLE_VOLTAGE
    return {State.SWITCH_ON_DISABLED: Command.SHUTDOWN,
            State.READY_TO_SWITCH_ON: Command.SWITCH_ON,
            State.SWITCHED_ON: Command.ENABLE_OPERATION,
            State.OPERATION_ENABLED: Command.ENABLE_OPERATION}.get(state, Command.DISABLE_VOLTAGE)


@dataclasses.dataclass(frozen=True, slots=True, kw_only=True)
class Cia402Spec(MotorSpec):
    """A CiA 402 drive as the driver sees a motor: the MIT-shaped ranges the driver's limits
    work in (``t_max`` is the drive's peak torque at its output, N·m) plus the drive's scaling.

    ``rated_torque_nm`` is 0x6076 (the per-mille base of 0x6071/0x6072/0x6077);
    ``counts_per_rad`` scales 0x6064 and ``velocity_units_per_rad_s`` 0x606C (drive units per
    rad and per rad/s at the drive's output); ``mode`` is 0x6060 (10 CST, 4 profile torque).
    """

    rated_torque_nm: float = 1.0
    counts_per_rad: float = 4096.0 / (2.0 * math.pi)
    velocity_units_per_rad_s: float = 4096.0 / (2.0 * math.pi)
    mode: int = Mode.CYCLIC_SYNCHRONOUS_TORQUE
    eds: str = DEFAULT_EDS

    def __post_init__(self) -> None:
        """Refuse scalings that would divide by zero or invert silently."""
        MotorSpec.__post_init__(self)
        for name in ("rated_torque_nm", "counts_per_rad", "velocity_units_per_rad_s"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not (
                    math.isfinite(value) and value > 0):
                raise ValueError(f"Cia402Spec.{name} must be a finite number > 0, got {value!r}")
        if self.mode not in tuple(Mode):
            raise ValueError(f"Cia402Spec.mode must be 10 (cyclic synchronous torque) or 4 "
                             f"(profile torque), got {self.mode!r}")
        if self.t_max > self.rated_torque_nm * _INT16 / 1000.0:
            raise ValueError(f"Cia402Spec.t_max {self.t_max} N·m is beyond the per-mille range of "
                             f"rated_torque_nm {self.rated_torque_nm}")

    def permille(self, torque_nm: float) -> int:
        """Drive-output torque (N·m) -> per mille of the rated torque, int16 (rounded)."""
        raw = round(torque_nm / self.rated_torque_nm * 1000.0)
        return max(-_INT16, min(_INT16, raw))

    def torque_nm(self, permille: int) -> float:
        """Per mille of the rated torque -> N·m."""
        return permille * self.rated_torque_nm / 1000.0


def cia402_spec(*, rated_torque_nm: float, peak_torque_nm: float,
                counts_per_rad: float = 4096.0 / (2.0 * math.pi),
                velocity_units_per_rad_s: float | None = None,
                mode: int = Mode.CYCLIC_SYNCHRONOUS_TORQUE, eds: str = DEFAULT_EDS,
                max_speed_rad_s: float = 50.0) -> Cia402Spec:
    """A drive spec: the MIT-shaped ranges the driver's limits use come from the drive's peak
    torque; position ±4π rad (the driver's prediction of the spring works in that field).

    Example:
        >>> s = cia402_spec(rated_torque_nm=10.0, peak_torque_nm=30.0)
        >>> s.permille(2.5), s.torque_nm(250)
        (250, 2.5)
    """
    # kp/kd: the host evaluates the law, no frame field bounds them (the torque limit does).
    return Cia402Spec(model=CIA402_MODEL, p_min=-4 * math.pi, p_max=4 * math.pi, kp_max=2000.0,
                      kd_max=50.0,
                      v_min=-max_speed_rad_s, v_max=max_speed_rad_s, t_min=-peak_torque_nm,
                      t_max=peak_torque_nm, gear_ratio=1.0, rated_torque_nm=rated_torque_nm,
                      counts_per_rad=counts_per_rad,
                      velocity_units_per_rad_s=(counts_per_rad if velocity_units_per_rad_s is None
                                                else velocity_units_per_rad_s),
                      mode=mode, eds=eds)


@dataclasses.dataclass(frozen=True, slots=True)
class Cia402Timing:
    """Heartbeats (ms): the drives' producer time (0x1017), how long the host waits for one
    before the drive counts as lost, the host's own heartbeat, and the drives' consumer time
    of it (0x1016: the drive's host-silence timeout, the counterpart of the AK CAN timeout).
    """

    drive_heartbeat_ms: int = 50
    drive_heartbeat_timeout_ms: int = 150
    host_heartbeat_ms: int = 50
    host_timeout_ms: int = 150
    host_node_id: int = 0x7F

    def __post_init__(self) -> None:
        """A disabled or inverted watchdog is refused."""
        for name in ("drive_heartbeat_ms", "drive_heartbeat_timeout_ms", "host_heartbeat_ms",
                     "host_timeout_ms"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 10_000:
                raise ValueError(f"Cia402Timing.{name} must be an int in 1..10000 ms, got "
                                 f"{value!r} (0 would disable the watchdog)")
        if not self.drive_heartbeat_timeout_ms > self.drive_heartbeat_ms:
            raise ValueError("drive_heartbeat_timeout_ms must exceed drive_heartbeat_ms")
        if not self.host_timeout_ms > self.host_heartbeat_ms:
            raise ValueError("host_timeout_ms must exceed host_heartbeat_ms")
        if not 1 <= self.host_node_id <= 127:
            raise ValueError(f"host_node_id must be in 1..127, got {self.host_node_id}")


@dataclasses.dataclass(slots=True)
class _Drive:
    """What the host knows of one drive: the latest statusword and reading, the wanted state."""

    spec: Cia402Spec
    statusword: int | None = None
    position: float = math.nan  # drive output, rad
    velocity: float = math.nan
    torque: float = math.nan
    have_tpdo1: bool = False
    have_tpdo2: bool = False
    enable: bool = False
    reached: bool = False  # OPERATION ENABLED seen since the last enable request
    reset_requested: bool = False
    max_torque_nm: float = math.inf  # 0x6072 as configured
    heartbeat_at: float | None = None
    nmt_state: int | None = None
    configured: bool = False
    faults: list[tuple[str, str]] = dataclasses.field(default_factory=list)
    last_emcy: int | None = None

    @property
    def state(self) -> State:
        return State.UNKNOWN if self.statusword is None else state_of(self.statusword)


#: Heartbeat byte -> NMT state name.
NMT_STATES = {0x00: "boot-up", 0x04: "stopped", 0x05: "operational", 0x7F: "pre-operational"}


class Cia402Protocol(MotorProtocol):
    """CiA 402 drives in cyclic synchronous (or profile) torque mode, one node id per motor.

    Stateful where CANopen is: it remembers each drive's statusword, latest reading and
    heartbeat, so that the controlword it sends follows the drive's reported state and the
    torque it sends is the MIT law evaluated on the reading the driver's limits used.

    Example:
        >>> proto = Cia402Protocol({1: cia402_spec(rated_torque_nm=10.0, peak_torque_nm=30.0)})
        >>> f = proto.enable_frames(1)[0]  # state unknown: disable voltage until it reports
        >>> hex(f.arbitration_id), f.data.hex(" ")
        ('0x201', '00 00 00 00')
        >>> _ = proto.parse_feedback(0x181, bytes.fromhex("4002 00000000"))
        >>> proto.enable_frames(1)[0].data.hex(" ")  # switch on disabled -> shutdown
        '06 00 00 00'
    """

    name: ClassVar[str] = "cia402"
    #: Every fault takes the drives' power stage off (the driver's exit_mode on every latch).
    disable_on_fault: ClassVar[bool] = True

    def __init__(self, specs: Mapping[int, MotorSpec], *, timing: Cia402Timing | None = None
                 ) -> None:
        if not specs:
            raise ValueError("Cia402Protocol needs at least one node id -> Cia402Spec")
        self.timing = timing or Cia402Timing()
        drives: dict[int, _Drive] = {}
        for node_id, spec in specs.items():
            if isinstance(node_id, bool) or not isinstance(node_id, int) or not (
                    1 <= node_id <= 127):
                raise ValueError(f"CANopen node id must be an int in 1..127, got {node_id!r}")
            if node_id == self.timing.host_node_id:
                raise ValueError(f"node id {node_id} is the host's heartbeat id")
            if not isinstance(spec, Cia402Spec):
                raise TypeError(f"spec for node {node_id} must be a Cia402Spec (model "
                                f"{CIA402_MODEL!r}), got {spec!r}")
            drives[node_id] = _Drive(spec)
        self._drives = drives
        self._ids = tuple(sorted(drives))
        self._by_cob = {}
        for i in self._ids:
            self._by_cob.update({TPDO1_BASE + i: (i, 1), TPDO2_BASE + i: (i, 2),
                                 EMCY_BASE + i: (i, 0), HEARTBEAT_BASE + i: (i, 7)})
        self._host_heartbeat_at = -math.inf

    # ----- bookkeeping ------------------------------------------------------------------

    @property
    def motor_ids(self) -> tuple[int, ...]:
        """Configured node ids, sorted."""
        return self._ids

    def _drive(self, node_id: int) -> _Drive:
        try:
            return self._drives[node_id]
        except KeyError:
            raise UnknownMotorIdError(f"node id {node_id!r} is not configured; configured ids: "
                                      f"{list(self._ids)}") from None

    def spec(self, node_id: int) -> Cia402Spec:
        """The drive spec of ``node_id``."""
        return self._drive(node_id).spec

    def state(self, node_id: int) -> State:
        """The state the drive's latest statusword reports (UNKNOWN before one)."""
        return self._drive(node_id).state

    def statusword(self, node_id: int) -> int | None:
        """The latest statusword of ``node_id`` (None before one)."""
        return self._drive(node_id).statusword

    def set_max_torque(self, node_id: int, torque_nm: float) -> None:
        """The drive's max torque as configured (0x6072); the host never sends more."""
        self._drive(node_id).max_torque_nm = float(torque_nm)

    def mark_configured(self, node_id: int, now: float) -> None:
        """The drive was configured and started (NMT operational): a boot-up from now on is a
        reset that lost the configuration; its heartbeat is watched from ``now``.
        """
        d = self._drive(node_id)
        d.configured = True
        d.heartbeat_at = now
        d.nmt_state = 0x05
        d.faults.clear()

    def request_fault_reset(self) -> None:
        """An operator's reset: each drive in FAULT now gets one fault-reset edge on its next
        frame (a drive that faults later does not: `cancel_fault_reset` after the attempt).
        """
        for d in self._drives.values():
            d.reset_requested = d.state is State.FAULT

    def reset_pending(self, node_id: int) -> bool:
        """A fault reset was requested for ``node_id`` and has not gone out yet."""
        return self._drive(node_id).reset_requested

    def cancel_fault_reset(self) -> None:
        """Drop every fault-reset request not sent (the reset attempt is over)."""
        for d in self._drives.values():
            d.reset_requested = False

    def clear_faults(self) -> None:
        """Forget the recorded EMCY/heartbeat faults (an explicit recovery is under way)."""
        for d in self._drives.values():
            d.faults.clear()

    def all_operation_enabled(self) -> bool:
        """Every drive reports OPERATION ENABLED."""
        return all(d.state is State.OPERATION_ENABLED for d in self._drives.values())

    # ----- frames out ---------------------------------------------------------------------

    def _rpdo(self, node_id: int, torque_nm: float) -> Frame:
        d = self._drive(node_id)
        cw = next_controlword(d.state, enable=d.enable, fault_reset=d.reset_requested)
        if cw is Command.FAULT_RESET:
            d.reset_requested = False  # one edge per request
        if not (d.enable and d.state is State.OPERATION_ENABLED and math.isfinite(torque_nm)):
            torque_nm = 0.0
        limit = min(d.spec.t_max, d.max_torque_nm)
        torque_nm = max(-limit, min(limit, torque_nm))
        return Frame(RPDO1_BASE + node_id, _RPDO1.pack(int(cw), d.spec.permille(torque_nm)),
                     expects_reply=True, motor_id=node_id)

    def enable_frames(self, motor_id: int) -> tuple[Frame, ...]:
        """Want OPERATION ENABLED: the next controlword of the sequence, zero torque."""
        d = self._drive(motor_id)
        if not d.enable:
            d.enable, d.reached = True, False
        return (self._rpdo(motor_id, 0.0),)

    def disable_frames(self, motor_id: int) -> tuple[Frame, ...]:
        """Want no torque: shutdown (power stage off), zero torque."""
        d = self._drive(motor_id)
        d.enable, d.reached = False, False
        return (self._rpdo(motor_id, 0.0),)

    def zero_frames(self, motor_id: int) -> tuple[Frame, ...]:
        """No frame: a CiA 402 drive's zero is the device file's zero_offset (or homing)."""
        self._drive(motor_id)
        return ()

    def state_request_frames(self, motor_id: int) -> tuple[Frame, ...]:
        """The current controlword again with zero torque: the drive answers at the SYNC."""
        return (self._rpdo(motor_id, 0.0),)

    def command_frame(self, motor_id: int, cmd: MitCommand) -> CommandFrame:
        """The MIT law on the latest reading, as a target torque (N·m at the drive output)."""
        d = self._drive(motor_id)
        torque = cmd.t_ff
        if math.isfinite(d.position) and math.isfinite(d.velocity):
            torque += cmd.kp * (cmd.p_des - d.position) + cmd.kd * (cmd.v_des - d.velocity)
        limit = min(d.spec.t_max, d.max_torque_nm)
        clamped = ("t_ff",) if abs(torque) > limit else ()
        return CommandFrame(self._rpdo(motor_id, torque), clamped)

    def release_frames(self) -> tuple[Frame, ...]:
        """At a clean close, after the shutdown: NMT enter pre-operational to every drive, so
        that the PDOs stop and the end of the host's heartbeat is no fault (a killed host's
        silence in operational still is: 0x1016, 0x6007).
        """
        for d in self._drives.values():
            d.configured = False
        return tuple(Frame(NMT_ID, bytes((0x80, i))) for i in self._ids)

    def cycle_frames(self, now: float) -> tuple[Frame, ...]:
        """After each round of RPDOs: SYNC (the drives apply them and answer), plus the host's
        heartbeat when it is due.
        """
        frames = [Frame(SYNC_ID, b"")]
        if now - self._host_heartbeat_at >= self.timing.host_heartbeat_ms / 1000.0:
            self._host_heartbeat_at = now
            frames.append(Frame(HEARTBEAT_BASE + self.timing.host_node_id, b"\x05"))
        return tuple(frames)

    # ----- frames in ----------------------------------------------------------------------

    def parse_feedback(self, arbitration_id: int, data: bytes | bytearray,
                       is_extended_id: bool = False) -> Feedback | None:
        """TPDO1 + TPDO2 of one SYNC -> one Feedback (on the second of the pair); None for
        every other frame (EMCY and heartbeats go to :meth:`observe`).

        The feedback is FATAL when the statusword reports FAULT (or its reaction) or, once the
        drive reached OPERATION ENABLED, any other state while enabled.
        """
        hit = None if is_extended_id else self._by_cob.get(arbitration_id)
        if hit is None:
            return None
        node_id, kind = hit
        d = self._drives[node_id]
        if kind == 1 and len(data) == _TPDO1.size:
            d.statusword, counts = _TPDO1.unpack(data)
            d.position = counts / d.spec.counts_per_rad
            d.have_tpdo1 = True
        elif kind == 2 and len(data) == _TPDO2.size:
            speed, permille = _TPDO2.unpack(data)
            d.velocity = speed / d.spec.velocity_units_per_rad_s
            d.torque = d.spec.torque_nm(permille)
            d.have_tpdo2 = True
        else:
            return None
        if not (d.have_tpdo1 and d.have_tpdo2):
            return None
        d.have_tpdo1 = d.have_tpdo2 = False
        state = d.state
        if state is State.OPERATION_ENABLED and d.enable:
            d.reached = True
        severity = Severity.OK
        if state in (State.FAULT, State.FAULT_REACTION_ACTIVE) or (
                d.enable and d.reached and state is not State.OPERATION_ENABLED):
            severity = Severity.FATAL
        return Feedback(node_id, d.position, d.velocity, d.torque, None, d.statusword, severity)

    def observe(self, arbitration_id: int, data: bytes | bytearray, now: float) -> bool:
        """Record an EMCY or a heartbeat of a configured drive (True: it was one)."""
        hit = self._by_cob.get(arbitration_id)
        if hit is None or hit[1] not in (0, 7):
            return False
        node_id, kind = hit
        d = self._drives[node_id]
        if kind == 0:
            self._on_emcy(d, bytes(data))
        elif len(data) == 1:
            self._on_heartbeat(d, data[0], now)
        return True

    def _on_emcy(self, d: _Drive, data: bytes) -> None:
        if len(data) < 3:
            return
        code = int.from_bytes(data[:2], "little")
        d.last_emcy = code
        if code != 0:  # 0x0000: "error reset / no error"
            d.faults.append(("emcy", f"EMCY 0x{code:04X} ({emcy_description(code)}), error "
                                     f"register 0x{data[2]:02X}"))

    def _on_heartbeat(self, d: _Drive, state: int, now: float) -> None:
        state &= 0x7F
        d.heartbeat_at = now
        if d.configured and state == 0x00:
            d.faults.append(("lost", "boot-up: the drive restarted and lost its "
                                     "configuration (configure again)"))
        elif d.configured and state != 0x05 and d.nmt_state == 0x05:
            d.faults.append(("lost", f"NMT state {NMT_STATES.get(state, hex(state))}: left "
                                     "operational"))
        d.nmt_state = state

    def drive_faults(self, now: float) -> list[tuple[int, str, str]]:
        """(node id, kind, what) of every configured drive with an EMCY (kind "emcy"), a
        restart, an NMT state change or a heartbeat older than ``drive_heartbeat_timeout_ms``
        (kind "lost").
        """
        out: list[tuple[int, str, str]] = []
        timeout = self.timing.drive_heartbeat_timeout_ms / 1000.0
        for node_id, d in self._drives.items():
            for kind, what in d.faults:
                out.append((node_id, kind, what))
            if d.configured and d.heartbeat_at is not None and now - d.heartbeat_at > timeout:
                age_ms = (now - d.heartbeat_at) * 1e3
                out.append((node_id, "lost", f"heartbeat lost ({age_ms:.0f} ms, timeout "
                                             f"{self.timing.drive_heartbeat_timeout_ms} ms)"))
        return out

    def fault_description(self, node_id: int, code: int | None) -> str:
        """What a FATAL feedback means: the state its statusword reports."""
        d = self._drive(node_id)
        state = State.UNKNOWN if code is None else state_of(code)
        if state in (State.FAULT, State.FAULT_REACTION_ACTIVE):
            emcy = "" if d.last_emcy is None else (
                f", last EMCY 0x{d.last_emcy:04X} ({emcy_description(d.last_emcy)})")
            return f"statusword 0x{code or 0:04X}: {state.value}{emcy}"
        return f"statusword 0x{code or 0:04X}: left operation enabled ({state.value})"

    def can_filters(self, motor_ids: Iterable[int] | None = None) -> list[dict[str, Any]]:
        """TPDO1/2, EMCY, heartbeat and SDO replies of every drive (standard ids)."""
        ids = self._ids if motor_ids is None else tuple(motor_ids)
        out = []
        for i in ids:
            self._drive(i)
            for base in (EMCY_BASE, TPDO1_BASE, TPDO2_BASE, SDO_TX_BASE, HEARTBEAT_BASE):
                out.append({"can_id": base + i, "can_mask": 0x7FF, "extended": False})
        return out


#: EMCY error codes (CiA 301 / 402), by the most specific prefix.
_EMCY_CODES = {
    0x0000: "error reset or no error", 0x1000: "generic error", 0x2000: "current",
    0x2310: "continuous over-current", 0x3000: "voltage", 0x3210: "DC link over-voltage",
    0x3220: "DC link under-voltage", 0x4000: "temperature", 0x4210: "excess temperature device",
    0x4310: "excess temperature drive", 0x5000: "device hardware", 0x7300: "sensor",
    0x7305: "incremental sensor 1 fault", 0x8100: "communication", 0x8110: "CAN overrun",
    0x8120: "CAN error passive", 0x8130: "life guard error or heartbeat error",
    0x8140: "recovered from bus off", 0x8611: "following error", 0xFF00: "device specific",
}


def emcy_description(code: int) -> str:
    """The name of an EMCY error code, from its most specific known prefix."""
    for mask in (0xFFFF, 0xFFF0, 0xFF00, 0xF000):
        name = _EMCY_CODES.get(code & mask)
        if name is not None:
            return name
    return "unknown"


_NMT_COMMANDS = {0x01: "start (operational)", 0x02: "stop", 0x80: "enter pre-operational",
                 0x81: "reset node", 0x82: "reset communication"}
_CONTROLWORD_NAMES = {Command.DISABLE_VOLTAGE: "disable voltage", Command.QUICK_STOP: "quick stop",
                      Command.SHUTDOWN: "shutdown", Command.SWITCH_ON: "switch on",
                      Command.ENABLE_OPERATION: "enable operation",
                      Command.FAULT_RESET: "fault reset"}
_SDO_CLIENT = {0x2F: "download 1 B", 0x2B: "download 2 B", 0x27: "download 3 B",
               0x23: "download 4 B", 0x22: "download", 0x40: "upload request", 0x80: "abort"}
_SDO_SERVER = {0x60: "download confirmed", 0x4F: "upload 1 B", 0x4B: "upload 2 B",
               0x47: "upload 3 B", 0x43: "upload 4 B", 0x42: "upload", 0x80: "abort"}


def controlword_name(cw: int) -> str:
    """The controlword's command (bits 7, 3..0), by the standard's table."""
    for command, name in _CONTROLWORD_NAMES.items():
        if command is Command.FAULT_RESET:
            if cw & 0x80:
                return name
        elif cw & 0x8F == command:
            return name
    return "no standard command"


def name_frame(arbitration_id: int, data: bytes | bytearray, *, is_extended_id: bool = False,
               host_node_id: int = 0x7F) -> tuple[str, int | None, str]:
    """A CANopen frame in words for a monitor: (kind, node id or None, what), with the PDOs
    read in this driver's mapping (RPDO1 controlword + target torque; TPDO1 statusword +
    position; TPDO2 velocity + torque). Kind: nmt, sync, emcy, rpdo, tpdo, sdo, heartbeat,
    or foreign.

    Example:
        >>> name_frame(0x201, bytes.fromhex("0f00 fa00"))
        ('rpdo', 1, 'RPDO1 controlword 0x000F (enable operation), target torque 250 ‰')
        >>> name_frame(0x181, bytes.fromhex("3702 00000000"))[2]
        'TPDO1 statusword 0x0237 (operation enabled), position 0'
    """
    data = bytes(data)
    if is_extended_id:
        return "foreign", None, "extended id (CANopen uses 11-bit ids)"
    if arbitration_id == NMT_ID:
        if len(data) != 2:
            return "foreign", None, "NMT of a wrong length"
        target = "all nodes" if data[1] == 0 else f"node {data[1]}"
        return "nmt", data[1] or None, (f"NMT {_NMT_COMMANDS.get(data[0], hex(data[0]))}, "
                                        f"{target}")
    if arbitration_id == SYNC_ID:
        return "sync", None, "SYNC" + (f" counter {data[0]}" if data else "")
    base, node = arbitration_id & 0x780, arbitration_id & 0x7F
    if node == 0:
        return "foreign", None, "not a CANopen id"
    if base == EMCY_BASE and len(data) >= 3:
        code = int.from_bytes(data[:2], "little")
        return "emcy", node, (f"EMCY 0x{code:04X} ({emcy_description(code)}), error register "
                              f"0x{data[2]:02X}")
    if base == RPDO1_BASE and len(data) == _RPDO1.size:
        cw, torque = _RPDO1.unpack(data)
        return "rpdo", node, (f"RPDO1 controlword 0x{cw:04X} ({controlword_name(cw)}), target "
                              f"torque {torque} ‰")
    if base == TPDO1_BASE and len(data) == _TPDO1.size:
        sw, position = _TPDO1.unpack(data)
        return "tpdo", node, (f"TPDO1 statusword 0x{sw:04X} ({state_of(sw).value}), position "
                              f"{position}")
    if base == TPDO2_BASE and len(data) == _TPDO2.size:
        speed, torque = _TPDO2.unpack(data)
        return "tpdo", node, f"TPDO2 velocity {speed}, torque {torque} ‰"
    if base in (SDO_RX_BASE, SDO_TX_BASE) and len(data) == 8:
        table = _SDO_CLIENT if base == SDO_RX_BASE else _SDO_SERVER
        index, sub = int.from_bytes(data[1:3], "little"), data[3]
        what = table.get(data[0], f"segment 0x{data[0]:02X}")
        value = int.from_bytes(data[4:], "little")
        arrow = "request" if base == SDO_RX_BASE else "response"
        return "sdo", node, f"SDO {arrow} {what} 0x{index:04X}:{sub:02X} data 0x{value:08X}"
    if base == HEARTBEAT_BASE and len(data) == 1:
        who = "host" if node == host_node_id else "node"
        state = NMT_STATES.get(data[0] & 0x7F, hex(data[0]))
        return "heartbeat", node, f"heartbeat ({who}) {state}"
    return "foreign", node, "not a frame of this driver's CANopen set"
