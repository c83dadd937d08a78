"""can_driver writes a command as it arrives, within one write per motor per cycle period
(`exo_ros.canbus.pacing.WritePacer`); the cycle writes only what the arrivals did not."""

from __future__ import annotations

import math
import random
import types

import pytest

from exo_ros.canbus.pacing import WritePacer

P = 0.002  # cycle period, s


def simulate(arrivals, seconds, period=P):
    """Cycles every `period` s and the given arrival times: (arrival writes, cycle writes,
    (arrival time, written-at time) per arrival)."""
    pacer = WritePacer(period)
    events = sorted([(t, "cmd") for t in arrivals] + [
        (k * period + 0.37 * period, "cycle") for k in range(round(seconds / period))])
    by_arrival, by_cycle, waits, waiting = 0, 0, [], []
    for t, kind in events:
        if kind == "cmd":
            if pacer.on_arrival(t):
                by_arrival += 1
                waits.append(0.0)
                waiting.clear()
            else:
                waiting.append(t)
        elif pacer.cycle_writes(t):
            by_cycle += 1
            waits += [t - a for a in waiting]
            waiting.clear()
    return by_arrival, by_cycle, waits


def test_commands_at_the_cycle_rate_are_all_written_as_they_arrive():
    """A controller at the driver's rate with ±30 % jitter: every command goes out on arrival,
    the cycle writes nothing while they flow."""
    rng = random.Random(3)
    arrivals = [k * P + rng.uniform(-0.3, 0.3) * P for k in range(1, 1000)]
    by_arrival, by_cycle, waits = simulate(arrivals, 1000 * P)
    assert by_arrival == len(arrivals) and max(waits) == 0.0
    assert by_cycle <= 2  # before the first command, and after the last one


def test_a_faster_publisher_gets_one_write_per_period():
    """A controller at 4× the driver's rate: one write per period, never more."""
    arrivals = [k * P / 4 for k in range(1, 4000)]
    by_arrival, by_cycle, _ = simulate(arrivals, 1000 * P)
    assert by_arrival + by_cycle <= 1000 + 2
    assert by_arrival >= 990


def test_a_backlog_delivered_at_once_writes_one_frame_and_the_cycle_the_latest():
    pacer = WritePacer(P)
    assert pacer.on_arrival(1.0)
    assert not any(pacer.on_arrival(1.0 + 1e-5 * k) for k in range(1, 10))  # held back
    assert pacer.pending and not pacer.cycle_writes(1.0 + 0.2 * P)  # over the budget yet
    assert pacer.cycle_writes(1.0 + 0.4 * P)  # the next cycle writes the latest
    assert not pacer.pending and not pacer.cycle_writes(1.0 + 1.4 * P)
    assert pacer.on_arrival(2.0)  # and a command on time goes out on arrival


def test_the_cycle_takes_over_when_the_commands_stop():
    """No command written for 1.5 periods: the cycle writes every cycle again (zero torque
    once the commands are stale, as without send-on-arrival)."""
    pacer = WritePacer(P)
    assert pacer.cycle_writes(0.0)  # no command yet: the cycle writes
    assert pacer.on_arrival(1.0)
    assert not pacer.cycle_writes(1.0 + 0.5 * P) and not pacer.cycle_writes(1.0 + 1.4 * P)
    assert all(pacer.cycle_writes(1.0 + (1.6 + k) * P) for k in range(5))


def test_a_slower_publisher_is_written_as_it_arrives():
    """A controller at half the driver's rate: each command on arrival (the motors then reply
    at the controller's rate)."""
    arrivals = [k * 2 * P + 0.9 * P for k in range(500)]
    by_arrival, _, waits = simulate(arrivals, 1000 * P)
    assert by_arrival == len(arrivals) and max(waits) == 0.0


@pytest.mark.parametrize("kwargs", [dict(period=0.0), dict(period=math.nan),
                                    dict(period=P, tolerance=1.0),
                                    dict(period=P, takeover=0.5)])
def test_invalid_settings_are_refused(kwargs):
    with pytest.raises(ValueError):
        WritePacer(**kwargs)


def test_replies_go_out_together_a_late_one_is_waited_for_once():
    """A command written between two reads: one motor's reply is read, the other's is still
    on its way. The set waits one read for it (a complete /slave/joint_states message, which
    is all exo_controller takes); a motor that stays silent does not hold the other back."""
    from exo_ros.canbus.driver import JointReading, NewReplies

    status = {j: types.SimpleNamespace(received=0) for j in ("knee", "ankle")}
    driver = types.SimpleNamespace(status=status)
    reading = JointReading(0.1, 0.0, 0.0, True)
    readings = {"knee": reading, "ankle": reading}
    new = NewReplies()
    status["knee"].received = 1
    assert new.take(driver, readings) == []  # the ankle's reply is on its way: held once
    status["ankle"].received = 1
    assert [j for j, _ in new.take(driver, readings)] == ["knee", "ankle"]
    assert new.take(driver, readings) == []  # nothing new: nothing again
    status["knee"].received = 2  # the ankle is silent from now on
    assert new.take(driver, readings) == []
    assert [j for j, _ in new.take(driver, readings)] == ["knee"]
