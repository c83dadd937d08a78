"""Passive master reader against emulated AK motors on an in-process virtual bus (no ROS)."""

from __future__ import annotations

import contextlib
import itertools
import math

import can
import pytest

from exo_ros.calibration import load_device_file
from exo_ros.canbus.ak_mit import MotorError, SpecialFrame, parse_special
from exo_ros.canbus.emulator import AkMotorEmulator
from exo_ros.device import config_path
from exo_ros.master.can_source import PassiveMasterReader, master_joint_maps, master_protocol
from exo_ros.master.velocity import VelocityFilterConfig

DEVICE = load_device_file(config_path("exoskeleton.yaml"))
DT = 0.002
T0 = 1000.0  # synthetic clock, far from the frames' wall-clock stamps (so `now` is used)
_channels = itertools.count()


class Rig:
    """Reader + two emulators (knee id 5, ankle id 6; ankle mounted mirrored)."""

    def __init__(self, offsets=(0.1, -0.05)) -> None:
        channel = f"master_test_{next(_channels)}"
        self.host = can.Bus(interface="virtual", channel=channel)
        self.motor_bus = can.Bus(interface="virtual", channel=channel)
        maps = master_joint_maps(DEVICE, {"knee": 5, "ankle": 6}, {"knee": 1, "ankle": -1})
        self.protocol = master_protocol(DEVICE, maps)
        self.reader = PassiveMasterReader(
            self.host, self.protocol, maps, {"knee": offsets[0], "ankle": offsets[1]},
            VelocityFilterConfig(20.0, 0.05))
        self.emus = {"knee": AkMotorEmulator(5, maps["knee"].spec),
                     "ankle": AkMotorEmulator(6, maps["ankle"].spec)}
        self.offsets = offsets
        self.specials: list[tuple[int, SpecialFrame]] = []
        self.t = T0

    def pump(self) -> None:
        """The motors answer every frame addressed to them."""
        while (msg := self.motor_bus.recv(0.0)) is not None:
            kind = parse_special(msg.data)
            if kind is not None:
                self.specials.append((msg.arbitration_id, kind))
            for emu in self.emus.values():
                if emu.accepts(msg.arbitration_id, msg.is_extended_id):
                    reply = emu.handle(bytes(msg.data), self.t)
                    if reply is not None:
                        self.motor_bus.send(can.Message(arbitration_id=emu.reply_arbitration_id,
                                                        data=reply, is_extended_id=False))

    def cycle(self, motion=None):
        """One node cycle at the next tick; ``motion(t) -> {joint: (pos, vel)}`` moves motors."""
        self.t += DT
        if motion is not None:
            for joint, (p, v) in motion(self.t).items():
                self.emus[joint].set_state(p, v)
        self.reader.poll(self.t)
        reading = self.reader.read(self.t)
        self.reader.command(self.t)
        self.pump()
        return reading

    def close(self) -> None:
        self.host.shutdown()
        self.motor_bus.shutdown()


@pytest.fixture
def rig():
    r = Rig()
    r.reader.start(r.t)
    r.pump()
    yield r
    r.reader.stop()
    r.close()


def test_master_maps_take_model_and_gear_from_the_device_but_own_ids_and_sign() -> None:
    maps = master_joint_maps(DEVICE, {"knee": 5, "ankle": 6}, {"knee": -1, "ankle": 1})
    assert maps["knee"].spec == DEVICE.motors["knee"].spec
    assert (maps["knee"].can_id, maps["knee"].direction, maps["knee"].zero_offset) == (5, -1, 0.0)
    with pytest.raises(ValueError, match="distinct"):
        master_protocol(DEVICE, master_joint_maps(DEVICE, {"knee": 3, "ankle": 3},
                                                  {"knee": 1, "ankle": 1}))


def test_motors_are_passive_zero_gain_zero_torque(rig: Rig) -> None:
    for _ in range(5):
        rig.cycle()
    for emu in rig.emus.values():
        assert emu.motor_mode
        tgt = emu.target
        assert tgt.kp == 0.0 and tgt.kd == 0.0
        assert abs(tgt.t_ff) <= emu.spec.t_lsb  # the 12-bit field's zero is half an LSB off
        assert abs(emu.torque(0.3, 1.0)) <= emu.spec.t_lsb
    assert [k for _, k in rig.specials] == [SpecialFrame.ENTER_MOTOR_MODE] * 2


def test_positions_signs_offsets_and_velocity(rig: Rig) -> None:
    def motion(t):
        s = t - T0
        return {"knee": (0.8 + 0.3 * s, 0.3), "ankle": (0.2 - 0.1 * s, -0.1)}

    reading = None
    for _ in range(200):
        reading = rig.cycle(motion)
    assert reading.valid and reading.fresh == (True, True)
    # The reading is the reply to the previous cycle's command (set one tick earlier).
    s = rig.t - DT - T0
    lsb = rig.emus["knee"].spec.p_lsb
    assert reading.position[0] == pytest.approx(0.8 + 0.3 * s + 0.1, abs=lsb)
    assert reading.position[1] == pytest.approx(-(0.2 - 0.1 * s) - 0.05, abs=lsb)
    assert reading.velocity == pytest.approx((0.3, 0.1), abs=0.02)


