"""The integrating updates' time base (exo_ros.control.integral.TimeBase): what step a tick
integrates over, and what breaks the time base (the integral's and the adaptation's tests
show the same rules through their values)."""

from __future__ import annotations

import math

import pytest

from exo_ros.control.integral import TimeBase


def test_the_first_tick_starts_the_time_base_and_integrates_nothing():
    base = TimeBase(0.1)
    assert base.step(5.0) == 0.0
    assert base.step(5.002) == pytest.approx(0.002)
    assert base.step(5.012) == pytest.approx(0.010)


def test_a_repeated_or_backward_time_integrates_nothing_and_moves_the_base():
    base = TimeBase(0.1)
    base.step(1.0)
    assert base.step(1.0) == 0.0
    assert base.step(0.9) == 0.0
    assert base.step(0.95) == pytest.approx(0.05)  # from the backward tick, not from 1.0


def test_a_stall_counts_as_max_step_exactly():
    base = TimeBase(0.02)
    base.step(0.0)
    assert base.step(3.0) == 0.02
    assert base.step(3.02) == pytest.approx(0.02)  # exactly the bound: itself
    assert base.step(3.0201) == pytest.approx(0.0001)


@pytest.mark.parametrize("now, valid", [(math.nan, True), (math.inf, True), (2.0, False)])
def test_invalid_input_integrates_nothing_and_breaks_the_time_base(now, valid):
    base = TimeBase(0.1)
    base.step(1.9)
    assert base.step(now, valid) == 0.0
    assert base.step(2.01) == 0.0  # a new time base starts here
    assert base.step(2.02) == pytest.approx(0.01)


def test_restart_breaks_the_time_base():
    base = TimeBase(0.1)
    base.step(1.0)
    base.restart()
    assert base.step(1.01) == 0.0
    assert base.step(1.02) == pytest.approx(0.01)


@pytest.mark.parametrize("max_step", [0.0, -0.1, math.inf, math.nan])
def test_a_max_step_that_is_not_finite_and_positive_is_refused(max_step):
    with pytest.raises(ValueError, match="max_step"):
        TimeBase(max_step)
