"""Gait mirroring (exo_ros.control.gait, Mode.MIRROR_GAIT in exo_ros.control.tick), no ROS.

Unit tests of the period estimator (sine, the shipped gait_like exercise, noise, irregular and
stopping masters) and of the delay line; closed loops in simulated time (test/leg_sim.py
`ClosedLoop`): with the gait_like exercise the slave's knee lags the master's by half a cycle in
mirror_gait (and not in follow), and an irregular master falls back to hold and back.
"""

import math
import random

import core_harness
import pytest
from core_harness import make_core
from hypothesis import given
from hypothesis import strategies as st
from leg_sim import PASSIVE_RANGE, ClosedLoop, plant_with_passive_stops
from paths import PATIENTS

from exo_ros.control import Mode
from exo_ros.control.gait import (
    HYSTERESIS_FRACTION,
    DelayLine,
    GaitMirror,
    GaitPeriod,
    GaitSettings,
)
from exo_ros.control.tick import ControlSettings
from exo_ros.control.window import TimedRing
from exo_ros.device import config_path
from exo_ros.master.trajectory import load_exercise
from exo_ros.patient import load_patient_file
from exo_ros.sim.plant import rest_pose

SUBJECT2 = load_patient_file(PATIENTS / "subject2_65kg_170cm.yaml")
LEG = SUBJECT2.joint_space_leg()
MOTORS = (25.0, 15.0)  # config/exoskeleton.yaml: AK70-10 knee, AK60-6 ankle
DT = 0.002  # the controller's 500 Hz
DEG = math.radians(1.0)
GAIT_LIKE = load_exercise(config_path("exercises.yaml"), "gait_like")
GAIT_PERIOD = GAIT_LIKE.profile("knee").period_s  # 5 s: 24 steps/min


def sine(period, amplitude=20 * DEG, centre=45 * DEG):
    w = 2.0 * math.pi / period
    return lambda t: centre + amplitude * math.sin(w * t)


def piecewise_cycles(periods, amplitude=20 * DEG, centre=45 * DEG, start=0.0):
    """Knee (q, q̇) of whole sine cycles of the given periods one after the other, from
    `start`; continuous in position (each cycle starts and ends at the centre)."""
    edges = [start]
    for p in periods:
        edges.append(edges[-1] + p)

    def knee(t):
        for t0, p in zip(edges, periods, strict=False):
            if t < t0 + p:
                w = 2.0 * math.pi / p
                x = max(t - t0, 0.0)
                return centre + amplitude * math.sin(w * x), amplitude * w * math.cos(w * x)
        return centre, 0.0
    return knee, edges[-1]


def feed_estimator(signal, seconds, estimator=None, dt=DT, t0=0.0):
    """Run `signal(t)` through a GaitPeriod; returns it and [(t, irregular reason)]."""
    est = estimator or GaitPeriod()
    verdicts = []
    for k in range(round(seconds / dt)):
        t = t0 + k * dt
        est.update(t, signal(t))
        verdicts.append((t, est.irregular(t)))
    return est, verdicts


def first_regular(verdicts):
    return next((t for t, why in verdicts if not why), None)


# ----- settings ---------------------------------------------------------------------------------

@pytest.mark.parametrize("field, value", [
    ("min_period", 0.1), ("max_period", 30.0), ("tolerance", 0.0), ("tolerance", math.nan),
    ("min_amplitude", 0.0), ("periods", 1), ("periods", 3.0), ("periods", True)])
def test_gait_settings_are_validated(field, value):
    with pytest.raises(ValueError, match=field):
        GaitSettings(**{field: value})


def test_the_shortest_period_must_be_below_the_longest():
    with pytest.raises(ValueError, match="min_period 4 s must be below max_period 4 s"):
        GaitSettings(min_period=4.0, max_period=4.0)


def test_the_core_refuses_gait_settings_of_the_wrong_type():
    with pytest.raises(ValueError, match="gait"):
        ControlSettings(gait={"min_period": 1.0})


