"""Protocol abstraction: frames, feedback parsing, filters, registry, and a virtual-bus loop."""

from __future__ import annotations

import ast
import pathlib
import subprocess
import sys

import can
import pytest

from exo_ros.canbus import protocol as protocol_module
from exo_ros.canbus.ak_mit import (
    MitCommand,
    MitReply,
    SpecialFrame,
    encode_command,
    encode_reply,
    special_frame_data,
)
from exo_ros.canbus.emulator import AkMotorEmulator
from exo_ros.canbus.errors import CanbusError, Severity, UnknownMotorIdError, UnknownProtocolError
from exo_ros.canbus.protocol import (
    PROTOCOLS,
    VALID_PROTOCOLS,
    AkMitProtocol,
    CommandFrame,
    Feedback,
    Frame,
    MotorProtocol,
    get_protocol,
    protocol_class,
    to_message,
)
from exo_ros.canbus.specs import motor_spec

AK80_9 = motor_spec("AK80-9")
AK60_6 = motor_spec("AK60-6")
CANBUS_DIR = pathlib.Path(protocol_module.__file__).parent
REPO = CANBUS_DIR.parent.parent


@pytest.fixture
def proto() -> AkMitProtocol:
    """Two motors of different models, replies on master id 0 or on their own id."""
    return AkMitProtocol({1: AK80_9, 2: AK60_6})


def _reply(motor_id: int, spec: object = AK80_9, dlc: int = 8, error: int = 0) -> bytes:
    return encode_reply(MitReply(motor_id, 1.0, -2.0, 3.0, 30.0, error), spec, dlc)  # type: ignore[arg-type]


# ----- frames -----------------------------------------------------------------------------------

@pytest.mark.parametrize(("method", "code", "expects_reply"), [
    ("enable_frames", 0xFC, True), ("disable_frames", 0xFD, False), ("zero_frames", 0xFE, False),
    ("state_request_frames", 0xFC, True),
])
def test_special_frames_to_the_driver_id(proto: AkMitProtocol, method: str, code: int,
                                         expects_reply: bool) -> None:
    """Special frames go to the driver id, standard 11-bit, 8 bytes."""
    frames = getattr(proto, method)(2)
    assert frames == (Frame(2, b"\xff" * 7 + bytes((code,)), False, expects_reply),)


def test_command_frame_uses_that_motors_spec(proto: AkMitProtocol) -> None:
    """Each id encodes with its own ranges; clamps are passed on."""
    cmd = MitCommand(0.5, 1.0, 20.0, 0.5, 16.0)  # 16 N·m: fine for AK80-9, clamped on AK60-6
    f1 = proto.command_frame(1, cmd)
    f2 = proto.command_frame(2, cmd)
    assert f1 == CommandFrame(Frame(1, encode_command(cmd, AK80_9).data, False, True), ())
    assert f2.frame.data == encode_command(cmd, AK60_6).data
    assert f2.clamped == ("t_ff",)
    assert f2.frame.arbitration_id == 2


def test_unknown_motor_id_is_a_named_error(proto: AkMitProtocol) -> None:
    """Asking for an unconfigured motor names it and the configured ones."""
    for call in (lambda: proto.enable_frames(7), lambda: proto.zero_frames(7),
                 lambda: proto.command_frame(7, MitCommand(0, 0, 0, 0, 0)),
                 lambda: proto.can_filters([7])):
        with pytest.raises(UnknownMotorIdError, match=r"7.*\[1, 2\]"):
            call()


def test_constructor_validation() -> None:
    """Ids must fit in D0; the master id cannot be a motor; specs must be specs."""
    with pytest.raises(ValueError):
        AkMitProtocol({})
    with pytest.raises(ValueError, match=r"1\.\.255"):
        AkMitProtocol({256: AK80_9})
    with pytest.raises(ValueError, match=r"1\.\.255"):
        AkMitProtocol({0: AK80_9})
    with pytest.raises(ValueError, match="master_id"):
        AkMitProtocol({1: AK80_9}, master_id=1)
    with pytest.raises(TypeError):
        AkMitProtocol({1: "AK80-9"})  # type: ignore[dict-item]


