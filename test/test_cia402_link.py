"""exo_ros.canbus.cia402_link: the CiA 402 drives' configuration over SDO, and the SDO reads.

Against emulated drives answering in lock step (no drive thread): the limit written into the
drive (0x6072) and the host's own, what is refused and how the refusal reads (the node and the
object), how often a silent drive is asked, and that the bus has one reader again afterwards
(the SDO client's receive thread lives only while configuring).
"""

from __future__ import annotations

import collections
import struct
import time
from pathlib import Path

import can
import pytest
from canopen.sdo.exceptions import SdoAbortedError

from exo_ros.canbus.ak_mit import MitCommand
from exo_ros.canbus.cia402 import DEFAULT_EDS, Cia402Protocol, Mode, cia402_spec
from exo_ros.canbus.cia402_link import DriveConfigError, configure_drives, read_objects
from exo_ros.sim.cia402_drive import SW_OPERATION_ENABLED, Cia402DriveEmulator

#: The emulated drive's identity and device type (its object dictionary, config/eds).
PRODUCT_CODE = 0x402
PROBE_ID = 0x555  # a frame no drive sends
DEFAULT_EDS_TEXT = Path(DEFAULT_EDS).read_text(encoding="utf-8")


class LockstepBus(can.BusABC):
    """Drives answering inside `send`; their answers wait for the next read. `fail_when(msg)`
    makes a send raise; `sent` is every frame the host sent.
    """

    opened: list[LockstepBus] = []  # shut down after each test

    def __init__(self, drives) -> None:
        super().__init__(channel="lockstep")
        LockstepBus.opened.append(self)
        self.drives = list(drives)
        self.sent: list[can.Message] = []
        self.fail_when = lambda msg: False
        self._out: collections.deque[can.Message] = collections.deque()

    def send(self, msg, timeout=None):
        if self.fail_when(msg):
            raise can.CanOperationError("send failed")
        self.sent.append(msg)
        for d in self.drives:
            self._out.extend(can.Message(arbitration_id=i, data=data, is_extended_id=False)
                             for i, data in d.handle(msg.arbitration_id, msg.data, 0.0))

    def queue(self, msg: can.Message) -> None:
        """A frame arrives on the bus."""
        self._out.append(msg)

    def _recv_internal(self, timeout):
        if not self._out and timeout:
            time.sleep(min(timeout, 0.0005))  # canopen's SDO thread polls
        return (self._out.popleft() if self._out else None), False


@pytest.fixture(autouse=True)
def _shut_buses_down():
    yield
    while LockstepBus.opened:
        LockstepBus.opened.pop().shutdown()


def make_drives(rated_mnm: int = 10000):
    drives = {1: Cia402DriveEmulator(1), 2: Cia402DriveEmulator(2)}
    for d in drives.values():
        d.node.sdo[0x6076].raw = rated_mnm
    return drives


def protocol(rated_nm: float = 10.0, peak_nm: float = 30.0, mode: int = 10) -> Cia402Protocol:
    spec = cia402_spec(rated_torque_nm=rated_nm, peak_torque_nm=peak_nm, mode=mode)
    return Cia402Protocol({1: spec, 2: spec})


def configure(drives, proto=None, limits=None, bus=None):
    bus = bus or LockstepBus(drives.values())
    return configure_drives(bus, proto or protocol(), limits or {1: 24.0, 2: 10.0},
                            lambda: 5.0, sdo_timeout=0.05)


def refusal(drives, proto=None, limits=None, bus=None) -> str:
    with pytest.raises(DriveConfigError) as info:
        configure(drives, proto, limits, bus)
    return str(info.value)


def torque_sent(proto: Cia402Protocol, node_id: int, t_ff: float) -> int:
    """The target torque (‰) the host sends for `t_ff` N·m on a drive in OPERATION ENABLED."""
    proto.enable_frames(node_id)
    proto.parse_feedback(0x180 + node_id, struct.pack("<Hi", SW_OPERATION_ENABLED, 0))
    proto.parse_feedback(0x280 + node_id, struct.pack("<ih", 0, 0))
    frame = proto.command_frame(node_id, MitCommand(0.0, 0.0, 0.0, 0.0, t_ff)).frame
    return struct.unpack("<Hh", frame.data)[1]


