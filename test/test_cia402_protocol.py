"""The CiA 402 protocol core, frame by frame against the standard.

The tables below are written from CiA 402 (statusword states, controlword commands and the
transitions of the power state machine), not from exo_ros's encoder: each step feeds the
statusword a drive in that state reports and checks the bytes of the RPDO that goes out.
"""

from __future__ import annotations

import math
import struct

import pytest

from exo_ros.canbus.ak_mit import MitCommand
from exo_ros.canbus.cia402 import (
    Cia402Protocol,
    Cia402Timing,
    State,
    cia402_spec,
    state_of,
)
from exo_ros.canbus.errors import Severity, UnknownMotorIdError
from exo_ros.canbus.protocol import VALID_PROTOCOLS, get_protocol

# CiA 402 statusword of each state (bits 0-3, 5, 6; bit 4 voltage enabled, bit 9 remote set
# as drives report them), and the controlword commands (bits 7, 3..0).
STATUSWORD = {
    "not ready to switch on": 0x0200,
    "switch on disabled": 0x0250,
    "ready to switch on": 0x0231,
    "switched on": 0x0233,
    "operation enabled": 0x0237,
    "quick stop active": 0x0217,
    "fault reaction active": 0x021F,
    "fault": 0x0218,
}
SHUTDOWN, SWITCH_ON, ENABLE_OPERATION, DISABLE_VOLTAGE, FAULT_RESET = (
    0x0006, 0x0007, 0x000F, 0x0000, 0x0080)
# Power-up: (state the drive reports, controlword the standard's transition needs).
POWER_UP = [("switch on disabled", SHUTDOWN),  # transition 2
            ("ready to switch on", SWITCH_ON),  # transition 3
            ("switched on", ENABLE_OPERATION),  # transition 4
            ("operation enabled", ENABLE_OPERATION)]  # stays
RATED = 10.0  # N·m (0x6076 = 10000 mN·m)


def tpdos(node: int, statusword: int, counts: int = 0, speed: int = 0, permille: int = 0):
    return [(0x180 + node, struct.pack("<Hi", statusword, counts)),
            (0x280 + node, struct.pack("<ih", speed, permille))]


def feed(proto: Cia402Protocol, frames):
    out = None
    for arbitration_id, data in frames:
        out = proto.parse_feedback(arbitration_id, data) or out
    return out


def rpdo(frame) -> tuple[int, int, int]:
    """(cob id, controlword, target torque per mille), read with the standard's layout."""
    cw, torque = struct.unpack("<Hh", frame.data)
    return frame.arbitration_id, cw, torque


@pytest.fixture
def proto() -> Cia402Protocol:
    p = get_protocol("cia402", {1: cia402_spec(rated_torque_nm=RATED, peak_torque_nm=30.0),
                                2: cia402_spec(rated_torque_nm=RATED, peak_torque_nm=30.0)})
    assert isinstance(p, Cia402Protocol)
    p.set_max_torque(1, 20.0)
    return p


def test_registered_and_statusword_table() -> None:
    assert "cia402" in VALID_PROTOCOLS
    for name, sw in STATUSWORD.items():
        assert state_of(sw).value == name
        assert state_of(sw | 0x0C80).value == name  # warning, target reached, limit: ignored
    assert state_of(0x0001) is State.UNKNOWN


