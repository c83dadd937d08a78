"""Configure CiA 402 drives over SDO with the ``canopen`` package, on the driver's own bus.

At configure, per drive: NMT pre-operational; the device type (profile 402), the mode of
operation supported (0x6502) and written (0x6060), the rated torque the device file's scaling
assumes (0x6076, read and compared), the max torque (0x6072) written from the joint's limit
and read back; the PDO mapping (RPDO1 controlword 0x6040 + target torque 0x6071; TPDO1
statusword 0x6041 + position 0x6064; TPDO2 velocity 0x606C + torque 0x6077; synchronous); the
drive's heartbeat producer (0x1017), its consumer of the host's heartbeat (0x1016) and what it
does when the host goes silent (0x6007 = 1, fault); then NMT operational.

canopen's SDO client waits for its answers on a receive thread: a `can.Notifier` runs on the
bus only while configuring, so that the driver stays the bus's only reader afterwards.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any

from exo_ros.canbus.cia402 import (
    RPDO1_MAP,
    TPDO1_MAP,
    TPDO2_MAP,
    Cia402Protocol,
    Mode,
)
from exo_ros.canbus.errors import CanbusError

if TYPE_CHECKING:
    import can

__all__ = ["DriveConfigError", "configure_drives", "read_objects"]

#: 0x6502 bit per mode of operation (CiA 402: bit 3 profile torque, bit 9 CST).
SUPPORTED_MODE_BIT = {Mode.PROFILE_TORQUE: 1 << 3, Mode.CYCLIC_SYNCHRONOUS_TORQUE: 1 << 9}
#: Rated torque in the drive vs the device file: beyond this relative difference, refused.
RATED_TORQUE_TOLERANCE = 0.005
#: 0x6007 abort connection option: 1 = fault (the drive's last line when the host dies).
ABORT_CONNECTION_FAULT = 1


class DriveConfigError(CanbusError):
    """A drive refused or contradicted its configuration; the message names the object."""


def _map(pdo: Any, entries: tuple[tuple[int, int, int], ...], trans_type: int) -> None:
    pdo.clear()
    for index, subindex, bits in entries:
        pdo.add_variable(index, subindex, bits)
    pdo.trans_type = trans_type
    pdo.enabled = True
    pdo.save()


def configure_drives(bus: can.BusABC, protocol: Cia402Protocol,
                     max_torque_nm: Mapping[int, float], clock: Callable[[], float], *,
                     sdo_timeout: float = 0.3) -> dict[int, dict[str, int]]:
    """Configure every drive of ``protocol`` (see the module docstring) and start it.

    ``max_torque_nm`` is the drive-side torque limit per node id (N·m), from min(device
    torque_limit, patient max_effort). Returns per node id what was read (identity, rated
    torque, ...). The drives' heartbeats are watched from `clock()` once each is started.
    Raises DriveConfigError naming the drive and the object.
    """
    import can
    import canopen

    network = canopen.Network(bus)
    notifier = can.Notifier(bus, network.listeners, timeout=0.005)
    timing = protocol.timing
    found: dict[int, dict[str, int]] = {}
    node_id = 0
    what = ""
    try:
        for node_id in protocol.motor_ids:
            spec = protocol.spec(node_id)
            node = canopen.RemoteNode(node_id, spec.eds)
            network.add_node(node)
            node.sdo.RESPONSE_TIMEOUT = sdo_timeout
            node.sdo.MAX_RETRIES = 1  # one try (0 would retry forever)
            what = "NMT pre-operational"
            node.nmt.state = "PRE-OPERATIONAL"
            what = "device type 0x1000"
            device_type = int(node.sdo[0x1000].raw)
            if device_type & 0xFFFF != 402:
                raise DriveConfigError(f"node {node_id}: device type 0x{device_type:08X} is not "
                                       "a CiA 402 drive (profile 402 in the low 16 bits)")
            what = "supported drive modes 0x6502"
            supported = int(node.sdo[0x6502].raw)
            if not supported & SUPPORTED_MODE_BIT[Mode(spec.mode)]:
                cst = spec.mode == Mode.CYCLIC_SYNCHRONOUS_TORQUE
                alt = ("; set mode: 4 (profile torque)" if cst and supported
                       & SUPPORTED_MODE_BIT[Mode.PROFILE_TORQUE] else "")
                raise DriveConfigError(f"node {node_id}: mode {spec.mode} not supported (0x6502 "
                                       f"= 0x{supported:08X}){alt}")
            what = "motor rated torque 0x6076"
            rated_nm = int(node.sdo[0x6076].raw) / 1000.0
            if abs(rated_nm - spec.rated_torque_nm) > RATED_TORQUE_TOLERANCE * spec.rated_torque_nm:
                raise DriveConfigError(
                    f"node {node_id}: the drive's rated torque (0x6076) is {rated_nm:g} N·m, the "
                    f"device file's rated_torque_nm {spec.rated_torque_nm:g}: every torque "
                    "would be scaled wrong; set rated_torque_nm to the drive's")
            what = "modes of operation 0x6060"
            node.sdo[0x6060].raw = int(spec.mode)
            limit = min(max_torque_nm[node_id], spec.t_max)
            permille = max(0, spec.permille(limit))
            what = "max torque 0x6072"
            node.sdo[0x6072].raw = permille
            back = int(node.sdo[0x6072].raw)
            if back != permille:
                raise DriveConfigError(f"node {node_id}: max torque 0x6072 reads back {back}, "
                                       f"written {permille} (per mille of 0x6076)")
            what = "abort connection option 0x6007"
            if 0x6007 in node.object_dictionary:
                node.sdo[0x6007].raw = ABORT_CONNECTION_FAULT
            what = "PDO mapping (0x1400/0x1600, 0x1800/0x1A00, 0x1801/0x1A01)"
            node.pdo.read(from_od=True)  # COB-ids from the dictionary ($NODEID + base)
            sync = 1
            _map(node.rpdo[1], RPDO1_MAP,
                 sync if spec.mode == Mode.CYCLIC_SYNCHRONOUS_TORQUE else 255)
            _map(node.tpdo[1], TPDO1_MAP, sync)
            _map(node.tpdo[2], TPDO2_MAP, sync)
            what = "heartbeat producer 0x1017"
            node.sdo[0x1017].raw = timing.drive_heartbeat_ms
            what = "heartbeat consumer 0x1016"
            node.sdo[0x1016][1].raw = (timing.host_node_id << 16) | timing.host_timeout_ms
            what = "identity 0x1018"
            identity = {name: int(node.sdo[0x1018][sub].raw)
                        for sub, name in ((1, "vendor_id"), (2, "product_code"))}
            found[node_id] = {**identity, "rated_torque_mnm": round(rated_nm * 1000),
                              "max_torque_permille": permille}
            protocol.set_max_torque(node_id, limit)
        what = "NMT operational"
        for node_id in protocol.motor_ids:
            network[node_id].nmt.state = "OPERATIONAL"
            protocol.mark_configured(node_id, clock())
    except DriveConfigError:
        raise
    except Exception as exc:  # SdoAbortedError, SdoCommunicationError, bus errors
        raise DriveConfigError(f"node {node_id}: {what}: {exc}") from None
    finally:
        notifier.stop(timeout=0.5)
        with contextlib.suppress(Exception):
            for nid in list(network):
                del network[nid]
    return found


def read_objects(bus: can.BusABC, protocol: Cia402Protocol,
                 objects: list[tuple[int, int]], timeout: float = 0.3
                 ) -> dict[int, dict[tuple[int, int], int | None]]:
    """SDO reads of ``objects`` from every drive: node id -> (index, subindex) -> value (None
    for an object the drive did not give). A short-lived receive thread, as in configure.
    """
    import can
    import canopen

    network = canopen.Network(bus)
    notifier = can.Notifier(bus, network.listeners, timeout=0.005)
    out: dict[int, dict[tuple[int, int], int | None]] = {}
    try:
        for node_id in protocol.motor_ids:
            node = canopen.RemoteNode(node_id, canopen.ObjectDictionary())
            network.add_node(node)
            node.sdo.RESPONSE_TIMEOUT = timeout
            node.sdo.MAX_RETRIES = 1  # one try (0 would retry forever)
            values: dict[tuple[int, int], int | None] = {}
            for index, subindex in objects:
                try:
                    values[(index, subindex)] = int.from_bytes(node.sdo.upload(index, subindex),
                                                               "little")
                except Exception:
                    values[(index, subindex)] = None
            out[node_id] = values
    finally:
        notifier.stop(timeout=0.5)
        with contextlib.suppress(Exception):
            for nid in list(network):
                del network[nid]
    return out
