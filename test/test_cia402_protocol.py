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
    controlword_name,
    emcy_description,
    name_frame,
    next_controlword,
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


# ----- from the mutants (issue 23): every row of the tables, the boundaries, what is refused ----

ALL_STATES = [State(name) for name in STATUSWORD] + [State.UNKNOWN]
#: The standard's transitions (CiA 402 figure "state machine"): toward OPERATION ENABLED and
#: toward no torque, per state; FAULT gets disable voltage unless a reset was asked.
TOWARD_ENABLED = {"switch on disabled": SHUTDOWN, "ready to switch on": SWITCH_ON,
                  "switched on": ENABLE_OPERATION, "operation enabled": ENABLE_OPERATION}
TOWARD_DISABLED = {"ready to switch on": SHUTDOWN, "switched on": SHUTDOWN,
                   "operation enabled": SHUTDOWN}


@pytest.mark.parametrize("state", ALL_STATES, ids=lambda s: s.value)
def test_next_controlword_is_the_standards_transition_from_every_state(state: State) -> None:
    for enable, table in ((True, TOWARD_ENABLED), (False, TOWARD_DISABLED)):
        want = DISABLE_VOLTAGE if state is State.FAULT else table.get(state.value,
                                                                      DISABLE_VOLTAGE)
        assert next_controlword(state, enable=enable) == want, (state, enable)
        reset = FAULT_RESET if state is State.FAULT else want  # a reset only leaves FAULT
        assert next_controlword(state, enable=enable, fault_reset=True) == reset


@pytest.mark.parametrize("name", list(STATUSWORD))
def test_a_statusword_is_read_by_its_state_bits_only(name: str) -> None:
    """Bits 0-3 and 6 decide (and bit 5 where the standard uses it): any other bit, or bit 5
    where it is a don't-care, does not change the state."""
    sw = STATUSWORD[name]
    dont_care = 0x20 if name in ("not ready to switch on", "switch on disabled",
                                 "fault reaction active", "fault") else 0x00
    assert state_of((sw ^ dont_care) | 0xFF80).value == name
    assert state_of(sw & ~0xFF90 & 0xFFFF).value == name  # bit 4 and the high byte cleared
    for bit in (0x01, 0x02, 0x04, 0x08, 0x40, 0x20 ^ dont_care):
        if bit:
            assert state_of(sw ^ bit).value != name, hex(bit)


@pytest.mark.parametrize("name", ["rated_torque_nm", "counts_per_rad", "velocity_units_per_rad_s"])
@pytest.mark.parametrize("value", [0.0, -1.0, math.nan, math.inf, True, "1"])
def test_a_scaling_that_is_not_a_finite_positive_number_is_refused(name: str, value) -> None:
    kwargs = {"rated_torque_nm": RATED, "peak_torque_nm": 30.0, name: value}
    if name == "rated_torque_nm":
        kwargs["peak_torque_nm"] = 1e-6  # the per-mille check must not be what refuses
    with pytest.raises(ValueError) as info:
        cia402_spec(**kwargs)
    assert str(info.value) == f"Cia402Spec.{name} must be a finite number > 0, got {value!r}"


def test_the_smallest_positive_scalings_and_both_modes_are_accepted() -> None:
    spec = cia402_spec(rated_torque_nm=1e-3, peak_torque_nm=1e-3, counts_per_rad=1e-9,
                       velocity_units_per_rad_s=1e-9, mode=4)
    assert (spec.rated_torque_nm, spec.counts_per_rad, spec.mode) == (1e-3, 1e-9, 4)
    assert cia402_spec(rated_torque_nm=1, peak_torque_nm=30.0, mode=10).mode == 10


def test_a_mode_other_than_the_two_torque_modes_is_refused_by_name() -> None:
    with pytest.raises(ValueError) as info:
        cia402_spec(rated_torque_nm=RATED, peak_torque_nm=30.0, mode=9)
    assert str(info.value) == ("Cia402Spec.mode must be 10 (cyclic synchronous torque) or 4 "
                               "(profile torque), got 9")


def test_the_peak_torque_may_reach_the_per_mille_range_but_not_pass_it() -> None:
    """int16 per mille of 1 N·m ends at 32.767 N·m."""
    assert cia402_spec(rated_torque_nm=1.0, peak_torque_nm=32.767).t_max == 32.767
    with pytest.raises(ValueError) as info:
        cia402_spec(rated_torque_nm=1.0, peak_torque_nm=32.768)
    assert str(info.value) == ("Cia402Spec.t_max 32.768 N·m is beyond the per-mille range of "
                               "rated_torque_nm 1.0")


