"""ControlCore: the controller's per-tick sequencing (exo_ros.control.tick), with no ROS.

Unit tests drive the core tick by tick with hand-made samples; closed-loop tests run it around
the model leg with the simulated plant's anatomical stops (test/leg_sim.py `ClosedLoop`), with
the loop delay a real chain has (the controller sees the leg one or two ticks late and its
command arrives one or two ticks later).
"""

import dataclasses
import itertools
import math

import pytest
from core_harness import Feed, make_core
from leg_sim import PASSIVE_RANGE, ClosedLoop, plant_with_passive_stops
from paths import PATIENTS

from exo_ros.control import ControlGains, Controller, Mode
from exo_ros.control.law import MAX_SAMPLED_DAMPING, MAX_SAMPLED_STIFFNESS
from exo_ros.control.tick import (
    ControlCore,
    ControlSettings,
    LatestJointState,
    StopCategory,
    TickEvent,
)
from exo_ros.patient import load_patient_file
from exo_ros.safety import Fault, SafetyConfig, SafetyLayer, SafetyWarning
from exo_ros.safety.limits import MAX_SPRING_GAIN
from exo_ros.sim.plant import rest_pose

SUBJECT2 = load_patient_file(PATIENTS / "subject2_65kg_170cm.yaml")
LEG = SUBJECT2.joint_space_leg()
MOTORS = (25.0, 15.0)  # config/exoskeleton.yaml: AK70-10 knee, AK60-6 ankle
#: The guest VM's gains (test/vm/guest_sim_session.py): what a 50–100 Hz loop runs with.
SLOW_LOOP_GAINS = ControlGains(kp=(25.0, 3.0), kd=(2.5, 0.1))
DEG = math.radians(1.0)
REST = rest_pose(LEG, PASSIVE_RANGE)  # seated, relaxed: knee ≈ 96°, foot on its stop ≈ −43.5°


# ----- settings ---------------------------------------------------------------------------------

@pytest.mark.parametrize("field, value", [
    ("period", 0.0), ("period", math.nan), ("fallback_mode", Mode.FOLLOW),
    ("state_lost_time", 0.0), ("stop_time", 6.0), ("stop_time", math.inf),
    ("stop_damping", (0.0, 1.0)), ("stop_damping", (8.0,)),
])
def test_settings_are_validated(field, value):
    with pytest.raises(ValueError, match=field):
        ControlSettings(**{field: value})


@pytest.mark.parametrize("field, value, message", [
    ("period", 0.1000001, r"period=0.1000001 outside \(0, 0.1\] s"),
    ("state_lost_time", 0.0499, r"state_lost_time=0.0499 outside \[0.05, 10\] s"),
    ("state_lost_time", 10.01, r"state_lost_time=10.01 outside \[0.05, 10\] s"),
    ("state_lost_time", math.nan, r"state_lost_time=nan outside"),
    ("stop_time", 0.099, r"stop_time=0.099 outside \[0.1, 5.0\] s"),
    ("stop_damping", (12.0, 50.01), r"stop_damping=\(12.0, 50.01\): two values in \(0, 50\]"),
    ("stop_damping", (math.nan, 1.0), r"stop_damping=\(nan, 1.0\)"),
    ("stop_damping", (1.0, 1.0, 1.0), r"stop_damping=\(1.0, 1.0, 1.0\)"),
    ("fallback_mode", Mode.ASSIST, r"fallback_mode=.*: hold \| gravity"),
    ("gait", {}, r"gait=\{\} must be GaitSettings"),
])
def test_settings_just_outside_their_bounds_are_refused_with_the_bound(field, value, message):
    with pytest.raises(ValueError, match=rf"^ControlSettings\.{message}"):
        ControlSettings(**{field: value})


def test_settings_at_their_bounds_are_accepted():
    ControlSettings(period=0.1, state_lost_time=0.05, stop_time=0.1, stop_damping=(50.0, 1e-3))
    ControlSettings(state_lost_time=10.0, stop_time=5.0, fallback_mode=Mode.GRAVITY)


def test_the_period_estimate_is_a_running_mean_of_the_achieved_period():
    """est += (min(dt, 0.1) − est) / 20, never below the nominal period; a repeated or
    backward tick changes nothing."""
    core = make_core()
    for t in (0.0, 0.002):
        step_at(core, t)
    assert core.period_estimate == 0.002
    step_at(core, 0.012)  # one 10 ms tick
    assert core.period_estimate == pytest.approx(0.002 + 0.008 / 20, rel=1e-12)
    before = core.period_estimate
    step_at(core, 0.012)
    step_at(core, 0.011)
    assert core.period_estimate == before
    step_at(core, 0.511)  # a 0.5 s stall counts as 0.1 s
    assert core.period_estimate == pytest.approx(before + (0.1 - before) / 20, rel=1e-12)
    for k in range(1, 400):  # faster than nominal (1 kHz): decays, never below nominal
        step_at(core, 0.511 + k * 0.001)
    assert core.period_estimate == 0.002


def test_master_data_exactly_master_timeout_old_is_still_fresh():
    core = make_core(config=SafetyConfig(master_timeout=0.125))
    core.request_mode(Mode.FOLLOW)
    slave, master = LatestJointState(), LatestJointState()
    q = (45 * DEG, 0.0)
    master.set(1.0, q, (0.0, 0.0))
    assert step_at(core, 1.125, q=q, master=master, slave=slave).mode == Mode.FOLLOW
    late = step_at(core, 1.1251, q=q, master=master, slave=slave)
    assert late.mode == Mode.HOLD and core.fallback_active
    assert [(e.level, e.message) for e in late.events] == [
        ("warning", "master data stale: fallback to hold")]


def test_leaving_a_tracking_mode_during_its_fallback_ends_the_fallback_quietly():
    core = make_core()
    core.request_mode(Mode.FOLLOW)
    feed = Feed(core)
    q = (45 * DEG, 0.0)
    feed.run(0.5, q=q, master=q)
    stale = feed.run(0.5, q=q)
    assert core.fallback_active and stale[-1].mode == Mode.HOLD
    core.request_mode(Mode.GRAVITY)
    gravity = feed.run(0.1, q=q)
    assert not core.fallback_active and gravity[0].mode == Mode.GRAVITY
    assert not any("master data" in e.message for r in gravity for e in r.events)
    core.request_mode(Mode.FOLLOW)  # still stale: the fallback, announced again
    again = feed.run(0.01, q=q)
    assert [e.message for e in again[0].events] == ["master data stale: fallback to hold"]


def test_a_slave_gap_is_logged_once_when_it_starts_and_once_when_it_ends():
    core = make_core()
    core.request_mode(Mode.GRAVITY)
    feed = Feed(core)
    q = (60 * DEG, 0.0)
    feed.run(0.5, q=q)
    results = feed.run(0.1, q=q, slave_fresh=False) + feed.run(0.1, q=q)
    lines = [(e.level, e.message) for r in results for e in r.events]
    assert len(lines) == 2
    (level, stale), back = lines
    assert level == "error" and stale.endswith(" ms): zero torque until it is fresh")
    assert 20 <= int(stale.removeprefix("slave data stale (").split(" ms")[0]) <= 24
    assert back == ("info", "slave data fresh again: torque ramps in")


# ----- every re-enable starts from the measured pose --------------------------------------------

def test_hold_recaptures_the_measured_pose_whenever_torque_returns():
    """Old behaviour: the hold pose was captured only on entering HOLD, so after stale slave
    data (not latched) the leg was driven back to the old pose at the velocity limit.
    """
    core = make_core()
    core.request_mode(Mode.HOLD)
    feed = Feed(core)
    a = (math.radians(40.0), 0.0)
    feed.run(1.5, q=a)
    assert core.controller.hold_pose == pytest.approx(a)
    # The slave data stops (stale: zero torque, not latched); the leg is then found elsewhere.
    off = feed.run(0.3, q=a, slave_fresh=False)
    assert off[-1].torque == (0.0, 0.0) and not off[-1].safety.faults
    b = (math.radians(85.0), math.radians(-10.0))
    back = feed.run(1.5, q=b)
    assert core.controller.hold_pose == pytest.approx(b)
    # Holding where the leg is costs only its weight: no PD push towards the old pose.
    gravity = LEG.gravity_torque(*b)
    assert back[-1].torque == pytest.approx(gravity, abs=1e-6)


def test_hold_keeps_its_pose_while_torque_is_on():
    """The pose is captured when torque comes on, not every tick: a leg pushed 5° off it
    (torque on throughout) is pulled back towards it."""
    core = make_core()
    core.request_mode(Mode.HOLD)
    feed = Feed(core)
    a = (40 * DEG, 0.0)
    feed.run(1.5, q=a)
    pushed = (45 * DEG, 0.0)
    r = feed.run(0.5, q=pushed)[-1]
    assert r.safety.torque_on and core.controller.hold_pose == pytest.approx(a)
    assert r.torque[0] == pytest.approx(LEG.gravity_torque(*pushed)[0] - 40.0 * 5 * DEG,
                                        abs=1e-6)