# ----- feedback ---------------------------------------------------------------------------------

def test_parse_feedback_on_master_and_driver_id(proto: AkMitProtocol) -> None:
    """D0 names the motor; the reply may come on id 0 or on the driver's own id."""
    for arb in (0, 1):
        fb = proto.parse_feedback(arb, _reply(1))
        assert isinstance(fb, Feedback)
        assert fb.motor_id == 1
        assert fb.position == pytest.approx(1.0, abs=AK80_9.p_lsb)
        assert fb.velocity == pytest.approx(-2.0, abs=AK80_9.v_lsb)
        assert fb.torque == pytest.approx(3.0, abs=AK80_9.t_lsb)
        assert fb.temperature_c == 30.0
        assert (fb.error_code, fb.severity) == (0, Severity.OK)
    fb2 = proto.parse_feedback(0, bytearray(_reply(2, AK60_6)))
    assert fb2 is not None and fb2.motor_id == 2
    assert fb2.torque == pytest.approx(3.0, abs=AK60_6.t_lsb)  # decoded with the AK60-6 range


@pytest.mark.parametrize(("arb", "data", "extended"), [
    (0, _reply(9), False),  # a motor we do not drive
    (0x123, _reply(1), False),  # foreign arbitration id
    (0, _reply(1), True),  # extended frame
    (2, _reply(1), False),  # on driver id 2 but D0 says motor 1
    (0, _reply(1)[:7], False),  # DLC 7
    (0, b"", False),
    (0, _reply(1) + b"\x00", False),
    (1, special_frame_data(SpecialFrame.ENTER_MOTOR_MODE), False),  # our own enter, echoed
])
def test_parse_feedback_rejects_foreign_and_malformed(proto: AkMitProtocol, arb: int,
                                                      data: bytes, extended: bool) -> None:
    """None (to be counted by the caller), never an exception, never a wrong motor."""
    assert proto.parse_feedback(arb, data, extended) is None


def test_special_echo_rejected_even_for_motor_255() -> None:
    """D0 = 0xFF is a valid id, but FF×7 + code is a special frame, not a reply."""
    proto = AkMitProtocol({255: AK80_9})
    assert proto.parse_feedback(0, special_frame_data(SpecialFrame.SET_ZERO)) is None
    assert proto.parse_feedback(0, _reply(255)) is not None


def test_parse_feedback_severity_and_dlc6(proto: AkMitProtocol) -> None:
    """Error codes arrive classified; DLC 6 means 'not reported'."""
    fb = proto.parse_feedback(0, _reply(1, error=5))
    assert fb is not None and (fb.error_code, fb.severity) == (5, Severity.FATAL)
    fb = proto.parse_feedback(0, _reply(1, error=4))
    assert fb is not None and fb.severity is Severity.NONFATAL
    fb = proto.parse_feedback(0, _reply(1, dlc=6))
    assert fb is not None
    assert (fb.temperature_c, fb.error_code, fb.severity) == (None, None, Severity.OK)


def test_master_id_only_mode() -> None:
    """With driver-id replies off, only the master id passes (safe with echoed commands)."""
    proto = AkMitProtocol({1: AK80_9}, master_id=0x10, accept_driver_id_replies=False)
    assert proto.master_id == 0x10
    assert proto.parse_feedback(0x10, _reply(1)) is not None
    assert proto.parse_feedback(1, _reply(1)) is None
    assert proto.parse_feedback(0, _reply(1)) is None
    assert proto.can_filters() == [{"can_id": 0x10, "can_mask": 0x7FF, "extended": False},
                                   {"can_id": 0x2901, "can_mask": 0x1FFFFFFF, "extended": True}]


# ----- filters ----------------------------------------------------------------------------------