# ----- the period estimator ---------------------------------------------------------------------

@pytest.mark.parametrize("period", [1.2, 2.0, 4.0, 8.0])
def test_a_sine_period_is_found_within_half_a_percent(period):
    est, verdicts = feed_estimator(sine(period), 5 * period)
    # Two measurements a cycle: regular once three agree, within the third cycle.
    assert first_regular(verdicts) is not None and first_regular(verdicts) < 3.0 * period
    assert not est.irregular(verdicts[-1][0])
    assert est.period == pytest.approx(period, rel=0.005)
    assert est.amplitude == pytest.approx(20 * DEG, rel=0.01)


def test_the_gait_like_exercise_period_is_found_within_a_percent():
    """The shipped gait_like knee (5..60°, 5 s stride, ramped in over 5 s) has a second, small
    flexion (loading response, 18°) every cycle: it must not count as a cycle of its own."""
    knee = GAIT_LIKE.profile("knee")
    est, verdicts = feed_estimator(lambda t: knee.sample(t).position, 6 * GAIT_PERIOD)
    start = first_regular(verdicts)
    assert start is not None and start < 3.0 * GAIT_PERIOD
    assert all(not why for t, why in verdicts if t > start)  # regular ever after
    assert est.period == pytest.approx(GAIT_PERIOD, rel=0.01)
    assert est.amplitude == pytest.approx(27.5 * DEG, rel=0.02)  # (60° − 5°) / 2


def test_noise_of_half_a_degree_changes_nothing():
    rng = random.Random(7)
    clean = sine(2.0)
    est, verdicts = feed_estimator(lambda t: clean(t) + rng.gauss(0.0, 0.5 * DEG), 12.0)
    start = first_regular(verdicts)
    assert start is not None and start < 6.0
    assert all(not why for t, why in verdicts if t > start)
    assert est.period == pytest.approx(2.0, rel=0.01)


def test_noise_alone_is_no_gait():
    rng = random.Random(3)
    _, verdicts = feed_estimator(lambda t: 45 * DEG + rng.gauss(0.0, 0.5 * DEG), 20.0)
    assert all(why for _, why in verdicts)


def test_cycles_of_disagreeing_periods_are_not_regular():
    """Cycles alternately 30 % shorter and longer than 2 s: never regular, and said why."""
    knee, end = piecewise_cycles([1.4, 2.6] * 6)
    _, verdicts = feed_estimator(lambda t: knee(t)[0], end)
    assert all(why for _, why in verdicts), first_regular(verdicts)
    assert "periods disagree" in verdicts[-1][1]


def test_a_cadence_change_is_irregular_until_the_new_one_is_measured():
    knee, end = piecewise_cycles([2.0] * 5 + [3.0] * 5)
    est, verdicts = feed_estimator(lambda t: knee(t)[0], end)
    irregular = [t for t, why in verdicts if why and t > 6.0]
    assert irregular and min(irregular) < 10.0 + 3.0  # noticed within the first slower cycle
    assert not verdicts[-1][1] and est.period == pytest.approx(3.0, rel=0.005)


def test_a_master_that_stops_is_irregular_within_one_and_a_tolerance_periods():
    moving = sine(2.0)
    _, verdicts = feed_estimator(lambda t: moving(t) if t < 10.0 else moving(10.0), 14.0)
    before = [why for t, why in verdicts if 8.0 < t < 10.0]
    assert before and not any(before)
    lost, why = next((t, why) for t, why in verdicts if t > 10.0 and why)
    assert lost <= 10.0 + 1.1 * 2.0 + DT
    assert why.startswith("no knee crossing for")


