"""Drive side of CANopen CiA 402, for the simulated plant and for tests.

One emulated servo drive in a torque mode, built on the ``canopen`` package's own slave
(`canopen.LocalNode` with the shipped EDS: its object dictionary, SDO server and NMT slave), so
that a standard master (``canopen.BaseNode402``) as well as exo_ros's driver can configure and
run it. On top of the package: the CiA 402 power state machine as a drive implements it (from
the controlword, independent of the host's encoder in :mod:`exo_ros.canbus.cia402`), the
synchronous PDOs (RPDO applied and TPDOs sent at SYNC, mapped as the object dictionary says),
the heartbeat producer (0x1017) and the consumer of the host's heartbeat (0x1016, reaction
0x6007), EMCY on a fault.

It is pure and deterministic like :class:`~exo_ros.canbus.emulator.AkMotorEmulator`: feed
every frame to :meth:`Cia402DriveEmulator.handle` and call :meth:`advance` with the time; both
return the frames the drive sends. :class:`DriveResponder` runs drives on a python-can bus in a
thread for tests and for a standard master. The plant owns the physics (:meth:`torque`,
:meth:`set_state`). Fault injection by attributes and methods: ``drop_tpdo``,
``silence_heartbeat``, ``freeze_encoder``, :meth:`inject_fault` (EMCY + FAULT),
:meth:`reboot` (boot-up mid-session), :meth:`drop_to` (a state change the host did not ask for).
"""

from __future__ import annotations

import math
import struct
import threading
import time
from collections.abc import Iterable
from typing import Any

import can
import canopen

from exo_ros.canbus.cia402 import DEFAULT_EDS

__all__ = ["Cia402DriveEmulator", "DriveResponder"]

#: Drive-side statusword per state: bit 9 remote, bit 4 voltage enabled, bit 5 quick stop off.
SW_NOT_READY = 0x0200
SW_SWITCH_ON_DISABLED = 0x0250
SW_READY = 0x0231
SW_SWITCHED_ON = 0x0233
SW_OPERATION_ENABLED = 0x0237
SW_QUICK_STOP = 0x0217
SW_FAULT = 0x0218

#: Objects the drive changes or the RPDO writes every cycle: held in the emulator's memo, not
#: in the object dictionary's store (SDO reads get them through the read callback).
LIVE = frozenset({0x1001, 0x603F, 0x6040, 0x6041, 0x6061, 0x6064, 0x606C, 0x6071, 0x6077})

_STATE_NAMES = {SW_NOT_READY: "NOT READY TO SWITCH ON", SW_SWITCH_ON_DISABLED: "SWITCH ON DISABLED",
                SW_READY: "READY TO SWITCH ON", SW_SWITCHED_ON: "SWITCHED ON",
                SW_OPERATION_ENABLED: "OPERATION ENABLED", SW_QUICK_STOP: "QUICK STOP ACTIVE",
                SW_FAULT: "FAULT"}


class _Outbox:
    """The bus of the drive's private canopen.Network: what the package sends is collected."""

    def __init__(self) -> None:
        self.frames: list[tuple[int, bytes]] = []
        self.channel_info = "emulated drive"

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.frames.append((msg.arbitration_id, bytes(msg.data)))

    def send_periodic(self, msg: can.Message, period: float) -> _Periodic:
        """The NMT slave's heartbeat task: kept, and sent by `advance` on the drive's time."""
        return _Periodic(msg, period)


class _Periodic:
    def __init__(self, msg: can.Message, period: float) -> None:
        self.msg, self.period, self.stopped = msg, period, False

    def stop(self) -> None:
        self.stopped = True

    def modify_data(self, msg: can.Message) -> None:
        self.msg = msg