def test_per_mille_rounds_and_saturates_at_the_int16_range_symmetrically() -> None:
    spec = cia402_spec(rated_torque_nm=1.0, peak_torque_nm=30.0)
    assert [spec.permille(t) for t in (0.0, 0.0004, 0.0006, -0.0006, 32.767, 40.0, -40.0)] == [
        0, 0, 1, -1, 32767, 32767, -32767]
    assert spec.torque_nm(-32767) == pytest.approx(-32.767) and spec.torque_nm(0) == 0.0
    assert cia402_spec(rated_torque_nm=4.0, peak_torque_nm=30.0).torque_nm(250) == 1.0


def test_the_drive_spec_the_driver_limits_work_in() -> None:
    spec = cia402_spec(rated_torque_nm=RATED, peak_torque_nm=30.0, counts_per_rad=1000.0,
                       max_speed_rad_s=12.0)
    assert (spec.model, spec.p_min, spec.p_max, spec.v_min, spec.v_max, spec.t_min,
            spec.t_max, spec.kp_max, spec.kd_max, spec.gear_ratio) == (
        "cia402", -4 * math.pi, 4 * math.pi, -12.0, 12.0, -30.0, 30.0, 2000.0, 50.0, 1.0)
    assert spec.velocity_units_per_rad_s == 1000.0  # the counts, unless given
    assert cia402_spec(rated_torque_nm=RATED, peak_torque_nm=30.0, counts_per_rad=1000.0,
                       velocity_units_per_rad_s=10.0).velocity_units_per_rad_s == 10.0
    default = cia402_spec(rated_torque_nm=RATED, peak_torque_nm=30.0)
    assert default.counts_per_rad == default.velocity_units_per_rad_s == 4096.0 / (2 * math.pi)
    assert (default.v_max, default.mode) == (50.0, 10)


TIMING_FIELDS = ("drive_heartbeat_ms", "drive_heartbeat_timeout_ms", "host_heartbeat_ms",
                 "host_timeout_ms")


@pytest.mark.parametrize("name", TIMING_FIELDS)
@pytest.mark.parametrize("value", [0, 10_001, True, 50.0])
def test_a_disabled_or_out_of_range_watchdog_time_is_refused(name: str, value) -> None:
    with pytest.raises(ValueError) as info:
        Cia402Timing(**{name: value})
    assert str(info.value) == (f"Cia402Timing.{name} must be an int in 1..10000 ms, got "
                               f"{value!r} (0 would disable the watchdog)")


def test_the_watchdog_times_at_their_range_ends_are_accepted() -> None:
    short = Cia402Timing(drive_heartbeat_ms=1, drive_heartbeat_timeout_ms=2,
                         host_heartbeat_ms=1, host_timeout_ms=2, host_node_id=1)
    assert (short.drive_heartbeat_ms, short.host_node_id) == (1, 1)
    long = Cia402Timing(drive_heartbeat_ms=9_999, drive_heartbeat_timeout_ms=10_000,
                        host_heartbeat_ms=9_999, host_timeout_ms=10_000, host_node_id=127)
    assert (long.host_timeout_ms, long.host_node_id) == (10_000, 127)
    assert Cia402Timing() == Cia402Timing(50, 150, 50, 150, 0x7F)


@pytest.mark.parametrize("kwargs, message", [
    ({"drive_heartbeat_ms": 150}, "drive_heartbeat_timeout_ms must exceed drive_heartbeat_ms"),
    ({"host_heartbeat_ms": 150}, "host_timeout_ms must exceed host_heartbeat_ms"),
    ({"host_node_id": 0}, "host_node_id must be in 1..127, got 0"),
    ({"host_node_id": 128}, "host_node_id must be in 1..127, got 128"),
])
def test_a_watchdog_no_longer_than_its_heartbeat_or_a_bad_host_id_is_refused(kwargs,
                                                                             message) -> None:
    with pytest.raises(ValueError) as info:
        Cia402Timing(**kwargs)
    assert str(info.value) == message