@pytest.mark.parametrize("amplitude, reason", [
    (0.8 * 5 * DEG, "knee amplitude 4.0° below 5.0°"),  # crosses the band, too small
    (0.9 * HYSTERESIS_FRACTION * 5 * DEG, "0 of 3 periods measured"),  # crosses nothing
])
def test_a_small_knee_motion_is_not_a_gait(amplitude, reason):
    _, verdicts = feed_estimator(sine(2.0, amplitude), 12.0)
    assert all(why for _, why in verdicts)
    assert reason in verdicts[-1][1]


def test_a_master_whose_steps_shrink_becomes_irregular():
    big, small = sine(2.0), sine(2.0, 3.5 * DEG)
    _, verdicts = feed_estimator(lambda t: big(t) if t < 8.0 else small(t), 12.0)
    assert not any(why for t, why in verdicts if 6.0 < t < 8.0)
    lost = next(t for t, why in verdicts if t > 6.0 and why)
    assert 8.0 < lost < 10.0  # the first small excursion crosses the band late
    # Its peak-to-trough is known once both halves have been seen (at most a cycle later).
    assert all(why.startswith("knee amplitude 3.") for t, why in verdicts if 10.3 < t < 11.2)


def test_a_period_longer_than_max_period_is_not_regular():
    _, verdicts = feed_estimator(sine(6.0), 30.0, GaitPeriod(GaitSettings(max_period=5.0)))
    assert all(why for _, why in verdicts)
    assert "outside [1, 5] s" in verdicts[-1][1]


@pytest.mark.parametrize("interrupt, reason", [
    ("nan", "since a master sample that was not finite"),
    ("gap", "since a 0.60 s gap in the master's samples")])
def test_a_bad_sample_or_a_gap_starts_the_estimate_over(interrupt, reason):
    est = GaitPeriod()  # max_gap: min_period / 2 = 0.5 s
    est, verdicts = feed_estimator(sine(2.0), 8.0, est)
    assert not verdicts[-1][1]
    if interrupt == "nan":
        est.update(8.0, math.nan)
        t0 = 8.0 + DT
    else:
        t0 = 8.0 - DT + 0.6
    _, after = feed_estimator(sine(2.0), 2.0, est, t0=t0)
    assert all(why for _, why in after)
    assert reason in after[0][1] and est.restarts == 1
    _, later = feed_estimator(sine(2.0), 6.0, est, t0=t0 + 2.0)
    assert not later[-1][1]  # and it comes back


def test_a_gap_shorter_than_half_the_shortest_period_is_bridged():
    est, _ = feed_estimator(sine(2.0), 8.0)
    _, after = feed_estimator(sine(2.0), 4.0, est, t0=8.0 - DT + 0.45)
    assert not any(why for _, why in after) and est.restarts == 0
    assert est.period == pytest.approx(2.0, rel=0.01)


# ----- the delay line and TimedRing.around --------------------------------------------------

def test_the_delay_line_interpolates_between_samples():
    line = DelayLine(span=1.0, period=0.01)
    rng = random.Random(1)
    t = 0.0
    while t < 0.8:
        line.add(t, (1.0 + 2.0 * t, -t), (2.0, -1.0), (0.5 * t, 0.0))
        t += rng.uniform(0.002, 0.01)
    for query in (0.1, 0.3337, 0.5, 0.79):
        (q0, q1), (v0, v1), acc = line.at(query)
        assert q0 == pytest.approx(1.0 + 2.0 * query, abs=1e-12)
        assert q1 == pytest.approx(-query, abs=1e-12)
        assert (v0, v1) == pytest.approx((2.0, -1.0))
        assert acc == pytest.approx((0.5 * query, 0.0), abs=1e-12)
    assert line.at(-0.1) is None and line.at(t + 1.0) is None


def test_an_unknown_acceleration_stays_unknown():
    line = DelayLine(span=1.0, period=0.01)
    line.add(0.0, (0.0, 0.0), (0.0, 0.0), None)
    line.add(0.01, (1.0, 0.0), (0.0, 0.0), None)
    assert line.at(0.005)[2] is None


