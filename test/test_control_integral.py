"""FOLLOW's tracking integral (exo_ros.control.integral): bounded, frozen, reset, of the right sign.

Unit tests of `TrackingIntegral` and its rules on hand-made errors; then `ControlCore` around the
model leg (test/leg_sim.py ClosedLoop, simulated time): a leg 20 % heavier than its model held
in FOLLOW loses its gravity offset, the exact model gets no correction beyond noise, and what
is estimated from the measurements (the participation estimate, the gravity check at rest)
reads the same with the integral as without it.
"""

from __future__ import annotations

import math

import pytest
from core_harness import SUBJECT2, Feed, make_core
from leg_sim import PASSIVE_RANGE, ClosedLoop, EstimatingCore, plant_with_passive_stops

from exo_ros.control import ControlGains, GravityCheck, Mode
from exo_ros.control.integral import (
    MAX_AUTHORITY,
    MAX_INTEGRAL_RATIO,
    MAX_INTEGRAL_STEP,
    IntegralSettings,
    TrackingIntegral,
    integral_rate,
    integral_time_warnings,
)
from exo_ros.control.participation import ParticipationEstimator
from exo_ros.safety import SafetyConfig
from exo_ros.safety.layer import Limited
from exo_ros.sim.patient import PatientSettings, SimulatedPatient
from exo_ros.sim.plant import rest_pose

ON = IntegralSettings(enabled=True)
DT = 0.002


def integrate(integral, seconds, error, rate=(40.0, 10.0), t0=0.0, free=(True, True)):
    """`seconds` of ticks at DT with a constant error; returns the end time."""
    t = t0
    for _ in range(round(seconds / DT)):
        integral.update(t, error, rate, free)
        t += DT
    return t


# ----- the integral alone ------------------------------------------------------------------

def test_settings_are_checked():
    assert IntegralSettings().enabled is False  # the core's default; the node turns it on
    # the ends of every range are accepted (an authority of 0: that joint gets none)
    IntegralSettings(authority=(0.0, 0.0), integral_time=0.1, leak_time=1.0)
    IntegralSettings(authority=MAX_AUTHORITY, integral_time=60.0, leak_time=3600.0)
    with pytest.raises(ValueError, match=r"^integral\.authority=\(3\.0,\) must be a \(knee, "
                                         r"ankle\) tuple$"):
        IntegralSettings(authority=(3.0,))
    for bad in ({"enabled": 1}, {"authority": (3.0,)}, {"authority": (-0.1, 0.5)},
                {"authority": (MAX_AUTHORITY[0] + 0.1, 0.5)}, {"authority": (3.0, math.nan)},
                {"integral_time": 0.0}, {"integral_time": math.inf}, {"leak_time": 0.5},
                {"integral_time": True}):
        with pytest.raises(ValueError, match="integral"):
            IntegralSettings(**bad)


def test_a_constant_error_integrates_at_ki_with_its_leak_exactly():
    """u̇ = −u/T + Ki·e from zero: u(t) = Ki·e·T·(1 − exp(−t/T)), of the error's sign."""
    integral = TrackingIntegral(IntegralSettings(enabled=True, authority=(8.0, 2.0),
                                                 leak_time=5.0))
    integrate(integral, 1.0 + DT, (0.01, -0.02))  # the first tick only starts the time base
    for j, (ki, e) in enumerate(((40.0, 0.01), (10.0, -0.02))):
        assert integral.value[j] == pytest.approx(ki * e * 5.0 * (1.0 - math.exp(-1.0 / 5.0)),
                                                  rel=1e-9)
    assert integral.value[0] > 0.0 > integral.value[1]  # the sign of the error: push towards r


def test_the_value_never_exceeds_its_authority_either_way():
    integral = TrackingIntegral(IntegralSettings(enabled=True, authority=(3.0, 0.6)))
    t = integrate(integral, 2.0, (1.0, -1.0), rate=(1000.0, 1000.0))
    assert integral.value == (3.0, -0.6)
    # Clamped, not stored beyond: the opposite error unwinds it at once, no windup to work off.
    integrate(integral, DT * 3, (-0.01, 0.01), rate=(1000.0, 1000.0), t0=t)
    assert integral.value[0] < 3.0 and integral.value[1] > -0.6