def test_hold_after_reset_starts_from_the_pose_at_reset():
    core = make_core()
    core.request_mode(Mode.HOLD)
    feed = Feed(core)
    feed.run(1.5, q=(math.radians(40.0), 0.0))
    feed.run(0.01, q=(math.radians(40.0), 0.0), estop=True)
    b = (math.radians(90.0), math.radians(-20.0))
    feed.run(4.0, q=b)  # the controlled stop ends, e-stop released, still faulted
    assert core.safety.faults & Fault.ESTOP
    assert core.reset(estop=False)[0]
    after = feed.run(1.5, q=b)
    assert core.controller.hold_pose == pytest.approx(b)
    assert after[-1].torque == pytest.approx(LEG.gravity_torque(*b), abs=1e-6)


def test_hold_with_no_measured_pose_gives_no_torque():
    core = make_core()
    core.request_mode(Mode.HOLD)
    results = Feed(core).run(0.5)  # no slave sample at all
    assert all(r.torque == (0.0, 0.0) for r in results)
    assert results[-1].mode == Mode.OFF


@pytest.mark.parametrize("q", [(math.nan, 0.0), (0.5, math.nan)])
def test_hold_with_half_a_measured_pose_holds_nothing(q):
    core = make_core()
    core.request_mode(Mode.HOLD)
    results = Feed(core).run(0.1, q=q)
    assert all(r.torque == (0.0, 0.0) and r.mode == Mode.OFF for r in results)


def test_fallback_gravity_when_the_master_goes_stale():
    core = make_core(fallback_mode=Mode.GRAVITY)
    core.request_mode(Mode.FOLLOW)
    feed = Feed(core)
    q = (math.radians(60.0), 0.0)
    feed.run(2.0, q=q, master=q)
    stale = feed.run(0.5, q=q)  # the master stops; torque stays on, gravity only
    assert stale[-1].mode == Mode.GRAVITY
    assert any(e.message.startswith("master data stale") for r in stale for e in r.events)
    assert stale[-1].torque == pytest.approx(LEG.gravity_torque(*q), abs=1e-6)


def test_a_master_back_after_its_fallback_is_re_engaged_from_the_held_pose():
    """A lost link: following, then hold while the master is silent, then the master fresh
    again 30° away (it moved on meanwhile). The reference starts at the leg's pose, never a
    step onto the master, and blends onto it within engage_time; no fault."""
    core = make_core()  # fallback hold, engage_time 2 s
    core.request_mode(Mode.FOLLOW)
    feed = Feed(core)
    q = (math.radians(60.0), 0.0)
    feed.run(3.0, q=q, master=q)  # ramped in and following
    held = feed.run(0.5, q=q)
    assert held[-1].mode == Mode.HOLD and held[-1].q_ref == pytest.approx(q)
    master = (math.radians(90.0), math.radians(-10.0))
    back = []
    for _ in range(1250):  # 2.5 s; an ideal leg: where the last reference was
        back += feed.run(feed.period, q=back[-1].q_ref if back else q, master=master)
    assert back[0].mode == Mode.FOLLOW
    assert any(e.message == "master data fresh again: following" for e in back[0].events)
    assert back[0].q_ref == pytest.approx(q, abs=1e-9)
    knee = [r.q_ref[0] for r in back]
    assert all(b >= a for a, b in itertools.pairwise(knee))  # towards the master, no step back
    assert max(b - a for a, b in itertools.pairwise(knee)) < math.radians(0.1)  # per 2 ms tick
    arrived = next(i for i, r in enumerate(back) if r.q_ref == pytest.approx(master, abs=1e-9))
    assert arrived * feed.period <= 2.0 + 1e-9
    assert not any(r.safety.faults for r in (*held, *back))


# ----- slave data: stale gaps and lost data -------------------------------------------------------

def test_a_short_slave_gap_is_not_latched_and_torque_ramps_in_again():
    core = make_core(state_lost_time=1.0)
    core.request_mode(Mode.GRAVITY)
    feed = Feed(core)
    q = (math.radians(60.0), 0.0)
    feed.run(1.5, q=q)
    gap = feed.run(0.5, q=q, slave_fresh=False)
    assert gap[-1].torque == (0.0, 0.0) and not gap[-1].safety.faults
    back = feed.run(1.5, q=q)
    assert 0.0 < back[0].safety.ramp < 0.05 or back[0].torque == (0.0, 0.0)
    assert back[-1].torque == pytest.approx(LEG.gravity_torque(*q), abs=1e-6)


def test_slave_data_lost_for_longer_than_state_lost_time_latches():
    core = make_core(state_lost_time=1.0)
    core.request_mode(Mode.GRAVITY)
    feed = Feed(core)
    q = (math.radians(60.0), 0.0)
    feed.run(1.5, q=q)
    feed.run(1.1, q=q, slave_fresh=False)
    assert core.safety.faults & Fault.STATE_LOST
    back = feed.run(1.0, q=q)  # fresh data does not bring torque back: reset does
    assert all(r.torque == (0.0, 0.0) for r in back)
    assert core.reset(estop=False)[0]
    feed.run(0.01, q=q)
    core.request_mode(Mode.GRAVITY)
    again = feed.run(1.5, q=q)
    assert again[-1].torque == pytest.approx(LEG.gravity_torque(*q), abs=1e-6)


def test_no_slave_data_at_start_up_is_not_a_lost_state():
    core = make_core(state_lost_time=0.1)
    core.request_mode(Mode.GRAVITY)
    Feed(core).run(1.0)
    assert not core.safety.faults


# ----- stop categories ---------------------------------------------------------------------------

def test_estop_is_a_controlled_stop_that_only_removes_energy():
    core = make_core(stop_time=2.0, stop_damping=(8.0, 1.0))
    core.request_mode(Mode.GRAVITY)
    feed = Feed(core)
    q = (math.radians(40.0), 0.0)
    before = feed.run(1.5, q=q)[-1].torque
    # The leg falls while the e-stop is pressed: knee −1 rad/s (extending... any sign).
    stop = feed.run(0.5, q=q, qd=(3.0, -2.0), estop=True)
    assert stop[0].stop == StopCategory.CONTROLLED
    for r in stop:
        assert abs(r.torque[0]) <= abs(before[0]) + 1e-12
        assert abs(r.torque[1]) <= abs(before[1]) + 1e-12
        # pure damping: opposite to the motion
        assert r.torque[0] <= 0.0 and r.torque[1] >= 0.0
    assert stop[-1].torque[0] == pytest.approx(-min(8.0 * 3.0, abs(before[0])))
    # It ends within stop_time (the leg keeps moving here), then torque off, still latched.
    rest = feed.run(2.0, q=q, qd=(3.0, -2.0), estop=True)
    assert rest[-1].torque == (0.0, 0.0) and rest[-1].stop == StopCategory.IMMEDIATE
    ended = next(i for i, r in enumerate(stop + rest) if r.torque == (0.0, 0.0))
    assert ended * feed.period <= 2.0 + 2 * feed.period


def test_a_controlled_stop_ends_early_once_the_leg_is_at_rest():
    core = make_core(stop_time=5.0)
    core.request_mode(Mode.GRAVITY)
    feed = Feed(core)
    q = (math.radians(40.0), 0.0)
    feed.run(1.5, q=q)
    stop = feed.run(2.0, q=q, qd=(0.0, 0.0), estop=True)
    end = next(i for i, r in enumerate(stop) if r.stop == StopCategory.IMMEDIATE) * feed.period
    assert 0.5 <= end <= 0.9  # MIN_STOP_TIME, then REST_TIME still — not the 5 s limit


@pytest.mark.parametrize("operator", [False, True])
def test_the_tick_a_controlled_stop_completes_in_is_already_zero_torque(operator):
    """Old risk: the stop's "torque off" return could be anything — the next tick is zero
    anyway (latched or mode off), so only the completing tick itself shows it. Here the leg
    keeps moving, so the stop ends on its time limit; the knee's damping torque is non-zero up
    to the tick before and exactly zero (both joints) from the completing tick on."""
    core = make_core(stop_time=0.6)
    core.request_mode(Mode.GRAVITY)
    feed = Feed(core)
    q = (math.radians(40.0), 0.0)
    feed.run(1.5, q=q)
    if operator:
        core.request_mode(Mode.OFF)
    results = feed.run(1.0, q=q, qd=(1.0, -1.0), estop=not operator)
    assert results[0].stop == StopCategory.CONTROLLED
    end = next(i for i, r in enumerate(results) if r.stop != StopCategory.CONTROLLED)
    done = results[end]
    assert results[end - 1].torque[0] < 0.0 and results[end - 1].torque[1] > 0.0
    assert done.torque == (0.0, 0.0)
    assert done.stop == (StopCategory.NONE if operator else StopCategory.IMMEDIATE)
    messages = [e.message for e in done.events]
    assert any(m.startswith("controlled stop complete after 0.60 s (time limit)")
               for m in messages), messages
    assert all(r.torque == (0.0, 0.0) for r in results[end:])
    assert end * feed.period == pytest.approx(0.6, abs=1.5 * feed.period)