def test_the_delay_lines_memory_is_bounded_by_the_longest_delay():
    """max_period 10 s at 500 Hz: half a period of samples (2500) and a margin, whatever runs
    through it."""
    mirror = GaitMirror(GaitSettings(max_period=10.0), period=DT)
    assert 2500 <= mirror.delay_line.capacity <= 1.3 * 2500
    for k in range(4 * mirror.delay_line.capacity):
        mirror.feed(k * DT, (0.0, 0.0), (0.0, 0.0), None)
    now = (4 * mirror.delay_line.capacity - 1) * DT
    assert mirror.delay_line.at(now - 5.0) is not None  # the longest delay is there
    assert mirror.delay_line.at(now - 1.3 * 5.0) is None  # older is gone


def test_after_a_restart_no_sample_before_it_is_used():
    line = DelayLine(span=1.0, period=0.01)
    for k in range(50):
        line.add(0.01 * k, (float(k), 0.0), (0.0, 0.0), None)
    line.forget(0.3)
    assert line.at(0.295) is None  # would interpolate from the sample at 0.29
    assert line.at(0.3)[0][0] == pytest.approx(30.0)


@given(st.lists(st.floats(0.0, 1.0), min_size=1, max_size=60),
       st.lists(st.floats(-1.0, 40.0), min_size=1, max_size=40), st.integers(1, 25))
def test_around_finds_the_samples_either_side_like_a_scan(steps, queries, capacity):
    ring = TimedRing(capacity)
    t = 0.0
    kept = []
    for i, step in enumerate(steps):
        t += step
        ring.add(t, i)
        kept = [*kept, (t, i)][-capacity:]
    for q in queries:  # in any order: the walk from the last answer and the bisection
        found = ring.around(q)
        if not kept[0][0] <= q <= kept[-1][0]:
            assert found is None
            continue
        k = max(j for j, (tj, _) in enumerate(kept) if tj <= q)
        after = kept[min(k + 1, len(kept) - 1)]
        assert found == (kept[k][0], kept[k][1], after[0], after[1])


# ----- the control core: closed loops -------------------------------------------------------

def lag_of_the_fundamental(times, master, slave, period):
    """How far `slave` lags `master`, as a fraction of the cycle (0..1): the difference of the
    phases of their components at 1 / `period`, over whole cycles."""
    def phase(values):
        w = 2.0 * math.pi / period
        a = sum(v * math.cos(w * t) for t, v in zip(times, values, strict=True))
        b = sum(v * math.sin(w * t) for t, v in zip(times, values, strict=True))
        return math.atan2(b, a)
    return ((phase(slave) - phase(master)) / (2.0 * math.pi)) % 1.0


def gait_like_master(t):
    s = GAIT_LIKE.sample(t)
    return s.position, s.velocity


@pytest.fixture(scope="module")
def gait_like_loops():
    """The seated leg (knee ≈ 96°) under mirror_gait and follow with the gait_like master."""
    loops = {}
    for mode, seconds in ((Mode.MIRROR_GAIT, 27.0), (Mode.FOLLOW, 20.0)):
        loop = ClosedLoop(make_core(mode=mode), plant_with_passive_stops(SUBJECT2),
                          rest_pose(LEG, PASSIVE_RANGE), period=DT, delay=2)
        loops[mode] = loop.run(seconds, gait_like_master)
    return loops


def engaged_lag(loop, since):
    """The knee lag (fraction of the gait_like cycle) over the last two cycles from `since`."""
    rows = [r for r in loop.trace if since <= r[0] < since + 2 * GAIT_PERIOD]
    times = [r[0] for r in rows]
    return lag_of_the_fundamental(times, [gait_like_master(t)[0][0] for t in times],
                                  [r[1][0] for r in rows], GAIT_PERIOD)