def test_a_limited_joint_holds_its_value_the_other_integrates():
    integral = TrackingIntegral(ON)
    t = integrate(integral, 0.5, (0.01, 0.01))
    held = integral.value[0]
    integrate(integral, 0.5, (0.05, 0.01), t0=t, free=(False, True))
    assert integral.value[0] == held and integral.value[1] > 0.09


def test_freeze_holds_and_the_frozen_interval_is_never_integrated():
    integral = TrackingIntegral(ON)
    t = integrate(integral, 0.5, (0.01, 0.0))
    before = integral.value
    integral.freeze()
    integral.update(t + 10.0, (0.01, 0.0), (40.0, 10.0))  # a new time base: nothing added
    assert integral.value == before
    integral.update(t + 10.0 + DT, (0.01, 0.0), (40.0, 10.0))
    assert integral.value[0] == pytest.approx(before[0] * math.exp(-DT / 30.0)
                                              + 40.0 * 0.01 * 30.0 * (1 - math.exp(-DT / 30.0)))


def test_a_stall_counts_as_one_bounded_step_and_nonfinite_input_holds():
    integral = TrackingIntegral(ON)
    integral.update(0.0, (0.01, 0.0), (40.0, 10.0))
    integral.update(5.0, (0.01, 0.0), (40.0, 10.0))  # 5 s late
    assert integral.value[0] == pytest.approx(40.0 * 0.01 * MAX_INTEGRAL_STEP, rel=1e-3)
    before = integral.value
    integral.update(5.002, (math.nan, 0.0), (40.0, 10.0))
    integral.update(5.004, (0.01, 0.0), (40.0, 10.0))  # restarts the time base only
    assert integral.value == before


def test_settings_changes_clamp_and_disabling_resets():
    integral = TrackingIntegral(IntegralSettings(enabled=True, authority=(3.0, 0.6)))
    integrate(integral, 1.0, (1.0, 1.0), rate=(100.0, 100.0))
    integral.set_settings(IntegralSettings(enabled=True, authority=(1.0, 0.2)))
    assert integral.value == (1.0, 0.2)
    integral.set_settings(IntegralSettings(enabled=False))
    assert integral.value == (0.0, 0.0)
    integrate(integral, 0.5, (1.0, 1.0))
    assert integral.value == (0.0, 0.0)
    with pytest.raises(TypeError, match=r"^settings must be IntegralSettings, got dict$"):
        integral.set_settings({})


def test_a_negative_value_is_clamped_into_a_smaller_authority_too():
    integral = TrackingIntegral(IntegralSettings(enabled=True, authority=(3.0, 0.6)))
    integrate(integral, 1.0, (-1.0, -1.0), rate=(100.0, 100.0))
    assert integral.value == (-3.0, -0.6)
    integral.set_settings(IntegralSettings(enabled=True, authority=(1.0, 0.2)))
    assert integral.value == (-1.0, -0.2)


def test_the_rate_is_capped_by_the_damping_in_effect():
    """Ki = Kp/T_i, at most MAX_INTEGRAL_RATIO of the Routh bound Kd·Kp/I; none without
    damping or stiffness."""
    assert integral_rate(40.0, 5.0, 0.38, 1.0) == 40.0
    assert integral_rate(40.0, 1.0, 0.38, 1.0) == pytest.approx(
        MAX_INTEGRAL_RATIO * 1.0 * 40.0 / 0.38)
    assert integral_rate(40.0, 0.0, 0.38, 1.0) == 0.0 == integral_rate(0.0, 5.0, 0.38, 1.0)
    assert integral_rate(1.0, 5.0, 0.38, 2.0) == 0.5


