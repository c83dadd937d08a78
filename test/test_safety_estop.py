"""EstopSources: the e-stop is the OR of its sources; releases, replays, stamps, the deadman."""

from __future__ import annotations

import math

import pytest

from exo_ros.safety.estop import ANONYMOUS, EstopSources, Refusal, SourceMessage

WALL = 1_700_000_000.0  # the receiver's wall clock in these tests (s since the epoch)


class Sender:
    """One identified source: fresh stamps, increasing sequence numbers."""

    def __init__(self, name: str, sequence: int = 100) -> None:
        self.name = name
        self.sequence = sequence

    def msg(self, pressed: bool, stamp: float = WALL, release_all: bool = False,
            sequence: int | None = None) -> SourceMessage:
        if sequence is None:
            self.sequence += 1
            sequence = self.sequence
        return SourceMessage(self.name, pressed, stamp, sequence, release_all)


def test_released_at_the_start_and_nothing_received():
    e = EstopSources()
    assert not e.engaged and not e.received
    assert e.describe() == "no e-stop message yet"


def test_a_one_shot_press_is_not_released_by_another_sources_heartbeat():
    """The issue's scenario: heartbeat sends released at 20 Hz, a one-shot press stays."""
    e = EstopSources()
    heartbeat, oneshot = Sender("heartbeat"), Sender("oneshot")
    assert e.identified(heartbeat.msg(False), 0.0, WALL).refusal is None
    assert not e.engaged
    verdict = e.identified(oneshot.msg(True), 0.01, WALL)
    assert verdict.changed and e.engaged
    for i in range(40):  # two seconds of heartbeat "released"
        assert e.identified(heartbeat.msg(False), 0.05 * i, WALL).refusal is None
    assert e.engaged and e.pressed_sources == ["oneshot"]
    assert "pressed by oneshot" in e.describe()
    assert e.identified(oneshot.msg(False), 2.1, WALL).changed
    assert not e.engaged


def test_a_release_clears_only_its_source():
    e = EstopSources()
    a, b = Sender("a"), Sender("b")
    e.identified(a.msg(True), 0.0, WALL)
    e.identified(b.msg(True), 0.0, WALL)
    e.anonymous(True, 0.0)
    e.identified(a.msg(False), 0.1, WALL)
    assert e.pressed_sources == [ANONYMOUS, "b"]
    e.anonymous(False, 0.2)  # the Bool releases "anonymous" only
    assert e.pressed_sources == ["b"] and e.engaged


def test_a_false_bool_does_not_release_an_identified_press():
    e = EstopSources()
    e.identified(Sender("oneshot").msg(True), 0.0, WALL)
    assert not e.anonymous(False, 0.1)
    assert e.engaged


def test_release_all_clears_every_source_anonymous_included():
    e = EstopSources()
    e.identified(Sender("a").msg(True), 0.0, WALL)
    e.anonymous(True, 0.0)
    operator = Sender("operator")
    verdict = e.identified(operator.msg(False, release_all=True), 0.1, WALL)
    assert verdict.refusal is None and verdict.changed and not e.engaged
    e.anonymous(True, 0.2)
    assert e.release_all(0.3) and not e.engaged


def test_a_replayed_release_all_is_refused():
    e = EstopSources()
    operator = Sender("operator")
    old = operator.msg(False, release_all=True)
    e.identified(old, 0.0, WALL)
    e.identified(Sender("a").msg(True), 0.1, WALL)
    e.identified(operator.msg(False), 0.2, WALL)
    verdict = e.identified(old, 0.3, WALL)  # lower sequence than the last one taken
    assert verdict.refusal is Refusal.REPLAYED and e.engaged


@pytest.mark.parametrize(("stamp", "refusal"), [
    (WALL - 0.6, Refusal.STALE), (WALL - 100.0, Refusal.STALE), (WALL + 0.6, Refusal.FUTURE),
    (math.nan, Refusal.STALE)])
def test_an_old_or_future_release_is_refused_and_counted(stamp, refusal):
    e = EstopSources()
    a = Sender("a")
    e.identified(a.msg(True), 0.0, WALL)
    verdict = e.identified(a.msg(False, stamp=stamp), 0.1, WALL)
    assert verdict.refusal is refusal and e.engaged
    assert e.refused[refusal] == 1


def test_the_freshness_bound_follows_the_heartbeat_timeout():
    assert EstopSources().freshness == 0.5
    assert EstopSources(heartbeat_timeout=2.0).freshness == 2.0
    e = EstopSources(heartbeat_timeout=2.0)
    assert e.identified(Sender("a").msg(False, stamp=WALL - 1.5), 0.0, WALL).refusal is None


