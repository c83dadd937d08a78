"""MotorDriver on CiA 402 drives, on the virtual bus against the emulated drives (in-process).

The same driver core as the AK path: configuration over SDO (canopen), the power-up from the
statusword, torque with direction and gearing, and every fault injected from outside the
driver (at the drive) latching with every drive taken out of OPERATION ENABLED at zero torque.
"""

from __future__ import annotations

import collections
import dataclasses
import itertools
import time

import can
import pytest

from exo_ros.canbus.cia402 import SYNC_ID, cia402_spec, emcy_description
from exo_ros.canbus.cia402_link import DriveConfigError
from exo_ros.canbus.driver import DriverConfig, DriverFault, DriverState, MotorDriver, NoReplyError
from exo_ros.canbus.errors import CanbusError
from exo_ros.canbus.joint_map import JointMotorMap
from exo_ros.sim.cia402_drive import (
    SW_FAULT,
    SW_NOT_READY,
    SW_OPERATION_ENABLED,
    SW_READY,
    SW_SWITCH_ON_DISABLED,
    Cia402DriveEmulator,
    DriveResponder,
)

_channels = itertools.count()
RATED = 10.0
PERIOD = 0.002


class SetClock:
    """A clock that reads exactly what the test set."""

    def __init__(self, t: float = 10.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


class InlineDrives(can.BusABC):
    """Emulated drives answering inside `send`, no thread: every frame the driver sends is
    handled at once at the fake clock's time, and the drives' answers wait for the driver's
    next read (lock step: no timing flake under load). `advance` runs the drives' own time
    (heartbeats, the consumer watchdog) when the host sends nothing.
    """

    def __init__(self, drives, clock: SetClock) -> None:
        super().__init__(channel="inline")
        self.drives = list(drives)
        self.clock = clock
        self._out: collections.deque[can.Message] = collections.deque()

    def _queue(self, frames) -> None:
        self._out.extend(can.Message(arbitration_id=i, data=d, is_extended_id=False)
                         for i, d in frames)

    def send(self, msg, timeout=None):
        for d in self.drives:
            self._queue(d.handle(msg.arbitration_id, msg.data, self.clock.t))
        self.advance()

    def advance(self) -> None:
        for d in self.drives:
            self._queue(d.advance(self.clock.t))

    def inject(self, action) -> None:
        """A fault injected at a drive; the frames it sends go on the bus."""
        self._queue(action() or [])

    def _recv_internal(self, timeout):
        if not self._out and timeout:
            time.sleep(min(timeout, 0.0005))  # canopen's SDO thread during configure
        return (self._out.popleft() if self._out else None), False


class Rig:
    """Two emulated drives (knee node 1, ankle node 2) and a driver: on python-can's virtual
    bus with the drives in a thread (``inline=False``), or in lock step with a set clock.
    """

    def __init__(self, *, inline: bool = True, rated_in_drive: int = 10000, mode: int = 10,
                 knee_torque_scale: float = 1.0) -> None:
        self.drives = {1: Cia402DriveEmulator(1), 2: Cia402DriveEmulator(2)}
        for d in self.drives.values():
            d.node.sdo[0x6076].raw = rated_in_drive  # the drive's own motor data
        spec = cia402_spec(rated_torque_nm=RATED, peak_torque_nm=30.0, mode=mode)
        self.motors = {
            "knee": JointMotorMap(joint="knee", can_id=1, spec=spec, torque_limit=24.0,
                                  direction=-1, joint_gear=2.0, position_range=(-1.0, 2.0),
                                  torque_scale=knee_torque_scale),
            "ankle": JointMotorMap(joint="ankle", can_id=2, spec=spec, torque_limit=10.0,
                                   position_range=(-1.0, 1.0)),
        }
        self.inline = inline
        if inline:
            self.clock = SetClock()
            self.bus = InlineDrives(self.drives.values(), self.clock)
            for d in self.drives.values():
                self.bus.inject(d.boot)
            self.responder = None
            config, clock = DriverConfig(ramp_time=0.05), self.clock
        else:
            channel = f"cia402-driver-{next(_channels)}"
            self.responder = DriveResponder(can.Bus(interface="virtual", channel=channel),
                                            self.drives.values())
            self.bus = can.Bus(interface="virtual", channel=channel)
            # A drive thread shares two loaded cores: the AK threaded rigs' reply timeout.
            config, clock = DriverConfig(reply_timeout=0.1, ramp_time=0.05), time.monotonic
        self.driver = MotorDriver(self.bus, self.motors, protocol="cia402", config=config,
                                  clock=clock, effort_limits={"knee": 20.0})

    def inject(self, action) -> None:
        (self.bus if self.inline else self.responder).inject(action)

    def run(self, seconds: float, efforts: dict[str, float] | None = None,
            until=None) -> None:
        for _ in range(round(seconds / PERIOD)):
            for joint, effort in (efforts or {}).items():
                self.driver.set_command(joint, effort)
            self.driver.cycle()
            if until is not None and until():
                return
            if self.inline:
                self.clock.t += PERIOD
                self.bus.advance()
            else:
                time.sleep(PERIOD)

    def idle(self, seconds: float) -> None:
        """The host sends nothing for `seconds` (a hung process)."""
        if self.inline:
            for _ in range(round(seconds / PERIOD)):
                self.clock.t += PERIOD
                self.bus.advance()
        else:
            time.sleep(seconds)

    def close(self) -> None:
        self.driver.close()
        if self.responder is not None:
            self.responder.close()


@pytest.fixture
def rig():
    r = Rig()
    try:
        yield r
    finally:
        r.close()


@pytest.fixture
def bus_rig():
    r = Rig(inline=False)
    try:
        yield r
    finally:
        r.close()


def settle(predicate, timeout: float = 0.3) -> bool:
    """Wait for the drives' thread to have handled what was sent."""
    deadline = time.monotonic() + timeout
    while not predicate() and time.monotonic() < deadline:
        time.sleep(0.002)
    return predicate()


def enabled(rig: Rig) -> None:
    rig.driver.check_motors()
    rig.driver.enable()
    assert rig.driver.state is DriverState.ENABLED


def test_configure_writes_the_drive(bus_rig: Rig) -> None:
    rig = bus_rig
    info = rig.driver.check_motors()
    assert set(info) == {"knee", "ankle"}
    for node_id, drive in rig.drives.items():
        od = drive.node.sdo
        assert drive.operational
        assert od[0x6060].raw == 10  # cyclic synchronous torque
        assert od[0x1017].raw == 50
        assert od[0x1016][1].raw == (0x7F << 16) | 150
        assert od[0x6007].raw == 1  # abort connection: fault
        assert [od[0x1600][i].raw for i in (1, 2)] == [0x60400010, 0x60710010]
        assert [od[0x1A00][i].raw for i in (1, 2)] == [0x60410010, 0x60640020]
        assert [od[0x1A01][i].raw for i in (1, 2)] == [0x606C0020, 0x60770010]
        assert od[0x1400][2].raw == od[0x1800][2].raw == od[0x1801][2].raw == 1  # on SYNC
        assert drive.statusword == SW_SWITCH_ON_DISABLED  # configure enables nothing
        assert rig.driver.drive_info[node_id]["product_code"] == 0x402
    # Max torque from min(device, patient) at the drive side: knee 20 N·m / gear 2 = 10 N·m.
    assert rig.drives[1].node.sdo[0x6072].raw == 1000
    assert rig.drives[2].node.sdo[0x6072].raw == 1000  # ankle: its 10 N·m torque_limit


def test_enable_follows_the_statusword_and_torque_reaches_the_drive(bus_rig: Rig) -> None:
    rig = bus_rig
    enabled(rig)
    for drive in rig.drives.values():
        assert drive.statusword == SW_OPERATION_ENABLED
        changes = [cw for i, cw in enumerate(drive.controlwords)
                   if i == 0 or cw != drive.controlwords[i - 1]]
        assert changes[-3:] == [0x0006, 0x0007, 0x000F]
        assert 0x0080 not in drive.controlwords
    rig.run(0.15, {"knee": 4.0, "ankle": -3.0})
    assert rig.driver.fault is None, rig.driver.fault_detail
    # Joint torque -> drive torque: knee direction -1 and joint_gear 2.
    assert settle(lambda: rig.drives[1].torque() == pytest.approx(-2.0, abs=0.011))
    assert rig.drives[2].torque() == pytest.approx(-3.0, abs=0.011)
    assert rig.driver.status["knee"].received > 20
    # The drive's limit is the patient's: 30 N·m asked at the knee -> 20 N·m -> 10 N·m there.
    rig.run(0.1, {"knee": 30.0, "ankle": 0.0})
    assert settle(lambda: rig.drives[1].torque() == pytest.approx(-10.0, abs=0.011))
    rig.driver.disable()
    assert settle(lambda: all(d.statusword == SW_READY and d.torque() == 0.0
                              for d in rig.drives.values()))


def _fault(rig: Rig, node: int, how: str):
    drive = rig.drives[node]
    return {
        "fault": lambda: drive.inject_fault(0x2310),
        "emcy": lambda: drive.send_emcy(0x4310),
        "heartbeat": lambda: setattr(drive, "silence_heartbeat", True),
        "tpdo": lambda: setattr(drive, "drop_tpdo", True),
        "statusword": lambda: drive.drop_to(SW_SWITCH_ON_DISABLED),
        "reboot": drive.reboot,
    }[how]


@pytest.mark.parametrize(("how", "fault", "words"), [
    ("fault", DriverFault.DRIVE_EMCY, "EMCY 0x2310"),
    ("emcy", DriverFault.DRIVE_EMCY, "excess temperature"),
    ("heartbeat", DriverFault.DRIVE_LOST, "heartbeat lost"),
    ("tpdo", DriverFault.REPLY_TIMEOUT, "silent"),
    # the drive, the statusword it reported and the state that is
    ("statusword", DriverFault.DRIVE_STATE, f"ankle (node 2) statusword "
     f"0x{SW_SWITCH_ON_DISABLED:04X}: left operation enabled (switch on disabled)"),
    ("reboot", DriverFault.DRIVE_LOST, "boot-up"),
])
def test_every_drive_fault_latches_and_takes_every_drive_out(rig: Rig, how, fault, words):
    enabled(rig)
    rig.run(0.08, {"knee": 4.0, "ankle": 3.0})
    assert all(d.torque() != 0.0 for d in rig.drives.values())
    rig.inject(_fault(rig, 2, how))
    rig.run(0.4, {"knee": 4.0, "ankle": 3.0}, until=lambda: rig.driver.fault is not None)
    assert rig.driver.state is DriverState.FAULT
    assert rig.driver.fault is fault and words in rig.driver.fault_detail
    rig.run(0.05, {"knee": 4.0, "ankle": 3.0})  # commands keep coming: latched
    assert rig.driver.state is DriverState.FAULT
    assert settle(lambda: all(d.torque() == 0.0 and d.statusword != SW_OPERATION_ENABLED
                              for d in rig.drives.values()))
    assert rig.drives[1].statusword == SW_READY  # the healthy drive: shutdown


def test_deactivate_then_activate_walks_the_sequence_again(rig: Rig) -> None:
    enabled(rig)
    rig.driver.disable()
    rig.run(0.02)
    assert all(d.statusword == SW_READY for d in rig.drives.values())
    rig.driver.enable()  # ready to switch on -> switch on -> enable operation
    assert rig.driver.state is DriverState.ENABLED
    for drive in rig.drives.values():
        assert drive.statusword == SW_OPERATION_ENABLED
        changes = [cw for i, cw in enumerate(drive.controlwords)
                   if i == 0 or cw != drive.controlwords[i - 1]]
        assert changes[-3:] == [0x0006, 0x0007, 0x000F]
    rig.run(0.1, {"knee": 4.0, "ankle": 3.0})
    assert rig.drives[2].torque() == pytest.approx(3.0, abs=0.011) and rig.driver.fault is None


def test_fault_reset_only_from_reset(rig: Rig) -> None:
    enabled(rig)
    rig.inject(lambda: rig.drives[1].inject_fault(0x2310))
    rig.run(0.3, until=lambda: rig.driver.fault is not None)
    assert rig.drives[1].statusword == SW_FAULT
    rig.driver.disable()
    with pytest.raises(NoReplyError, match="reset only by ~/reset"):
        rig.driver.enable()  # re-activation never resets a drive's fault
    rig.run(0.05)
    assert 0x0080 not in rig.drives[1].controlwords and rig.drives[1].statusword == SW_FAULT
    rig.inject(lambda: rig.drives[1].inject_fault(0x2310))
    rig.run(0.05)
    rig.driver.estop()  # latch a fault again, then the operator's reset
    rig.driver.reset()
    assert rig.driver.state is DriverState.ENABLED
    assert rig.drives[1].controlwords.count(0x0080) == 1  # one rising edge of bit 7
    assert rig.drives[1].statusword == SW_OPERATION_ENABLED


def test_estop_is_the_category_1_stop_then_shutdown(rig: Rig) -> None:
    enabled(rig)
    rig.run(0.08, {"knee": 4.0, "ankle": 3.0})
    rig.driver.estop()
    assert rig.driver.state is DriverState.STOPPING
    rig.run(3.5, {"knee": 4.0, "ankle": 3.0},
            until=lambda: rig.driver.state is not DriverState.STOPPING)
    assert rig.driver.state is DriverState.FAULT and rig.driver.fault is DriverFault.ESTOP
    assert "at rest" in rig.driver.fault_detail  # the joints do not move: ends at once
    assert settle(lambda: all(d.torque() == 0.0 and d.statusword == SW_READY
                              for d in rig.drives.values()))


def test_a_clean_close_leaves_the_drives_pre_operational_not_faulted(rig: Rig) -> None:
    enabled(rig)
    rig.run(0.05, {"knee": 4.0, "ankle": 3.0})
    rig.driver.close()
    rig.idle(0.3)  # no heartbeat from the host any more
    for drive in rig.drives.values():
        assert drive.nmt_state == "PRE-OPERATIONAL" and drive.host_timeouts == 0
        assert drive.statusword == SW_READY and drive.torque() == 0.0


def test_the_drive_guards_a_silent_host(rig: Rig) -> None:
    """The drive's own last line (0x1016 consumer, 0x6007 fault) when the host stops."""
    enabled(rig)
    rig.run(0.08, {"knee": 4.0, "ankle": 3.0})
    rig.idle(0.3)  # the host's process hangs: no RPDO, no SYNC, no heartbeat
    assert all(d.host_timeouts == 1 and d.statusword == SW_FAULT and d.torque() == 0.0
               for d in rig.drives.values())
    rig.run(0.1, until=lambda: rig.driver.fault is not None)
    assert rig.driver.fault is DriverFault.DRIVE_EMCY and "0x8130" in rig.driver.fault_detail


def test_zero_is_refused_on_cia402(rig: Rig) -> None:
    rig.driver.check_motors()
    with pytest.raises(CanbusError) as refused:
        rig.driver.zero()
    assert str(refused.value) == (  # the remedy, in full
        "zero is not supported on CiA 402 drives yet: set motors.<joint>.zero_offset in the "
        "device file, or home the drive with its vendor tool")


def test_a_missing_drive_fails_configure_with_its_node(rig: Rig) -> None:
    rig.bus.drives.remove(rig.drives[2])  # node 2 unpowered: no SDO answer
    with pytest.raises(DriveConfigError, match="node 2: device type 0x1000: No SDO"):
        rig.driver.check_motors()


def test_profile_torque_for_drives_without_cst() -> None:
    """mode 4: the RPDO is event-driven (applied on arrival), the TPDOs still answer SYNC."""
    r = Rig(mode=4)
    try:
        enabled(r)
        for drive in r.drives.values():
            assert drive.node.sdo[0x6060].raw == 4 and drive.node.sdo[0x1400][2].raw == 255
            assert drive.node.sdo[0x1800][2].raw == 1
        r.run(0.1, {"knee": 4.0, "ankle": 3.0})
        assert r.drives[2].torque() == pytest.approx(3.0, abs=0.011) and r.driver.fault is None
    finally:
        r.close()


def test_a_wrong_rated_torque_is_refused_at_configure() -> None:
    r = Rig(rated_in_drive=12000)
    try:
        with pytest.raises(DriveConfigError, match="rated torque"):
            r.driver.check_motors()
    finally:
        r.close()


#: How the knee's FAULT after EMCY 0x2310 reads in the driver's messages.
KNEE_FAULT = ("knee (node 1) statusword 0x0218: fault, last EMCY 0x2310 "
              f"({emcy_description(0x2310)})")


def _quick_startup(rig: Rig, seconds: float = 0.05) -> None:
    """A short start-up timeout: the power-up's failures in a test's time."""
    rig.driver.config = dataclasses.replace(rig.driver.config, startup_timeout=seconds)


def _reset_edges(drive: Cia402DriveEmulator) -> int:
    """Rising edges of controlword bit 7 (fault reset) the drive applied."""
    cws = [0, *drive.controlwords]
    return sum(1 for a, b in itertools.pairwise(cws) if b & 0x80 and not a & 0x80)


def test_a_drive_stuck_short_of_operation_enabled_fails_enable_and_both_are_shut_down(
        rig: Rig) -> None:
    """A drive that never leaves NOT READY TO SWITCH ON (its own start-up unfinished): enable
    gives up after startup_timeout naming each drive's state; the other drive, already on its
    way, is taken back to READY TO SWITCH ON with no torque."""
    rig.driver.check_motors()
    _quick_startup(rig)
    rig.drives[1].drop_to(SW_NOT_READY)
    with pytest.raises(NoReplyError, match=r"enable failed: not in operation enabled within "
                                           r"0\.05 s: knee not ready to switch on, ankle "):
        rig.driver.enable()
    assert rig.driver.state is DriverState.CONNECTED
    assert rig.drives[2].statusword == SW_READY and rig.drives[2].torque() == 0.0
    rig.run(0.02, {"knee": 4.0, "ankle": 3.0})  # not enabled: commands reach no drive
    assert all(d.torque() == 0.0 for d in rig.drives.values())


def test_a_drive_silent_during_the_power_up_fails_enable_naming_it(rig: Rig) -> None:
    rig.driver.check_motors()
    _quick_startup(rig)
    rig.drives[2].drop_tpdo = True  # answers SDO and heartbeats, not the SYNC
    with pytest.raises(NoReplyError, match=r"enable failed: no reply from ankle$"):
        rig.driver.enable()
    assert rig.driver.state is DriverState.CONNECTED
    assert all(d.statusword != SW_OPERATION_ENABLED and d.torque() == 0.0
               for d in rig.drives.values())


def test_a_reset_that_leaves_a_drive_in_fault_stays_latched_with_one_reset_edge(
        rig: Rig) -> None:
    """The fault's cause persists (the drive faults again at once): the reset fails after
    startup_timeout, the driver stays in FAULT with its first fault, both drives without
    torque, and the drive got one fault-reset edge, not a reset loop."""
    enabled(rig)
    drive = rig.drives[1]
    rig.inject(lambda: drive.inject_fault(0x2310))
    rig.run(0.3, until=lambda: rig.driver.fault is not None)
    assert rig.driver.fault is DriverFault.DRIVE_EMCY
    rig.run(0.01)
    assert rig.driver.status["knee"].error_code == SW_FAULT  # the host reads it in FAULT
    apply = drive._apply_controlword

    def faults_again(cw: int) -> None:
        apply(cw)
        drive.statusword = SW_FAULT

    drive._apply_controlword = faults_again
    _quick_startup(rig)
    with pytest.raises(NoReplyError) as failed:
        rig.driver.reset()
    assert str(failed.value) == f"enable failed: {KNEE_FAULT}: still in FAULT after a fault reset"
    assert rig.driver.state is DriverState.FAULT and rig.driver.fault is DriverFault.DRIVE_EMCY
    assert "EMCY 0x2310" in rig.driver.fault_detail
    assert "reset failed: enable failed" in rig.driver.fault_detail
    assert _reset_edges(drive) == 1
    rig.run(0.05, {"knee": 4.0, "ankle": 3.0})
    assert rig.driver.state is DriverState.FAULT
    assert rig.drives[2].statusword == SW_READY
    assert all(d.torque() == 0.0 for d in rig.drives.values())


def test_a_reset_request_that_found_no_fault_is_dropped_not_kept_for_a_later_fault(
        rig: Rig) -> None:
    """The drive clears its own fault just before the operator's reset (the host still knew it
    in FAULT when the reset was asked for): no edge is sent, and the request ends with that
    attempt, so a later fault of the drive is again refused by a plain re-activation. The
    EMCY before the reset is answered by it: the reset's session does not trip on it."""
    enabled(rig)
    drive = rig.drives[1]
    rig.inject(lambda: drive.inject_fault(0x2310))
    rig.run(0.3, until=lambda: rig.driver.fault is not None)
    rig.run(0.01)
    assert rig.driver.status["knee"].error_code == SW_FAULT  # the host reads it in FAULT
    drive.drop_to(SW_SWITCH_ON_DISABLED)
    rig.driver.write()  # its SYNC: the drives' answers wait for the reset's first read
    rig.driver.reset()
    assert rig.driver.state is DriverState.ENABLED and _reset_edges(drive) == 0
    rig.run(0.05, {"knee": 4.0, "ankle": 3.0})
    assert rig.driver.fault is None, rig.driver.fault_detail
    assert rig.drives[2].torque() == pytest.approx(3.0, abs=0.011)

    rig.inject(lambda: drive.inject_fault(0x2310))  # later: the drive faults again
    rig.run(0.3, until=lambda: rig.driver.fault is not None)
    rig.driver.disable()
    with pytest.raises(NoReplyError, match="reset only by ~/reset"):
        rig.driver.enable()
    assert _reset_edges(drive) == 0 and drive.statusword == SW_FAULT


def test_a_connected_driver_keeps_the_drives_fed_and_read_without_enabling(rig: Rig) -> None:
    """Out of ENABLED (configured, not yet enabled) every cycle still sends the SYNC and the
    host's heartbeat: the drives' watchdog of the host stays quiet and their states are read.
    """
    rig.driver.check_motors()
    received = rig.driver.status["knee"].received
    rig.run(0.3)  # 150 cycles, twice the drives' 150 ms host timeout
    assert rig.driver.state is DriverState.CONNECTED
    assert all(d.host_timeouts == 0 and d.statusword == SW_SWITCH_ON_DISABLED
               for d in rig.drives.values())
    assert rig.driver.status["knee"].received >= received + 140


def test_a_close_without_enable_still_releases_the_drives(rig: Rig) -> None:
    """Configured, never enabled, then closed: the drives go pre-operational (no PDO, no
    watchdog of the host), so the host's silence afterwards is no fault."""
    rig.driver.check_motors()
    rig.run(0.02)
    rig.driver.close()
    rig.idle(0.3)
    for drive in rig.drives.values():
        assert drive.nmt_state == "PRE-OPERATIONAL" and drive.host_timeouts == 0
        assert drive.statusword == SW_SWITCH_ON_DISABLED and drive.torque() == 0.0


def test_faults_of_both_drives_in_one_read_are_named_in_one_detail(rig: Rig) -> None:
    enabled(rig)
    rig.inject(lambda: rig.drives[1].send_emcy(0x4310))
    rig.inject(lambda: rig.drives[2].send_emcy(0x3210))
    rig.run(0.1, until=lambda: rig.driver.fault is not None)
    assert rig.driver.fault is DriverFault.DRIVE_EMCY
    # One part per drive, in node order, each with its own code and error register.
    assert rig.driver.fault_detail.split("; ") == [
        "knee (node 1) EMCY 0x4310 (excess temperature drive), error register 0x01",
        "ankle (node 2) EMCY 0x3210 (DC link over-voltage), error register 0x01"]


def test_the_drives_max_torque_is_the_joint_limit_through_gear_and_torque_scale() -> None:
    """The limit configured in the drive (0x6072) and the host's agree at a torque scale
    other than 1: knee min(24, patient 20) N·m / (gear 2 × scale 0.8) = 12.5 N·m."""
    r = Rig(knee_torque_scale=0.8)
    try:
        enabled(r)
        assert r.drives[1].node.sdo[0x6072].raw == 1250  # per mille of the rated 10 N·m
        r.run(0.1, {"knee": 30.0, "ankle": 0.0})
        assert r.drives[1].torque() == pytest.approx(-12.5, abs=0.011)
    finally:
        r.close()


def test_a_send_error_takes_every_drive_out_on_the_next_cycles(rig: Rig) -> None:
    """A CAN send error (the SYNC lost to a full buffer) latches BUS_ERROR without a frame of
    its own: the shutdown (zero torque, power stage off) goes out on the next cycles, so the
    drives do not keep the last torque while the host's SYNC and heartbeat feed their watchdog.
    """
    enabled(rig)
    rig.run(0.08, {"knee": 4.0, "ankle": 3.0})
    assert all(d.torque() != 0.0 for d in rig.drives.values())
    send, lost = rig.bus.send, []

    def loses_one_sync(msg, timeout=None):
        if msg.arbitration_id == 0x080 and not lost:
            lost.append(msg)
            raise can.CanOperationError("No buffer space available [Error Code 105]")
        send(msg, timeout)

    rig.bus.send = loses_one_sync
    rig.run(0.05, {"knee": 4.0, "ankle": 3.0})
    assert lost and rig.driver.state is DriverState.FAULT
    assert rig.driver.fault is DriverFault.BUS_ERROR and "ENOBUFS" in rig.driver.fault_detail
    assert all(d.statusword == SW_READY and d.torque() == 0.0 for d in rig.drives.values())


def test_a_drive_in_fault_is_refused_at_once_and_nothing_is_powered_up(rig: Rig) -> None:
    """Re-activation with a drive in FAULT stops before any transition (the healthy drive is
    not enabled meanwhile); with both in FAULT the message names both, each with its remedy."""
    enabled(rig)
    rig.inject(lambda: rig.drives[1].inject_fault(0x2310))
    rig.run(0.3, until=lambda: rig.driver.fault is not None)
    rig.run(0.01)
    rig.driver.disable()
    mark = len(rig.drives[2].controlwords)
    with pytest.raises(NoReplyError) as refused:
        rig.driver.enable()
    remedy = ": a drive in FAULT is reset only by ~/reset"
    assert str(refused.value) == f"enable failed: {KNEE_FAULT}{remedy}"
    assert 0x000F not in rig.drives[2].controlwords[mark:]  # enable operation never sent
    assert rig.drives[2].statusword == SW_READY
    rig.inject(lambda: rig.drives[2].inject_fault(0x2310))
    rig.run(0.01)
    with pytest.raises(NoReplyError) as refused:
        rig.driver.enable()
    ankle = KNEE_FAULT.replace("knee (node 1)", "ankle (node 2)")
    assert str(refused.value) == f"enable failed: {KNEE_FAULT}{remedy}; {ankle}{remedy}"


def test_an_emcy_is_read_but_not_counted_as_a_reply(rig: Rig) -> None:
    """poll() counts the drives' replies only: an EMCY is read (the next cycle latches it) but
    is no reply, so it neither answers a command nor passes for a drive that is still there."""
    enabled(rig)
    rig.run(0.02, {"knee": 1.0, "ankle": 0.0})
    rig.driver.poll()  # the replies to the last round
    received = {j: st.received for j, st in rig.driver.status.items()}
    rig.inject(lambda: rig.drives[1].send_emcy(0x4310))
    rig.bus.advance()  # the drive's outbox onto the bus
    assert rig.driver.poll() == 0
    assert {j: st.received for j, st in rig.driver.status.items()} == received
    rig.run(PERIOD)
    assert rig.driver.fault is DriverFault.DRIVE_EMCY
    assert rig.driver.fault_detail.startswith("knee (node 1) EMCY 0x4310")


def test_every_cycle_sends_one_sync_through_the_stop_and_after(rig: Rig) -> None:
    """One SYNC per cycle (the drives apply the round's RPDOs and answer once): while
    enabled, in every cycle of the e-stop's controlled stop, in the one that ends it (its
    shutdown round) and in FAULT afterwards, where it keeps the drives fed and read."""
    enabled(rig)
    sent: list[int] = []
    send = rig.bus.send

    def spy(msg, timeout=None):
        sent.append(msg.arbitration_id)
        send(msg, timeout)

    rig.bus.send = spy

    def syncs_of_one_cycle() -> int:
        sent.clear()
        rig.driver.set_command("knee", 4.0)
        rig.driver.set_command("ankle", 3.0)
        rig.driver.cycle()
        rig.clock.t += PERIOD
        rig.bus.advance()
        return sent.count(SYNC_ID)

    assert [syncs_of_one_cycle() for _ in range(20)] == [1] * 20
    rig.driver.estop()
    cycles = 0
    while rig.driver.state is DriverState.STOPPING and cycles < 2000:
        assert syncs_of_one_cycle() == 1, cycles
        cycles += 1
    assert rig.driver.state is DriverState.FAULT and rig.driver.fault is DriverFault.ESTOP
    assert [syncs_of_one_cycle() for _ in range(10)] == [1] * 10