def test_the_stability_warning_names_the_joint_and_the_time_in_effect():
    inertia = (0.3833, 0.0229)
    assert integral_time_warnings((5.0, 0.7), inertia, 1.0) == []
    [knee] = integral_time_warnings((1.0, 0.7), inertia, 1.0)
    assert knee.startswith("integral.time 1 s on the knee: with gains.knee.kd 1 N·m·s/rad")
    assert f"≥ {0.3833 / (MAX_INTEGRAL_RATIO * 1.0):.3g} s, the time it uses" in knee
    [ankle] = integral_time_warnings((5.0, 0.0), inertia, 1.0)
    assert ankle.endswith("stable only with a time ≥ ∞: no damping, no integral")
    # the bound itself is stable: I / (ratio·kd) = 0.25 / (0.25·1) = 1 s exactly
    assert integral_time_warnings((1.0, 1.0), (0.25, 0.25), 1.0) == []
    with pytest.raises(ValueError):
        integral_time_warnings((5.0, 0.7, 1.0), inertia, 1.0)
    with pytest.raises(ValueError):
        integral_time_warnings((5.0, 0.7), (0.3,), 1.0)


# ----- in the core ---------------------------------------------------------------------------

KNEE_45 = (math.radians(45.0), 0.0)
MASTER_43 = (math.radians(43.0), 0.0)  # 2° below the leg at KNEE_45


def heavy_loop(integral, mass_scale=1.2, seconds=8.0, mode=Mode.FOLLOW, gains=None):
    """FOLLOW (or `mode`) of a master at rest at the leg's pose, plant masses × mass_scale."""
    core = make_core(gains=gains or ControlGains(feedforward=True), mode=mode,
                     integral=integral)
    loop = ClosedLoop(core, plant_with_passive_stops(SUBJECT2, mass_scale), KNEE_45,
                      period=DT)
    loop.run(seconds, lambda t: (KNEE_45, (0.0, 0.0)))
    return loop


def test_a_heavier_leg_held_in_follow_loses_its_gravity_offset():
    """20 % heavier than its model: the PD law alone sags by 0.2·G/Kp (3° at the knee); the
    integral carries the missing 0.2·G, of G's sign, and the error is gone."""
    leg = SUBJECT2.joint_space_leg()
    missing = [0.2 * g for g in leg.gravity_torque(*KNEE_45)]
    without, with_ = heavy_loop(None), heavy_loop(ON)
    for loop in (without, with_):
        assert not loop.core.safety.faults
    # Ĝ is the holding torque: the PD law supplies the missing part as Kp·(r − q) = 0.2·G.
    sag = [math.degrees(KNEE_45[j] - without.q[j]) for j in range(2)]
    assert sag[0] == pytest.approx(math.degrees(missing[0] / 40.0), abs=0.3)
    assert abs(sag[0]) > 2.5
    # What is left is the leak's share: the sag times T_i / T_leak (0.1° here).
    err = [math.degrees(KNEE_45[j] - with_.q[j]) for j in range(2)]
    assert err[0] == pytest.approx(sag[0] * ON.integral_time / ON.leak_time, rel=0.1), err
    assert abs(err[1]) < 0.1 < abs(sag[1]), (err, sag)
    u = with_.core.integral.value
    assert u[0] < 0.0 and u[0] == pytest.approx(missing[0], rel=0.05)
    assert u[1] > 0.0 and u[1] == pytest.approx(missing[1], rel=0.1)


def test_the_exact_model_gets_no_correction_beyond_noise():
    loop = heavy_loop(ON, mass_scale=1.0)
    assert max(abs(v) for v in loop.core.integral.value) < 0.02
    assert max(abs(loop.q[j] - KNEE_45[j]) for j in range(2)) < math.radians(0.02)


@pytest.mark.parametrize("mode", [Mode.ASSIST, Mode.HOLD, Mode.GRAVITY, Mode.MIRROR_GAIT])
def test_no_mode_but_follow_integrates(mode):
    loop = heavy_loop(ON, seconds=3.0, mode=mode)
    assert loop.core.integral.value == (0.0, 0.0)


def test_no_damping_means_no_integral():
    loop = heavy_loop(ON, seconds=5.0, gains=ControlGains(kd=(0.0, 0.7), feedforward=True))
    assert loop.core.integral.value[0] == 0.0 and loop.core.integral.value[1] != 0.0