def abort_at(drive: Cia402DriveEmulator, index: int) -> None:
    """The drive aborts every SDO read and write of `index`."""
    def refuse(index_: int, **_) -> None:
        if index_ == index:
            raise SdoAbortedError(0x08000020)
    drive.node.add_read_callback(lambda index, subindex, od: refuse(index))
    drive.node.add_write_callback(lambda index, subindex, od, data: refuse(index))


# ----- what configure writes and returns ------------------------------------------------------

def test_configure_limits_each_drive_and_the_host_then_starts_it() -> None:
    drives = make_drives()
    proto = protocol()
    found = configure(drives, proto)
    assert found == {
        1: {"vendor_id": 0, "product_code": PRODUCT_CODE, "rated_torque_mnm": 10000,
            "max_torque_permille": 2400},
        2: {"vendor_id": 0, "product_code": PRODUCT_CODE, "rated_torque_mnm": 10000,
            "max_torque_permille": 1000}}
    assert [drives[i].node.sdo[0x6072].raw for i in (1, 2)] == [2400, 1000]
    assert all(d.operational for d in drives.values())
    # the host never sends more than the drive's limit, in either direction
    assert (torque_sent(proto, 1, 100.0), torque_sent(proto, 1, -100.0)) == (2400, -2400)
    assert torque_sent(proto, 2, 100.0) == 1000


def test_configure_watches_the_heartbeats_from_its_clock() -> None:
    proto = protocol()
    configure(make_drives(), proto)  # clock() = 5.0 at the start
    assert proto.drive_faults(5.0 + 0.149) == []
    assert [(n, kind) for n, kind, _ in proto.drive_faults(5.0 + 0.151)] == [
        (1, "lost"), (2, "lost")]


def test_a_limit_beyond_the_drives_peak_is_the_peak_and_zero_is_zero() -> None:
    drives = make_drives()
    proto = protocol()
    found = configure(drives, proto, {1: 50.0, 2: 0.0})
    assert [found[i]["max_torque_permille"] for i in (1, 2)] == [3000, 0]
    assert [drives[i].node.sdo[0x6072].raw for i in (1, 2)] == [3000, 0]
    assert (torque_sent(proto, 1, 100.0), torque_sent(proto, 2, 5.0)) == (3000, 0)


@pytest.mark.parametrize("rated_mnm", [199000, 201000])
def test_a_rated_torque_at_exactly_the_tolerance_is_accepted(rated_mnm: int) -> None:
    """0.5 % of 200 N·m is 1 N·m: the drive's 199 or 201 N·m still agrees."""
    found = configure(make_drives(rated_mnm), protocol(rated_nm=200.0, peak_nm=300.0),
                      {1: 24.0, 2: 10.0})
    assert found[1]["rated_torque_mnm"] == rated_mnm


@pytest.mark.parametrize("rated_mnm, reads", [(198999, "198.999"), (201001, "201.001")])
def test_a_rated_torque_past_the_tolerance_is_refused(rated_mnm: int, reads: str) -> None:
    message = refusal(make_drives(rated_mnm), protocol(rated_nm=200.0, peak_nm=300.0))
    assert message == (f"node 1: the drive's rated torque (0x6076) is {reads} N·m, the device "
                       "file's rated_torque_nm 200: every torque would be scaled wrong; set "
                       "rated_torque_nm to the drive's")


def test_the_pdo_layout_is_the_codecs_whatever_sizes_the_eds_declares(tmp_path) -> None:
    """RPDO1 is controlword 16 + target torque 16 bits, TPDO1 statusword 16 + position 32 (the
    codec's frames): an EDS declaring 0x6071 and 0x6064 at other sizes does not move them."""
    eds = (DEFAULT_EDS_TEXT.replace("[6071]\nParameterName=Target torque\nObjectType=0x7\n"
                                    "DataType=0x0003", "[6071]\nParameterName=Target torque\n"
                                    "ObjectType=0x7\nDataType=0x0004")
           .replace("[6064]\nParameterName=Position actual value\nObjectType=0x7\n"
                    "DataType=0x0004", "[6064]\nParameterName=Position actual value\n"
                    "ObjectType=0x7\nDataType=0x0003"))
    assert eds != DEFAULT_EDS_TEXT
    path = tmp_path / "vendor.eds"
    path.write_text(eds, encoding="utf-8")
    spec = cia402_spec(rated_torque_nm=10.0, peak_torque_nm=30.0, eds=str(path))
    drives = make_drives()
    configure(drives, Cia402Protocol({1: spec, 2: spec}))
    od = drives[1].node.sdo
    assert [od[0x1600][i].raw for i in (1, 2)] == [0x60400010, 0x60710010]
    assert [od[0x1A00][i].raw for i in (1, 2)] == [0x60410010, 0x60640020]