def test_a_controlled_stop_at_rest_says_so_and_ends_with_zero_torque():
    core = make_core(stop_time=5.0)
    core.request_mode(Mode.GRAVITY)
    feed = Feed(core)
    q = (math.radians(40.0), 0.0)
    feed.run(1.5, q=q)
    results = feed.run(1.0, q=q, estop=True)
    end = next(i for i, r in enumerate(results) if r.stop != StopCategory.CONTROLLED)
    assert results[end].torque == (0.0, 0.0)
    assert any("(at rest): torque off" in e.message for e in results[end].events)


def test_slave_data_going_stale_during_a_controlled_stop_turns_it_into_category_0():
    """The stop's damper needs the measured velocity: once the slave data is stale the stop
    becomes category 0 in that same tick (zero torque, logged), not a damper on old data."""
    core = make_core(stop_time=3.0)
    core.request_mode(Mode.GRAVITY)
    feed = Feed(core)
    q = (math.radians(40.0), 0.0)
    feed.run(1.5, q=q)
    stop = feed.run(0.2, q=q, qd=(1.0, -1.0), estop=True)
    assert stop[-1].torque[0] < 0.0 and stop[-1].stop == StopCategory.CONTROLLED
    gap = feed.run(0.1, q=q, qd=(1.0, -1.0), estop=True, slave_fresh=False)
    first = next(i for i, r in enumerate(gap) if r.stop != StopCategory.CONTROLLED)
    assert first > 0 and gap[first - 1].torque[0] < 0.0  # the damper acts while data is fresh
    assert gap[first].stop == StopCategory.IMMEDIATE
    assert gap[first].torque == (0.0, 0.0)
    assert ("error", "controlled stop: slave data not trusted any more: torque off now "
                     "(category 0)") in [(e.level, e.message) for e in gap[first].events]
    assert all(r.torque == (0.0, 0.0) for r in gap[first:])


def step_at(core, t, q=(40 * DEG, 0.0), qd=(0.0, 0.0), estop=False, master=None,
            slave=None):
    """One tick at exactly `t` with a fresh slave sample (and the master's, if given)."""
    slave = slave if slave is not None else LatestJointState()
    slave.set(t, q, qd, (0.0, 0.0))
    master = master if master is not None else LatestJointState()
    return core.step(t, master, slave, estop)


def stop_ticks(core, times, qd, estop=True):
    slave = LatestJointState()
    return [step_at(core, t, qd=qd(t) if callable(qd) else qd, estop=estop, slave=slave)
            for t in times]


def completed(results):
    """(index, message) of the tick whose events say the controlled stop completed."""
    return next((i, e) for i, r in enumerate(results) for e in r.events
                if e.message.startswith("controlled stop complete"))


def test_a_controlled_stop_at_rest_ends_at_exactly_min_stop_time():
    """Still from the stop's first tick: at rest once it has run MIN_STOP_TIME (0.5 s, here
    exactly on a tick) — not one tick later."""
    core = make_core(stop_time=5.0)
    results = stop_ticks(core, [k * 0.0625 for k in range(12)], qd=(0.0, 0.0))
    assert results[0].stop == StopCategory.CONTROLLED
    i, event = completed(results)
    assert i == 8 and event.level == "warning"
    assert event.message == "controlled stop complete after 0.50 s (at rest): torque off"
    assert results[i].stop == StopCategory.IMMEDIATE  # the e-stop stays latched


def test_a_controlled_stop_at_rest_needs_rest_time_still_exactly():
    """Moving until t = 0, still from then on: at rest at exactly REST_TIME (0.3 s) later."""
    core = make_core(stop_time=5.0)
    times = [round(-1.0 + k * 0.1, 10) for k in range(16)]
    results = stop_ticks(core, times, qd=lambda t: (0.5, 0.0) if t < 0.0 else (0.0, 0.0))
    i, event = completed(results)
    assert times[i] == 0.3 and "(at rest)" in event.message


def test_a_controlled_stop_ends_at_exactly_stop_time_while_the_leg_moves():
    core = make_core(stop_time=0.6)
    times = [round(k * 0.1, 10) for k in range(10)]
    results = stop_ticks(core, times, qd=(1.0, 0.0))
    i, event = completed(results)
    assert times[i] == 0.6
    assert event.message == "controlled stop complete after 0.60 s (time limit): torque off"


@pytest.mark.parametrize("qd", [(0.05, 0.0), (0.0, -0.05)])
def test_a_joint_at_exactly_rest_speed_is_not_at_rest(qd):
    from exo_ros.safety.controlled_stop import REST_SPEED

    assert max(abs(v) for v in qd) == REST_SPEED
    core = make_core(stop_time=1.0)
    times = [round(k * 0.1, 10) for k in range(14)]
    i, event = completed(stop_ticks(core, times, qd=qd))
    assert times[i] == 1.0 and "(time limit)" in event.message


def test_an_estop_on_the_first_tick_has_no_torque_to_keep():
    """The stop's torque never exceeds what was applied when it began: nothing, before the
    first tick — the damper stays at zero however the leg moves."""
    core = make_core()
    core.request_mode(Mode.GRAVITY)
    results = stop_ticks(core, [k * 0.002 for k in range(50)], qd=(2.0, -2.0))
    assert results[0].stop == StopCategory.CONTROLLED
    assert all(r.torque == (0.0, 0.0) for r in results)


def test_the_stop_damper_is_capped_for_the_achieved_period():
    """At 50 Hz the configured stop damping (12, 1) would ring: each joint's is capped at
    MAX_SAMPLED_DAMPING·I/T (9.6 and 0.57 N·m·s/rad for this patient)."""
    core = make_core(rate=50.0)
    core.request_mode(Mode.GRAVITY)
    feed = Feed(core, period=0.02)
    q = (math.radians(60.0), math.radians(-20.0))
    before = feed.run(4.0, q=q)[-1].torque
    qd = (0.3, -0.5)
    stop = feed.run(0.2, q=q, qd=qd, estop=True)
    period = core.period_estimate
    assert period == pytest.approx(0.02)
    cap = [MAX_SAMPLED_DAMPING * i / period for i in core.inertia]
    assert cap[0] < 12.0 and cap[1] < 1.0
    expected = (-cap[0] * qd[0], -cap[1] * qd[1])
    assert all(abs(e) < abs(b) for e, b in zip(expected, before, strict=True))  # not the cap
    assert stop[-1].torque == pytest.approx(expected, rel=1e-9)


def test_an_estop_during_an_operator_stop_continues_that_stop():
    """One stop at a time: the e-stop pressed while an operator stop lowers the leg is logged
    and latched, but the stop goes on (same damper, same deadline from its start) and,
    latched now, ends in zero torque until reset."""
    core = make_core(stop_time=1.0)
    core.request_mode(Mode.GRAVITY)
    feed = Feed(core)
    q = (math.radians(40.0), 0.0)
    feed.run(1.5, q=q)
    core.request_mode(Mode.OFF)
    operator = feed.run(0.4, q=q, qd=(1.0, 0.0))
    pressed = feed.run(1.0, q=q, qd=(1.0, 0.0), estop=True)
    fault = [e for e in pressed[0].events if e.message.startswith("FAULT")]
    assert len(fault) == 1 and fault[0].level == "error"
    assert fault[0].message.startswith("FAULT ESTOP: controlled stop, latched until ~/reset")
    assert pressed[0].stop == StopCategory.CONTROLLED
    assert pressed[0].torque == operator[-1].torque
    i, _ = completed(operator + pressed)
    assert i * feed.period == pytest.approx(1.0, abs=1.5 * feed.period)
    assert (operator + pressed)[i].stop == StopCategory.IMMEDIATE


@pytest.mark.parametrize("bad", ["nan_slave", "range"])
def test_untrusted_data_is_a_category_0_stop_in_the_same_tick(bad):
    core = make_core()
    core.request_mode(Mode.FOLLOW)
    feed = Feed(core)
    q = (math.radians(40.0), 0.0)
    assert feed.run(3.0, q=q, master=q)[-1].torque != (0.0, 0.0)
    if bad == "nan_slave":  # the slave's own feedback: nothing to trust
        result = feed.run(0.002, q=(math.nan, 0.0), master=q)[0]
    else:  # a lost zero: the knee reads 30° past its limit
        result = feed.run(0.002, q=(math.radians(150.0), 0.0), master=q)[0]
    assert result.torque == (0.0, 0.0)
    assert result.stop == StopCategory.IMMEDIATE


