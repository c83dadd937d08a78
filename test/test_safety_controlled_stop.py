"""The category-1 controlled stop (exo_ros.safety.controlled_stop): its rest detector, its time
limits, the damping bound, its ends at exactly zero torque, and a re-trigger during a stop.

Times are chosen so that every boundary is met exactly in floating point (0.5 − 0.0, 0.3 − 0.0).
"""

import math

import pytest

from exo_ros.safety.controlled_stop import (
    MAX_STOP_TIME,
    MIN_STOP_TIME,
    REST_SPEED,
    REST_TIME,
    ControlledStop,
    StopConfig,
    StopPhase,
    StopStep,
    bounded_damping,
)

DAMPING = (8.0, 1.0)
STILL = (0.0, 0.0)


def begun(stop_time=3.0, bounds=(20.0, 5.0), now=0.0):
    stop = ControlledStop(StopConfig(stop_time))
    assert stop.begin(now, bounds)
    return stop


def run(stop, times, velocities=STILL, **kwargs):
    """One step per time; `velocities` a pair or a function of the time."""
    return [stop.step(t, velocities(t) if callable(velocities) else velocities, **kwargs)
            for t in times]


def run_with_torque(stop, times, velocities, **kwargs):
    """(step, the torque after it) per time, as a host-side caller uses them."""
    out = []
    for t in times:
        step = stop.step(t, velocities, **kwargs)
        out.append((step, stop.torque(velocities, DAMPING)))
    return out


def first_end(steps):
    return next(i for i, s in enumerate(steps) if s.phase is not StopPhase.DAMPING)


# ----- configuration and phases ---------------------------------------------------------------


def test_the_constants_are_the_readme_ones():
    assert (REST_SPEED, REST_TIME, MIN_STOP_TIME, MAX_STOP_TIME) == (0.05, 0.3, 0.5, 5.0)


@pytest.mark.parametrize("stop_time", [1e-9, 0.1, 3.0, MAX_STOP_TIME])
def test_stop_times_up_to_the_maximum_are_accepted(stop_time):
    assert StopConfig(stop_time).stop_time == stop_time


@pytest.mark.parametrize("stop_time", [0.0, -1.0, math.nextafter(MAX_STOP_TIME, 10.0),
                                       math.inf, math.nan])
def test_a_stop_time_outside_zero_to_the_maximum_is_refused(stop_time):
    with pytest.raises(ValueError, match=r"stop_time=.*outside \(0, 5\] s"):
        StopConfig(stop_time)


def test_the_default_stop_time_is_three_seconds():
    assert StopConfig().stop_time == 3.0


@pytest.mark.parametrize("phase", list(StopPhase))
def test_only_damping_applies_torque(phase):
    assert phase.torque_off is (phase is not StopPhase.DAMPING)


# ----- the damping bound ---------------------------------------------------------------------


def test_bounded_damping_keeps_a_damping_within_the_bound():
    assert bounded_damping(8.0, 0.5, 5.0) == 8.0  # 4 N·m of 5
    assert bounded_damping(8.0, 0.625, 5.0) == 8.0  # exactly 5 N·m: still within


def test_bounded_damping_lowers_a_damping_to_exactly_the_bound():
    assert bounded_damping(8.0, 2.0, 5.0) == 2.5  # 16 N·m asked, 2.5·2 = 5 allowed
    assert bounded_damping(8.0, 2.0, 0.0) == 0.0


def test_bounded_damping_at_rest_keeps_the_damping_for_when_the_leg_moves():
    assert bounded_damping(8.0, 0.0, 0.0) == 8.0


@pytest.mark.parametrize("bound", [-1.0, math.nan])
def test_bounded_damping_never_goes_negative(bound):
    # A bound that is not positive (or not a number) allows no damping torque, never a
    # pushing one; at rest there is nothing to bound.
    assert bounded_damping(8.0, 2.0, bound) == 0.0
    assert bounded_damping(8.0, 0.0, bound) == 8.0