def test_the_node_ids_at_the_range_ends_and_the_refusals_by_name() -> None:
    spec = cia402_spec(rated_torque_nm=RATED, peak_torque_nm=30.0)
    proto = Cia402Protocol({127: spec, 1: spec}, timing=Cia402Timing(host_node_id=64))
    assert proto.motor_ids == (1, 127) and proto.timing.host_node_id == 64
    for node_id in (0, 128, True, 1.0):
        with pytest.raises(ValueError) as info:
            Cia402Protocol({node_id: spec})
        assert str(info.value) == f"CANopen node id must be an int in 1..127, got {node_id!r}"
    with pytest.raises(ValueError) as info:
        Cia402Protocol({64: spec}, timing=Cia402Timing(host_node_id=64))
    assert str(info.value) == "node id 64 is the host's heartbeat id"
    with pytest.raises(ValueError) as info:
        Cia402Protocol({})
    assert str(info.value) == "Cia402Protocol needs at least one node id -> Cia402Spec"
    with pytest.raises(UnknownMotorIdError) as unknown:
        proto.spec(2)
    assert str(unknown.value) == "node id 2 is not configured; configured ids: [1, 127]"


def test_the_hosts_heartbeat_goes_out_when_exactly_due(proto: Cia402Protocol) -> None:
    def heartbeat(now: float) -> bool:
        return any(f.arbitration_id == 0x77F for f in proto.cycle_frames(now))
    assert [heartbeat(t) for t in (0.0, 0.0499, 0.05, 0.0999, 0.1)] == [
        True, False, True, False, True]


def test_a_drives_heartbeat_is_lost_only_past_the_timeout(proto: Cia402Protocol) -> None:
    proto.mark_configured(1, now=0.0)
    assert proto.drive_faults(0.15) == []  # exactly 150 ms: not yet
    assert proto.drive_faults(0.2) == [(1, "lost", "heartbeat lost (200 ms, timeout 150 ms)")]
    proto.observe(0x702, b"\x05", 0.0)  # node 2 not configured: its silence is no fault
    assert [n for n, _, _ in proto.drive_faults(1.0)] == [1]


def test_heartbeat_states_read_without_the_toggle_bit(proto: Cia402Protocol) -> None:
    proto.mark_configured(1, now=0.0)
    assert proto.observe(0x701, b"\x85", 0.01) and proto.drive_faults(0.01) == []
    proto.observe(0x701, b"\x84", 0.02)  # stopped
    assert proto.drive_faults(0.02) == [(1, "lost", "NMT state stopped: left operational")]
    proto.clear_faults()
    proto.observe(0x701, b"\x7f", 0.03)  # from stopped to pre-operational: not from operational
    proto.observe(0x701, b"\x80", 0.04)  # a boot-up with the toggle bit is still a boot-up
    assert proto.drive_faults(0.04) == [(1, "lost", "boot-up: the drive restarted and lost its "
                                                    "configuration (configure again)")]


def test_an_unknown_nmt_state_is_named_by_its_number(proto: Cia402Protocol) -> None:
    proto.mark_configured(2, now=0.0)
    proto.observe(0x702, b"\x42", 0.01)
    assert proto.drive_faults(0.01) == [(2, "lost", "NMT state 0x42: left operational")]


def test_only_a_configured_drive_has_heartbeat_faults(proto: Cia402Protocol) -> None:
    proto.observe(0x701, b"\x05", 0.0)
    proto.observe(0x701, b"\x00", 0.01)  # boot-up before configure: expected
    proto.observe(0x701, b"\x04", 0.02)
    assert proto.drive_faults(5.0) == []
    assert proto.observe(0x701, b"\x05\x00", 0.03)  # a heartbeat's id, wrong length: ignored
    proto.mark_configured(1, now=0.03)
    proto.observe(0x701, b"\x00\x00", 0.04)
    assert proto.drive_faults(0.04) == []


def test_frames_that_are_not_events_or_too_short_an_emcy(proto: Cia402Protocol) -> None:
    assert not proto.observe(0x703, b"\x05", 0.0)  # node 3 is not configured
    assert not proto.observe(0x281, b"\x00" * 6, 0.0)
    assert proto.observe(0x081, b"\x10\x23", 0.0)  # an EMCY, two bytes: nothing to read
    assert proto.drive_faults(0.0) == []
    assert "EMCY" not in proto.fault_description(1, STATUSWORD["fault"])