def test_a_nan_master_sample_is_the_fallback_not_a_category_0_drop():
    """The master is only a reference: a NaN in it leaves the slave's feedback trusted, so the
    leg is held where it is (fallback hold), not dropped by a NONFINITE fault."""
    core = make_core()
    core.request_mode(Mode.FOLLOW)
    feed = Feed(core)
    q = (math.radians(40.0), 0.0)
    before = feed.run(3.0, q=q, master=q)[-1].torque
    bad = feed.run(0.5, q=q, master=(math.nan, 0.0))
    assert all(r.mode == Mode.HOLD and not r.safety.faults for r in bad)
    assert all(r.stop == StopCategory.NONE for r in bad)
    assert any("master data not usable" in e.message for r in bad for e in r.events)
    assert bad[-1].torque == pytest.approx(before, abs=1e-6)  # G(q): held, no drop, no jump
    assert bad[-1].torque == pytest.approx(LEG.gravity_torque(*q), abs=1e-6)
    back = feed.run(0.1, q=q, master=q)
    assert back[-1].mode == Mode.FOLLOW and not back[-1].safety.faults


def test_a_driver_fault_zeroes_torque_and_re_engages_from_the_measured_pose():
    """A driver fault that kept motor mode (under-voltage, reply timeout, a second command
    source) and its reset: while the driver is down the leg sinks from a to b; when it is back
    the torque ramps in holding b, never pushing towards a, the HOLD target from before."""
    core = make_core()
    core.request_mode(Mode.HOLD)
    feed = Feed(core)
    a, b = (math.radians(40.0), 0.0), (math.radians(80.0), math.radians(-15.0))
    feed.run(1.5, q=a)
    down = [core.step(feed.t + i * feed.period, feed.master, feed.slave, driver_ok=False)
            for i in range(100)]
    feed.t += 100 * feed.period
    assert all(r.torque == (0.0, 0.0) and not r.safety.faults for r in down)
    assert [(i, e.level, e.message) for i, r in enumerate(down) for e in r.events
            if "driver" in e.message] == [
        (0, "error", "driver fault or not enabled: zero torque until it is back, then "
                     "re-engaged from the measured pose")]
    back = feed.run(1.5, q=b)
    assert [(i, e.level, e.message) for i, r in enumerate(back) for e in r.events
            if "driver" in e.message] == [
        (0, "info", "driver enabled again: torque ramps in from the measured pose")]
    assert core.controller.hold_pose == pytest.approx(b)
    gravity = LEG.gravity_torque(*b)
    for r in back:  # ramp·G(b) at most: nothing towards a
        assert r.torque[0] == pytest.approx(r.safety.ramp * gravity[0], abs=1e-6)
    assert back[-1].torque == pytest.approx(gravity, abs=1e-6)


def test_a_second_slave_source_is_a_latched_category_0_fault():
    core = make_core()
    core.request_mode(Mode.GRAVITY)
    feed = Feed(core)
    q = (math.radians(40.0), 0.0)
    assert feed.run(1.5, q=q)[-1].torque != (0.0, 0.0)
    core.latch(Fault.STATE_SOURCE)
    after = feed.run(0.5, q=q, qd=(1.0, 0.0))
    assert all(r.torque == (0.0, 0.0) for r in after)
    assert after[0].stop == StopCategory.IMMEDIATE and after[-1].safety.faults & Fault.STATE_SOURCE
    assert [e.level for e in after[0].events] == ["error"]  # the fault; no stop "completes"
    assert after[0].events[0].message.startswith(
        "FAULT STATE_SOURCE: zero torque (category 0), latched until ~/reset")
    assert after[0].events[0].message.endswith(
        "(measured knee 40.0°, ankle 0.0°, reference none)")
    assert core.reset(estop=False)[0]
    assert feed.run(1.5, q=q)[-1].torque == pytest.approx(LEG.gravity_torque(*q), abs=1e-6)


def test_a_category_0_fault_cuts_a_controlled_stop_short():
    core = make_core(stop_time=3.0)
    core.request_mode(Mode.GRAVITY)
    feed = Feed(core)
    q = (math.radians(40.0), 0.0)
    feed.run(1.5, q=q)
    stop = feed.run(0.2, q=q, qd=(1.0, 0.0), estop=True)
    assert stop[-1].torque[0] < 0.0
    cut = feed.run(0.002, q=(math.nan, 0.0), qd=(1.0, 0.0), estop=True)[0]
    assert cut.torque == (0.0, 0.0) and cut.stop == StopCategory.IMMEDIATE
    assert [e.level for e in cut.events] == ["error"]  # one line: the fault, nothing else
    assert cut.events[0].message.startswith(
        "FAULT NONFINITE: zero torque (category 0, controlled stop cut short), latched")


def test_mode_off_from_torque_on_is_a_controlled_stop_not_a_drop():
    core = make_core(stop_time=2.0)
    core.request_mode(Mode.GRAVITY)
    feed = Feed(core)
    q = (math.radians(40.0), 0.0)
    feed.run(1.5, q=q)
    core.request_mode(Mode.OFF)
    stop = feed.run(0.2, q=q, qd=(1.0, 0.0))
    assert stop[0].stop == StopCategory.CONTROLLED and stop[-1].torque[0] < 0.0
    assert [(e.level, e.message) for e in stop[0].events] == [
        ("warning", "operator stop (mode off): controlled stop (category 1: lowered under "
                    "damping for at most 2 s, then zero torque)")]
    done = feed.run(2.0, q=q, qd=(1.0, 0.0))
    assert done[-1].torque == (0.0, 0.0) and done[-1].stop == StopCategory.NONE
    assert not core.safety.faults  # an operator stop is no fault
    core.request_mode(Mode.GRAVITY)  # torque comes back by asking for it
    assert feed.run(1.5, q=q)[-1].torque == pytest.approx(LEG.gravity_torque(*q), abs=1e-6)


def test_reset_is_refused_while_the_estop_is_pressed():
    core = make_core()
    ok, message = core.reset(estop=True)
    assert not ok and message == "release /estop first"


def test_reset_says_what_it_cleared():
    core = make_core()
    assert core.reset(estop=False) == (True, "nothing latched; torque ramps in again")
    core.latch(Fault.STATE_SOURCE)
    assert core.reset(estop=False) == (True, "cleared STATE_SOURCE; torque ramps in again")
    assert not core.safety.faults
    after = step_at(core, 0.0)  # no stop left over: nothing "completes", nothing stops
    assert after.stop == StopCategory.NONE and after.events == ()


# ----- damping capped for the achieved loop period ------------------------------------------------

def test_damping_is_capped_for_the_period_the_loop_achieves():
    core = make_core(rate=500.0)
    core.request_mode(Mode.GRAVITY)
    nominal = core.controller.applied_kd
    assert nominal == ControlGains().kd  # fine at 500 Hz
    late = 0.02  # the host only manages 50 Hz
    feed = Feed(core, period=late)
    feed.run(4.0, q=(math.radians(60.0), 0.0))  # 200 ticks: the running mean has settled
    ankle_inertia = core.inertia[1]
    cap = MAX_SAMPLED_DAMPING * ankle_inertia / late
    assert cap < ControlGains().kd[1]  # the default ankle kd would ring at 50 Hz
    assert core.controller.applied_kd[1] == pytest.approx(cap, rel=1e-2)
    assert core.controller.applied_kd[0] == ControlGains().kd[0]  # the knee is heavy enough
    # kp·dt²/I ≤ 0.0625: the ankle's kp 10 → 0.0625 · I / 0.02², the knee's 40 stays
    assert core.controller.applied_kp[1] == pytest.approx(
        MAX_SAMPLED_STIFFNESS * ankle_inertia / late**2, rel=1e-2)
    assert core.controller.applied_kp[0] == ControlGains().kp[0]
    soft = core.safety._soft[1]  # recomputed when the period moved by 2 %: within 3 % here
    assert soft.k_velocity * late / ankle_inertia <= 1.03 * MAX_SAMPLED_DAMPING
    assert soft.k_velocity * soft.k_position * late ** 2 / ankle_inertia <= 1.07 * MAX_SPRING_GAIN
    # Back to the nominal rate: the estimate decays and the configured kd returns.
    Feed(core, period=0.002).run(3.0, q=(math.radians(60.0), 0.0))
    assert core.controller.applied_kd == ControlGains().kd
    assert core.controller.applied_kp == ControlGains().kp


def test_a_single_host_stall_does_not_soften_the_loop():
    """The caps follow the period the loop keeps, not one late tick: after one 300 ms stall
    in a 500 Hz loop the gains stay as configured (the stall is the watchdogs' business)."""
    core = make_core(rate=500.0)
    core.request_mode(Mode.GRAVITY)
    feed = Feed(core, period=0.002)
    feed.run(1.0, q=(math.radians(60.0), 0.0))
    feed.t += 0.3
    feed.run(0.01, q=(math.radians(60.0), 0.0))
    assert core.controller.applied_kp == ControlGains().kp
    assert core.controller.applied_kd[0] == ControlGains().kd[0]


# ----- closed loop: enabling from rest ----------------------------------------------------------