# ----- begin and re-trigger ------------------------------------------------------------------


def test_a_new_stop_is_idle_and_applies_nothing():
    stop = ControlledStop(StopConfig())
    assert stop.phase is StopPhase.IDLE and stop.started == -math.inf and stop.bounds == ()
    assert stop.step(1.0, (1.0, -1.0)) == StopStep(StopPhase.IDLE, 0.0, False)
    assert stop.torque((1.0, -1.0), DAMPING) == (0.0, 0.0)


def test_begin_keeps_the_bounds_as_magnitudes():
    stop = begun(bounds=(-3.0, 2.0), now=7.0)
    assert stop.phase is StopPhase.DAMPING and stop.started == 7.0
    assert stop.bounds == (3.0, 2.0)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_a_bound_that_is_not_finite_gives_that_joint_no_damping_torque(bad):
    stop = begun(bounds=(bad, 2.0))
    assert stop.bounds == (0.0, 2.0)
    stop.step(0.1, (1.0, -1.0))
    assert stop.torque((1.0, -1.0), DAMPING) == (0.0, 1.0)


def test_re_triggered_during_a_stop_the_running_stop_keeps_its_start_and_bounds():
    """Pressing the e-stop again must neither extend the stop past stop_time nor re-capture
    its bounds from the damping torque."""
    stop = begun(stop_time=1.0, bounds=(20.0, 5.0), now=0.0)
    run(stop, [0.25, 0.5], velocities=(1.0, 0.0))
    assert not stop.begin(0.75, (1.0, 1.0))
    assert stop.started == 0.0 and stop.bounds == (20.0, 5.0)
    (step, torque), (last, _) = run_with_torque(stop, [0.75, 1.0], (1.0, 0.0))
    assert step.phase is StopPhase.DAMPING and step.elapsed == 0.75
    assert torque == (-8.0, 0.0)  # the first stop's bound: 20 N·m, not 1
    assert last.phase is StopPhase.TIME_LIMIT  # at the first stop's limit


def test_re_triggered_the_rest_detector_goes_on():
    stop = begun(stop_time=5.0)
    run(stop, [0.0, 0.25])
    assert not stop.begin(0.25, (20.0, 5.0))
    assert stop.step(0.5, STILL).phase is StopPhase.AT_REST


def test_a_stop_begun_again_after_its_end_is_a_new_stop():
    stop = begun(stop_time=0.5, bounds=(20.0, 5.0))
    assert stop.step(0.5, (1.0, 0.0)).phase is StopPhase.TIME_LIMIT
    assert stop.begin(10.0, (4.0, 1.0))
    assert stop.phase is StopPhase.DAMPING and stop.started == 10.0
    assert stop.bounds == (4.0, 1.0)
    assert stop.step(10.25, (1.0, 0.0)).phase is StopPhase.DAMPING
    assert stop.torque((1.0, 0.0), DAMPING) == (-4.0, 0.0)


def test_a_new_stop_does_not_inherit_the_previous_stops_rest():
    """The leg was still during the first stop; the second one's first step comes late (0.4 s
    in): it has been at rest for 0.1 s at 0.5 s, not since the first stop."""
    stop = begun(stop_time=5.0)
    assert run(stop, [0.0, 0.5])[-1].phase is StopPhase.AT_REST
    assert stop.begin(10.0, (20.0, 5.0))
    steps = run(stop, [10.4, 10.5])
    assert [s.phase for s in steps] == [StopPhase.DAMPING, StopPhase.DAMPING]
    assert not steps[1].rested


# ----- the damping torque --------------------------------------------------------------------


def test_the_damping_torque_opposes_the_motion():
    stop = begun(bounds=(20.0, 5.0))
    assert stop.torque((1.5, -2.0), DAMPING) == (-12.0, 2.0)
    assert stop.torque((-1.5, 2.0), DAMPING) == (12.0, -2.0)