def test_a_pdo_configuration_left_in_the_drive_is_replaced_by_the_codecs() -> None:
    """Another tool left event-driven PDOs on other COB-ids with other contents: configure
    sets the ids the codec listens on, the SYNC transmission and the codec's mapping."""
    drives = make_drives()
    od = drives[2].node.sdo
    for pdo in (0x1400, 0x1800, 0x1801):
        od[pdo][1].raw = 0x80000000 | (0x300 + pdo % 0x100 + 2)  # disabled, elsewhere
        od[pdo][2].raw = 255
    for mapping in (0x1600, 0x1A00, 0x1A01):
        od[mapping][1].raw = 0x60770010
        od[mapping][2].raw = 0x60770010
    configure(drives)
    assert [od[pdo][1].raw & 0x800007FF for pdo in (0x1400, 0x1800, 0x1801)] == [
        0x202, 0x182, 0x282]  # enabled, the standard ids
    assert [od[pdo][2].raw for pdo in (0x1400, 0x1800, 0x1801)] == [1, 1, 1]  # on SYNC
    assert [od[0x1600][i].raw for i in (1, 2)] == [0x60400010, 0x60710010]
    assert [od[0x1A00][i].raw for i in (1, 2)] == [0x60410010, 0x60640020]
    assert [od[0x1A01][i].raw for i in (1, 2)] == [0x606C0020, 0x60770010]


# ----- what configure refuses -----------------------------------------------------------------

def test_a_drive_of_another_profile_is_refused() -> None:
    drives = make_drives()
    drives[2].node.sdo[0x1000].raw = 0x00020191  # profile 401
    assert refusal(drives) == ("node 2: device type 0x00020191 is not a CiA 402 drive (profile "
                               "402 in the low 16 bits)")


def test_the_profile_is_the_low_16_bits_of_the_device_type() -> None:
    drives = make_drives()
    drives[1].node.sdo[0x1000].raw = 0xFFFF0192  # 402 with every additional-information bit
    assert set(configure(drives)) == {1, 2}


@pytest.mark.parametrize("mode, supported", [(Mode.CYCLIC_SYNCHRONOUS_TORQUE, 1 << 9),
                                             (Mode.PROFILE_TORQUE, 1 << 3)])
def test_a_drive_supporting_only_the_mode_asked_is_accepted(mode: int, supported: int) -> None:
    drives = make_drives()
    for d in drives.values():
        d.node.sdo[0x6502].raw = supported
    configure(drives, protocol(mode=mode))
    assert [d.node.sdo[0x6060].raw for d in drives.values()] == [mode, mode]


@pytest.mark.parametrize("mode, supported, message", [
    (10, 1 << 3, "node 1: mode 10 not supported (0x6502 = 0x00000008); set mode: 4 (profile "
     "torque)"),
    (10, 0, "node 1: mode 10 not supported (0x6502 = 0x00000000)"),
    (4, 1 << 9, "node 1: mode 4 not supported (0x6502 = 0x00000200)"),
])
def test_an_unsupported_mode_is_refused_naming_the_one_to_use(mode: int, supported: int,
                                                              message: str) -> None:
    drives = make_drives()
    drives[1].node.sdo[0x6502].raw = supported
    assert refusal(drives, protocol(mode=mode)) == message


def test_a_max_torque_that_does_not_read_back_is_refused() -> None:
    drives = make_drives()
    drives[1].node.add_read_callback(
        lambda index, subindex, od: 999 if index == 0x6072 else None)
    assert refusal(drives) == ("node 1: max torque 0x6072 reads back 999, written 2400 (per "
                               "mille of 0x6076)")


@pytest.mark.parametrize("index, what", [
    (0x1000, "device type 0x1000"),
    (0x6502, "supported drive modes 0x6502"),
    (0x6076, "motor rated torque 0x6076"),
    (0x6060, "modes of operation 0x6060"),
    (0x6072, "max torque 0x6072"),
    (0x6007, "abort connection option 0x6007"),
    (0x1600, "PDO mapping (0x1400/0x1600, 0x1800/0x1A00, 0x1801/0x1A01)"),
    (0x1017, "heartbeat producer 0x1017"),
    (0x1016, "heartbeat consumer 0x1016"),
    (0x1018, "identity 0x1018"),
])
def test_an_sdo_abort_names_the_drive_and_the_object(index: int, what: str) -> None:
    drives = make_drives()
    abort_at(drives[2], index)
    message = refusal(drives)
    assert message.startswith(f"node 2: {what}: ") and "0x08000020" in message
    assert drives[1].node.sdo[0x6072].raw == 2400  # node 1 was configured before


