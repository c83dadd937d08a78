"""The V3 speed-unit check on its own: ∫v dt against Δp over windows of real motion."""

import math

import pytest

from exo_ros.canbus.speed_check import SpeedCheckConfig, SpeedUnitCheck


def feed(check, speed, reported_scale, seconds, dt=0.002, start=0.0):
    """A joint moving at `speed` rad/s whose reply reports `reported_scale` × its speed."""
    ratios = []
    for k in range(round(seconds / dt) + 1):
        t = start + k * dt
        ratio = check.update(t, 0.3 + speed * t, reported_scale * speed)
        if ratio is not None:
            ratios.append(ratio)
    return ratios


def test_matching_unit_is_verified():
    check = SpeedUnitCheck()
    ratios = feed(check, 2.0, 1.0, 0.5)
    assert ratios and all(r == pytest.approx(1.0, abs=0.02) for r in ratios)
    assert check.verified == len(ratios)


@pytest.mark.parametrize("scale", [14.0, 31.5, 1 / 14.0, 1 / 31.5, -1.0])
def test_either_wrong_unit_and_a_wrong_sign_are_caught(scale):
    check = SpeedUnitCheck()
    ratios = feed(check, 2.0, scale, 0.5)
    assert ratios and not any(check.matches(r) for r in ratios)
    assert ratios[0] == pytest.approx(scale, rel=0.02) and check.verified == 0


def test_slow_or_short_motion_is_not_judged():
    """At 0.1 rad/s the deg_s10 field reads 0 or 1 count: no verdict either way."""
    check = SpeedUnitCheck()
    assert feed(check, 0.1, 0.0, 3.0) == []
    assert feed(check, 0.0, 31.5, 1.0, start=10.0) == []  # at rest


def test_derived_speed_follows_the_positions():
    check = SpeedUnitCheck()
    feed(check, 1.5, 0.0, 0.1)
    assert check.derived_speed() == pytest.approx(1.5, rel=1e-6)
    check.reset()
    assert check.derived_speed() == 0.0
    assert check.update(0.0, math.nan, 0.0) is None


@pytest.mark.parametrize("tolerance", [1.0, 3.8])
def test_a_tolerance_that_lets_a_wrong_unit_pass_is_refused(tolerance):
    with pytest.raises(ValueError, match="tolerance"):
        SpeedCheckConfig(tolerance=tolerance)
