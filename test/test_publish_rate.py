"""The monitoring topics' rate (`exo_ros.publish_rate`): every n-th cycle, the newest of each,
and the composed loop still writes one frame per motor every cycle (`publish_rate_hz`).
"""

from __future__ import annotations

import pytest
from test_slave_cycle import Rig

from exo_ros.nodes.exo_slave_params import PUBLISH_RATE, slave_params
from exo_ros.publish_rate import (
    DEFAULT_PUBLISH_RATE_HZ,
    Decimator,
    MonitorDecimator,
    decimation,
)


@pytest.mark.parametrize(("loop", "publish", "every"), [
    (1000.0, 250.0, 4), (500.0, 250.0, 2), (250.0, 250.0, 1), (500.0, 300.0, 2),
    (1000.0, 300.0, 4), (500.0, 2000.0, 1), (1000.0, 1.0, 1000), (1900.0, 250.0, 8)])
def test_decimation_never_publishes_faster_than_asked(loop, publish, every):
    assert decimation(loop, publish) == every
    assert loop / every <= publish + 1e-9
    assert every == 1 or loop / (every - 1) > publish  # and no slower than it must


@pytest.mark.parametrize(("loop", "publish"), [(0.0, 250.0), (500.0, 0.0), (500.0, -1.0),
                                               (float("nan"), 250.0)])
def test_decimation_refuses_rates_that_are_not_positive(loop, publish):
    with pytest.raises(ValueError, match="positive"):
        decimation(loop, publish)


def test_a_decimator_is_due_on_the_first_cycle_then_every_nth():
    d = Decimator(4)
    assert [d.due() for _ in range(10)] == [True, False, False, False] * 2 + [True, False]
    assert all(Decimator(1).due() for _ in range(5))
    with pytest.raises(ValueError):
        Decimator(0)


def test_a_publication_carries_the_newest_reading_of_every_joint_since_the_last():
    m = MonitorDecimator[str](3)
    first = m.offer(1, (("knee", "k1"), ("ankle", "a1")), (0.5, 0.1))
    assert first is not None and first.states == (("knee", "k1"), ("ankle", "a1"))
    assert first.states_stamp == 1 and first.effort == (0.5, 0.1) and first.effort_stamp == 1
    assert m.offer(2, (("knee", "k2"),)) is None  # the ankle's reply is late this cycle
    assert m.offer(3, (("ankle", "a3"),), (0.7, 0.2)) is None
    out = m.offer(4, ())  # nobody replied in the cycle that publishes
    assert out is not None
    assert dict(out.states) == {"knee": "k2", "ankle": "a3"}  # each joint's newest
    assert out.states_stamp == 3  # the cycle the newest reading came from, not 4
    assert out.effort == (0.7, 0.2) and out.effort_stamp == 3


def test_an_old_reading_or_estimate_never_goes_out_twice():
    m = MonitorDecimator[str](2)
    assert m.offer(1, (("knee", "k1"), ("ankle", "a1")), (1.0, 1.0)) is not None
    assert m.offer(2, ()) is None
    out = m.offer(3, ())  # silent motors (out of motor mode): an empty publication
    assert out is not None and out.states == () and out.states_stamp is None
    assert out.effort is None and out.effort_stamp is None
    assert m.every == 2


def test_exo_slave_declares_publish_rate_hz_once_with_its_range():
    specs = [s for s in slave_params(("knee", "ankle")) if s.name == "publish_rate_hz"]
    assert specs == [PUBLISH_RATE]
    spec = specs[0]
    assert spec.default == DEFAULT_PUBLISH_RATE_HZ <= 250.0 and spec.read_only
    assert not spec.reason(1000.0) and spec.reason(0.5) and spec.reason(5000.0)
    rng = spec.descriptor().floating_point_range[0]
    assert (rng.from_value, rng.to_value) == spec.range


def test_the_loop_writes_every_cycle_while_its_topics_go_out_one_in_four():
    """1 kHz loop, 250 Hz topics: what exo_slave's cycle does with `MonitorDecimator`."""
    rig = Rig()
    try:
        monitor = MonitorDecimator(decimation(1000.0, 250.0))
        rig.run(0.2)
        published, cycles = [], 40
        for _ in range(cycles):
            sent = rig.driver.status["knee"].sent, rig.driver.status["ankle"].sent
            result = rig.step()
            assert (rig.driver.status["knee"].sent, rig.driver.status["ankle"].sent) == (
                sent[0] + 1, sent[1] + 1)  # the bus is never decimated
            due = monitor.offer(rig.t, result.fresh)
            if due is not None:
                published.append(due)
                assert due.states == result.fresh and due.states_stamp == rig.t
        assert len(published) == cycles // 4
    finally:
        rig.close()