def test_an_old_or_replayed_press_is_still_obeyed_but_counted():
    """A press errs on the safe side: obeyed whatever its stamp; it is no heartbeat."""
    e = EstopSources(heartbeat_timeout=0.5)
    a = Sender("a")
    verdict = e.identified(a.msg(True, stamp=WALL - 60.0), 0.0, WALL)
    assert verdict.refusal is Refusal.STALE and e.engaged
    assert not e.heartbeat_heard
    e.identified(a.msg(False), 0.1, WALL)
    assert not e.engaged
    assert e.identified(a.msg(True, sequence=1), 0.2, WALL).refusal is Refusal.REPLAYED
    assert e.engaged


def test_the_same_message_heard_twice_is_a_duplicate_not_a_replay():
    e = EstopSources()
    msg = Sender("a").msg(True)
    e.identified(msg, 0.0, WALL)
    assert e.identified(msg, 0.0, WALL).duplicate
    assert e.refused[Refusal.REPLAYED] == 0 and e.press_count == 1


@pytest.mark.parametrize("msg", [SourceMessage("", False, WALL, 5),
                                 SourceMessage("a", False, WALL, None)])
def test_a_message_without_name_or_sequence_is_malformed(msg):
    e = EstopSources()
    assert e.identified(msg, 0.0, WALL).refusal is Refusal.MALFORMED
    assert not e.received


def test_a_malformed_press_with_a_name_is_obeyed():
    e = EstopSources()
    e.identified(SourceMessage("a", True, WALL, None), 0.0, WALL)
    assert e.engaged


# ----- press edges ------------------------------------------------------------------------


def test_a_press_and_release_between_two_ticks_latches_the_next_tick():
    e = EstopSources()
    assert not e.take_engaged()
    e.anonymous(True, 0.0)
    e.anonymous(False, 0.001)
    assert not e.engaged
    assert e.take_engaged()  # the edge is consumed once
    assert not e.take_engaged()


def test_press_edges_count_transitions_per_source_not_repeats():
    e = EstopSources()
    a = Sender("a")
    for _ in range(5):
        e.identified(a.msg(True), 0.0, WALL)
    assert e.press_count == 1 and e.sources["a"].presses == 1
    e.identified(Sender("b").msg(True), 0.0, WALL)  # a second source while engaged: an edge
    assert e.press_count == 2


# ----- the deadman --------------------------------------------------------------------------


def run_checks(e: EstopSources, t0: float, t1: float) -> list[float]:
    """Run the 20 Hz deadman check from t0 to t1; the times it declared the heartbeat lost."""
    lost = []
    t = t0
    while t <= t1 + 1e-9:
        if e.check_heartbeat(t):
            lost.append(t)
        t += 0.05
    return lost


def test_the_deadman_trips_when_the_heartbeat_stops():
    e = EstopSources(heartbeat_timeout=0.5, first_message_grace=2.0)
    hb = Sender("heartbeat")
    t = 0.0
    while t < 1.0:
        e.identified(hb.msg(False, stamp=WALL + t), t, WALL + t)
        assert not e.check_heartbeat(t)
        t += 0.05
    assert not e.engaged
    lost = run_checks(e, 1.0, 2.0)
    assert len(lost) == 1 and 1.45 < lost[0] < 1.6
    assert e.engaged and "heartbeat lost" in e.describe()
    assert e.take_engaged()
    e.identified(hb.msg(False, stamp=WALL + 2.1), 2.1, WALL + 2.1)  # back: the level follows again
    assert not e.engaged


def test_an_anonymous_bool_is_never_a_heartbeat():
    """A bag replaying /estop must not keep the deadman alive."""
    e = EstopSources(heartbeat_timeout=0.5, first_message_grace=0.5)
    t = 0.0
    lost = []
    while t < 1.5:
        e.anonymous(False, t)
        if e.check_heartbeat(t):
            lost.append(t)
        t += 0.05
    assert lost and e.engaged


def test_stale_replayed_messages_are_no_heartbeat():
    """A replay of recorded released messages (old stamps) does not keep the deadman alive."""
    e = EstopSources(heartbeat_timeout=0.5, first_message_grace=0.5)
    hb = Sender("heartbeat")
    recorded = [hb.msg(False, stamp=WALL - 30.0 + 0.05 * i) for i in range(30)]
    lost = []
    for i, msg in enumerate(recorded):
        t = 0.05 * i
        assert e.identified(msg, t, WALL + t).refusal is Refusal.STALE
        if e.check_heartbeat(t):
            lost.append(t)
    assert lost and e.engaged