def test_the_core_caps_the_rate_on_the_largest_inertia_each_joint_sees():
    """The Routh bound Kd·Kp/I is tightest where I is largest: the knee's with the ankle held
    (M11 at the ankle angle where it is largest in the ankle's range), the ankle's own M22;
    the core integrates at that capped rate with the damping in effect."""
    core, feed = settled_feed(gains=ControlGains(kd=(1.0, 0.7)))
    leg = SUBJECT2.joint_space_leg()
    ankle = SUBJECT2.limits["ankle"]
    m11 = [leg.dynamics.mass_matrix(leg.frame.to_model(0.0, ankle.min_position + (
        ankle.max_position - ankle.min_position) * k / 100)[1])[0][0] for k in range(101)]
    knee_inertia = core.integral_inertia[0]
    assert knee_inertia == pytest.approx(max(m11), rel=1e-3) and knee_inertia > core.inertia[0]
    assert core.integral_inertia[1] > core.inertia[1]
    before = core.integral.value[0]
    feed.run(0.5, q=KNEE_45, master=MASTER_43)
    ki = MAX_INTEGRAL_RATIO * 1.0 * 40.0 / knee_inertia  # capped: 16 instead of 40
    assert ki == pytest.approx(integral_rate(40.0, 1.0, knee_inertia, ON.integral_time))
    e = MASTER_43[0] - KNEE_45[0]
    decay = math.exp(-0.5 / ON.leak_time)
    assert core.integral.value[0] == pytest.approx(
        before * decay + ki * e * ON.leak_time * (1.0 - decay), rel=1e-2)


def settled_feed(q=KNEE_45, master=MASTER_43, **kw):
    """A Feed in FOLLOW with the slave fixed 2° below a resting master, after the ramp and the
    engagement: the integral is winding up towards the master."""
    core = make_core(mode=Mode.FOLLOW, integral=ON, **kw)
    feed = Feed(core)
    feed.run(3.5, q=q, master=master)
    return core, feed


def test_it_resets_on_every_stop_fault_mode_change_and_engagement():
    core, feed = settled_feed()
    assert core.integral.value[0] < -0.3  # wound towards the master (2° below the leg)
    core.request_mode(Mode.OFF)  # operator stop: controlled stop, reset at once
    feed.run(0.004, q=KNEE_45, master=MASTER_43)
    assert core.integral.value == (0.0, 0.0)
    core.request_mode(Mode.FOLLOW)
    feed.run(4.0, q=KNEE_45, master=MASTER_43)
    assert core.integral.value[0] < -0.3  # re-engaged from zero, wound again
    feed.run(0.004, q=KNEE_45, master=MASTER_43, estop=True)
    assert core.integral.value == (0.0, 0.0)  # e-stop fault: reset
    core.reset(estop=False)
    feed.run(4.0, q=KNEE_45, master=MASTER_43)
    assert core.integral.value[0] < -0.3
    core.request_mode(Mode.HOLD)  # a mode change
    feed.run(0.004, q=KNEE_45, master=MASTER_43)
    assert core.integral.value == (0.0, 0.0)
    core.request_mode(Mode.FOLLOW)
    feed.run(4.0, q=KNEE_45, master=MASTER_43)
    before = core.integral.value[0]
    assert before < -0.3
    # Slave data stale long enough to zero torque: on the return, a new engagement from zero.
    feed.run(0.2, q=KNEE_45, master=MASTER_43, slave_fresh=False)
    feed.run(0.004, q=KNEE_45, master=MASTER_43)
    assert core.integral.value == (0.0, 0.0)


def test_stale_master_freezes_then_the_fallback_resets():
    core, feed = settled_feed()
    feed.run(0.06, q=KNEE_45, master=MASTER_43, master_fresh=False)
    # master_timeout 0.1 s not reached: FOLLOW on the last sample, still integrating
    assert core.mode == Mode.FOLLOW and core.integral.value[0] < -0.3
    feed.run(0.1, q=KNEE_45, master=MASTER_43, master_fresh=False)
    assert core.mode == Mode.HOLD and core.integral.value == (0.0, 0.0)


def test_the_core_passes_new_settings_on():
    core, _ = settled_feed()
    assert core.integral.value[0] < -0.3
    core.set_integral(IntegralSettings(enabled=True, authority=(0.1, 0.1)))
    assert core.integral.value[0] == -0.1 and core.integral.settings.authority == (0.1, 0.1)


