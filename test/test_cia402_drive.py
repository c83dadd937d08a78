"""The emulated CiA 402 drive speaks the standard: canopen's own master brings it up.

`canopen.BaseNode402` (the package's CiA 402 master, not exo_ros code) configures the emulated
drive over SDO, reads its PDO mapping, walks its power state machine to OPERATION ENABLED with
synchronous PDOs and commands a torque; then the drive's fault injections as the wire shows them.
"""

from __future__ import annotations

import itertools
import struct
import time

import can
import canopen
import pytest

from exo_ros.canbus.cia402 import DEFAULT_EDS
from exo_ros.sim.cia402_drive import (
    SW_FAULT,
    SW_OPERATION_ENABLED,
    SW_SWITCH_ON_DISABLED,
    Cia402DriveEmulator,
    DriveResponder,
)

_channels = itertools.count()


def _wait(predicate, timeout: float = 1.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.002)
    return predicate()


@pytest.fixture
def master_and_drive():
    channel = f"cia402-drive-{next(_channels)}"
    drive = Cia402DriveEmulator(3)
    responder = DriveResponder(can.Bus(interface="virtual", channel=channel), [drive])
    network = canopen.Network(can.Bus(interface="virtual", channel=channel))
    network.NOTIFIER_CYCLE = 0.01
    network.connect()
    node = canopen.BaseNode402(3, DEFAULT_EDS)
    network.add_node(node)
    try:
        yield network, node, drive
    finally:
        network.sync.stop()
        node.pdo.stop()
        network.disconnect()
        responder.close()


def test_base_node_402_enables_the_emulated_drive_and_commands_a_torque(master_and_drive):
    network, node, drive = master_and_drive
    node.nmt.state = "PRE-OPERATIONAL"
    assert node.sdo[0x1018][2].raw == 0x402  # identity, over SDO
    node.sdo[0x6076].raw = 12000  # rated torque, mN·m
    node.sdo[0x6072].raw = 1000  # max torque: 100 % of rated
    node.sdo[0x6060].raw = 10  # cyclic synchronous torque
    assert node.is_op_mode_supported("CYCLIC SYNCHRONOUS TORQUE")
    node.setup_402_state_machine(read_pdos=True)  # the drive's PDO mapping, read over SDO
    assert 0x6040 in node.rpdo_pointers and 0x6041 in node.tpdo_values
    node.nmt.state = "OPERATIONAL"
    network.sync.start(0.005)
    node.rpdo[1].start(0.005)
    assert _wait(lambda: drive.operational)
    node.state = "OPERATION ENABLED"  # the package's own transition table and checks
    assert node.state == "OPERATION ENABLED" and drive.statusword == SW_OPERATION_ENABLED
    # The standard sequence reached the drive: shutdown, switch on, enable operation.
    applied = [cw for i, cw in enumerate(drive.controlwords)
               if i == 0 or cw != drive.controlwords[i - 1]]
    assert applied[-3:] == [0x0006, 0x0007, 0x000F]
    node.rpdo[1]["Target torque"].raw = 250  # 25 % of 12 N·m
    node.rpdo[1].update()
    assert _wait(lambda: abs(drive.torque() - 3.0) < 1e-9)
    assert _wait(lambda: node.tpdo[2]["Torque actual value"].raw == 250)
    assert node.op_mode == "CYCLIC SYNCHRONOUS TORQUE"
    # A fault: EMCY on the wire, FAULT in the statusword, the package's reset brings it back.
    emcy: list[int] = []
    node.emcy.add_callback(lambda err: emcy.append(err.code))
    drive.inject_fault(0x2310)
    assert _wait(lambda: emcy == [0x2310]) and _wait(lambda: node.is_faulted())
    assert drive.torque() == 0.0
    node.state = "SWITCH ON DISABLED"  # FAULT -> fault reset (bit 7 rising edge)
    assert drive.statusword == SW_SWITCH_ON_DISABLED


def test_emulated_drive_watchdogs_and_injections() -> None:
    """Pure stepping: heartbeat producer, the consumer of the host's heartbeat, TPDO drop."""
    drive = Cia402DriveEmulator(2)
    assert drive.boot() == [(0x702, b"\x00")]
    assert drive.nmt_state == "PRE-OPERATIONAL"

    def sdo_write(index: int, sub: int, value: int, size: int, t: float) -> None:
        cmd = {1: 0x2F, 2: 0x2B, 4: 0x23}[size]
        data = struct.pack("<BHB", cmd, index, sub) + value.to_bytes(4, "little")
        (reply,) = drive.handle(0x602, data, t)
        assert reply[0] == 0x582 and reply[1][0] == 0x60, reply  # download confirmed

    sdo_write(0x1017, 0, 20, 2, 0.0)
    sdo_write(0x1016, 1, (0x7F << 16) | 100, 4, 0.0)
    sdo_write(0x6060, 0, 10, 1, 0.0)
    assert drive.handle(0x000, b"\x01\x02", 0.0) == []
    assert drive.operational
    beats = [f for t in range(0, 100, 5) for f in drive.advance(t / 1000.0) if f[0] == 0x702]
    assert len(beats) == 5 and beats[0] == (0x702, b"\x05")  # every 20 ms, operational
    drive.handle(0x77F, b"\x05", 0.1)  # the host's heartbeat
    for cw in (0x06, 0x07, 0x0F):
        drive.handle(0x202, struct.pack("<Hh", cw, 0), 0.1)
        tpdos = drive.handle(0x080, b"", 0.1)
        assert [i for i, _ in tpdos] == [0x182, 0x282]
    assert drive.statusword == SW_OPERATION_ENABLED
    drive.drop_tpdo = True
    assert drive.handle(0x080, b"", 0.11) == []
    drive.silence_heartbeat = True
    assert [f for f in drive.advance(0.15) if f[0] == 0x702] == []
    # The host fell silent for more than 0x1016's 100 ms: abort connection (0x6007 = 1, fault).
    frames = drive.advance(0.25)
    assert drive.statusword == SW_FAULT and frames == [
        (0x082, struct.pack("<HB5s", 0x8130, 1, b"\0" * 5))]
    assert drive.host_timeouts == 1