class Cia402DriveEmulator:
    """One emulated CiA 402 drive (node ``node_id``) serving the object dictionary ``eds``.

    Scaling (drive output): torque per mille of 0x6076 (mN·m), position 0x6064 in
    ``counts_per_rad``, velocity 0x606C in ``velocity_units_per_rad_s``.

    Example:
        >>> drive = Cia402DriveEmulator(1)
        >>> [hex(i) for i, _ in drive.boot()]  # boot-up heartbeat
        ['0x701']
    """

    def __init__(self, node_id: int, eds: str = DEFAULT_EDS, *,
                 counts_per_rad: float = 4096.0 / (2.0 * math.pi),
                 velocity_units_per_rad_s: float | None = None) -> None:
        if not 1 <= node_id <= 127:
            raise ValueError(f"node_id must be in 1..127, got {node_id}")
        self.node_id = node_id
        self.counts_per_rad = counts_per_rad
        self.velocity_units_per_rad_s = (counts_per_rad if velocity_units_per_rad_s is None
                                         else velocity_units_per_rad_s)
        self._outbox = _Outbox()
        self._network = canopen.Network(self._outbox)  # type: ignore[arg-type]
        self.node = canopen.LocalNode(node_id, eds)
        self._network.add_node(self.node)
        self.node.add_write_callback(self._on_write)
        self.node.add_read_callback(self._on_read)
        self._values: dict[tuple[int, int], Any] = {}
        self._mappings: dict[int, list[tuple[int, int, int]]] = {}
        self._packers: dict[tuple[int, int], Any] = {}
        # Fault injection.
        self.drop_tpdo = False
        self.silence_heartbeat = False
        self.freeze_encoder = False
        # Drive state.
        self.statusword = SW_NOT_READY
        self._last_controlword = 0
        self._pending_rpdo: bytes | None = None
        self._host_seen_at: float | None = None
        self._heartbeat_due = -math.inf
        self._position = 0.0
        self._velocity = 0.0
        self.host_timeouts = 0
        self.emcy_sent: list[int] = []
        self.controlwords: list[int] = []  # every controlword applied, in order
        self._booted = False

    # ----- object dictionary --------------------------------------------------------------

    def _od(self, index: int, subindex: int) -> canopen.objectdictionary.ODVariable:
        obj = self.node.object_dictionary[index]
        if not isinstance(obj, canopen.objectdictionary.ODVariable):
            obj = obj[subindex]
        assert isinstance(obj, canopen.objectdictionary.ODVariable)
        return obj

    def _raw(self, index: int, subindex: int = 0) -> Any:
        """An object's value, memoised until it is written (a SYNC reads a dozen). The live
        objects (`LIVE`) are held here only: SDO reads get them through `_on_read`.
        """
        key = (index, subindex)
        try:
            return self._values[key]
        except KeyError:
            pass
        if index == 0x6041:
            return self.statusword
        value = self._od(index, subindex).decode_raw(self.node.get_data(index, subindex))
        if index != 0x6061:
            self._values[key] = value
        return value

    def _set_raw(self, index: int, value: int) -> None:
        """A live object's new value (no encoding: the PDOs and SDO reads encode it)."""
        self._values[(index, 0)] = value

    def _encoded(self, index: int, subindex: int) -> bytes:
        """A mapped object's bytes for a TPDO, from its memoised value."""
        key = (index, subindex)
        packer = self._packers.get(key) or self._encoded_packer(index, subindex)
        return bytes(packer.pack(self._raw(index, subindex)))

    @property
    def state(self) -> str:
        """The drive's power state, named as canopen's BaseNode402 names it."""
        return _STATE_NAMES.get(self.statusword, "UNKNOWN")

    @property
    def nmt_state(self) -> str:
        """The NMT slave's state (canopen's name)."""
        return self.node.nmt.state

    @property
    def operational(self) -> bool:
        """NMT operational: PDOs flow."""
        return self.node.nmt.state == "OPERATIONAL"

    def _on_read(self, index: int, subindex: int, od: Any) -> int | None:
        """SDO reads of the live objects: the statusword, the mode display, the actual
        values and what the RPDO wrote.
        """
        if index == 0x6041:
            return self.statusword
        if index == 0x6061:
            return int(self._raw(0x6060))
        if index in LIVE:
            value = self._values.get((index, subindex))
            return None if value is None else int(value)
        return None

    def _on_write(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        """SDO writes: the memo follows, the controlword drives the state machine."""
        self._values[(index, subindex)] = od.decode_raw(data)
        if 0x1400 <= index <= 0x1BFF:
            self._mappings.clear()
        if index == 0x6040:
            self._apply_controlword(int.from_bytes(data[:2], "little"))

    # ----- the power state machine (the drive's side) --------------------------------------

    def _apply_controlword(self, cw: int) -> None:
        self.controlwords.append(cw)
        rising_reset = bool(cw & 0x80) and not (self._last_controlword & 0x80)
        self._last_controlword = cw
        sw = self.statusword
        if sw == SW_FAULT:
            if rising_reset:
                self.statusword = SW_SWITCH_ON_DISABLED  # transition 15
                self._set_raw(0x603F, 0)
            return
        low = cw & 0x8F
        if low & 0x02 == 0:  # disable voltage (x x 0 x): 7, 9, 10, 12
            if sw != SW_NOT_READY:
                self.statusword = SW_SWITCH_ON_DISABLED
            return
        if low & 0x07 == 0x02:  # quick stop (x 0 1 x)
            if sw == SW_OPERATION_ENABLED:
                self.statusword = SW_QUICK_STOP  # 11
            elif sw in (SW_READY, SW_SWITCHED_ON):
                self.statusword = SW_SWITCH_ON_DISABLED  # 7, 10
            return
        if low & 0x87 == 0x06:  # shutdown (0 x 1 1 0): 2, 6, 8
            if sw in (SW_SWITCH_ON_DISABLED, SW_SWITCHED_ON, SW_OPERATION_ENABLED):
                self.statusword = SW_READY
            return
        if low & 0x8F == 0x07:  # switch on / disable operation (0 0 1 1 1): 3, 5
            if sw in (SW_READY, SW_OPERATION_ENABLED):
                self.statusword = SW_SWITCHED_ON
            return
        if low & 0x8F == 0x0F:  # enable operation (0 1 1 1 1): 4, 16
            if sw in (SW_SWITCHED_ON, SW_QUICK_STOP):
                self.statusword = SW_OPERATION_ENABLED
            elif sw == SW_READY:
                self.statusword = SW_SWITCHED_ON  # 3 (many drives go 2 -> 4 in two steps)

    def inject_fault(self, code: int = 0x2310, now: float | None = None) -> None:
        """A drive fault: EMCY ``code`` (over-current by default), then FAULT (torque off)."""
        self.statusword = SW_FAULT
        self._set_raw(0x603F, code)
        self._set_raw(0x1001, 0x01)
        self.emcy_sent.append(code)
        self._outbox.frames.append((0x80 + self.node_id,
                                    struct.pack("<HB5s", code, 0x01, b"\0" * 5)))

    def send_emcy(self, code: int) -> None:
        """An EMCY without a state change (a warning-class code the drive reports)."""
        self.emcy_sent.append(code)
        self._outbox.frames.append((0x80 + self.node_id,
                                    struct.pack("<HB5s", code, 0x01, b"\0" * 5)))

    def drop_to(self, statusword: int) -> None:
        """Put the drive into a state the host did not command (e.g. SW_SWITCH_ON_DISABLED)."""
        self.statusword = statusword

    def reboot(self) -> list[tuple[int, bytes]]:
        """A drive reset mid-session: configuration lost, boot-up heartbeat, pre-operational."""
        self.node.data_store.clear()
        self._values.clear()
        self._mappings.clear()
        self.statusword = SW_NOT_READY
        self._pending_rpdo = None
        self._host_seen_at = None
        self._booted = False
        self.node.nmt.stop_heartbeat()
        return self.boot()

    def boot(self) -> list[tuple[int, bytes]]:
        """Power-up: boot-up message, NMT pre-operational, state SWITCH ON DISABLED."""
        self.node.nmt.send_command(0x81)  # INITIALISING: sends the boot-up frame
        self.node.nmt.send_command(0x80)  # -> PRE-OPERATIONAL (heartbeat from 0x1017)
        self.statusword = SW_SWITCH_ON_DISABLED  # transition 1 (automatic)
        self._booted = True
        return self._take()

    # ----- the bus ------------------------------------------------------------------------

    def _take(self) -> list[tuple[int, bytes]]:
        out, self._outbox.frames = self._outbox.frames, []
        return out

    def handle(self, arbitration_id: int, data: bytes | bytearray, now: float
               ) -> list[tuple[int, bytes]]:
        """One received frame; the frames the drive sends in answer."""
        data = bytes(data)
        nid = self.node_id
        if arbitration_id == 0x000:
            if len(data) == 2 and data[1] in (0, nid):
                if data[0] == 0x81:  # reset node
                    return self.reboot()
                before = self.node.nmt.state
                self._network.notify(0x000, bytearray(data), now)
                if before == "OPERATIONAL" and not self.operational and (
                        self.statusword == SW_OPERATION_ENABLED):
                    self.statusword = SW_SWITCH_ON_DISABLED  # leaving operational: no torque
        elif arbitration_id == 0x080:
            if self.operational:
                self._on_sync()
        elif arbitration_id == 0x200 + nid:
            valid = not int(self._raw(0x1400, 1)) & 0x80000000
            if self.operational and valid and len(data) == self._rpdo_size():
                if self._rpdo_type() <= 240:
                    self._pending_rpdo = data  # applied at the next SYNC
                else:
                    self._apply_rpdo(data)
        elif arbitration_id == 0x600 + nid:
            self._network.notify(arbitration_id, bytearray(data), now)
        elif 0x701 <= arbitration_id <= 0x77F:
            self._host_seen(arbitration_id - 0x700, now)
        return self._take()

    def _host_seen(self, producer: int, now: float) -> None:
        if producer == (self._consumer() >> 16) & 0x7F:
            self._host_seen_at = now

    def _consumer(self) -> int:
        try:
            return int(self._raw(0x1016, 1))
        except Exception:
            return 0

    def _mapping(self, index: int) -> list[tuple[int, int, int]]:
        cached = self._mappings.get(index)
        if cached is not None:
            return cached
        n = int(self._raw(index, 0))
        out = []
        for sub in range(1, n + 1):
            entry = int(self._raw(index, sub))
            out.append((entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF))
        self._mappings[index] = out
        return out

    def _rpdo_size(self) -> int:
        return sum(bits for _, _, bits in self._mapping(0x1600)) // 8

    def _rpdo_type(self) -> int:
        return int(self._raw(0x1400, 2))

    def _apply_rpdo(self, data: bytes) -> None:
        offset = 0
        for index, sub, bits in self._mapping(0x1600):
            chunk = data[offset:offset + bits // 8]
            offset += bits // 8
            if index in LIVE:  # the cyclic objects: no trip through the object dictionary
                key = (index, sub)
                packer = self._packers.get(key) or self._encoded_packer(index, sub)
                (self._values[key],) = packer.unpack(chunk)
                if index == 0x6040:
                    self._apply_controlword(self._values[key])
            else:
                self.node.set_data(index, sub, chunk)  # write callbacks see it

    def _encoded_packer(self, index: int, subindex: int) -> Any:
        od = self._od(index, subindex)
        assert od.data_type is not None
        packer = self._packers[(index, subindex)] = od.STRUCT_TYPES[od.data_type]
        return packer

    def _on_sync(self) -> None:
        if self._pending_rpdo is not None:
            self._apply_rpdo(self._pending_rpdo)
            self._pending_rpdo = None
        self._publish_actuals()
        if self.drop_tpdo:
            return
        for comm, mapping in ((0x1800, 0x1A00), (0x1801, 0x1A01)):
            cob = int(self._raw(comm, 1))
            if cob & 0x80000000 or int(self._raw(comm, 2)) > 240:
                continue
            payload = b"".join(self._encoded(index, sub)
                               for index, sub, _ in self._mapping(mapping))
            self._outbox.frames.append((cob & 0x7FF, payload))

    def _publish_actuals(self) -> None:
        counts = round(self._position * self.counts_per_rad)
        self._set_raw(0x6064, max(-(2**31), min(2**31 - 1, counts)))
        speed = round(self._velocity * self.velocity_units_per_rad_s)
        self._set_raw(0x606C, max(-(2**31), min(2**31 - 1, speed)))
        rated = float(self._raw(0x6076))
        self._set_raw(0x6077, round(self.torque() * 1e6 / rated) if rated else 0)

    def advance(self, now: float) -> list[tuple[int, bytes]]:
        """The drive's own time: its heartbeat, and its consumer watchdog of the host."""
        task = self.node.nmt._send_task  # the NMT slave's heartbeat (see _Outbox)
        if self._booted and task is not None and (
                not self.silence_heartbeat) and now >= self._heartbeat_due:
            self._heartbeat_due = now + task.period
            self._outbox.frames.append((0x700 + self.node_id, bytes(task.msg.data)))
        consumer = self._consumer()
        timeout = (consumer & 0xFFFF) / 1000.0
        if timeout > 0 and self.operational and self._host_seen_at is not None and (
                now - self._host_seen_at > timeout) and self.statusword != SW_FAULT:
            # The host went silent: abort connection (0x6007 = 1: fault).
            self.host_timeouts += 1
            self._host_seen_at = None
            if int(self._raw(0x6007)) == 1:
                self.inject_fault(0x8130)
            else:
                self.statusword = SW_SWITCH_ON_DISABLED
        return self._take()

    # ----- physics ------------------------------------------------------------------------

    def torque(self) -> float:
        """The torque the drive applies (N·m at its output): target torque, clamped to max
        torque, only in OPERATION ENABLED in a torque mode.
        """
        if self.statusword != SW_OPERATION_ENABLED or int(self._raw(0x6060)) not in (4, 10):
            return 0.0
        rated_nm = float(self._raw(0x6076)) / 1000.0
        target = int(self._raw(0x6071))
        limit = int(self._raw(0x6072))
        return max(-limit, min(limit, target)) * rated_nm / 1000.0

    def set_state(self, position: float, velocity: float) -> None:
        """The plant's motion at the drive output (rad, rad/s)."""
        if not self.freeze_encoder:
            self._position, self._velocity = position, velocity


class DriveResponder:
    """Emulated drives on a python-can bus, in a thread: every received frame is handled and
    the drives' own time advanced every ``tick`` s. For a standard master (canopen) and tests.
    """

    def __init__(self, bus: can.BusABC, drives: Iterable[Cia402DriveEmulator], *,
                 tick: float = 0.002, boot: bool = True) -> None:
        self.bus = bus
        self.drives = list(drives)
        self.tick = tick
        self.lock = threading.Lock()
        self._stop = threading.Event()
        if boot:
            for d in self.drives:
                self._send(d.boot())
        self._thread = threading.Thread(target=self._run, name="cia402-drives", daemon=True)
        self._thread.start()

    def _send(self, frames: list[tuple[int, bytes]]) -> None:
        for arbitration_id, data in frames:
            self.bus.send(can.Message(arbitration_id=arbitration_id, data=data,
                                      is_extended_id=False))

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(timeout=self.tick)
            now = time.monotonic()
            with self.lock:
                out: list[tuple[int, bytes]] = []
                if msg is not None and not msg.is_error_frame and not msg.is_extended_id:
                    for d in self.drives:
                        out.extend(d.handle(msg.arbitration_id, msg.data, now))
                for d in self.drives:
                    out.extend(d.advance(now))
            self._send(out)

    def inject(self, action: Any) -> None:
        """Run ``action()`` under the drives' lock (a fault injection from the test's thread)
        and send the frames it returns, if any.
        """
        with self.lock:
            frames = action()
        if frames:
            self._send(frames)

    def close(self) -> None:
        """Stop the thread and release the bus (twice is fine)."""
        self._stop.set()
        self._thread.join(timeout=1.0)
        self.bus.shutdown()

    def __enter__(self) -> DriveResponder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class PlantDrive(Cia402DriveEmulator):
    """A drive as `exo_ros.sim.plant.SimulatedPlant` drives its motors: the AK emulator's
    attributes the plant and sim_plant read (motor_mode, temperatures, the fault knobs).

    ``drop_replies`` drops the TPDOs; a non-zero ``error_code`` is a drive fault (EMCY
    0xFF00 | code, device specific, then FAULT); a ``temperature_override_c`` at or above
    ``over_temperature_c`` is the drive's own over-temperature (EMCY 0x4310, FAULT).
    """

    firmware = "cia402"

    def __init__(self, node_id: int, spec: Any, *, over_temperature_c: float = 80.0,
                 ambient_c: float = 25.0) -> None:
        super().__init__(node_id, spec.eds, counts_per_rad=spec.counts_per_rad,
                         velocity_units_per_rad_s=spec.velocity_units_per_rad_s)
        self.motor_id = node_id
        self.spec = spec
        self.over_temperature_c = over_temperature_c
        self.ambient_c = ambient_c
        self.reply_dlc = 8
        self._error_code = 0
        self._temperature_override: float | None = None

    @property
    def motor_mode(self) -> bool:
        """OPERATION ENABLED: the drive applies torque."""
        return self.statusword == SW_OPERATION_ENABLED

    @property
    def drop_replies(self) -> bool:
        """The TPDOs are dropped (a silent drive)."""
        return self.drop_tpdo

    @drop_replies.setter
    def drop_replies(self, value: bool) -> None:
        self.drop_tpdo = bool(value)

    @property
    def error_code(self) -> int:
        """The injected device-specific fault code (0: none)."""
        return self._error_code

    @error_code.setter
    def error_code(self, code: int) -> None:
        if code and code != self._error_code:
            self.inject_fault(0xFF00 | (code & 0xFF))
        self._error_code = code

    @property
    def temperature_override_c(self) -> float | None:
        """An injected drive temperature (None: ambient)."""
        return self._temperature_override

    @temperature_override_c.setter
    def temperature_override_c(self, value: float | None) -> None:
        self._temperature_override = value
        if value is not None and value >= self.over_temperature_c and (
                self.statusword != SW_FAULT):
            self.inject_fault(0x4310)

    @property
    def temperature_c(self) -> float:
        """The drive's temperature (not on the bus: the drive guards it itself)."""
        return self.ambient_c if self._temperature_override is None else self._temperature_override

    @property
    def model_temperature_c(self) -> float:
        return self.ambient_c

    @property
    def reported_error(self) -> int:
        """0x603F error code."""
        return int(self._raw(0x603F))

    def is_silent(self, now: float) -> bool:
        return False

    def torque(self, position: float = 0.0, velocity: float = 0.0) -> float:
        """The drive's torque (a torque loop: independent of the motion within a step)."""
        return super().torque()

    def set_state(self, position: float, velocity: float,
                  effort: float | None = None) -> None:
        """The plant's motion at the drive output."""
        super().set_state(position, velocity)