def test_the_damping_torque_never_exceeds_the_torque_the_stop_began_with():
    stop = begun(bounds=(10.0, 0.5))
    assert stop.torque((3.0, -2.0), DAMPING) == (-10.0, 0.5)
    assert stop.torque((-3.0, 2.0), DAMPING) == (10.0, -0.5)
    # exactly at the bound: the bound
    assert stop.torque((1.25, -0.5), DAMPING) == (-10.0, 0.5)


def test_a_stop_begun_with_no_torque_has_none_to_brake_with():
    stop = begun(bounds=(0.0, 0.0))
    assert stop.torque((3.0, -2.0), DAMPING) == (0.0, 0.0)


def test_a_joint_without_a_finite_velocity_gets_no_damping_torque_and_is_never_at_rest():
    stop = begun(stop_time=2.0)
    steps = run(stop, [0.0, 0.5, 1.0], velocities=(math.nan, -1.0))
    assert all(s.phase is StopPhase.DAMPING for s in steps)
    assert stop.torque((math.nan, -1.0), DAMPING) == (0.0, 1.0)
    assert stop.torque((0.5, math.inf), DAMPING) == (-4.0, 0.0)
    assert not steps[-1].rested


def test_the_damping_needs_one_value_per_joint():
    stop = begun()
    with pytest.raises(ValueError):
        stop.torque((1.0, 1.0), (8.0,))


# ----- rest, the minimum and the maximum stop time -------------------------------------------


@pytest.mark.parametrize("velocities", [(REST_SPEED, 0.0), (0.0, -REST_SPEED)])
def test_a_joint_at_exactly_rest_speed_is_not_at_rest(velocities):
    stop = begun(stop_time=1.0)
    steps = run(stop, [0.0, 0.5, 0.75, 1.0], velocities=velocities)
    assert not any(s.rested for s in steps)
    assert steps[-1].phase is StopPhase.TIME_LIMIT


def test_both_joints_just_below_rest_speed_are_at_rest():
    just = math.nextafter(REST_SPEED, 0.0)
    stop = begun(stop_time=5.0)
    steps = run(stop, [0.0, 0.5], velocities=(just, -just))
    assert steps[-1].phase is StopPhase.AT_REST and steps[-1].rested


def test_still_from_the_start_the_stop_ends_at_exactly_min_stop_time():
    stop = begun(stop_time=5.0)
    before = math.nextafter(MIN_STOP_TIME, 0.0)
    steps = run(stop, [0.0, 0.25, before, MIN_STOP_TIME])
    assert [s.phase for s in steps[:-1]] == [StopPhase.DAMPING] * 3
    assert steps[-2].rested  # at rest long enough, but too early
    assert steps[-1] == StopStep(StopPhase.AT_REST, MIN_STOP_TIME, True)
    assert stop.torque((1.0, -1.0), DAMPING) == (0.0, 0.0)


def test_still_from_a_moment_into_the_stop_it_ends_at_exactly_rest_time_later():
    stop = begun(stop_time=5.0, now=-1.0)
    moving = run(stop, [-1.0, -0.5, -0.25], velocities=(0.5, 0.0))
    assert not any(s.rested for s in moving)
    still = run(stop, [0.0, 0.25, math.nextafter(REST_TIME, 0.0), REST_TIME])
    assert [s.rested for s in still] == [False, False, False, True]
    assert [s.phase for s in still][-2:] == [StopPhase.DAMPING, StopPhase.AT_REST]
    assert still[-1].elapsed == 1.3


def test_a_movement_restarts_the_rest_time():
    stop = begun(stop_time=5.0)
    steps = run(stop, [0.0, 0.25, 0.5, 0.75, 1.0, 1.25],
                velocities=lambda t: (0.0, 0.2) if t == 0.5 else STILL)
    assert [s.rested for s in steps] == [False, False, False, False, False, True]
    assert first_end(steps) == 5