def test_a_restarted_configuration_clears_the_faults_and_expects_operational(
        proto: Cia402Protocol) -> None:
    proto.mark_configured(1, now=0.0)
    proto.observe(0x081, struct.pack("<HB5s", 0x2310, 1, b""), 0.0)
    proto.mark_configured(1, now=0.01)
    assert proto.drive_faults(0.01) == []
    proto.observe(0x701, b"\x7f", 0.02)  # leaves operational (mark_configured: it is in it)
    assert proto.drive_faults(0.02)[0][2] == "NMT state pre-operational: left operational"


def test_a_clean_release_ends_the_heartbeat_watch(proto: Cia402Protocol) -> None:
    proto.mark_configured(1, now=0.0)
    proto.mark_configured(2, now=0.0)
    frames = proto.release_frames()
    assert [(f.arbitration_id, f.data) for f in frames] == [(0, b"\x80\x01"), (0, b"\x80\x02")]
    proto.observe(0x701, b"\x00", 0.1)
    assert proto.drive_faults(10.0) == []


@pytest.mark.parametrize("statusword, emcy, text", [
    (0x0218, None, "statusword 0x0218: fault"),
    (0x0218, 0x2310, "statusword 0x0218: fault, last EMCY 0x2310 (continuous over-current)"),
    (0x021F, 0x4310, "statusword 0x021F: fault reaction active, last EMCY 0x4310 (excess "
                     "temperature drive)"),
    (0x0250, 0x2310, "statusword 0x0250: left operation enabled (switch on disabled)"),
    (None, None, "statusword 0x0000: left operation enabled (unknown)"),
])
def test_a_fatal_feedback_is_described_by_its_statusword(proto, statusword, emcy, text) -> None:
    if emcy is not None:
        proto.observe(0x081, struct.pack("<HB5s", emcy, 1, b""), 0.0)
    assert proto.fault_description(1, statusword) == text


def test_an_emcy_error_reset_is_remembered_but_no_fault(proto: Cia402Protocol) -> None:
    proto.observe(0x081, struct.pack("<HB5s", 0x0000, 0, b""), 0.0)
    assert proto.drive_faults(0.0) == []
    assert proto.fault_description(1, 0x0218) == ("statusword 0x0218: fault, last EMCY 0x0000 "
                                                   "(error reset or no error)")


def test_severity_of_each_state_while_enabled_and_not(proto: Cia402Protocol) -> None:
    def severity(statusword: int) -> Severity:
        return feed(proto, tpdos(1, statusword)).severity
    # not enabled: only the fault states are fatal
    assert severity(STATUSWORD["fault reaction active"]) is Severity.FATAL
    assert severity(STATUSWORD["switch on disabled"]) is Severity.OK
    assert severity(STATUSWORD["operation enabled"]) is Severity.OK  # not asked: not "reached"
    assert severity(STATUSWORD["switched on"]) is Severity.OK
    # enabled, not reached yet: the power-up's states are not fatal
    proto.enable_frames(1)
    assert severity(STATUSWORD["switched on"]) is Severity.OK
    assert severity(STATUSWORD["operation enabled"]) is Severity.OK
    proto.enable_frames(1)  # asked again while enabled: still reached
    assert severity(STATUSWORD["switched on"]) is Severity.FATAL
    # disabled then enabled again: reached again only once OPERATION ENABLED is seen anew
    proto.disable_frames(1)
    assert severity(STATUSWORD["operation enabled"]) is Severity.OK
    proto.enable_frames(1)
    assert severity(STATUSWORD["switched on"]) is Severity.OK
    assert proto.parse_feedback(0x181, bytes(6), is_extended_id=True) is None


def test_no_torque_unless_enabled_operation_enabled_and_finite(proto: Cia402Protocol) -> None:
    def torque(t_ff: float) -> int:
        return rpdo(proto.command_frame(1, MitCommand(0.0, 0.0, 0.0, 0.0, t_ff)).frame)[2]
    feed(proto, tpdos(1, STATUSWORD["operation enabled"]))
    assert torque(2.0) == 0  # operation enabled, but not asked to be
    proto.enable_frames(1)
    assert (torque(2.0), torque(-2.0), torque(math.nan)) == (200, -200, 0)
    # the limit: min(t_max 30, 0x6072 20) N·m, either sign; exactly at it is not clamped
    assert torque(-25.0) == -2000
    at = proto.command_frame(1, MitCommand(0.0, 0.0, 0.0, 0.0, 20.0))
    assert rpdo(at.frame)[2] == 2000 and at.clamped == ()
    assert proto.command_frame(1, MitCommand(0.0, 0.0, 0.0, 0.0, -20.01)).clamped == ("t_ff",)
    proto.set_max_torque(1, 40.0)  # above the peak: the peak
    assert torque(35.0) == 3000
    assert proto.command_frame(1, MitCommand(0.0, 0.0, 0.0, 0.0, 30.5)).clamped == ("t_ff",)