def test_power_up_sequence_frame_by_frame(proto: Cia402Protocol) -> None:
    # Before any statusword nothing is assumed: disable voltage, zero torque.
    assert rpdo(proto.enable_frames(1)[0]) == (0x201, DISABLE_VOLTAGE, 0)
    for state, controlword in POWER_UP:
        assert feed(proto, tpdos(1, STATUSWORD[state])).severity is Severity.OK
        (frame,) = proto.enable_frames(1)
        assert rpdo(frame) == (0x201, controlword, 0), state
        assert frame.expects_reply
    # Enabled: the torque goes out, per mille of the rated torque.
    cmd = proto.command_frame(1, MitCommand(0.0, 0.0, 0.0, 0.0, 2.5))
    assert rpdo(cmd.frame) == (0x201, ENABLE_OPERATION, 250) and cmd.clamped == ()
    # One SYNC per round, and the host's heartbeat (NMT operational) when due.
    frames = proto.cycle_frames(0.0)
    assert [(f.arbitration_id, f.data) for f in frames] == [(0x080, b""), (0x77F, b"\x05")]
    assert [(f.arbitration_id, f.data) for f in proto.cycle_frames(0.01)] == [(0x080, b"")]
    # Disable: shutdown (transition 8, power stage off), zero torque.
    assert rpdo(proto.disable_frames(1)[0]) == (0x201, SHUTDOWN, 0)
    assert rpdo(proto.command_frame(1, MitCommand(0.0, 0.0, 0.0, 0.0, 2.5)).frame) == (
        0x201, SHUTDOWN, 0)


def test_no_torque_until_operation_enabled(proto: Cia402Protocol) -> None:
    proto.enable_frames(1)
    for state in ("switch on disabled", "ready to switch on", "switched on"):
        feed(proto, tpdos(1, STATUSWORD[state]))
        assert rpdo(proto.command_frame(1, MitCommand(0.0, 0.0, 0.0, 0.0, 5.0)).frame)[2] == 0


@pytest.mark.parametrize("state", ["quick stop active", "not ready to switch on",
                                   "fault reaction active"])
def test_other_states_are_left_through_switch_on_disabled(proto, state) -> None:
    proto.enable_frames(1)
    feed(proto, tpdos(1, STATUSWORD[state]))
    assert rpdo(proto.enable_frames(1)[0])[1] == DISABLE_VOLTAGE


def test_fault_reset_only_on_request_and_one_edge(proto: Cia402Protocol) -> None:
    proto.enable_frames(1)
    fb = feed(proto, tpdos(1, STATUSWORD["fault"]))
    assert fb.severity is Severity.FATAL and fb.error_code == STATUSWORD["fault"]
    for _ in range(3):  # never automatic
        assert rpdo(proto.enable_frames(1)[0])[1] == DISABLE_VOLTAGE
    proto.request_fault_reset()
    assert not proto.reset_pending(2)  # only drives in FAULT get the edge
    assert rpdo(proto.enable_frames(1)[0])[1] == FAULT_RESET  # rising edge of bit 7
    assert rpdo(proto.enable_frames(1)[0])[1] == DISABLE_VOLTAGE  # once per request
    feed(proto, tpdos(1, STATUSWORD["switch on disabled"]))  # transition 15
    assert rpdo(proto.enable_frames(1)[0])[1] == SHUTDOWN


def test_leaving_operation_enabled_is_fatal(proto: Cia402Protocol) -> None:
    proto.enable_frames(1)
    for state, _ in POWER_UP:
        assert feed(proto, tpdos(1, STATUSWORD[state])).severity is Severity.OK
    fb = feed(proto, tpdos(1, STATUSWORD["switch on disabled"]))
    assert fb.severity is Severity.FATAL
    assert "left operation enabled" in proto.fault_description(1, fb.error_code)


def test_scaling_and_host_side_impedance(proto: Cia402Protocol) -> None:
    spec = proto.spec(1)
    cpr = spec.counts_per_rad
    proto.enable_frames(1)
    fb = feed(proto, tpdos(1, STATUSWORD["operation enabled"], counts=round(1.0 * cpr),
                           speed=round(-2.0 * cpr), permille=-150))
    assert fb.position == pytest.approx(1.0, abs=1 / cpr)
    assert fb.velocity == pytest.approx(-2.0, abs=1 / cpr)
    assert fb.torque == pytest.approx(-1.5)
    assert fb.temperature_c is None  # the drive guards its own temperature (EMCY + FAULT)
    # tau = t_ff + kp (p_des - p) + kd (v_des - v), on the reading above.
    cmd = MitCommand(p_des=1.5, v_des=0.0, kp=4.0, kd=0.5, t_ff=1.0)
    expected = 1.0 + 4.0 * (1.5 - fb.position) + 0.5 * (0.0 - fb.velocity)
    assert rpdo(proto.command_frame(1, cmd).frame)[2] == round(expected / RATED * 1000)
    # Never above 0x6072 as configured (20 N·m here): clamped and reported.
    big = proto.command_frame(1, MitCommand(0.0, 0.0, 0.0, 0.0, 25.0))
    assert rpdo(big.frame)[2] == 2000 and big.clamped == ("t_ff",)
    assert rpdo(proto.command_frame(1, MitCommand(0.0, 0.0, 0.0, 0.0, -math.inf)).frame)[2] == 0


