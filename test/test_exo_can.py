"""`exo_can` in-process against emulated AK motors on a python-can virtual bus, and on log files.

Expected numbers are computed with the manual's formula ``x = x_int (x_max - x_min) / (2**bits - 1)
+ x_min`` from hand-chosen integers, not with the codec under test.
"""

import io
import json
import logging
import math
import sys
import threading
import time
import uuid

import can
import pytest
from can_fixtures import EmulatedMotors

from exo_ros.canbus.ak_mit import MitCommand, SpecialFrame, encode_command, special_frame_data
from exo_ros.canbus.frame_classifier import (
    FrameDecoder,
    FrameKind,
    MotorInfo,
    format_ids,
    parse_ids,
)
from exo_ros.canbus.specs import motor_spec
from exo_ros.cli import exo_can

KNEE = motor_spec("AK70-10")  # id 1 in config/exoskeleton.yaml
ANKLE = motor_spec("AK60-6")  # id 2
ENTER = special_frame_data(SpecialFrame.ENTER_MOTOR_MODE)
EXIT = special_frame_data(SpecialFrame.EXIT_MOTOR_MODE)
ZERO = special_frame_data(SpecialFrame.SET_ZERO)


def lin(x_int, lo, hi, bits):
    return x_int * (hi - lo) / ((1 << bits) - 1) + lo


def quantised_position(p):
    return lin(round((p + 12.5) * 65535 / 25.0), -12.5, 12.5, 16)


@pytest.fixture
def channel():
    return f"exo-can-{uuid.uuid4().hex[:8]}"


@pytest.fixture
def motors(channel):
    m = EmulatedMotors(channel, {1: KNEE, 2: ANKLE})
    yield m
    m.close()


def bus_args(channel):
    return ["--interface", "virtual", "--channel", channel]


def one_error_line(err):
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("exo_can: error: ")
    return lines[0]


# ----- scan -----------------------------------------------------------------------------------

def test_scan_finds_ids_1_and_2_not_3(motors, channel, capsys):
    motors.positions[1] = 0.5
    motors.positions[2] = -0.25
    motors.emulators[1].temperature_override_c = 42.0
    motors.emulators[2].error_code = 4  # under-voltage
    rc = exo_can.main(["scan", *bus_args(channel), "--ids", "1-3", "--timeout", "0.05"])
    out = capsys.readouterr().out
    assert rc == 0, out
    rows = {int(line.split()[0]): line for line in out.splitlines() if line[:4].strip().isdigit()}
    assert sorted(rows) == [1, 2]
    assert "knee" in rows[1] and "AK70-10" in rows[1]
    p1 = quantised_position(0.5)
    assert f"{p1:+.4f} rad ({math.degrees(p1):+.2f}°)" in rows[1]
    assert "42 °C" in rows[1] and rows[1].endswith("NONE")
    assert "ankle" in rows[2] and f"{quantised_position(-0.25):+.4f} rad" in rows[2]
    assert "25 °C" in rows[2] and rows[2].endswith("UNDER_VOLTAGE")
    assert "no reply: 3" in out
    assert "2 of 3 ids answered" in out
    time.sleep(0.05)  # the responder handles the exit frames asynchronously
    # enter, a zero-torque command, exit; and the motors are left out of motor mode
    sent = motors.frames_to(1)
    assert sent[0] == ENTER and sent[-1] == EXIT and len(sent) == 3
    cmd = exo_can.FrameDecoder({1: MotorInfo("knee", KNEE)}).decode(1, sent[1]).command
    assert (cmd.kp, cmd.kd) == (0.0, 0.0) and abs(cmd.t_ff) <= KNEE.t_lsb
    assert motors.frames_to(3) == [ENTER, EXIT]  # silent id: no command, but exit anyway
    assert not any(e.motor_mode for e in motors.emulators.values())