def engage_from_rest(rate, gains, delay=2, tick_period=None, patient=SUBJECT2, mass_scale=1.0,
                     leg_model=None, seconds=6.0):
    """Follow a master parked at the exercise's start pose from the seated rest pose."""
    core = make_core(rate=rate, gains=gains, patient=patient)
    core.request_mode(Mode.FOLLOW)
    leg = patient.joint_space_leg()
    loop = ClosedLoop(core, plant_with_passive_stops(patient, mass_scale, leg_model),
                      rest_pose(leg, PASSIVE_RANGE), period=1.0 / rate, delay=delay)
    target = (math.radians(45.0), 0.0)
    loop.run(seconds, lambda t: (target, (0.0, 0.0)), tick_period=tick_period)
    return loop, target


def wiggle(trace, joint):
    """Total variation of the commanded torque over its range: 1 for a monotonic ramp, about
    2–3 for a ramp with one overshoot, much more for a command that oscillates.
    """
    values = [r[3][joint] for r in trace]
    spread = max(values) - min(values)
    return sum(abs(b - a) for a, b in itertools.pairwise(values)) / spread if spread > 0 else 0.0


def torque_reversals(trace, joint):
    """Sign changes of the commanded torque (ignoring sub-0.2 N·m wiggles around zero)."""
    return sum(1 for a, b in itertools.pairwise(trace)
               if a[3][joint] * b[3][joint] < 0.0 and abs(a[3][joint] - b[3][joint]) > 0.2)


@pytest.mark.parametrize("rate, gains, delay", [
    (1000.0, ControlGains(), 2), (500.0, ControlGains(), 2), (250.0, ControlGains(), 2),
    (100.0, SLOW_LOOP_GAINS, 2), (50.0, SLOW_LOOP_GAINS, 1)])
def test_enabling_from_the_seated_rest_pose_is_smooth_at_every_supported_rate(rate, gains,
                                                                            delay):
    """Old behaviour (references clipped to the hard limits, the soft zone a fixed 172 N·m/rad
    spring): the foot, resting on its stop below the patient's range, chattered ±2 N·m at
    ~12 Hz at 500 Hz with two ticks of delay, and at 50 Hz the knee swung to 128° and latched.
    `delay` ticks each way: a round trip of 4 ticks (8 ms at 500 Hz) is pessimistic for the
    nodes; at 50 Hz 2 ticks (40 ms, as in the VM session) is the realistic one.
    """
    loop, target = engage_from_rest(rate, gains, delay=delay)
    trace = loop.trace
    assert not any(r[4].safety.faults for r in trace)
    assert torque_reversals(trace, 0) == 0 and torque_reversals(trace, 1) == 0
    assert wiggle(trace, 0) < 3.0 and wiggle(trace, 1) < 3.0
    peak = [max(abs(r[2][j]) for r in trace) for j in range(2)]
    assert peak[0] < 1.0 and peak[1] < 1.5  # the 2 s blend of 51° peaks at 0.7 rad/s
    last = [r for r in trace if r[0] > 5.0]  # holding at the target: a steady command
    spread = [max(r[3][j] for r in last) - min(r[3][j] for r in last) for j in range(2)]
    assert spread[0] < 0.5 and spread[1] < 0.3
    assert abs(loop.q[0] - target[0]) < 2 * DEG and abs(loop.q[1] - target[1]) < 2 * DEG


@pytest.mark.parametrize("achieved", [0.008, "jitter"])
def test_enabling_stays_smooth_when_the_loop_runs_slower_than_nominal(achieved):
    ticks = iter([0.002] * 7 + [0.02, 0.01, 0.004] for _ in range(10**6))
    flat = (p for group in ticks for p in group)
    loop, target = engage_from_rest(500.0, ControlGains(), tick_period=(
        (lambda t: achieved) if achieved != "jitter" else (lambda t: next(flat))))
    trace = loop.trace
    assert not any(r[4].safety.faults for r in trace)
    assert torque_reversals(trace, 0) == 0 and torque_reversals(trace, 1) == 0
    assert abs(loop.q[0] - target[0]) < 2 * DEG


# ----- closed loop: the two stop categories from knee 30° --------------------------------------

@pytest.mark.parametrize("rate", [500.0, 100.0])
def test_a_controlled_stop_from_knee_30_lowers_the_leg_without_a_swing(rate):
    """The issue's numbers: after a category-1 stop from knee 30° in follow the knee never
    passes the hanging pose by more than 5° and its speed stays under 1.5 rad/s. Before
    (immediate torque-off) the knee swung to 149°, 55° past hanging.
    """
    core = make_core(rate=rate, gains=ControlGains() if rate >= 250 else SLOW_LOOP_GAINS)
    core.request_mode(Mode.FOLLOW)
    pose = (math.radians(30.0), 0.0)
    loop = ClosedLoop(core, plant_with_passive_stops(SUBJECT2), pose, period=1.0 / rate)
    loop.run(3.0, lambda t: (pose, (0.0, 0.0)))
    start = len(loop.trace)
    loop.run(9.0, lambda t: (pose, (0.0, 0.0)), estop=lambda t: True)
    after = loop.trace[start:]
    knee_max = max(r[1][0] for r in after)
    speed = max(abs(r[2][0]) for r in after)
    assert knee_max <= REST[0] + 5 * DEG
    assert speed < 1.5
    assert after[-1][3] == (0.0, 0.0)  # torque off at the end
    assert after[0][4].stop == StopCategory.CONTROLLED


def test_an_immediate_stop_from_knee_30_is_zero_torque_within_one_cycle():
    core = make_core()
    core.request_mode(Mode.FOLLOW)
    pose = (math.radians(30.0), 0.0)
    loop = ClosedLoop(core, plant_with_passive_stops(SUBJECT2), pose, period=0.002)
    loop.run(3.0, lambda t: (pose, (0.0, 0.0)))
    assert loop.trace[-1][3] != (0.0, 0.0)
    start = len(loop.trace)
    # A category-0 fault (a NaN master is a fallback now, not one): a second slave source.
    core.latch(Fault.STATE_SOURCE)
    loop.run(3.5, lambda t: (pose, (0.0, 0.0)))
    first = loop.trace[start]
    assert first[3] == (0.0, 0.0) and first[4].stop == StopCategory.IMMEDIATE
    assert all(r[3] == (0.0, 0.0) for r in loop.trace[start:])


# ----- the master's acceleration, for the model feedforward ----------------------------------

def test_a_sample_estimates_its_acceleration_from_stamped_velocities():
    """v = A ω cos ωt sampled at 500 Hz: the estimate follows a = −A ω² sin ωt delayed by the
    cascade's time constants (3 × 10 ms) and half a sample (the difference), within 3 % of
    the amplitude A ω²."""
    from exo_ros.control.tick import ACCELERATION_STAGES, ACCELERATION_TAU

    sample = LatestJointState()
    amplitude, w = math.radians(20.0), 2.0 * math.pi * 0.5
    worst = 0.0
    for k in range(2000):
        t = k * 0.002
        sample.set(100.0 + t, (0.0, 0.0), (amplitude * w * math.cos(w * t), 0.0), stamp=t)
        if t > 0.5:
            delay = ACCELERATION_STAGES * ACCELERATION_TAU + 0.001
            expected = -amplitude * w * w * math.sin(w * (t - delay))
            worst = max(worst, abs(sample.acceleration[0] - expected))
    assert worst < 0.03 * amplitude * w * w


def test_a_gap_in_the_stamps_restarts_the_acceleration_estimate():
    sample = LatestJointState()
    sample.set(0.0, (0.0, 0.0), (0.0, 0.0), stamp=0.0)
    assert sample.acceleration is None
    sample.set(0.002, (0.0, 0.0), (0.01, 0.0), stamp=0.002)
    assert sample.acceleration == pytest.approx((5.0, 0.0))
    sample.set(0.5, (0.0, 0.0), (1.0, 0.0), stamp=0.5)  # 0.5 s later: no derivative across it
    assert sample.acceleration is None


def test_a_sample_keeps_its_stamp_and_effort():
    sample = LatestJointState()
    assert math.isnan(sample.stamp) and not sample.seen
    sample.set(5.0, (0.1, 0.2), (0.0, 0.0), (1.5, -2.5), stamp=4.9)
    assert sample.stamp == 4.9 and sample.received_at == 5.0 and sample.age(5.25) == 0.25
    assert sample.effort == (1.5, -2.5)
    sample.set(5.002, (0.1, 0.2), (0.0, 0.0))  # no effort, no stamp: the effort is kept
    assert sample.effort == (1.5, -2.5) and sample.stamp == 5.002