def test_can_filters_exact_standard_ids(proto: AkMitProtocol) -> None:
    """Exact 11-bit matches for the master id and our driver ids, and exact 29-bit matches for
    the V3 reply ids of our motors (both forms, whatever the firmware: a motor in the other
    profile must reach the host to be named), nothing else."""
    assert proto.can_filters() == [
        {"can_id": 0, "can_mask": 0x7FF, "extended": False},
        {"can_id": 1, "can_mask": 0x7FF, "extended": False},
        {"can_id": 2, "can_mask": 0x7FF, "extended": False},
        {"can_id": 0x2901, "can_mask": 0x1FFFFFFF, "extended": True},
        {"can_id": 0x2902, "can_mask": 0x1FFFFFFF, "extended": True},
    ]
    assert [f["can_id"] for f in proto.can_filters([2])] == [0, 2, 0x2902]


def test_can_filters_work_on_a_python_can_bus(proto: AkMitProtocol) -> None:
    """The filter dicts are accepted by python-can and pass only our ids."""
    channel = "exo_ros_filter_test"
    with can.Bus(interface="virtual", channel=channel, can_filters=proto.can_filters()) as rx, \
            can.Bus(interface="virtual", channel=channel) as tx:
        for arb, ext in ((0x05, False), (0x01, False), (0x100, False), (0x00, False),
                         (0x02, False), (0x01, True), (0x401, False)):
            tx.send(can.Message(arbitration_id=arb, data=_reply(1), is_extended_id=ext))
        got = []
        while (msg := rx.recv(timeout=0.05)) is not None:
            got.append((msg.arbitration_id, msg.is_extended_id))
    assert got == [(0x01, False), (0x00, False), (0x02, False)]


# ----- registry ---------------------------------------------------------------------------------

def test_registry_lookup() -> None:
    """The config string selects the class; positional and keyword args are passed on."""
    assert VALID_PROTOCOLS == frozenset(PROTOCOLS) == {"ak_mit", "cia402"}
    assert protocol_class("ak_mit") is AkMitProtocol
    p = get_protocol("ak_mit", {3: AK80_9}, master_id=5)
    assert isinstance(p, MotorProtocol) and isinstance(p, AkMitProtocol)
    assert p.name == "ak_mit"
    assert p.motor_ids == (3,)
    assert p.master_id == 5


@pytest.mark.parametrize("name", ["ak_servo", "AK_MIT ", "", None])
def test_unknown_protocol_quotes_name_and_lists_valid(name: str) -> None:
    """A typo in the config fails with the name and the valid choices."""
    with pytest.raises(UnknownProtocolError) as info:
        get_protocol(name, {1: AK80_9})
    assert repr(name) in str(info.value)
    assert "ak_mit" in str(info.value)
    assert isinstance(info.value, CanbusError)


def test_registry_is_lazy_and_wraps_import_errors(monkeypatch: pytest.MonkeyPatch) -> None:
    """Entries are strings, imported only when chosen; a missing module is a domain error."""
    assert all(isinstance(m, str) and isinstance(c, str) for m, c in PROTOCOLS.values())
    monkeypatch.setitem(PROTOCOLS, "odrive_cansimple",
                        ("exo_ros.canbus._no_such_module", "ODriveProtocol"))
    with pytest.raises(UnknownProtocolError, match=r"odrive_cansimple.*could not be loaded"):
        get_protocol("odrive_cansimple")
    monkeypatch.setitem(PROTOCOLS, "not_a_protocol", ("exo_ros.canbus.ak_mit", "MitCommand"))
    with pytest.raises(UnknownProtocolError, match="not a MotorProtocol"):
        get_protocol("not_a_protocol")


def test_to_message() -> None:
    """One-line bridge to python-can, preserving id, data and id type."""
    msg = to_message(Frame(0x12, b"\x01\x02", True))
    assert isinstance(msg, can.Message)
    assert (msg.arbitration_id, bytes(msg.data), msg.is_extended_id, msg.dlc) == (
        0x12, b"\x01\x02", True, 2)