def test_scan_nothing_answers_exits_1_with_hint(channel, capsys):
    rc = exo_can.main(["scan", *bus_args(channel), "--ids", "1,2", "--timeout", "0.02"])
    out = capsys.readouterr().out
    assert rc == 1
    assert "no reply: 1-2 (device file: knee (id 1), ankle (id 2))" in out
    for hint in ("power", "wiring", "bitrate", "MIT mode"):
        assert hint in out


def test_scan_marks_assumed_model_for_unconfigured_id(channel, capsys):
    m = EmulatedMotors(channel, {5: motor_spec("AK80-9")})
    try:
        rc = exo_can.main(["scan", *bus_args(channel), "--ids", "5", "--timeout", "0.05"])
    finally:
        m.close()
    out = capsys.readouterr().out
    assert rc == 0
    assert "AK80-9?" in out


# ----- zero -----------------------------------------------------------------------------------

def test_zero_yes_sends_exactly_set_zero(motors, channel, capsys):
    motors.positions[1] = 0.3
    motors.emulators[1].set_state(0.3, 0.0)
    rc = exo_can.main(["zero", "--id", "1", "--yes", *bus_args(channel)])
    out = capsys.readouterr().out
    assert rc == 0
    time.sleep(0.05)
    assert [bytes(m.data) for m in motors.received] == [ZERO]
    assert motors.received[0].arbitration_id == 1
    assert motors.emulators[1].zero_position == pytest.approx(0.3)
    assert "knee" in out and "1 s" in out


def test_zero_without_yes_and_without_tty_refuses(motors, channel, capsys, monkeypatch):
    monkeypatch.setattr(sys, "stdin", io.StringIO("y\n"))
    rc = exo_can.main(["zero", "--id", "1", *bus_args(channel)])
    assert rc == 2
    assert "--yes" in one_error_line(capsys.readouterr().err)
    time.sleep(0.02)
    assert motors.received == []


class FakeTTY(io.StringIO):
    def isatty(self):
        return True


@pytest.mark.parametrize(("answer", "rc", "frames"), [("y\n", 0, [ZERO]), ("\n", 1, [])])
def test_zero_asks_on_a_tty(motors, channel, capsys, monkeypatch, answer, rc, frames):
    monkeypatch.setattr(sys, "stdin", FakeTTY(answer))
    assert exo_can.main(["zero", "--id", "2", *bus_args(channel)]) == rc
    assert "[y/N]" in capsys.readouterr().out
    time.sleep(0.05)
    assert motors.frames_to(2) == frames


def test_zero_refuses_while_another_host_drives_motors(motors, channel, capsys):
    stop = threading.Event()

    def driver():
        bus = can.Bus(interface="virtual", channel=channel)
        data = encode_command(MitCommand(0, 0, 0, 0, 0), KNEE).data
        while not stop.is_set():
            bus.send(can.Message(arbitration_id=1, data=data, is_extended_id=False))
            time.sleep(0.005)
        bus.shutdown()

    thread = threading.Thread(target=driver, daemon=True)
    thread.start()
    try:
        rc = exo_can.main(["zero", "--id", "1", "--yes", *bus_args(channel)])
    finally:
        stop.set()
        thread.join(1)
    assert rc == 2
    assert "busy" in one_error_line(capsys.readouterr().err)
    assert ZERO not in motors.frames_to(1)


# ----- monitor --------------------------------------------------------------------------------

def run_monitor(channel, monkeypatch, extra, traffic):
    """Run monitor in this thread while ``traffic(host_bus)`` sends once the monitor is open."""
    opened = threading.Event()
    real_open = exo_can.open_bus

    def open_and_signal(*args, **kwargs):
        bus = real_open(*args, **kwargs)
        opened.set()
        return bus

    monkeypatch.setattr(exo_can, "open_bus", open_and_signal)

    def host():
        assert opened.wait(2)
        bus = can.Bus(interface="virtual", channel=channel)
        traffic(bus)
        bus.shutdown()

    thread = threading.Thread(target=host, daemon=True)
    thread.start()
    rc = exo_can.main(["monitor", *bus_args(channel), "--duration", "0.5", *extra])
    thread.join(1)
    return rc