def test_the_acceleration_estimate_of_both_joints_by_hand():
    """First derivative as is (it seeds every stage), then each stage of the cascade
    s += k (its input − s), k = dt / (τ + dt), the last stage's output the estimate."""
    from exo_ros.control.tick import ACCELERATION_STAGES, ACCELERATION_TAU

    assert ACCELERATION_STAGES == 3
    sample = LatestJointState()
    sample.set(0.0, (0.0, 0.0), (0.0, 0.0), stamp=0.0)
    sample.set(0.002, (0.0, 0.0), (0.01, 0.02), stamp=0.002)
    assert sample.acceleration == pytest.approx((5.0, 10.0))
    sample.set(0.004, (0.0, 0.0), (0.01, 0.06), stamp=0.004)  # raw (0, 20)
    k = 0.002 / (ACCELERATION_TAU + 0.002)
    # the step of the input, (−5, +10), reaches the third stage as k³ of it
    assert sample.acceleration == pytest.approx((5.0 - k**3 * 5.0, 10.0 + k**3 * 10.0),
                                                rel=1e-12)
    sample.set(0.006, (0.0, 0.0), (0.01, 0.06), stamp=0.006)  # raw (0, 0)
    s1 = 5.0 - k * 5.0
    s1, s2 = s1 + k * (0.0 - s1), 5.0 - k * k * 5.0
    s2 = s2 + k * (s1 - s2)
    s3 = 5.0 - k**3 * 5.0
    assert sample.acceleration[0] == pytest.approx(s3 + k * (s2 - s3), rel=1e-12)


def test_a_non_finite_derivative_restarts_the_acceleration_estimate():
    """A refused (NaN) velocity between two good ones: None, then a fresh seed, never a NaN
    carried in the filter's state."""
    sample = LatestJointState()
    sample.set(0.0, (0.0, 0.0), (0.0, 0.0), stamp=0.0)
    sample.set(0.002, (0.0, 0.0), (0.01, 0.0), stamp=0.002)
    sample.set(0.004, (0.0, 0.0), (math.nan, 0.0), stamp=0.004)
    sample.set(0.006, (0.0, 0.0), (0.01, 0.0), stamp=0.006)
    assert sample.acceleration is None
    sample.set(0.008, (0.0, 0.0), (0.03, 0.0), stamp=0.008)
    assert sample.acceleration == pytest.approx((10.0, 0.0))


def test_acceleration_at_exactly_the_gap_and_on_a_repeated_stamp():
    sample = LatestJointState()
    sample.set(0.0, (0.0, 0.0), (0.0, 0.0), stamp=0.0)
    sample.set(0.1, (0.0, 0.0), (0.1, 0.0), stamp=0.1)  # exactly ACCELERATION_GAP apart: used
    assert sample.acceleration == pytest.approx((1.0, 0.0))
    sample.set(0.2, (0.0, 0.0), (math.nan, 0.0), stamp=0.2)  # a refused velocity: kept
    assert sample.acceleration == pytest.approx((1.0, 0.0))
    sample.set(0.25, (0.0, 0.0), (0.0, 0.0), stamp=0.25)
    sample.set(0.3, (0.0, 0.0), (0.05, 0.0), stamp=0.3)
    assert sample.acceleration is not None
    sample.set(0.3, (0.0, 0.0), (0.05, 0.0), stamp=0.3)  # the same stamp again: no derivative
    assert sample.acceleration is None


def test_an_acceleration_too_large_for_a_float_is_none():
    sample = LatestJointState()
    sample.set(0.0, (0.0, 0.0), (-1e308, 0.0), stamp=0.0)
    sample.set(0.002, (0.0, 0.0), (1e308, 0.0), stamp=0.002)  # (2e308 / dt) overflows
    assert sample.acceleration is None
    sample = LatestJointState()
    sample.set(0.0, (0.0, 0.0), (0.0, 0.0), stamp=0.0)
    sample.set(0.002, (0.0, 0.0), (3e305, 3e305), stamp=0.002)  # each finite, not together
    assert sample.acceleration is None


def test_an_invalidated_sample_is_unusable_until_the_next_one():
    sample = LatestJointState()
    sample.set(0.0, (0.1, 0.2), (0.0, 0.0), stamp=0.0)
    sample.set(0.002, (0.1, 0.2), (0.01, 0.0), stamp=0.002)
    sample.invalidate()
    assert not sample.finite and sample.acceleration is None
    assert sample.stamp == 0.002 and sample.age(0.01) == pytest.approx(0.008)
    sample.set(0.004, (0.1, 0.2), (0.0, 0.0), stamp=0.004)
    assert sample.finite


def test_feedforward_uses_the_masters_estimated_acceleration():
    """The documented inertial feedforward M(q)·q̈_m: with the acceleration estimated from the
    master's stamped velocities the knee's 0.5 Hz ±20° tracking error falls about tenfold
    (measured 1.8° → 0.24° RMS); without an acceleration (the old node never had one) the
    feedforward did almost nothing (1.8°)."""
    def rms(feedforward):
        core = make_core(gains=ControlGains(feedforward=feedforward))
        core.request_mode(Mode.FOLLOW)
        centre = (math.radians(45.0), 0.0)
        loop = ClosedLoop(core, plant_with_passive_stops(SUBJECT2), centre, period=0.002)
        amplitude, w = math.radians(20.0), 2.0 * math.pi * 0.5

        def master(t):
            return ((centre[0] + amplitude * math.sin(w * t), 0.0),
                    (amplitude * w * math.cos(w * t), 0.0))

        loop.run(8.0, master)
        errors = [master(r[0])[0][0] - r[1][0] for r in loop.trace if r[0] > 4.0]
        return math.sqrt(sum(e * e for e in errors) / len(errors))

    assert rms(True) < 0.25 * rms(False)


def _model_errors():
    model = SUBJECT2.leg_model()
    longer = 1.1  # the shank 10 % longer than the anthropometric estimate, its COM with it
    return {
        "mass +20 %": model.scaled(1.2),
        "mass -20 %": model.scaled(0.8),
        "friction x2": dataclasses.replace(model, friction1=2 * model.friction1,
                                           friction2=2 * model.friction2),
        "shank +10 %": dataclasses.replace(model, length1=longer * model.length1,
                                           lc1=longer * model.lc1,
                                           inertia1=longer**2 * model.inertia1),
    }


@pytest.mark.parametrize("error", ["mass +20 %", "mass -20 %", "friction x2", "shank +10 %"])
def test_a_plant_unlike_the_model_still_engages_holds_and_is_told_apart(error):
    """The controller's model against a plant with a deliberate error (every other closed
    loop here uses the controller's own model): engaging from rest still has no fault and no
    torque reversal, the held pose stays well inside the tracking bound, and the gravity
    check at rest (what exo_controller publishes as "exo_controller: model") warns exactly
    for the errors that change the holding torque — not for friction, which does not act at
    rest."""
    from exo_ros.control.model_check import GravityCheck

    loop, target = engage_from_rest(500.0, ControlGains(), leg_model=_model_errors()[error],
                                    seconds=9.0)
    trace = loop.trace
    assert not any(r[4].safety.faults for r in trace)
    assert torque_reversals(trace, 0) == 0 and torque_reversals(trace, 1) == 0
    bound = SafetyConfig().tracking_bound
    assert abs(loop.q[0] - target[0]) < 0.5 * bound[0]
    assert abs(loop.q[1] - target[1]) < 0.5 * bound[1]
    # Tighter tolerances than exo_controller's (1 N·m / 20 %), so that the 8.6 % of a 10 %
    # longer shank counts as an error here.
    check = GravityCheck(abs_tolerance=0.3, rel_tolerance=0.05)
    for (t0, *_), (t1, q, qd, tau, _) in itertools.pairwise(trace):
        if t1 > 5.0:  # held at the target: the motors carry the plant's true weight
            check.update(t1 - t0, qd, tau, LEG.gravity_torque(*q))
    verdict = check.verdict()
    assert verdict is not None
    true_weight = loop.plant.leg.gravity_torque(*loop.q)
    assert verdict.measured == pytest.approx(true_weight, abs=0.05)  # it reads the plant
    assert verdict.ok == (error == "friction x2"), verdict.message()


# ----- assist-as-needed and gait mirroring: the core's sequencing around them ------------------

def assist_core(assist, gains=None):
    from exo_ros.control.assist import AssistSettings  # noqa: F401  (the type of `assist`)

    leg = SUBJECT2.joint_space_leg()
    layer = SafetyLayer.for_patient(SUBJECT2, MOTORS, SafetyConfig(), period=0.002)
    core = ControlCore(leg, Controller(leg, gains or ControlGains(), SUBJECT2.limits), layer,
                       ControlSettings(period=0.002), assist=assist)
    core.request_mode(Mode.ASSIST)
    return core


ASSIST_POSE = (45 * DEG, 10 * DEG)  # knee ≠ ankle: an error taken from the wrong joint shows


