"""TimedRing: p50 / p99 / max over the last span, with a bounded memory (the ring)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from exo_ros.control.window import TimedRing, nearest_rank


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