COMMAND = MitCommand(p_des=0.5, v_des=0.0, kp=20.0, kd=0.5, t_ff=1.0)


def bench_traffic(bus):
    for arbitration_id, data, ext in (
        (1, ENTER, False),
        (1, encode_command(COMMAND, KNEE).data, False),
        (0x123, b"\x01\x02", False),
        (0x18FF0001, bytes(8), True),
        (1, EXIT, False),
    ):
        bus.send(can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=ext))
        time.sleep(0.02)


def test_monitor_decodes_commands_replies_specials_and_marks_foreign(
        motors, channel, capsys, monkeypatch):
    motors.positions[1] = 0.25
    assert run_monitor(channel, monkeypatch, [], bench_traffic) == 0
    captured = capsys.readouterr()
    lines = captured.out.splitlines()
    specials = [ln for ln in lines if "ENTER_MOTOR_MODE" in ln or "EXIT_MOTOR_MODE" in ln]
    assert len(specials) == 2 and all("->  knee(1)" in ln for ln in specials)
    (cmd,) = [ln for ln in lines if " cmd " in ln]
    # the values after 16/12-bit quantisation: round((x - lo) (2**bits - 1) / (hi - lo))
    assert "001  ->  knee(1)" in cmd and f"p={quantised_position(0.5):+.4f} rad" in cmd
    assert f"kp={lin(round(20 * 4095 / 500), 0, 500, 12):.2f}" in cmd
    assert f"t_ff={lin(round(26 * 4095 / 50), -25, 25, 12):+.3f} N·m" in cmd
    assert "[AK70-10]" in cmd
    replies = [ln for ln in lines if " reply " in ln]
    assert len(replies) == 2  # to ENTER and to the command
    assert all("000  <-  knee(1)" in ln and "err=NONE" in ln and "T=25 °C" in ln for ln in replies)
    assert f"p={quantised_position(0.25):+.4f} rad" in replies[0]
    foreign = [ln for ln in lines if "FOREIGN" in ln]
    assert len(foreign) == 2 and all("??" in ln for ln in foreign)
    assert "123" in foreign[0] and "01 02" in foreign[0] and "not in the device file" in foreign[0]
    assert "18FF0001" in foreign[1] and "extended id" in foreign[1]
    assert "7 frames (2 special, 1 command, 2 reply, 2 foreign)" in captured.err


def test_monitor_json_lines(motors, channel, capsys, monkeypatch):
    assert run_monitor(channel, monkeypatch, ["--json"], bench_traffic) == 0
    records = [json.loads(ln) for ln in capsys.readouterr().out.splitlines()]
    kinds = [r["kind"] for r in records]
    assert kinds.count("special") == 2 and kinds.count("reply") == 2
    (cmd,) = [r for r in records if r["kind"] == "command"]
    assert cmd["direction"] == "to_motor" and cmd["joint"] == "knee" and cmd["model"] == "AK70-10"
    assert cmd["kp"] == pytest.approx(20.0, abs=KNEE.kp_lsb)
    reply = next(r for r in records if r["kind"] == "reply")
    assert reply["direction"] == "from_motor" and reply["error"] == "NONE"
    assert reply["motor_id"] == 1 and reply["arbitration_id"] == 0


def test_monitor_ctrl_c_ends_cleanly(channel, capsys, monkeypatch):
    real_open = exo_can.open_bus
    buses = []

    def open_interrupting(*args, **kwargs):
        bus = real_open(*args, **kwargs)

        def recv(timeout=None):
            raise KeyboardInterrupt

        bus.recv = recv
        buses.append(bus)
        return bus

    monkeypatch.setattr(exo_can, "open_bus", open_interrupting)
    assert exo_can.main(["monitor", *bus_args(channel)]) == 0
    assert "0 frames" in capsys.readouterr().err
    assert buses[0]._is_shutdown


# ----- decode ---------------------------------------------------------------------------------