def test_mirror_gait_lags_the_master_knee_by_half_a_cycle(gait_like_loops):
    loop = gait_like_loops[Mode.MIRROR_GAIT]
    results = [r[4] for r in loop.trace]
    mirrored = [r[0] for r in loop.trace if r[4].mode == Mode.MIRROR_GAIT]
    # Held (at the seated pose) until three periods agree, then mirroring for good.
    assert mirrored and 2 * GAIT_PERIOD < mirrored[0] < 3 * GAIT_PERIOD
    assert all(r[4].mode == Mode.MIRROR_GAIT for r in loop.trace if r[0] >= mirrored[0])
    assert all(r.mode == Mode.HOLD for r in results[:10])
    messages = [e.message for r in results for e in r.events]
    assert messages[0] == ("mirror_gait: master gait not regular (0 of 3 periods measured "
                           "since the start): fallback to hold")
    assert "mirror_gait: master gait regular (period 5.00 s): mirroring 2.50 s late" in messages
    assert not any(r.safety.faults for r in results)
    assert all(abs(r.torque[i]) <= lim + 1e-9 for r in results
               for i, lim in enumerate(loop.core.safety.torque_limits))
    # The reference is the master half a period ago, and the slave's knee lags by half.
    period = loop.core.gait.estimator.period
    assert period == pytest.approx(GAIT_PERIOD, rel=0.005)
    engaged = mirrored[0] + loop.core.settings.engage_time + 0.1
    for t, _, _, _, result in loop.trace:
        if t > engaged:
            assert result.q_ref[0] == pytest.approx(
                gait_like_master(t - period / 2)[0][0], abs=0.3 * DEG)
    lag = engaged_lag(loop, engaged)
    assert lag == pytest.approx(0.5, abs=0.05)
    # The tracking itself is FOLLOW's: the knee stays near the delayed master.
    errors = [abs(r[4].q_ref[0] - r[1][0]) for r in loop.trace if r[0] > engaged]
    assert max(errors) < 5 * DEG


def test_follow_does_not_lag_by_half_a_cycle(gait_like_loops):
    """The same measurement on follow: the slave is within a few % of the master (the lag
    check above can fail)."""
    loop = gait_like_loops[Mode.FOLLOW]
    assert all(r[4].mode == Mode.FOLLOW for r in loop.trace)
    lag = engaged_lag(loop, 2 * GAIT_PERIOD)
    assert min(lag, 1.0 - lag) < 0.03


def test_an_irregular_master_falls_back_to_hold_and_mirroring_resumes_from_the_pose():
    """2 s cycles, then cycles alternately 1.4 s and 2.6 s, then 2 s again."""
    periods = [2.0] * 6 + [1.4, 2.6] * 3 + [2.0] * 6
    knee, end = piecewise_cycles(periods)

    def master(t):
        q, v = knee(t)
        return (q, 0.0), (v, 0.0)

    core = make_core(mode=Mode.MIRROR_GAIT)
    loop = ClosedLoop(core, plant_with_passive_stops(SUBJECT2), (45 * DEG, 0.0), period=DT,
                      delay=2)
    loop.run(end, master)
    trace = loop.trace
    irregular_from, regular_again = 12.0, 24.0
    modes = [(r[0], r[4].mode) for r in trace]
    assert any(m == Mode.MIRROR_GAIT for t, m in modes if t < irregular_from)
    held = [t for t, m in modes if irregular_from < t and m == Mode.HOLD]
    assert held and held[0] < irregular_from + 3.0
    lost = next(r for r in trace if r[0] == held[0])[4]
    assert lost.events and lost.events[0].level == "warning"
    assert lost.events[0].message.startswith("mirror_gait: master gait not regular (")
    assert core.gait.estimator.period == pytest.approx(2.0, rel=0.005)
    # Held still while the master is irregular: the hold pose, the leg near it.
    during = [r for r in trace if held[0] < r[0] < regular_again]
    assert all(r[4].mode == Mode.HOLD for r in during)
    pose = during[0][4].q_ref
    assert all(r[4].q_ref == pose for r in during)
    assert max(abs(r[1][0] - pose[0]) for r in during[500:]) < 2 * DEG
    # Regular again: mirroring re-engaged from the measured pose (no step of the reference).
    back = [r for r in trace if r[0] > regular_again and r[4].mode == Mode.MIRROR_GAIT]
    assert back and back[0][0] < regular_again + 3 * 2.0
    assert any("master gait regular" in e.message for e in back[0][4].events)
    first = back[0]
    assert abs(first[4].q_ref[0] - first[1][0]) < 1 * DEG
    assert not any(r[4].safety.faults for r in trace)