# ----- end to end on a virtual bus --------------------------------------------------------------

def test_host_and_emulator_on_a_virtual_bus() -> None:
    """Enable, command, feedback and disable through real python-can messages."""
    proto = AkMitProtocol({1: AK80_9, 2: AK60_6})
    motors = {1: AkMotorEmulator(1, AK80_9), 2: AkMotorEmulator(2, AK60_6, reply_dlc=6)}
    motors[2].set_state(0.25, 0.0, 0.0)
    channel = "exo_ros_e2e_test"
    with can.Bus(interface="virtual", channel=channel, can_filters=proto.can_filters()) as host, \
            can.Bus(interface="virtual", channel=channel) as plant:

        def exchange(frames: tuple[Frame, ...], now: float) -> list[Feedback]:
            for frame in frames:
                host.send(to_message(frame))
            while (msg := plant.recv(timeout=0.01)) is not None:
                for emu in motors.values():
                    if emu.accepts(msg.arbitration_id, msg.is_extended_id):
                        data = emu.handle(bytes(msg.data), now)
                        if data is not None:
                            plant.send(can.Message(arbitration_id=emu.reply_arbitration_id,
                                                   data=data, is_extended_id=False))
            out = []
            while (msg := host.recv(timeout=0.01)) is not None:
                fb = proto.parse_feedback(msg.arbitration_id, bytes(msg.data),
                                          msg.is_extended_id)
                assert fb is not None
                out.append(fb)
            return out

        cmd = MitCommand(0.0, 0.0, 0.0, 0.0, 2.0)
        assert exchange((proto.command_frame(1, cmd).frame,), 0.0) == []  # silent before enter
        fbs = exchange(proto.enable_frames(1) + proto.enable_frames(2), 0.0)
        assert sorted(f.motor_id for f in fbs) == [1, 2]
        by_id = {f.motor_id: f for f in fbs}
        assert by_id[2].position == pytest.approx(0.25, abs=AK60_6.p_lsb)
        assert by_id[2].temperature_c is None and by_id[1].temperature_c == 25.0
        fbs = exchange((proto.command_frame(1, cmd).frame,), 0.001)
        assert [f.motor_id for f in fbs] == [1]
        assert motors[1].torque(0.0, 0.0) == pytest.approx(2.0, abs=AK80_9.t_lsb)
        assert exchange(proto.disable_frames(1), 0.002) == []
        assert motors[1].torque(0.0, 0.0) == 0.0


# ----- import hygiene ---------------------------------------------------------------------------

def test_canbus_imports_only_stdlib_and_python_can() -> None:
    """The core stays ROS-free and numpy-free (1 kHz path), checked on the source. PyYAML
    only as a lazy import inside a function (the homing record's file I/O, off the cycle),
    and so canopen (CiA 402 drives' SDO configuration at configure, off the cycle).
    Which exo_ros modules canbus may import is test_layers' table (the wire format only lower
    layers; the bus I/O also safety; the supervisor the domain below it).
    """
    allowed = set(sys.stdlib_module_names) | {"can", "exo_ros"}
    for path in sorted(CANBUS_DIR.glob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        lazy = {id(n) for f in ast.walk(tree)
                if isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef))
                for n in ast.walk(f)}
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            for name in names:
                ok = allowed | ({"yaml", "canopen"} if id(node) in lazy else set())
                assert name.split(".")[0] in ok, f"{path.name} imports {name}"


def test_import_does_not_load_python_can() -> None:
    """python-can is imported only when a message is built (no ROS: test_core_no_ros.py)."""
    code = ("import sys, exo_ros; before = 'can' in sys.modules; "
            "import exo_ros.canbus, exo_ros.canbus.emulator; "
            "print('can' in sys.modules and not before)")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True,
                         check=True, timeout=60)
    assert out.stdout.split() == ["False"]