def test_nothing_is_integrated_while_the_torque_ramps_in():
    """No engagement blend (engage_time 0): the reference is the master's from the first tick,
    2° from the stuck leg, and no limit acts; the error is there all through the ramp-in, but
    the law is not yet what acts: the integral stays zero until the ramp is complete."""
    core = make_core(mode=Mode.FOLLOW, integral=ON, engage_time=0.0)
    feed = Feed(core)
    values = []
    for _ in range(700):  # 1.4 s, the value after every tick
        [r] = feed.run(DT, q=KNEE_45, master=MASTER_43)
        assert r.safety.limited == (Limited.NONE, Limited.NONE)
        values.append((r.safety.ramp, core.integral.value[0]))
    ramping = [u for ramp, u in values if 0.0 < ramp < 1.0]
    assert len(ramping) > 400 and all(u == 0.0 for u in ramping)
    assert values[-1][0] == 1.0 and values[-1][1] < -0.1  # and it starts once it is complete


@pytest.mark.parametrize("mass_scale", [0.8, 1.0, 1.2, 1.5])
def test_engaging_from_a_sunk_pose_the_integral_adds_no_overshoot(mass_scale):
    """The knee hanging at 88° engages onto a master at rest at 45° (the whole 2 s blend, after
    the ramp-in). The integral acts during the blend too: its error there is the blend's lag,
    which it answers at its capped rate and bounded authority. It never carries the knee
    further past the master than the PD law alone does (a leg lighter than its model
    overshoots by itself: the integral holds it back), and it ends nearer the master."""
    master = (math.radians(45.0), 0.0)

    def engage(integral):
        core = make_core(gains=ControlGains(feedforward=True), mode=Mode.FOLLOW,
                         integral=integral)
        loop = ClosedLoop(core, plant_with_passive_stops(SUBJECT2, mass_scale),
                          (math.radians(88.0), 0.0), period=DT)
        loop.run(6.0, lambda t: (master, (0.0, 0.0)))
        assert not core.safety.faults
        knee = [q[0] for _, q, _, _, _ in loop.trace]
        return max(0.0, master[0] - min(knee)), abs(loop.q[0] - master[0])

    (past_pd, end_pd), (past_i, end_i) = engage(None), engage(ON)
    assert past_i <= past_pd + math.radians(0.05), (math.degrees(past_i), math.degrees(past_pd))
    assert end_i <= end_pd + math.radians(0.05), (math.degrees(end_i), math.degrees(end_pd))


def test_a_saturated_command_holds_the_joint_below_its_authority_anti_windup():
    """A knee motor of 12 N·m against 10.8 N·m of gravity: a master 0.1 rad below the stuck
    knee saturates the command within a few hundredths of a radian of blend; from then on the
    knee's value is held where it was, far inside its authority, while the ankle (free)
    integrates on."""
    from exo_ros.control import Controller
    from exo_ros.control.tick import ControlCore, ControlSettings
    from exo_ros.safety import SafetyLayer

    leg = SUBJECT2.joint_space_leg()
    layer = SafetyLayer.for_patient(SUBJECT2, (12.0, 15.0), SafetyConfig(), period=DT)
    core = ControlCore(leg, Controller(leg, ControlGains(), SUBJECT2.limits), layer,
                       ControlSettings(period=DT), integral=ON)
    core.request_mode(Mode.FOLLOW)
    feed = Feed(core)
    master = (KNEE_45[0] - 0.1, 0.02)
    results = feed.run(3.5, q=KNEE_45, master=master)
    assert all(r.safety.limited[0] & Limited.SATURATED for r in results[-250:])
    held = core.integral.value[0]
    more = feed.run(0.5, q=KNEE_45, master=master)
    assert all(r.safety.limited[0] & Limited.SATURATED for r in more)
    assert core.integral.value[0] == held and -ON.authority[0] < held <= 0.0
    assert core.integral.value[1] > 0.0 and not any(r.safety.limited[1] for r in more)