def test_only_the_named_heartbeat_source_counts():
    e = EstopSources(heartbeat_timeout=0.5, heartbeat_source="heartbeat",
                     first_message_grace=0.5)
    other = Sender("console")
    lost = []
    for i in range(30):
        t = 0.05 * i
        e.identified(other.msg(False), t, WALL)
        if e.check_heartbeat(t):
            lost.append(t)
    assert lost and "source 'heartbeat'" in e.describe()
    e2 = EstopSources(heartbeat_timeout=0.5, first_message_grace=0.5)  # "" = any source
    for i in range(30):
        e2.identified(other.msg(False), 0.05 * i, WALL)
        assert not e2.check_heartbeat(0.05 * i)


def test_the_first_message_grace_before_the_first_heartbeat():
    e = EstopSources(heartbeat_timeout=0.5, first_message_grace=2.0)
    lost = run_checks(e, 0.0, 3.0)
    assert len(lost) == 1 and 1.95 < lost[0] < 2.1
    assert "since the start" in e.describe()


def test_a_blocked_caller_does_not_count_the_block_as_silence():
    e = EstopSources(heartbeat_timeout=0.5, first_message_grace=0.5)
    e.identified(Sender("hb").msg(False), 0.0, WALL)
    assert not e.check_heartbeat(0.05)
    assert not e.check_heartbeat(3.0)  # 3 s in one callback: messages may still be queued
    assert e.check_heartbeat(3.05)  # the next check counts


def test_release_all_does_not_bring_back_a_lost_heartbeat():
    e = EstopSources(heartbeat_timeout=0.5, first_message_grace=0.5)
    run_checks(e, 0.0, 1.0)
    assert e.heartbeat_lost
    e.release_all(1.1)
    assert e.engaged


def test_deadman_off_never_trips():
    e = EstopSources()
    assert run_checks(e, 0.0, 100.0) == []


def test_rows_list_every_source_with_state_age_and_refused_counts():
    e = EstopSources()
    e.identified(Sender("oneshot").msg(True), 1.0, WALL)
    e.anonymous(False, 2.0)
    e.identified(Sender("x").msg(False, stamp=WALL - 10), 2.0, WALL)
    rows = e.rows(3.0)
    assert rows["source.oneshot"] == "PRESSED, 2.00 s ago"
    assert rows["source.anonymous"] == "released, 1.00 s ago (anonymous Bool)"
    assert rows["refused.stale"] == "1" and rows["refused.replayed"] == "0"


# ----- boundaries, verdicts, counts ----------------------------------------------------------


def test_stamps_exactly_at_the_freshness_bound_are_fresh():
    e = EstopSources()
    a = Sender("a")
    e.identified(a.msg(True), 0.0, WALL)
    assert e.identified(a.msg(True, stamp=WALL - 0.5), 0.1, WALL).refusal is None
    assert e.identified(a.msg(True, stamp=WALL + 0.5), 0.2, WALL).refusal is None
    assert e.identified(a.msg(False, stamp=WALL + 0.5), 0.3, WALL).changed
    assert not e.engaged


def test_changed_says_whether_engaged_changed():
    e = EstopSources()
    a = Sender("a")
    assert not e.anonymous(False, 0.0)  # released and stays released
    assert not e.identified(a.msg(False), 0.0, WALL).changed
    assert not e.release_all(0.1)
    verdict = e.identified(a.msg(True, stamp=WALL - 60.0), 0.2, WALL)  # refused, obeyed
    assert verdict.refusal is Refusal.STALE and verdict.changed is True
    verdict = e.identified(a.msg(True, stamp=WALL - 60.0), 0.3, WALL)  # pressed already
    assert verdict.refusal is Refusal.STALE and verdict.changed is False
    verdict = e.identified(a.msg(False, stamp=WALL - 60.0), 0.4, WALL)
    assert verdict.refusal is Refusal.STALE and verdict.changed is False and e.engaged


def test_every_message_counts_as_received():
    e = EstopSources()
    e.anonymous(False, 0.0)
    assert e.received and e.describe() == "released"
    e = EstopSources()
    e.identified(Sender("a").msg(False), 0.0, WALL)
    assert e.received and e.describe() == "released"
    e = EstopSources()
    e.identified(Sender("a").msg(True, stamp=WALL - 60.0), 0.0, WALL)  # a refused press
    assert e.received


def test_a_refused_press_is_recorded_as_an_identified_source_heard_now():
    e = EstopSources()
    e.identified(Sender("a").msg(True, stamp=WALL - 60.0), 1.0, WALL)
    assert e.rows(3.0)["source.a"] == "PRESSED, 2.00 s ago"