# Hand-packed frames (big-endian fields, see can-mit-mode.md):
#   command to knee (AK70-10): p=0x9000 v=0x800 kp=0x0CC kd=0x199 t=0xA00 -> 90 00 80 00 CC 19 9A 00
#   reply of ankle (AK60-6): id 2, p=0x7000 v=0x810 t=0x7F0 T=30 err=4 -> 02 70 00 81 07 F0 1E 04
CANDUMP = """\
(1700000000.000000) vcan0 001#FFFFFFFFFFFFFFFC
(1700000000.000500) vcan0 001#90008000CC199A00
(1700000000.001000) vcan0 000#0270008107F01E04
(1700000000.001500) vcan0 123#0102
(1700000000.002000) vcan0 002#FFFFFFFFFFFFFFFD
"""


def test_decode_candump_log(tmp_path, capsys):
    log = tmp_path / "capture.log"
    log.write_text(CANDUMP)
    assert exo_can.main(["decode", str(log)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 5
    assert lines[0].startswith("  0.000000") and "ENTER_MOTOR_MODE" in lines[0]
    p = lin(0x9000, -12.5, 12.5, 16)
    assert f"p={p:+.4f} rad" in lines[1] and f"t_ff={lin(0xA00, -25, 25, 12):+.3f}" in lines[1]
    assert lines[1].startswith("  0.000500")
    assert "<-  ankle(2)" in lines[2] and "err=UNDER_VOLTAGE" in lines[2] and "T=30 °C" in lines[2]
    assert f"τ={lin(0x7F0, -15, 15, 12):+.3f} N·m" in lines[2]
    assert "FOREIGN" in lines[3] and "EXIT_MOTOR_MODE" in lines[4] and "ankle(2)" in lines[4]


def test_decode_json_fields_match_the_formula(tmp_path, capsys):
    log = tmp_path / "capture.log"
    log.write_text(CANDUMP)
    assert exo_can.main(["decode", str(log), "--json"]) == 0
    records = [json.loads(ln) for ln in capsys.readouterr().out.splitlines()]
    assert [r["kind"] for r in records] == ["special", "command", "reply", "foreign", "special"]
    cmd, reply = records[1], records[2]
    assert cmd["timestamp"] == pytest.approx(1700000000.0005)
    assert cmd["t"] == pytest.approx(0.0005, abs=1e-6)
    assert cmd["p_des"] == pytest.approx(lin(0x9000, -12.5, 12.5, 16))
    assert cmd["v_des"] == pytest.approx(lin(0x800, -50, 50, 12))
    assert cmd["kp"] == pytest.approx(lin(0x0CC, 0, 500, 12))
    assert cmd["kd"] == pytest.approx(lin(0x199, 0, 5, 12))
    assert cmd["t_ff"] == pytest.approx(lin(0xA00, -25, 25, 12))
    assert reply["motor_id"] == 2 and reply["joint"] == "ankle"
    assert reply["position"] == pytest.approx(lin(0x7000, -12.5, 12.5, 16))
    assert reply["velocity"] == pytest.approx(lin(0x810, -45, 45, 12))
    assert reply["torque"] == pytest.approx(lin(0x7F0, -15, 15, 12))
    assert reply["temperature_c"] == 30 and reply["error_code"] == 4
    assert reply["error"] == "UNDER_VOLTAGE" and reply["severity"] == "NONFATAL"
    assert records[3]["data"] == "0102" and records[3]["direction"] is None


@pytest.mark.parametrize("suffix", [".log", ".asc", ".csv", ".blf"])
def test_decode_reads_python_can_logs(tmp_path, capsys, suffix):
    path = tmp_path / f"x{suffix}"
    with can.Logger(str(path)) as logger:
        for i, (arbitration_id, data) in enumerate(
                ((2, ENTER), (0, bytes.fromhex("0270008107F01E04")), (0x7FF, b"\xaa"))):
            logger(can.Message(timestamp=100.0 + i * 0.001, arbitration_id=arbitration_id,
                               data=data, is_extended_id=False))
    assert exo_can.main(["decode", str(path), "--json"]) == 0
    records = [json.loads(ln) for ln in capsys.readouterr().out.splitlines()]
    assert [r["kind"] for r in records] == ["special", "reply", "foreign"]
    assert records[1]["error"] == "UNDER_VOLTAGE"


def test_decode_bad_files_exit_2(tmp_path, capsys):
    assert exo_can.main(["decode", str(tmp_path / "missing.log")]) == 2
    assert "missing.log" in one_error_line(capsys.readouterr().err)
    garbage = tmp_path / "garbage.log"
    garbage.write_text("(1.0) vcan0 001#FFFFFFFFFFFFFFFC\nthis is not candump\n")
    assert exo_can.main(["decode", str(garbage)]) == 2
    captured = capsys.readouterr()
    assert "garbage.log" in one_error_line(captured.err) and "after 1 frames" in captured.err


# ----- bus and configuration errors -----------------------------------------------------------

@pytest.mark.parametrize("command", [["scan"], ["monitor", "--duration", "0.1"],
                                     ["zero", "--id", "1", "--yes"]])
def test_socketcan_can0_missing_exits_2_with_one_line(capsys, command):
    rc = exo_can.main([*command, "--interface", "socketcan", "--channel", "can0"])
    captured = capsys.readouterr()
    assert rc == 2
    assert "can0" in one_error_line(captured.err)
    assert captured.out == ""


def test_default_bus_is_the_device_files_socketcan_can0(capsys):
    assert exo_can.main(["scan"]) == 2  # no CAN on the test host
    assert "socketcan:can0" in one_error_line(capsys.readouterr().err)


def test_unknown_interface_exits_2_with_one_line(capsys):
    assert exo_can.main(["monitor", "--interface", "no_such_iface", "--channel", "x"]) == 2
    assert "no_such_iface" in one_error_line(capsys.readouterr().err)


def test_invalid_device_file_exits_2_with_one_line(tmp_path, capsys):
    bad = tmp_path / "exo.yaml"
    bad.write_text("/**:\n  ros__parameters:\n    motors:\n      knee:\n        can_id: 0\n")
    assert exo_can.main(["scan", "--exoskeleton", str(bad), "--interface", "virtual"]) == 2
    assert "exo.yaml" in one_error_line(capsys.readouterr().err)


def test_help():
    """--help exits 0 (that exo_can imports no ROS: test_core_no_ros.py)."""
    with pytest.raises(SystemExit) as exc:
        exo_can.main(["--help"])
    assert exc.value.code == 0


# ----- pure helpers ---------------------------------------------------------------------------

def test_parse_and_format_ids():
    assert parse_ids("1-3, 7,5") == [1, 2, 3, 5, 7]
    assert format_ids([1, 2, 3, 5, 7, 8]) == "1-3, 5, 7-8"
    for bad in ("0-2", "3-1", "x", "", "1-300"):
        with pytest.raises(ValueError):
            parse_ids(bad)


def test_decoder_replies_on_the_driver_id():
    dec = FrameDecoder({1: MotorInfo("knee", KNEE)})
    reply = bytes.fromhex("0180008008001900")  # D0 = 1, on arbitration id 1
    first = dec.decode(1, reply)
    assert first.kind is FrameKind.REPLY and first.note == "on the driver id"
    assert first.motor_id == 1 and first.direction == "from_motor"
    assert dec.decode(0, reply).note == ""  # on the master id: no ambiguity
    dec.decode(1, EXIT)  # no reply follows an exit: the same bytes are then a command
    assert dec.decode(1, reply).kind is FrameKind.COMMAND
    dec.decode(1, ENTER)
    assert dec.decode(1, reply).kind is FrameKind.REPLY


def test_decoder_fallback_model_decodes_unconfigured_ids():
    data = encode_command(COMMAND, motor_spec("AK80-9")).data
    assert FrameDecoder({}).decode(9, data).kind is FrameKind.FOREIGN
    frame = FrameDecoder({}, fallback=motor_spec("AK80-9")).decode(9, data)
    assert frame.kind is FrameKind.COMMAND and frame.motor.model == "AK80-9?"
    assert frame.command.kp == pytest.approx(20.0, abs=0.07)


def test_open_failure_is_one_line_and_python_can_logs_nothing(monkeypatch, caplog):
    """python-can logs its own "Could not access SocketCAN device" record before raising
    (seen on a kernel with CAN, in the VM); that record would be a second error line."""
    from exo_ros.canbus import bus as bus_module

    def logging_failure(**kwargs):
        logging.getLogger("can.interfaces.socketcan.socketcan").error(
            "Could not access SocketCAN device %s", kwargs["channel"])
        raise OSError(19, "No such device")

    monkeypatch.setattr(can, "Bus", logging_failure)
    caplog.set_level(logging.DEBUG)
    with pytest.raises(bus_module.BusOpenError, match="cannot open CAN bus socketcan:can0"):
        bus_module.open_bus("socketcan", "can0")
    assert not [r for r in caplog.records if r.name.startswith("can")], caplog.text
    assert logging.getLogger("can").level == logging.NOTSET  # restored


# ----- V3 firmware frames (extended ids) ------------------------------------------------------

KNEE_V3 = motor_spec("AK80-9", "v3")  # AK70-10 has no published V3 ranges


def test_decoder_reads_v3_commands_replies_and_set_origin():
    from exo_ros.canbus import ak_v3
    from exo_ros.canbus.ak_mit import MitReply
    from exo_ros.canbus.frame_classifier import format_frame, frame_to_json

    dec = FrameDecoder({1: MotorInfo("knee", KNEE_V3)})
    cmd = dec.decode(ak_v3.command_id(1), ak_v3.encode_command(COMMAND, KNEE_V3).data,
                     is_extended_id=True)
    assert cmd.kind is FrameKind.COMMAND and cmd.motor_id == 1 and cmd.direction == "to_motor"
    assert cmd.command.kp == pytest.approx(COMMAND.kp, abs=0.1)
    assert cmd.command.t_ff == pytest.approx(COMMAND.t_ff, abs=0.05)
    raw = ak_v3.encode_reply(MitReply(1, math.radians(90.0), 0.0, 1.0, 31.0,
                                      ak_v3.V3Error.UNDER_VOLTAGE), KNEE_V3)
    reply = dec.decode(ak_v3.reply_id(1), raw, is_extended_id=True)
    assert reply.kind is FrameKind.REPLY and reply.motor.joint == "knee"
    assert math.degrees(reply.reply.position) == pytest.approx(90.0, abs=0.1)
    assert reply.reply.temperature_c == pytest.approx(31.0)
    line = format_frame(reply, 0.0)
    assert "00002901" in line and "err=UNDER_VOLTAGE" in line  # V3's code 4, not legacy's
    assert frame_to_json(reply, 0.0)["firmware"] == "v3"
    origin = dec.decode(ak_v3.set_origin_id(1), ak_v3.SET_ORIGIN_DATA, is_extended_id=True)
    assert origin.kind is FrameKind.SPECIAL and origin.special is SpecialFrame.SET_ZERO


def test_decoder_names_a_firmware_mismatch():
    from exo_ros.canbus import ak_v3

    legacy = FrameDecoder({1: MotorInfo("knee", KNEE)})
    frame = legacy.decode(ak_v3.reply_id(1), bytes(8), is_extended_id=True)
    assert frame.kind is FrameKind.FOREIGN and "motors.knee.firmware: v3" in frame.note
    v3 = FrameDecoder({1: MotorInfo("knee", KNEE_V3)})
    std = v3.decode(1, encode_command(COMMAND, KNEE).data)
    assert std.kind is FrameKind.FOREIGN and "firmware v3" in std.note
    other = v3.decode(0x1234567, bytes(8), is_extended_id=True)
    assert other.kind is FrameKind.FOREIGN