def test_the_law_needs_a_reading_and_uses_both_terms(proto: Cia402Protocol) -> None:
    proto.enable_frames(1)
    cmd = MitCommand(p_des=1.0, v_des=2.0, kp=3.0, kd=0.5, t_ff=0.25)
    feed(proto, tpdos(1, STATUSWORD["operation enabled"]))
    # p = v = 0: 0.25 + 3 * 1 + 0.5 * 2 = 4.25 N·m
    assert rpdo(proto.command_frame(1, cmd).frame)[2] == 425
    assert rpdo(proto.command_frame(2, cmd).frame)[2] == 0  # node 2: no reading, not enabled
    fresh = get_protocol("cia402", {1: cia402_spec(rated_torque_nm=RATED, peak_torque_nm=30.0)})
    fresh.enable_frames(1)
    fresh.parse_feedback(0x181, struct.pack("<Hi", STATUSWORD["operation enabled"], 0))
    # a TPDO1 without its TPDO2: a position but no velocity yet, so the feedforward alone
    assert rpdo(fresh.command_frame(1, cmd).frame)[2] == 25


def test_reset_requests_go_to_drives_in_fault_only_and_can_be_dropped(proto) -> None:
    feed(proto, tpdos(1, STATUSWORD["fault"]))
    feed(proto, tpdos(2, STATUSWORD["switch on disabled"]))
    proto.request_fault_reset()
    assert (proto.reset_pending(1), proto.reset_pending(2)) == (True, False)
    proto.cancel_fault_reset()
    assert not proto.reset_pending(1)
    assert rpdo(proto.state_request_frames(1)[0]) == (0x201, DISABLE_VOLTAGE, 0)
    proto.request_fault_reset()
    assert rpdo(proto.state_request_frames(1)[0]) == (0x201, FAULT_RESET, 0)
    assert not proto.reset_pending(1)


def test_every_drive_must_be_operation_enabled(proto: Cia402Protocol) -> None:
    feed(proto, tpdos(1, STATUSWORD["operation enabled"]))
    assert not proto.all_operation_enabled()  # node 2 has not reported
    feed(proto, tpdos(2, STATUSWORD["operation enabled"]))
    assert proto.all_operation_enabled()
    assert proto.state(2) is State.OPERATION_ENABLED
    assert proto.statusword(2) == STATUSWORD["operation enabled"]


def test_zero_sends_nothing_but_checks_the_node(proto: Cia402Protocol) -> None:
    assert proto.zero_frames(1) == ()
    with pytest.raises(UnknownMotorIdError):
        proto.zero_frames(9)
    assert proto.statusword(1) is None and proto.state(1) is State.UNKNOWN


def test_the_filters_of_some_drives(proto: Cia402Protocol) -> None:
    assert [(f["can_id"], f["can_mask"], f["extended"]) for f in proto.can_filters([2])] == [
        (0x082, 0x7FF, False), (0x182, 0x7FF, False), (0x282, 0x7FF, False),
        (0x582, 0x7FF, False), (0x702, 0x7FF, False)]
    assert len(proto.can_filters()) == 10
    with pytest.raises(UnknownMotorIdError):
        proto.can_filters([3])


#: EMCY error codes and their names (CiA 301 table 21, CiA 402 annex), as the operator reads them.
EMCY_NAMES = [
    (0x0000, "error reset or no error"), (0x1000, "generic error"), (0x2000, "current"),
    (0x2310, "continuous over-current"), (0x3000, "voltage"), (0x3210, "DC link over-voltage"),
    (0x3220, "DC link under-voltage"), (0x4000, "temperature"),
    (0x4210, "excess temperature device"), (0x4310, "excess temperature drive"),
    (0x5000, "device hardware"), (0x7300, "sensor"), (0x7305, "incremental sensor 1 fault"),
    (0x8100, "communication"), (0x8110, "CAN overrun"), (0x8120, "CAN error passive"),
    (0x8130, "life guard error or heartbeat error"), (0x8140, "recovered from bus off"),
    (0x8611, "following error"), (0xFF00, "device specific"),
]