# ----- the control core: sequencing ---------------------------------------------------------

class Feed(core_harness.Feed):
    """Ticks a core at 500 Hz with a master knee signal and the slave at a fixed pose."""

    def run(self, seconds, knee=None, q=(45 * DEG, 0.0)):
        master = None if knee is None else (lambda t: (knee(t), 0.0))
        return super().run(seconds, q=q, master=master)


def test_switching_to_mirror_gait_during_a_regular_gait_mirrors_at_once():
    """The estimate runs in every mode: a walking master is mirrored from the first tick."""
    core = make_core(mode=Mode.FOLLOW)
    feed = Feed(core)
    feed.run(8.0, sine(2.0))
    core.request_mode(Mode.MIRROR_GAIT)
    first = feed.run(DT, sine(2.0))[0]
    assert first.mode == Mode.MIRROR_GAIT
    assert [e.message for e in first.events] == [
        "mirror_gait: master gait regular (period 2.00 s): mirroring 1.00 s late"]


@pytest.mark.parametrize("silence, restarted", [(0.3, False), (0.6, True)])
def test_a_stale_master_in_mirror_gait_falls_back_like_follow(silence, restarted):
    """Stale master: the follow fallback (hold). A gap shorter than min_period / 2 (a host
    stall) is bridged and mirroring resumes as soon as the data is fresh, re-engaged from the
    pose; a longer one may have hidden an excursion: the estimate starts over."""
    core = make_core(mode=Mode.MIRROR_GAIT)
    feed = Feed(core)
    assert feed.run(8.0, sine(2.0))[-1].mode == Mode.MIRROR_GAIT
    stale = feed.run(silence)  # the master stops sending
    assert stale[-1].mode == Mode.HOLD and core.fallback_active
    assert any(e.message == "master data stale: fallback to hold" for r in stale
               for e in r.events)
    back = feed.run(2.0, sine(2.0))
    assert not core.fallback_active
    if not restarted:
        assert back[0].mode == Mode.MIRROR_GAIT
        assert [e.message for e in back[0].events] == [
            "mirror_gait: master gait regular (period 2.00 s): mirroring 1.00 s late"]
        assert back[0].q_ref == pytest.approx(feed.slave.position)  # from the pose
        return
    assert all(r.mode == Mode.HOLD for r in back)
    assert [e.message for e in back[0].events] == [
        "mirror_gait: master gait not regular (0 of 3 periods measured since a 0.60 s gap in "
        "the master's samples): fallback to hold"]
    assert feed.run(6.0, sine(2.0))[-1].mode == Mode.MIRROR_GAIT


def test_a_non_finite_master_in_mirror_gait_holds_without_a_fault():
    """A non-finite master is refused before the mirror sees it (in follow too: a fallback,
    not a NONFINITE drop); the mirror holds the pose, no fault."""
    core = make_core(mode=Mode.MIRROR_GAIT)
    feed = Feed(core)
    feed.run(8.0, sine(2.0))
    bad = feed.run(0.2, lambda t: math.nan)
    assert all(r.mode == Mode.HOLD for r in bad)
    assert all(math.isfinite(v) for r in bad for v in r.torque)
    assert not core.safety.faults
    assert "master data not usable (non-finite" in bad[0].events[0].message