def test_a_leg_that_keeps_moving_ends_at_exactly_stop_time_with_zero_torque():
    """The issue 23 finding: the completing step itself is zero torque on both joints."""
    stop = begun(stop_time=0.75)
    steps = run_with_torque(stop, [0.0, 0.5, math.nextafter(0.75, 0.0), 0.75], (1.0, -1.0))
    assert [s.phase for s, _ in steps] == [StopPhase.DAMPING] * 3 + [StopPhase.TIME_LIMIT]
    assert steps[-2][1] == (-8.0, 1.0)
    assert steps[-1] == (StopStep(StopPhase.TIME_LIMIT, 0.75, False), (0.0, 0.0))


def test_at_rest_and_at_the_time_limit_in_one_step_the_stop_ended_at_rest():
    stop = begun(stop_time=0.5)
    steps = run(stop, [0.0, 0.5])
    assert steps[-1].phase is StopPhase.AT_REST


def test_a_stop_shorter_than_min_stop_time_ends_on_its_time_limit_even_at_rest():
    stop = begun(stop_time=0.375)
    steps = run(stop, [0.0, 0.375])
    assert steps[-1].phase is StopPhase.TIME_LIMIT and steps[-1].rested


def test_a_supported_leg_at_rest_is_not_dropped_but_the_time_limit_still_ends_the_stop():
    stop = begun(stop_time=1.0)
    steps = run(stop, [0.0, 0.5, 0.75, 1.0], supported=True)
    assert [s.phase for s in steps[:-1]] == [StopPhase.DAMPING] * 3
    assert steps[-1] == StopStep(StopPhase.TIME_LIMIT, 1.0, True)


def test_once_the_support_has_faded_a_leg_at_rest_ends_the_stop():
    stop = begun(stop_time=3.0)
    run(stop, [0.0, 0.5, 0.75], supported=True)
    assert stop.step(1.0, STILL, supported=False).phase is StopPhase.AT_REST


def test_speeds_count_as_velocities():
    """A caller that knows the speed better (a V3 unit not verified yet) passes speeds: the
    larger, derived speed keeps the stop going where the reported velocity would end it."""
    stop = begun(stop_time=1.0)
    steps = run(stop, [0.0, 0.5, 1.0], velocities=(0.2, 0.0))
    assert not any(s.rested for s in steps)
    assert steps[-1].phase is StopPhase.TIME_LIMIT


# ----- escalation to category 0 and after the end --------------------------------------------


def test_feedback_no_longer_trusted_cuts_the_stop_to_zero_torque_at_once():
    stop = begun(stop_time=3.0)
    assert run_with_torque(stop, [0.25], (1.0, -1.0))[0][1] == (-8.0, 1.0)
    cut = run_with_torque(stop, [0.5], (1.0, -1.0), trusted=False)
    assert cut == [(StopStep(StopPhase.CUT, 0.5, False), (0.0, 0.0))]
    assert stop.phase is StopPhase.CUT
    # Trusted again, the cut stays: no damping comes back.
    again = run_with_torque(stop, [0.75], (1.0, -1.0))
    assert again == [(StopStep(StopPhase.CUT, 0.0, False), (0.0, 0.0))]


def test_untrusted_feedback_wins_over_rest_and_time_limit():
    stop = begun(stop_time=0.5)
    run(stop, [0.0, 0.25])
    assert stop.step(0.5, STILL, trusted=False).phase is StopPhase.CUT


@pytest.mark.parametrize("end", [StopPhase.AT_REST, StopPhase.TIME_LIMIT])
def test_an_ended_stop_stays_ended_at_zero_torque(end):
    stop = begun(stop_time=0.5)
    velocities = STILL if end is StopPhase.AT_REST else (1.0, 1.0)
    assert run(stop, [0.0, 0.5], velocities=velocities)[-1].phase is end
    after = run_with_torque(stop, [0.75], (2.0, -2.0))
    assert after == [(StopStep(end, 0.0, False), (0.0, 0.0))]
    assert stop.phase is end
