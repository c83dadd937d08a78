"""`exo_can` on CANopen: scan finds the drives (SDO identity, heartbeats), monitor and decode
name the frames (NMT, SYNC, PDO, SDO, EMCY, heartbeat). In process, on a virtual bus."""

from __future__ import annotations

import itertools
import json
import struct
import time

import can
import pytest
from paths import ROOT

from exo_ros.canbus.cia402 import name_frame
from exo_ros.cli import exo_can
from exo_ros.sim.cia402_drive import Cia402DriveEmulator, DriveResponder

DEVICE = str(ROOT / "config" / "exoskeleton_cia402.yaml")
_channels = itertools.count()


@pytest.fixture
def channel():
    name = f"cia402-exo-can-{next(_channels)}"
    drive = Cia402DriveEmulator(2)
    with DriveResponder(can.Bus(interface="virtual", channel=name), [drive]):
        drive.node.sdo[0x1017].raw = 20  # a configured drive's heartbeat
        yield name


def test_scan_finds_the_drive_by_sdo_and_heartbeat(channel, capsys) -> None:
    status = exo_can.main(["scan", "--interface", "virtual", "--channel", channel,
                           "--exoskeleton", DEVICE, "--ids", "1-3", "--timeout", "0.05"])
    out = capsys.readouterr().out
    assert status == 0, out
    (row,) = [line for line in out.splitlines() if line.strip().startswith("2 ")]
    assert "ankle" in row and "CiA 402" in row and "0x00000402" in row
    assert row.endswith("pre-operational")  # its heartbeat, heard
    assert "no SDO answer from the device file's knee (node 1)" in out
    assert "1 of 3 node ids answered" in out


def test_no_drive_is_exit_1(capsys) -> None:
    status = exo_can.main(["scan", "--interface", "virtual", "--channel", "cia402-nobody",
                           "--exoskeleton", DEVICE, "--ids", "1", "--timeout", "0.02"])
    assert status == 1 and "no CANopen node answered" in capsys.readouterr().out


def test_decode_names_every_canopen_frame(tmp_path, capsys) -> None:
    log = tmp_path / "bus.log"
    frames = [(0x000, b"\x01\x00"), (0x080, b""), (0x201, struct.pack("<Hh", 0x0F, 250)),
              (0x181, struct.pack("<Hi", 0x0637, -42)), (0x281, struct.pack("<ih", 7, -3)),
              (0x601, bytes.fromhex("2f6060000a000000")),
              (0x581, bytes.fromhex("6060600000000000")),
              (0x081, struct.pack("<HB5s", 0x2310, 1, b"")), (0x701, b"\x05"), (0x77F, b"\x05"),
              (0x123, b"\x00")]
    with can.Logger(str(log)) as writer:
        for i, (arbitration_id, data) in enumerate(frames):
            writer(can.Message(timestamp=100.0 + i / 1000, arbitration_id=arbitration_id,
                               data=data, is_extended_id=False))
    assert exo_can.main(["decode", str(log), "--exoskeleton", DEVICE]) == 0
    captured = capsys.readouterr()
    lines = captured.out.splitlines()
    assert len(lines) == len(frames)
    expected = ["NMT start (operational), all nodes", "SYNC",
                "RPDO1 controlword 0x000F (enable operation), target torque 250 ‰",
                "TPDO1 statusword 0x0637 (operation enabled), position -42",
                "TPDO2 velocity 7, torque -3 ‰",
                "SDO request download 1 B 0x6060:00 data 0x0000000A",
                "SDO response download confirmed 0x6060:00",
                "EMCY 0x2310 (continuous over-current), error register 0x01",
                "heartbeat (node) operational", "heartbeat (host) operational",
                "not a frame of this driver's CANopen set"]
    for line, words in zip(lines, expected, strict=True):
        assert words in line, (line, words)
    assert "node 1 (knee)" in lines[2]
    assert "11 frames" in captured.err


@pytest.mark.parametrize(("cw", "name"), [(0x00, "disable voltage"), (0x02, "quick stop"),
                                          (0x06, "shutdown"), (0x07, "switch on"),
                                          (0x0F, "enable operation"), (0x80, "fault reset"),
                                          (0x0B, "no standard command")])
def test_controlwords_are_named_by_the_standard(cw, name) -> None:
    assert name_frame(0x205, struct.pack("<Hh", cw, 0))[2].startswith(
        f"RPDO1 controlword 0x{cw:04X} ({name})")


def test_selftest_passes_on_a_healthy_drive(capsys) -> None:
    name = f"cia402-exo-can-{next(_channels)}"
    drives = [Cia402DriveEmulator(1), Cia402DriveEmulator(2)]
    with DriveResponder(can.Bus(interface="virtual", channel=name), drives):
        status = exo_can.main(["selftest", "--interface", "virtual", "--channel", name,
                               "--exoskeleton", DEVICE, "--no-input", "--json"])
        deadline = time.monotonic() + 1.0  # the drives' thread handles the last frames
        while time.monotonic() < deadline and not all(
                d.nmt_state == "PRE-OPERATIONAL" for d in drives):
            time.sleep(0.005)
    out = capsys.readouterr().out
    report = json.loads(out)
    assert status == 0 and report["passed"], out
    rows = {(r["joint"], r["check"]): r["verdict"] for r in report["results"]}
    for joint in ("knee", "ankle"):
        for check in ("mode supported", "rated torque", "torque limit written back",
                      "PDO mapping accepted", "heartbeat present", "consumer timeout set",
                      "state"):
            assert rows[(joint, check)] == "PASS", (joint, check)
        assert rows[(joint, "sign and velocity")] == "SKIP"  # needs the operator
    assert all(d.nmt_state == "PRE-OPERATIONAL" and d.torque() == 0.0 for d in drives)


def test_selftest_names_a_drive_without_cst(capsys) -> None:
    name = f"cia402-exo-can-{next(_channels)}"
    drives = [Cia402DriveEmulator(1), Cia402DriveEmulator(2)]
    drives[1].node.object_dictionary[0x6502].default = 1 << 3  # profile torque only
    with DriveResponder(can.Bus(interface="virtual", channel=name), drives):
        status = exo_can.main(["selftest", "--interface", "virtual", "--channel", name,
                               "--exoskeleton", DEVICE, "--no-input", "--json"])
    report = json.loads(capsys.readouterr().out)
    assert status == 1
    (fail,) = [r for r in report["results"] if r["verdict"] == "FAIL"]
    assert fail["joint"] == "ankle" and fail["check"] == "mode supported"
    assert "set mode: 4 (profile torque)" in fail["measured"]


def test_zero_is_refused_on_cia402(capsys) -> None:
    assert exo_can.main(["zero", "--interface", "virtual", "--channel", "cia402-zero",
                         "--exoskeleton", DEVICE, "--id", "1", "--yes"]) == 2
    assert "zero is not supported on CiA 402 drives" in capsys.readouterr().err
