"""TimedRing: p50 / p99 / max over the last span, with a bounded memory (the ring); TickTimes:
a loop's rate and longest period over the last second."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from exo_ros.control.window import TickTimes, TimedRing, nearest_rank


def test_nearest_rank_is_one_of_the_values():
    values = [float(v) for v in range(1, 101)]  # 1..100
    assert nearest_rank(values, 0.50) == 50.0
    assert nearest_rank(values, 0.99) == 99.0
    assert nearest_rank(values, 1.0) == 100.0
    assert nearest_rank([7.0], 0.99) == 7.0
    assert nearest_rank([1.0, 2.0], 0.5) == 1.0
    with pytest.raises(ValueError):
        nearest_rank([], 0.5)


def test_stats_cover_only_the_span():
    ring = TimedRing(100)
    for i in range(20):  # t = 0.0 .. 1.9: 10 values per second
        ring.add(0.1 * i, 1000.0 if i < 10 else float(i))
    stats = ring.stats(now=1.95, span=1.0)
    assert stats is not None
    assert stats.count == 10  # the 1000s (t < 0.95) are out of the span
    assert (stats.p50, stats.p99, stats.max) == (14.0, 19.0, 19.0)


def test_the_ring_forgets_the_oldest_values_beyond_its_capacity():
    ring = TimedRing(5)
    for i in range(12):
        ring.add(float(i), float(i))
    assert ring.recent(now=100.0, span=1000.0) == [7.0, 8.0, 9.0, 10.0, 11.0]
    assert ring.total == 12


def test_no_value_in_the_span_is_none_and_nan_is_ignored():
    ring = TimedRing(4)
    assert ring.stats(0.0, 1.0) is None
    ring.add(0.0, math.nan)
    assert ring.stats(0.5, 1.0) is None
    ring.add(0.2, 3.0)
    assert ring.stats(5.0, 1.0) is None  # too old
    assert ring.stats(0.5, 1.0).count == 1


def test_capacity_must_be_positive():
    with pytest.raises(ValueError):
        TimedRing(0)


@given(st.lists(st.floats(-1e6, 1e6), min_size=1, max_size=300), st.integers(1, 400))
def test_stats_agree_with_a_plain_sort_of_the_last_values(values, capacity):
    ring = TimedRing(capacity)
    for i, v in enumerate(values):
        ring.add(float(i), v)
    kept = sorted(values[-capacity:])
    stats = ring.stats(now=float(len(values)), span=1e9)
    assert stats.count == len(kept)
    assert stats.max == kept[-1]
    assert stats.p50 == kept[math.ceil(0.5 * len(kept)) - 1]
    assert stats.p99 == kept[math.ceil(0.99 * len(kept)) - 1]
    assert stats.p50 <= stats.p99 <= stats.max


@given(st.lists(st.sampled_from([0.0, 0.001, 0.002, 0.5]), max_size=120), st.integers(1, 50),
       st.floats(-0.1, 70.0), st.floats(0.0, 30.0))
def test_recent_is_what_a_scan_of_the_held_values_finds(steps, capacity, now, span):
    """The bisection agrees with a plain scan of the last `capacity` pairs, equal times,
    a span reaching past the oldest and a `now` before them included."""
    ring, held, t = TimedRing(capacity), [], 0.0
    for i, step in enumerate(steps):
        t += step
        ring.add(t, i)
        held = [*held, (t, i)][-capacity:]
    assert ring.recent(now, span) == [v for ti, v in held if now - span < ti <= now]


def test_tick_times_count_the_span_and_find_its_longest_period():
    ticks = TickTimes(keep=1000)
    assert ticks.window(1.0, 1.0)[0] == 0 and math.isnan(ticks.window(1.0, 1.0)[1])
    for i in range(300):  # 1 ms ticks, t = 0 .. 0.299, with a 7 ms period before i = 250
        ticks.add(0.001 * i + (0.006 if i >= 250 else 0.0))
    count, longest = ticks.window(now=0.3055, span=0.1)  # t in [0.2055, 0.3055]
    assert count == 44 + 50  # i = 206..249 at 0.206..0.249, i = 250..299 at 0.256..0.305
    assert longest == pytest.approx(0.007)
    assert ticks.window(now=0.3055, span=0.01)[1] == pytest.approx(0.001)  # after the stall
    assert ticks.window(now=10.0, span=1.0)[0] == 0  # all older than the span


def test_tick_times_history_is_bounded_and_keeps_the_newest():
    ticks = TickTimes(keep=100)
    for i in range(1000):
        ticks.add(0.001 * i)
    assert ticks.window(now=0.9995, span=0.05)[0] == 50  # t = 0.950 .. 0.999
    assert 50 <= ticks.window(now=1.0, span=10.0)[0] <= 100


def test_tick_times_keep_at_least_two():
    with pytest.raises(ValueError):
        TickTimes(keep=1)