def test_assist_adapts_only_once_torque_is_fully_on_and_keeps_the_damping_ratio():
    """ASSIST enters at kp_max and keeps it while torque ramps in (1 s); then, the leg on the
    master (no error), kp forgets towards kp_min on both joints; the damping follows as
    kd·√(kp/kp_follow) (`damping_for`), the follow gains' damping ratio."""
    from exo_ros.control.assist import AssistSettings, damping_for
    from exo_ros.control.law import MAX_KD

    settings = AssistSettings(forgetting_time=1.0)
    core = assist_core(settings)
    feed = Feed(core)
    ramp = feed.run(0.9, q=ASSIST_POSE, master=ASSIST_POSE)
    assert all(r.mode == Mode.ASSIST and r.safety.ramp < 1.0 for r in ramp)
    assert core.controller.applied_kp == settings.kp_max
    assert core.controller.applied_kd == ControlGains().kd  # kp_max = follow kp: follow kd
    feed.run(1.5, q=ASSIST_POSE, master=ASSIST_POSE)
    kp = core.controller.applied_kp
    assert all(lo < k < 0.6 * hi for k, lo, hi in zip(kp, settings.kp_min, settings.kp_max,
                                                      strict=True))
    follow = ControlGains()
    expected = tuple(damping_for(kp[j], follow.kp[j], follow.kd[j], MAX_KD[j]) for j in (0, 1))
    assert core.controller.applied_kd == pytest.approx(expected, rel=1e-12)


def test_assist_is_held_at_kp_max_during_the_engagement_blend():
    """12° from the master: the blend runs after the ramp; K stays kp_max until it is over
    (the 12° error inside a 15° deadband adds nothing), then forgets."""
    from exo_ros.control.assist import AssistSettings

    settings = AssistSettings(forgetting_time=1.0, error_deadband=0.26)
    core = assist_core(settings)
    feed = Feed(core)
    slave = (ASSIST_POSE[0] + 12 * DEG, ASSIST_POSE[1])
    kps, blending = [], []
    for _ in range(1500):
        r = feed.run(0.002, q=slave, master=ASSIST_POSE)[0]
        kps.append(core.controller.applied_kp)
        blending.append(r.safety.ramp < 1.0 or r.q_ref[0] != pytest.approx(ASSIST_POSE[0],
                                                                           abs=1e-12))
    assert sum(blending) > 1.0 / feed.period  # ramp then blend: more than a second
    assert all(kp == settings.kp_max for kp, b in zip(kps, blending, strict=True) if b)
    assert kps[-1][0] < settings.kp_max[0]


def test_assist_restarts_at_kp_max_when_torque_returns_and_takes_new_settings():
    from exo_ros.control.assist import AssistSettings

    settings = AssistSettings(forgetting_time=1.0)
    core = assist_core(settings)
    feed = Feed(core)
    feed.run(3.0, q=ASSIST_POSE, master=ASSIST_POSE)
    assert core.controller.applied_kp[0] < 0.5 * settings.kp_max[0]
    feed.run(0.1, q=ASSIST_POSE, master=ASSIST_POSE, slave_fresh=False)  # stale: torque off
    feed.run(0.01, q=ASSIST_POSE, master=ASSIST_POSE)
    assert core.controller.applied_kp == settings.kp_max  # re-entry: full guidance
    lower = AssistSettings(kp_min=(2.0, 0.5), kp_max=(20.0, 5.0), forgetting_time=1.0)
    core.set_assist(lower)
    feed.run(0.004, q=ASSIST_POSE, master=ASSIST_POSE)
    assert core.controller.applied_kp == lower.kp_max  # K clamped into the new bound


def test_new_gains_take_effect_in_the_next_tick():
    core = make_core()
    core.request_mode(Mode.HOLD)
    feed = Feed(core)
    q = (40 * DEG, 0.0)
    feed.run(1.5, q=q)
    stiffer = ControlGains(kp=(30.0, 5.0), kd=(1.0, 0.2))
    core.set_gains(stiffer)
    feed.run(0.002, q=q)
    assert core.controller.gains == stiffer
    assert core.controller.applied_kp == stiffer.kp and core.controller.applied_kd == stiffer.kd


def test_mirror_gait_counts_the_periods_from_the_masters_first_sample():
    """Ticks before the master's first sample feed the gait estimate nothing."""
    core = make_core()
    core.request_mode(Mode.MIRROR_GAIT)
    feed = Feed(core)
    feed.run(0.02, q=(45 * DEG, 0.0))  # no master yet: the stale fallback
    first = feed.run(0.002, q=(45 * DEG, 0.0), master=(45 * DEG, 0.0))[0]
    assert first.mode == Mode.HOLD
    assert [e.message for e in first.events] == [
        "mirror_gait: master gait not regular (0 of 3 periods measured since the start): "
        "fallback to hold"]


def test_mirror_gait_holds_until_the_gait_is_regular_then_mirrors_from_the_pose():
    """A 2 s sine on the master's knee: HOLD (one warning) until three periods agree, then
    MIRROR_GAIT (one info line), engaged from the leg's pose, the reference then the master
    half a period ago; a stale master falls back to hold and mirroring resumes, announced by
    the mirror alone (no "following")."""
    core = make_core()
    core.request_mode(Mode.MIRROR_GAIT)
    feed = Feed(core)
    pose = (45 * DEG, 0.0)
    w = 2.0 * math.pi / 2.0

    def knee(t):
        return 45 * DEG + 20 * DEG * math.sin(w * t)

    results = []
    for _ in range(round(10.0 / feed.period)):
        feed.master.set(feed.t, (knee(feed.t), 0.0), (20 * DEG * w * math.cos(w * feed.t), 0.0))
        feed.slave.set(feed.t, pose, (0.0, 0.0))
        results.append(core.step(feed.t, feed.master, feed.slave))
        feed.t += feed.period
    events = [(i, e) for i, r in enumerate(results) for e in r.events]
    assert results[0].mode == Mode.HOLD and core.gait_fallback is False
    warned = [(i, e) for i, e in events if "not regular" in e.message]
    assert [i for i, _ in warned] == [0] and warned[0][1].level == "warning"
    assert warned[0][1].message.endswith("): fallback to hold")
    first = next(i for i, r in enumerate(results) if r.mode == Mode.MIRROR_GAIT)
    assert all(r.mode == Mode.HOLD for r in results[:first])
    assert all(r.mode == Mode.MIRROR_GAIT for r in results[first:])
    announced = [(i, e) for i, e in events if "gait regular" in e.message]
    assert len(announced) == 1 and announced[0][0] == first
    assert announced[0][1] == dataclasses.replace(announced[0][1], level="info")
    assert announced[0][1].message == (
        "mirror_gait: master gait regular (period 2.00 s): mirroring 1.00 s late")
    assert results[first].q_ref == pytest.approx(pose, abs=1e-9)  # engaged from the pose
    # The delayed reference carries the master's estimated acceleration (the feedforward's).
    t = (len(results) - 1) * feed.period
    _, _, acceleration = core.gait.reference(t)[0]
    amplitude = 20 * DEG * w * w
    assert acceleration[0] == pytest.approx(-amplitude * math.sin(w * (t - 1.0)),
                                            abs=0.1 * amplitude)
    t_first = first * feed.period
    assert t_first < 10.0 - 2.5
    for i in range(first + round(2.2 / feed.period), len(results)):
        t = i * feed.period
        assert results[i].q_ref[0] == pytest.approx(knee(t - 1.0), abs=0.3 * DEG)
    stale = feed.run(0.3, q=pose)  # the master stops sending
    assert stale[-1].mode == Mode.HOLD
    back = []
    for _ in range(5):
        feed.master.set(feed.t, (knee(feed.t), 0.0), (20 * DEG * w * math.cos(w * feed.t), 0.0))
        back += feed.run(feed.period, q=pose)
    assert back[0].mode == Mode.MIRROR_GAIT
    assert [e.message for e in back[0].events] == [
        "mirror_gait: master gait regular (period 2.00 s): mirroring 1.00 s late"]
    assert not any(e for r in back[1:] for e in r.events)


# ----- from the mutants (issue 23): first ticks, boundaries, what the layer is told -------------

def test_a_fresh_sample_has_no_effort_and_no_acceleration():
    sample = LatestJointState()
    assert sample.acceleration is None and all(math.isnan(e) for e in sample.effort)
    sample.set(0.0, (0.1, 0.2), (0.0, 0.0))  # no effort given: still unknown
    assert sample.acceleration is None and all(math.isnan(e) for e in sample.effort)


def test_a_new_core_is_off_not_in_a_fallback_and_reports_it_before_its_first_tick():
    core = make_core()
    assert core.mode == Mode.OFF
    assert core.fallback_active is False and core.gait_fallback is False


def test_references_are_kept_one_degree_inside_both_soft_limits():
    core = make_core()
    soft = [j.soft for j in core.safety.joints]
    assert core.controller.clip_reference((10.0, 10.0)) == pytest.approx(
        (soft[0].soft_upper - DEG, soft[1].soft_upper - DEG), abs=1e-12)
    assert core.controller.clip_reference((-10.0, -10.0)) == pytest.approx(
        (soft[0].soft_lower + DEG, soft[1].soft_lower + DEG), abs=1e-12)