@pytest.mark.parametrize("nmt_command, what", [(0x80, "NMT pre-operational"),
                                               (0x01, "NMT operational")])
def test_a_failed_nmt_command_names_the_drive_and_the_step(nmt_command: int, what: str) -> None:
    drives = make_drives()
    bus = LockstepBus(drives.values())
    bus.fail_when = lambda msg: msg.arbitration_id == 0 and msg.data[0] == nmt_command
    assert refusal(drives, bus=bus) == f"node 1: {what}: send failed"


def test_a_silent_drive_is_asked_once_and_refused_within_its_timeout() -> None:
    drives = make_drives()
    bus = LockstepBus([drives[1]])  # node 2 unpowered
    start = time.monotonic()
    with pytest.raises(DriveConfigError, match=r"^node 2: device type 0x1000: No SDO response"):
        configure_drives(bus, protocol(), {1: 24.0, 2: 10.0}, lambda: 5.0)
    assert time.monotonic() - start < 1.0  # the default SDO timeout is 0.3 s
    assert [m.data[0] for m in bus.sent if m.arbitration_id == 0x602] == [0x40, 0x80]


# ----- reads ----------------------------------------------------------------------------------

def test_read_objects_gives_every_drives_values_and_none_for_what_it_lacks() -> None:
    drives = make_drives()
    drives[2].node.sdo[0x1017].raw = 70
    bus = LockstepBus([drives[1], drives[2]])
    got = read_objects(bus, protocol(), [(0x1018, 2), (0x1017, 0), (0x2FFF, 0)], timeout=0.05)
    assert got == {1: {(0x1018, 2): PRODUCT_CODE, (0x1017, 0): 0, (0x2FFF, 0): None},
                   2: {(0x1018, 2): PRODUCT_CODE, (0x1017, 0): 70, (0x2FFF, 0): None}}


def test_read_objects_gives_up_on_a_silent_drive_within_its_default_timeout() -> None:
    bus = LockstepBus([make_drives()[1]])
    start = time.monotonic()
    got = read_objects(bus, protocol(), [(0x1018, 2)])
    assert time.monotonic() - start < 1.0  # the default SDO timeout is 0.3 s
    assert got == {1: {(0x1018, 2): PRODUCT_CODE}, 2: {(0x1018, 2): None}}


def test_read_objects_asks_a_silent_drive_once_per_object() -> None:
    drives = make_drives()
    bus = LockstepBus([drives[1]])
    got = read_objects(bus, protocol(), [(0x1018, 2), (0x1017, 0)], timeout=0.05)
    assert got[2] == {(0x1018, 2): None, (0x1017, 0): None}
    # one request per object, each ended by the client's abort (timed out)
    assert [m.data[0] for m in bus.sent if m.arbitration_id == 0x602] == [0x40, 0x80] * 2


# ----- the bus has one reader afterwards ------------------------------------------------------

def _next_frame_reaches_the_caller(bus: LockstepBus) -> bool:
    while bus.recv(0.0) is not None:  # what the drives answered last
        pass
    bus.queue(can.Message(arbitration_id=PROBE_ID, data=b"", is_extended_id=False))
    time.sleep(0.02)  # a receive thread left running would take it meanwhile
    frames = []
    while (msg := bus.recv(0.0)) is not None:
        frames.append(msg.arbitration_id)
    return PROBE_ID in frames


def test_after_configure_and_reads_the_caller_is_the_buss_only_reader() -> None:
    drives = make_drives()
    bus = LockstepBus(drives.values())
    configure(drives, bus=bus)
    assert _next_frame_reaches_the_caller(bus)
    read_objects(bus, protocol(), [(0x1018, 2)], timeout=0.05)
    assert _next_frame_reaches_the_caller(bus)


def test_after_a_refused_configure_the_caller_is_the_buss_only_reader() -> None:
    drives = make_drives()
    drives[2].node.sdo[0x1000].raw = 0x00020191
    bus = LockstepBus(drives.values())
    refusal(drives, bus=bus)
    assert _next_frame_reaches_the_caller(bus)