def test_refusals_and_presses_are_counted_one_by_one():
    e = EstopSources()
    a = Sender("a")
    for i in range(3):
        e.identified(a.msg(False, stamp=WALL - 60.0), 0.1 * i, WALL)
    assert e.refused[Refusal.STALE] == 3
    for i in range(3):
        e.identified(a.msg(True), 1.0 + i, WALL)
        e.identified(a.msg(False), 1.5 + i, WALL)
    assert e.sources["a"].presses == 3 and e.press_count == 3
    assert e.rows(5.0)["presses"] == "3"


def test_a_lost_heartbeat_is_one_more_press_edge():
    e = EstopSources(heartbeat_timeout=0.5, first_message_grace=0.5)
    e.anonymous(True, 0.0)
    e.anonymous(False, 0.0)
    assert e.press_count == 1
    assert run_checks(e, 0.0, 1.0)
    assert e.press_count == 2 and e.rows(1.0)["presses"] == "2"


def test_with_the_deadman_off_no_message_is_a_heartbeat():
    e = EstopSources()
    e.identified(Sender("a").msg(False), 0.0, WALL)
    assert not e.heartbeat_heard
    assert not e.check_heartbeat(10.0) and not e.check_heartbeat(10.0)  # repeated: still off
    assert not e.engaged


def test_a_heartbeat_back_clears_the_loss():
    e = EstopSources(heartbeat_timeout=0.5, first_message_grace=0.5)
    run_checks(e, 0.0, 1.0)
    assert e.heartbeat_lost is True
    e.identified(Sender("hb").msg(False), 1.1, WALL)
    assert e.heartbeat_lost is False and e.heartbeat_heard is True and not e.engaged


def test_the_deadman_at_exactly_its_timeout_and_checks_half_a_timeout_apart():
    e = EstopSources(heartbeat_timeout=0.5, first_message_grace=0.5)
    e.identified(Sender("hb").msg(False), 0.0, WALL)
    assert not e.check_heartbeat(0.25)  # checks exactly 0.25 s apart are not a blocked caller
    assert not e.check_heartbeat(0.5)  # silent for exactly the timeout: not yet lost
    assert e.check_heartbeat(0.75)


def test_a_gap_of_more_than_half_a_timeout_is_a_blocked_caller():
    e = EstopSources(heartbeat_timeout=0.5, first_message_grace=0.5)
    e.identified(Sender("hb").msg(False), 0.0, WALL)
    assert not e.check_heartbeat(0.05)
    assert not e.check_heartbeat(0.6)  # 0.55 s since the last check: only noted
    assert e.check_heartbeat(0.65)


def test_describe_names_every_part():
    e = EstopSources(heartbeat_timeout=0.5, first_message_grace=2.0)
    e.identified(Sender("b").msg(True, stamp=WALL - 60.0), 0.0, WALL)
    e.anonymous(True, 0.0)
    run_checks(e, 0.0, 3.0)
    assert e.describe() == ("no heartbeat (any identified source on /estop/sources) since the "
                            "start (2 s); pressed by anonymous, b")
    e.identified(Sender("hb").msg(False), 3.1, WALL)
    run_checks(e, 3.15, 4.0)
    assert e.describe() == ("heartbeat lost: nothing from any identified source for 0.5 s; "
                            "pressed by anonymous, b")


# ----- the wire format ---------------------------------------------------------------------


def _array(sec, nanosec, *statuses):
    """A diagnostic_msgs/DiagnosticArray as rclpy or a bag reader gives it (duck-typed)."""
    from types import SimpleNamespace

    ns = SimpleNamespace
    return ns(header=ns(stamp=ns(sec=sec, nanosec=nanosec)), status=[
        ns(name=name, level=level, values=[ns(key=k, value=v) for k, v in values.items()])
        for name, level, values in statuses])


def test_source_messages_read_a_diagnostic_array():
    from exo_ros.safety.estop import source_messages

    msgs = source_messages(_array(
        1_700_000_000, 250_000_000,
        ("console", b"\x00", {"sequence": "7"}),
        ("button", b"\x02", {"sequence": "8", "release_all": "True"}),
        ("bag", 1, {}),
        ("op", 0, {"sequence": "x", "release_all": "false"})))
    assert msgs == [
        SourceMessage("console", False, 1_700_000_000.25, 7, False),
        SourceMessage("button", True, 1_700_000_000.25, 8, True),
        SourceMessage("bag", True, 1_700_000_000.25, None, False),
        SourceMessage("op", False, 1_700_000_000.25, None, False),
    ]
    assert source_messages(_array(1, 0)) == []