@pytest.mark.parametrize("code, name", EMCY_NAMES)
def test_every_emcy_code_is_named(code: int, name: str) -> None:
    assert emcy_description(code) == name


@pytest.mark.parametrize("code, name", [
    (0x2311, "continuous over-current"),  # by 0xFFF0
    (0x2345, "current"),  # no 0x2340, no 0x2300: by 0xF000
    (0x7301, "sensor"),  # by 0xFF00
    (0xFF42, "device specific"),
    (0x9000, "unknown"), (0x6100, "unknown"),
])
def test_an_emcy_code_is_named_by_its_most_specific_known_prefix(code: int, name: str) -> None:
    assert emcy_description(code) == name


@pytest.mark.parametrize("data, text", [
    (b"\x01\x00", "NMT start (operational), all nodes"),
    (b"\x02\x05", "NMT stop, node 5"),
    (b"\x80\x01", "NMT enter pre-operational, node 1"),
    (b"\x81\x02", "NMT reset node, node 2"),
    (b"\x82\x00", "NMT reset communication, all nodes"),
    (b"\x42\x03", "NMT 0x42, node 3"),
])
def test_nmt_commands_are_named(data: bytes, text: str) -> None:
    assert name_frame(0x000, data) == ("nmt", data[1] or None, text)


@pytest.mark.parametrize("command, what", [
    (0x2F, "download 1 B"), (0x2B, "download 2 B"), (0x27, "download 3 B"),
    (0x23, "download 4 B"), (0x22, "download"), (0x40, "upload request"), (0x80, "abort"),
    (0x61, "segment 0x61"),
])
def test_sdo_requests_are_named(command: int, what: str) -> None:
    data = bytes((command, 0x76, 0x60, 0x00, 0x10, 0x27, 0x00, 0x00))
    assert name_frame(0x603, data) == (
        "sdo", 3, f"SDO request {what} 0x6076:00 data 0x00002710")


@pytest.mark.parametrize("command, what", [
    (0x60, "download confirmed"), (0x4F, "upload 1 B"), (0x4B, "upload 2 B"),
    (0x47, "upload 3 B"), (0x43, "upload 4 B"), (0x42, "upload"), (0x80, "abort"),
])
def test_sdo_responses_are_named(command: int, what: str) -> None:
    data = bytes((command, 0x18, 0x10, 0x02, 0x02, 0x04, 0x00, 0x00))
    assert name_frame(0x583, data) == (
        "sdo", 3, f"SDO response {what} 0x1018:02 data 0x00000402")


def test_frames_that_are_not_this_drivers_canopen_set() -> None:
    assert name_frame(0x181, b"", is_extended_id=True) == (
        "foreign", None, "extended id (CANopen uses 11-bit ids)")
    assert name_frame(0x000, b"\x01") == ("foreign", None, "NMT of a wrong length")
    assert name_frame(0x180, bytes(6)) == ("foreign", None, "not a CANopen id")
    assert name_frame(0x181, bytes(5)) == ("foreign", 1, "not a frame of this driver's CANopen "
                                                         "set")
    assert name_frame(0x081, b"\x10\x23") == ("foreign", 1, "not a frame of this driver's "
                                                            "CANopen set")  # a short EMCY
    assert name_frame(0x601, bytes(7))[0] == "foreign"
    assert name_frame(0x701, b"\x05\x00")[0] == "foreign"


def test_sync_emcy_and_heartbeats_are_named() -> None:
    assert name_frame(0x080, b"") == ("sync", None, "SYNC")
    assert name_frame(0x080, b"\x07") == ("sync", None, "SYNC counter 7")
    assert name_frame(0x082, bytes((0x10, 0x23, 0x01, 0, 0, 0, 0, 0))) == (
        "emcy", 2, "EMCY 0x2310 (continuous over-current), error register 0x01")
    assert name_frame(0x705, b"\x85") == ("heartbeat", 5, "heartbeat (node) operational")
    assert name_frame(0x705, b"\x05", host_node_id=5) == (
        "heartbeat", 5, "heartbeat (host) operational")
    assert name_frame(0x77F, b"\x7f") == ("heartbeat", 0x7F, "heartbeat (host) pre-operational")
    assert name_frame(0x701, b"\x42") == ("heartbeat", 1, "heartbeat (node) 0x42")
    assert name_frame(0x282, struct.pack("<ih", -7, 300)) == (
        "tpdo", 2, "TPDO2 velocity -7, torque 300 ‰")