def test_a_saturated_command_freezes_the_joint_anti_windup():
    """A master 0.5 rad below a stuck knee: PD + gravity ask for more than the motor's 25 N·m;
    while the layer saturates the knee's command the integral holds, within its authority
    (the tracking bound raised so that the watchdog does not end the test first)."""
    far = (KNEE_45[0] - 0.5, 0.0)
    core = make_core(mode=Mode.FOLLOW, integral=ON,
                     config=SafetyConfig(tracking_bound=(0.7, 0.7), tracking_time=2.0))
    feed = Feed(core)
    results = feed.run(3.2, q=KNEE_45, master=far)
    saturated = [i for i, r in enumerate(results) if r.safety.limited[0] & Limited.SATURATED]
    assert saturated and saturated[-1] == len(results) - 1
    held = core.integral.value[0]
    more = feed.run(1.0, q=KNEE_45, master=far)
    assert all(r.safety.limited[0] & Limited.SATURATED for r in more)
    assert core.integral.value[0] == held and abs(held) <= ON.authority[0]


# ----- what is estimated from the measurements reads the same -----------------------------

def pushing_patient(integral):
    """The default exercise's master, a patient pushing 6 / 1.5 N·m at 0.5 Hz (exo_sim's
    `--patient-effort sine:6,1.5:0.5`), engaging from the seated rest pose."""
    from tracking_sim import exercise

    ex = exercise("knee_sine_20deg_0p5hz")
    plant = plant_with_passive_stops(SUBJECT2)
    core = make_core(gains=ControlGains(feedforward=True), mode=Mode.FOLLOW, integral=integral)
    wrapped = EstimatingCore(core, ParticipationEstimator(SUBJECT2.joint_space_leg()))
    patient = SimulatedPatient(plant.leg, PatientSettings(kind="sine", amplitude=(6.0, 1.5),
                                                          frequency_hz=0.5))
    loop = ClosedLoop(wrapped, plant, rest_pose(SUBJECT2.joint_space_leg(), PASSIVE_RANGE),
                      period=DT, delay=2, patient=patient)

    def master(t):
        s = ex.sample(t)
        return s.position, s.velocity

    loop.run(8.0, master)
    return loop, wrapped.estimates


def test_the_participation_estimate_is_the_same_with_the_integral():
    """The estimate subtracts the measured motor torque from the model's: the integral changes
    the torque and the motion, not the estimate's error against the patient's own torque."""
    errors = {}
    for label, integral in (("without", None), ("with", ON)):
        loop, estimates = pushing_patient(integral)
        assert not loop.core.core.safety.faults
        if label == "with":
            assert max(abs(v) for v in loop.core.core.integral.value) > 0.1  # it acted
        lag = 2 * DT
        window = [(t, e) for t, e in estimates if t > 3.0]
        errors[label] = [
            math.sqrt(sum((e[j] - a * math.sin(math.pi * (t - lag))) ** 2 for t, e in window)
                      / len(window)) for j, a in enumerate((6.0, 1.5))]
    for j, amplitude in enumerate((6.0, 1.5)):
        assert errors["with"][j] < 0.15 * amplitude
        assert errors["with"][j] == pytest.approx(errors["without"][j], abs=0.01 * amplitude)


def test_the_gravity_check_at_rest_reports_the_same_mismatch_with_the_integral():
    """At rest the motors carry the leg's true weight whatever the law: the model check's
    mismatch (what `exo_controller: model` reports) is the same 20 %, integral or not."""
    shares = {}
    leg = SUBJECT2.joint_space_leg()
    for label, integral in (("without", None), ("with", ON)):
        loop = heavy_loop(integral, seconds=8.0)
        check = GravityCheck()
        last = None
        for t, q, qd, tau, _result in loop.trace:
            if t >= 5.0 and last is not None:
                # The motor's effort is the torque commanded (as the driver reports it).
                check.update(t - last, qd, tau, leg.gravity_torque(*q))
            last = t
        verdict = check.verdict()
        assert verdict is not None
        shares[label] = verdict.measured[0] / verdict.model[0] - 1.0
    assert shares["with"] == pytest.approx(0.2, abs=0.02)
    assert shares["with"] == pytest.approx(shares["without"], abs=0.02)