def test_feedback_needs_both_tpdos_of_the_pair(proto: Cia402Protocol) -> None:
    tp1, tp2 = tpdos(2, STATUSWORD["switch on disabled"])
    assert proto.parse_feedback(*tp1) is None
    assert proto.parse_feedback(*tp2).motor_id == 2
    assert proto.parse_feedback(*tp2) is None  # a lone TPDO2 is not a new reply
    assert proto.parse_feedback(0x183, tp1[1]) is None  # not configured
    assert proto.parse_feedback(0x181, b"\x00") is None  # malformed


def test_emcy_heartbeat_and_restart_are_drive_faults(proto: Cia402Protocol) -> None:
    proto.mark_configured(1, now=0.0)
    proto.mark_configured(2, now=0.0)
    assert proto.observe(0x701, b"\x05", 0.1) and proto.observe(0x702, b"\x05", 0.1)
    assert proto.drive_faults(0.2) == []
    assert proto.drive_faults(0.26)[0][0] == 1  # > 150 ms without node 1's heartbeat...
    assert proto.drive_faults(0.26)[0][1:2] == ("lost",)
    assert "heartbeat lost" in proto.drive_faults(0.26)[0][2]
    proto.observe(0x701, b"\x05", 0.26)
    proto.observe(0x702, b"\x05", 0.26)
    assert proto.observe(0x081, struct.pack("<HB5s", 0x4310, 0x09, b""), 0.27)
    assert proto.drive_faults(0.27) == [(1, "emcy", "EMCY 0x4310 (excess temperature drive), "
                                                    "error register 0x09")]
    proto.clear_faults()
    proto.observe(0x082, struct.pack("<HB5s", 0x0000, 0x00, b""), 0.28)  # error reset: none
    assert proto.drive_faults(0.28) == []
    proto.observe(0x702, b"\x00", 0.29)  # boot-up: the drive restarted
    assert "boot-up" in proto.drive_faults(0.29)[0][2]
    assert not proto.observe(0x181, b"\x00" * 6, 0.3)  # a TPDO is feedback, not an event


def test_configuration_is_checked() -> None:
    spec = cia402_spec(rated_torque_nm=RATED, peak_torque_nm=30.0)
    with pytest.raises(TypeError):
        Cia402Protocol({1: object()})  # type: ignore[dict-item]
    with pytest.raises(ValueError, match="node id"):
        Cia402Protocol({128: spec})
    with pytest.raises(ValueError, match="host"):
        Cia402Protocol({0x7F: spec})
    with pytest.raises(ValueError, match="disable the watchdog"):
        Cia402Timing(host_timeout_ms=0)
    with pytest.raises(ValueError, match="per-mille"):
        cia402_spec(rated_torque_nm=0.1, peak_torque_nm=30.0)
    with pytest.raises(ValueError, match="mode"):
        cia402_spec(rated_torque_nm=RATED, peak_torque_nm=30.0, mode=8)
    with pytest.raises(UnknownMotorIdError):
        Cia402Protocol({1: spec}).enable_frames(2)
    filters = Cia402Protocol({5: spec}).can_filters()
    assert sorted(f["can_id"] for f in filters) == [0x085, 0x185, 0x285, 0x585, 0x705]