@pytest.mark.parametrize("cw, name", [(0x008F, "fault reset"), (0x0080, "fault reset"),
                                      (0x001F, "enable operation"), (0x0106, "shutdown"),
                                      (0x0001, "no standard command")])
def test_a_controlword_is_named_by_bits_7_and_3_to_0(cw: int, name: str) -> None:
    assert controlword_name(cw) == name


def test_an_emcy_of_exactly_three_bytes_is_read(proto: Cia402Protocol) -> None:
    """Error code (2 bytes) and error register (1): the rest of the frame is optional."""
    assert proto.observe(0x081, b"\x10\x23\x05", 0.0)
    assert proto.drive_faults(0.0) == [(1, "emcy", "EMCY 0x2310 (continuous over-current), "
                                                   "error register 0x05")]
    assert name_frame(0x081, b"\x10\x23\x05") == (
        "emcy", 1, "EMCY 0x2310 (continuous over-current), error register 0x05")


def test_the_heartbeats_age_is_counted_from_its_last_heartbeat(proto: Cia402Protocol) -> None:
    proto.mark_configured(1, now=1.0)
    assert proto.drive_faults(2.0) == [(1, "lost", "heartbeat lost (1000 ms, timeout 150 ms)")]


def test_the_hosts_heartbeat_is_not_early(proto: Cia402Protocol) -> None:
    assert [any(f.arbitration_id == 0x77F for f in proto.cycle_frames(t))
            for t in (0.0, 0.04999, 0.05)] == [True, False, True]


def test_a_state_request_carries_no_torque_even_while_enabled(proto: Cia402Protocol) -> None:
    proto.enable_frames(1)
    feed(proto, tpdos(1, STATUSWORD["operation enabled"]))
    assert rpdo(proto.state_request_frames(1)[0]) == (0x201, ENABLE_OPERATION, 0)


def test_extended_or_misshapen_tpdos_are_no_reading(proto: Cia402Protocol) -> None:
    for frame in tpdos(1, STATUSWORD["operation enabled"], counts=100):
        assert proto.parse_feedback(*frame, is_extended_id=True) is None
    assert proto.parse_feedback(0x281, bytes(6)) is None  # a lone TPDO2: the pair not complete
    assert proto.statusword(1) is None  # the extended TPDO1 was not read
    assert proto.parse_feedback(0x281, bytes(5)) is None
    assert proto.parse_feedback(0x181, bytes(7)) is None


def test_an_emcy_code_known_only_by_its_high_byte() -> None:
    assert emcy_description(0x7311) == "sensor"  # no 0x7311, no 0x7310: 0x7300


def test_pdos_are_named_by_their_mapping_and_length() -> None:
    assert name_frame(0x201, struct.pack("<Hh", 0x0F, -5)) == (
        "rpdo", 1, "RPDO1 controlword 0x000F (enable operation), target torque -5 ‰")
    assert name_frame(0x181, struct.pack("<Hi", 0x0250, 7)) == (
        "tpdo", 1, "TPDO1 statusword 0x0250 (switch on disabled), position 7")
    foreign = ("foreign", 1, "not a frame of this driver's CANopen set")
    assert name_frame(0x201, bytes(3)) == foreign  # an RPDO1 of the wrong length
    assert name_frame(0x181, bytes(4)) == foreign  # four bytes, not on the RPDO1 id
    assert name_frame(0x201, bytes(6)) == foreign  # six bytes, not on the TPDO2 id
    assert name_frame(0x281, bytes(4)) == foreign


def test_a_spec_keeps_its_eds_and_a_wrong_spec_is_named() -> None:
    assert cia402_spec(rated_torque_nm=RATED, peak_torque_nm=30.0,
                       eds="/lab/vendor.eds").eds == "/lab/vendor.eds"
    with pytest.raises(TypeError) as info:
        Cia402Protocol({3: "AK70-10"})  # type: ignore[dict-item]
    assert str(info.value) == ("spec for node 3 must be a Cia402Spec (model 'cia402'), got "
                               "'AK70-10'")