def test_unwraps_across_the_position_field_limit(rig: Rig) -> None:
    def motion(t):
        return {"knee": (12.3 + 2.0 * (t - T0), 2.0), "ankle": (0.0, 0.0)}

    positions = [rig.cycle(motion).position[0] for _ in range(100)]
    assert positions[-1] > 12.5 + 0.1  # past +P_MAX, no jump to -12.5
    steps = [b - a for a, b in itertools.pairwise(positions[5:])]
    assert max(abs(d) for d in steps) < 0.01


def test_silent_motor_goes_stale_is_re_entered_and_recovers(rig: Rig) -> None:
    for _ in range(20):
        assert rig.cycle().valid or rig.t - T0 < 0.01
    rig.emus["ankle"].drop_replies = True
    readings = [rig.cycle() for _ in range(100)]  # 0.2 s
    stale_from = next(i for i, r in enumerate(readings) if not r.valid)
    assert stale_from * DT <= 0.05 + 2 * DT
    assert all(not r.valid for r in readings[stale_from:])
    assert readings[-1].fresh == (True, False)
    assert any("ankle (id 6) silent for" in line for line in rig.reader.silent(rig.t))
    re_enters = [i for i, k in rig.specials if k is SpecialFrame.ENTER_MOTOR_MODE and i == 6]
    assert 2 <= len(re_enters) <= 4  # initial + about every 0.1 s while silent
    rig.emus["ankle"].drop_replies = False
    readings = [rig.cycle() for _ in range(5)]
    assert readings[-1].valid
    assert rig.reader.stats()["ankle.restarts"] == "1"


def test_power_cycled_motor_comes_back_through_re_enter(rig: Rig) -> None:
    for _ in range(10):
        rig.cycle()
    rig.emus["knee"].handle(bytes.fromhex("ffffffffffffff fd".replace(" ", "")), rig.t)  # exit
    assert not rig.emus["knee"].motor_mode
    readings = [rig.cycle() for _ in range(150)]
    assert not all(r.valid for r in readings)
    assert rig.emus["knee"].motor_mode and readings[-1].valid


def test_fatal_motor_error_is_never_fresh(rig: Rig) -> None:
    for _ in range(10):
        rig.cycle()
    rig.emus["knee"].error_code = int(MotorError.ENCODER_FAULT)
    readings = [rig.cycle() for _ in range(3)]
    assert not readings[-1].valid
    assert rig.reader.stats()["knee.faults"] != "0"
    assert rig.reader.stats()["knee.error_code"] == "5"


def test_foreign_frames_are_counted_not_decoded(rig: Rig) -> None:
    rig.motor_bus.send(can.Message(arbitration_id=0x123, data=b"\x01" * 8, is_extended_id=False))
    rig.motor_bus.send(can.Message(arbitration_id=0, data=b"\x09" + b"\x00" * 7,
                                   is_extended_id=False))
    rig.cycle()
    assert rig.reader.foreign_frames >= 1  # id 0x123 is filtered only by the kernel on socketcan


def test_stop_exits_motor_mode_and_is_idempotent(rig: Rig) -> None:
    rig.cycle()
    rig.reader.stop()
    rig.pump()
    rig.reader.stop()
    rig.pump()
    assert all(not e.motor_mode for e in rig.emus.values())
    exits = [i for i, k in rig.specials if k is SpecialFrame.EXIT_MOTOR_MODE]
    assert sorted(exits) == [5, 6]


def test_send_errors_are_counted_not_raised() -> None:
    r = Rig()
    r.host.shutdown()  # sending now raises CanOperationError
    r.reader.start(r.t)
    r.reader.command(r.t)
    assert r.reader.send_errors >= 4
    assert r.reader.read(r.t).valid is False
    assert not math.isfinite(r.reader.read(r.t).velocity[0])
    r.motor_bus.shutdown()




@pytest.mark.parametrize("body_raises", [False, True])
def test_with_block_exits_motor_mode_and_leaves_the_bus_to_its_owner(body_raises: bool) -> None:
    r = Rig()
    try:
        with contextlib.suppress(RuntimeError), r.reader as reader:
            reader.start(r.t)
            r.pump()
            r.cycle()
            if body_raises:
                raise RuntimeError("the caller failed mid-session")
        r.pump()
        assert all(not e.motor_mode for e in r.emus.values())
        assert sorted(i for i, k in r.specials if k is SpecialFrame.EXIT_MOTOR_MODE) == [5, 6]
        r.host.send(can.Message(arbitration_id=0x7FF, data=bytes(8), is_extended_id=False))
    finally:
        r.close()
