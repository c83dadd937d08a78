"""MotorDriver.finish_stop: a stop asked for during the e-stop's controlled stop (category 1)
runs that stop to its end, bounded by stop_time, instead of cutting it to torque off (the
node's safe stop calls it; test_driver_exits.py shows it from outside). The motors answer
inside the bus's send (LockstepDriver(inline=True)): no thread to wait for."""

from __future__ import annotations

import time

import pytest
from can_fixtures import LockstepDriver

from exo_ros.canbus.driver import DriverConfig, DriverState

KNEE = 1


@pytest.fixture
def rig():
    r = LockstepDriver(inline=True)
    yield r
    r.close()


def lockstep_sleep(rig):
    """finish_stop's wait, in the rig's fake time."""
    return rig.clock.advance


def test_finish_stop_damps_to_the_end_then_close_exits(rig):
    rig.motors.positions[KNEE] = 0.5
    rig.enable()
    rig.run(0.3, knee=8.0, ankle=1.0)
    rig.motors.velocities[KNEE] = 0.5  # never at rest: the stop lasts stop_time
    rig.step(knee=8.0, ankle=1.0)
    rig.driver.estop()
    rig.run(0.2)
    since = rig.mark()
    start = rig.clock.t
    rig.driver.finish_stop(0.01, sleep=lockstep_sleep(rig))
    assert rig.driver.state is DriverState.FAULT  # the stop's own end: zero torque, exit
    assert rig.clock.t - start == pytest.approx(rig.driver.config.stop_time - 0.2, abs=0.03)
    damping = [c for c in rig.motors.commands_to(KNEE, since) if c.kd > 0.0]
    assert len(damping) >= 0.9 * (rig.driver.config.stop_time - 0.2) / 0.01
    assert not any(e.motor_mode for e in rig.motors.emulators.values())
    rig.driver.close()


def test_finish_stop_does_nothing_outside_a_controlled_stop(rig):
    rig.enable()
    assert rig.driver.finish_stop(0.01, sleep=lockstep_sleep(rig)) == 0.0
    assert rig.driver.state is DriverState.ENABLED


def test_finish_stop_is_bounded_when_the_stop_never_ends():
    """A clock that never moves (a stop that would never end by itself): it returns after
    the rest of stop_time on the wall clock."""
    config = DriverConfig(reply_timeout=0.02, command_timeout=0.05, ramp_time=0.2,
                          startup_timeout=0.05, stop_time=0.3, stop_support_time=0.1)
    rig = LockstepDriver(inline=True, config=config)
    rig.enable()
    rig.driver.estop()
    spent = rig.driver.finish_stop(0.01, sleep=lambda dt: time.sleep(0.005))
    assert spent == pytest.approx(0.3, abs=0.1)
    assert rig.driver.state is DriverState.STOPPING
    rig.driver.close()
    rig.settle()
    rig.motors.close()
    assert not any(e.motor_mode for e in rig.motors.emulators.values())


def test_finish_stop_waits_only_for_what_is_left_of_stop_time():
    """A stop 0.2 s into its 0.3 s when the finish is asked for, on a clock that then holds
    still (the stop cannot end by itself): finish_stop cycles for the 0.1 s left plus one
    period on the wall clock, not for the whole stop_time again."""
    config = DriverConfig(reply_timeout=0.02, command_timeout=0.05, ramp_time=0.2,
                          startup_timeout=0.05, stop_time=0.3, stop_support_time=0.1)
    rig = LockstepDriver(inline=True, config=config)
    try:
        rig.enable()
        rig.driver.estop()
        rig.clock.advance(0.2)
        assert rig.driver.stop_elapsed() == pytest.approx(0.2, abs=1e-3)
        spent = rig.driver.finish_stop(0.02, sleep=lambda dt: time.sleep(dt / 4))
        assert 0.1 + 0.02 <= spent < 0.1 + 0.02 + 0.08
        assert rig.driver.state is DriverState.STOPPING
    finally:
        rig.close()


def test_stop_elapsed_counts_from_the_estop_and_is_zero_outside_a_stop(rig):
    rig.enable()
    assert rig.driver.stop_elapsed() == 0.0 and rig.driver.stop_elapsed(1e9) == 0.0
    rig.run(0.1, knee=3.0, ankle=0.0)
    start = rig.clock.t
    rig.driver.estop()
    assert rig.driver.stop_elapsed(start + 0.25) == pytest.approx(0.25, abs=1e-4)
    rig.clock.advance(0.5)
    assert rig.driver.stop_elapsed() == pytest.approx(0.5, abs=1e-4)
    assert rig.driver.stopping
    rig.driver.disable()
    assert rig.driver.stop_elapsed() == 0.0 and not rig.driver.stopping