def test_the_first_tick_of_a_torque_mode_is_torque_on_at_ramp_zero():
    """No extra disabled tick at start-up: the ramp starts on the very first tick."""
    core = make_core()
    core.request_mode(Mode.GRAVITY)
    feed = Feed(core)
    first, second = feed.run(0.004, q=(60 * DEG, 0.0))
    assert first.safety.torque_on and first.safety.ramp == 0.0
    assert not first.safety.warnings & SafetyWarning.DISABLED
    assert second.safety.ramp > 0.0


def test_following_a_fresh_master_logs_no_fallback_and_no_fresh_again_line():
    core = make_core()
    core.request_mode(Mode.FOLLOW)
    results = Feed(core).run(0.5, q=(60 * DEG, 0.0), master=(60 * DEG, 0.0))
    assert not any(e for r in results for e in r.events)
    assert core.fallback_active is False


def test_the_end_of_a_fallback_is_an_info_line_and_clears_the_flag():
    core = make_core()
    core.request_mode(Mode.FOLLOW)
    feed = Feed(core)
    q = (60 * DEG, 0.0)
    feed.run(0.5, q=q, master=q)
    feed.run(0.3, q=q)  # master silent: fallback
    assert core.fallback_active is True
    back = feed.run(0.002, q=q, master=q)[0]
    assert back.events == (TickEvent("info", "master data fresh again: following"),)
    assert core.fallback_active is False


def test_leaving_mirror_gait_clears_its_fallback_flag():
    core = make_core()
    core.request_mode(Mode.MIRROR_GAIT)
    feed = Feed(core)
    feed.run(0.1, q=(45 * DEG, 0.0), master=(45 * DEG, 0.0))
    assert core.gait_fallback is True
    core.request_mode(Mode.HOLD)
    feed.run(0.002, q=(45 * DEG, 0.0), master=(45 * DEG, 0.0))
    assert core.gait_fallback is False


def test_the_gait_mirror_uses_the_settings_gait_estimator():
    """A 0.8 s gait is below the default minimum period (1 s): mirrored only when the
    settings' GaitSettings accept it."""
    from exo_ros.control.gait import GaitSettings

    def modes(**settings):
        core = make_core(**settings)
        core.request_mode(Mode.MIRROR_GAIT)
        feed = Feed(core)
        w = 2.0 * math.pi / 0.8
        out = []
        for _ in range(round(4.0 / feed.period)):
            feed.master.set(feed.t, (45 * DEG + 20 * DEG * math.sin(w * feed.t), 0.0),
                            (20 * DEG * w * math.cos(w * feed.t), 0.0))
            feed.slave.set(feed.t, (45 * DEG, 0.0), (0.0, 0.0))
            out.append(core.step(feed.t, feed.master, feed.slave).mode)
            feed.t += feed.period
        return out

    assert Mode.MIRROR_GAIT not in modes()
    assert modes(gait=GaitSettings(min_period=0.5))[-1] == Mode.MIRROR_GAIT


def test_the_gait_mirror_remembers_half_the_longest_gait_at_the_loops_own_rate():
    core = make_core(rate=1000.0)
    assert core.gait.delay_line.capacity >= 0.5 * core.settings.gait.max_period / 0.001


def test_slave_data_exactly_state_lost_time_old_is_not_lost_yet():
    core = make_core(state_lost_time=1.0)
    core.request_mode(Mode.GRAVITY)
    master, slave = LatestJointState(), LatestJointState()
    slave.set(0.0, (60 * DEG, 0.0), (0.0, 0.0))
    core.step(0.0, master, slave)
    core.step(1.0, master, slave)  # age exactly 1.0 s
    assert not core.safety.faults & Fault.STATE_LOST
    core.step(1.002, master, slave)
    assert core.safety.faults & Fault.STATE_LOST


def test_a_leg_that_cannot_follow_latches_tracking_with_the_reference_in_the_line():
    """The layer is given the reference: a slave stuck 20° from a fresh master is a TRACKING
    fault once the ramp is over, logged with the measured pose and the reference."""
    core = make_core(engage_time=0.0)
    core.request_mode(Mode.FOLLOW)
    feed = Feed(core)
    results = feed.run(2.0, q=(40 * DEG, 0.0), master=(60 * DEG, 0.0))
    assert core.safety.faults & Fault.TRACKING
    [line] = [e for r in results for e in r.events if e.message.startswith("FAULT")]
    assert line.message.startswith("FAULT TRACKING: controlled stop")
    assert line.message.endswith("(measured knee 40.0°, ankle 0.0°, reference knee 60.0°, "
                                 "ankle 0.0°)")


@pytest.mark.parametrize("mode", [Mode.HOLD, Mode.GRAVITY])
def test_the_layer_is_not_told_a_master_age_outside_the_tracking_modes(mode):
    """In HOLD or GRAVITY the master is not used: its age (stale, or never seen) is no
    MASTER_TIMEOUT of the layer."""
    core = make_core()
    core.request_mode(mode)
    results = Feed(core).run(0.3, q=(60 * DEG, 0.0))
    assert not any(r.safety.warnings & SafetyWarning.MASTER_TIMEOUT for r in results)
    assert not any(r.safety.fallback for r in results)


def test_a_master_sample_from_the_future_is_flagged_by_the_layer():
    """A master stamped after `now` by more than master_timeout (clocks that disagree): the
    core follows it (not aged), and the layer flags MASTER_TIMEOUT with its age."""
    core = make_core()
    core.request_mode(Mode.FOLLOW)
    master, slave = LatestJointState(), LatestJointState()
    master.set(1.0, (60 * DEG, 0.0), (0.0, 0.0))
    slave.set(0.5, (60 * DEG, 0.0), (0.0, 0.0))
    out = core.step(0.5, master, slave)
    assert out.mode == Mode.FOLLOW
    assert out.safety.warnings & SafetyWarning.MASTER_TIMEOUT and out.safety.fallback


def test_the_knee_stiffness_is_capped_for_a_slow_loop_too():
    core = make_core(rate=500.0)
    core.request_mode(Mode.GRAVITY)
    feed = Feed(core, period=0.05)  # 20 Hz
    feed.run(4.0, q=(60 * DEG, 0.0))
    knee_cap = MAX_SAMPLED_STIFFNESS * core.inertia[0] / core.period_estimate ** 2
    assert knee_cap < ControlGains().kp[0]
    assert core.controller.applied_kp[0] == pytest.approx(knee_cap, rel=1e-12)


def test_assist_never_adapts_its_stiffness_above_what_the_loop_may_apply():
    """At 50 Hz the ankle's rate-aware cap is below kp_max: an error that keeps asking for
    more guidance holds K at the cap, not at kp_max."""
    from exo_ros.control.assist import AssistSettings

    settings = AssistSettings(forgetting_time=1.0)
    core = assist_core(settings)
    feed = Feed(core, period=0.02)
    slave = (ASSIST_POSE[0], ASSIST_POSE[1] - 8 * DEG)  # 8° behind at the ankle
    results = feed.run(4.0, q=slave, master=ASSIST_POSE)
    assert not any(r.safety.faults for r in results)
    cap = MAX_SAMPLED_STIFFNESS * core.inertia[1] / core.period_estimate ** 2
    assert cap < settings.kp_max[1]
    assert core.assist.kp[1] == pytest.approx(cap, rel=1e-9)


def test_the_slave_gap_line_gives_its_age_in_milliseconds_capped_for_an_absurd_one():
    for age, text in ((2.0, "slave data stale (2000 ms)"),
                      (2e9, "slave data stale (1000000000000 ms)")):
        core = make_core()
        core.request_mode(Mode.GRAVITY)
        master, slave = LatestJointState(), LatestJointState()
        slave.set(0.0, (60 * DEG, 0.0), (0.0, 0.0))
        core.step(0.0, master, slave)
        events = core.step(age, master, slave).events
        assert any(e.message.startswith(text) for e in events), events


def test_assist_holds_its_stiffness_while_the_layer_flags_the_master():
    """A master stamped in the future (clocks that disagree) is MASTER_TIMEOUT for the layer:
    ASSIST freezes its adaptation, K neither forgets nor grows."""
    from exo_ros.control.assist import AssistSettings

    core = assist_core(AssistSettings(forgetting_time=1.0))
    feed = Feed(core)
    feed.run(2.5, q=ASSIST_POSE, master=ASSIST_POSE)  # ramped in, forgetting
    before = core.assist.kp
    assert before[0] < AssistSettings().kp_max[0]
    for _ in range(50):
        feed.master.set(feed.t + 0.5, ASSIST_POSE, (0.0, 0.0))
        feed.slave.set(feed.t, ASSIST_POSE, (0.0, 0.0))
        out = core.step(feed.t, feed.master, feed.slave)
        assert out.mode == Mode.ASSIST and out.safety.warnings & SafetyWarning.MASTER_TIMEOUT
        feed.t += feed.period
    assert core.assist.kp == before
