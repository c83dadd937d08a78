"""Assist-as-needed (exo_ros.control.assist, Mode.ASSIST in ControlCore), with no ROS.

The adaptation law alone (rise, forgetting, bounds, NaN), its sequencing inside ControlCore
(frozen and restarted where the issue says), and 60 s closed loops in simulated time around the
model leg with a simulated patient (test/leg_sim.py ClosedLoop): a patient who follows on their
own earns the assistance down, a patient who stops helping gets it back, tracking within the
documented bound; the torque never leaves the safety layer's limits.
"""

import math

import pytest
from core_harness import Feed, make_core
from leg_sim import ClosedLoop, plant_with_passive_stops
from paths import PATIENTS

from exo_ros.control import ControlGains, Mode
from exo_ros.control.assist import (
    MAX_ADAPT_STEP,
    AssistAdaptation,
    AssistSettings,
    damping_for,
)
from exo_ros.control.law import MAX_KD, MAX_KP, MAX_SAMPLED_DAMPING, MAX_SAMPLED_STIFFNESS
from exo_ros.control.tick import StopCategory
from exo_ros.patient import load_patient_file
from exo_ros.safety import Fault, SafetyConfig
from exo_ros.sim.patient import PatientSettings, SimulatedPatient

SUBJECT2 = load_patient_file(PATIENTS / "subject2_65kg_170cm.yaml")
MOTORS = (25.0, 15.0)  # config/exoskeleton.yaml: AK70-10 knee, AK60-6 ankle
DEG = math.radians(1.0)
DEFAULT = AssistSettings()


def run_law(adapt, seconds, error, period=0.002, start=0.0, cap=(math.inf, math.inf)):
    """Tick `adapt` every `period` s for `seconds` with a constant `error` (rad)."""
    n = round(seconds / period)
    for k in range(n + 1):
        adapt.update(start + k * period, error, cap)
    return start + n * period


# ----- the law ----------------------------------------------------------------------------------

@pytest.mark.parametrize("period", [0.002, 0.02])
def test_with_no_error_it_decays_to_kp_min_with_the_forgetting_time_constant(period):
    """K − kp_min falls by e every T seconds, at any loop period (exact exponential)."""
    adapt = AssistAdaptation()
    assert adapt.kp == DEFAULT.kp_max
    t = run_law(adapt, DEFAULT.forgetting_time, (0.0, 0.0), period)
    for j in range(2):
        share = (adapt.kp[j] - DEFAULT.kp_min[j]) / (DEFAULT.kp_max[j] - DEFAULT.kp_min[j])
        assert share == pytest.approx(math.exp(-1.0), rel=1e-9)
    run_law(adapt, 10 * DEFAULT.forgetting_time, (0.0, 0.0), period, start=t + period)
    assert adapt.kp == pytest.approx(DEFAULT.kp_min, abs=1e-3)
    assert all(k >= lo for k, lo in zip(adapt.kp, DEFAULT.kp_min, strict=True))


def test_an_error_within_the_deadband_adds_nothing():
    inside, none = AssistAdaptation(), AssistAdaptation()
    run_law(inside, 20.0, (0.9 * DEFAULT.error_deadband, -0.9 * DEFAULT.error_deadband))
    run_law(none, 20.0, (0.0, 0.0))
    assert inside.kp == none.kp  # the same forgetting, as if the patient tracked exactly
    assert inside.kp[0] < DEFAULT.kp_min[0] + 0.2 * (DEFAULT.kp_max[0] - DEFAULT.kp_min[0])


@pytest.mark.parametrize("period", [0.002, 0.02])
def test_a_sustained_error_raises_it_to_the_stated_equilibrium(period):
    """From kp_min with a constant error e above the deadband, K follows the linear ODE's
    solution kp_min + g·T·R·(e − e_db)·(1 − exp(−t/T)) (R = kp_max − kp_min): it rises, and
    settles where (e − e_db) = (K − kp_min) / (g·T·R), the documented equilibrium.
    """
    settings = AssistSettings(kp_min=(5.0, 1.0), kp_max=(100.0, 40.0))
    adapt = AssistAdaptation(settings)
    adapt.set_settings(settings)
    adapt._kp = settings.kp_min  # as after a patient who followed for long
    excess = 0.5 / (settings.error_gain * settings.forgetting_time)  # half the range at rest
    e = settings.error_deadband + excess
    t = run_law(adapt, 5.0, (e, -e), period)
    g, tau = settings.error_gain, settings.forgetting_time
    for j in range(2):
        span = settings.kp_max[j] - settings.kp_min[j]
        expected = settings.kp_min[j] + g * tau * span * excess * (1.0 - math.exp(-t / tau))
        assert adapt.kp[j] > settings.kp_min[j] + 0.1 * span  # it rose
        assert adapt.kp[j] == pytest.approx(expected, rel=0.01)
    run_law(adapt, 200.0, (e, -e), period, start=t + period)
    for j in range(2):
        span = settings.kp_max[j] - settings.kp_min[j]
        assert (adapt.kp[j] - settings.kp_min[j]) / (g * tau * span) == pytest.approx(
            excess, rel=1e-3)


def test_the_error_bound_is_deadband_plus_one_over_gain_times_time():
    assert DEFAULT.error_bound == pytest.approx(
        DEFAULT.error_deadband + 1.0 / (DEFAULT.error_gain * DEFAULT.forgetting_time))
    assert DEFAULT.error_bound == pytest.approx(math.radians(4.0), abs=0.05 * DEG)
    assert AssistSettings(error_gain=0.0).error_bound == math.inf


def test_it_never_leaves_the_bound_nor_the_loops_cap():
    adapt = AssistAdaptation()
    run_law(adapt, 30.0, (1.0, -1.0))  # a huge error: at most kp_max
    assert adapt.kp == DEFAULT.kp_max
    run_law(adapt, 1.0, (1.0, 1.0), start=40.0, cap=(30.0, 0.5))  # a slow loop's cap
    assert adapt.kp == (30.0, 0.5)  # 0.5 is below the ankle's kp_min: the cap wins
    run_law(adapt, 1.0, (0.0, 0.0), start=50.0, cap=(30.0, 0.5))
    assert adapt.kp[0] < 30.0 and adapt.kp[1] == 0.5
    adapt.restart(cap=(12.0, math.inf))
    assert adapt.kp == (12.0, DEFAULT.kp_max[1])


def test_non_finite_input_holds_k_and_restarts_the_time_base():
    adapt = AssistAdaptation()
    adapt.update(0.0, (0.0, 0.0))
    adapt.update(0.5, (0.0, 0.0))
    held = adapt.kp
    for bad in ((math.nan, 0.0), (0.0, math.inf), (-math.inf, math.nan)):
        assert adapt.update(0.6, bad) == held
    assert adapt.update(math.nan, (0.0, 0.0)) == held
    assert adapt.update(5.0, (0.0, 0.0)) == held  # the gap since 0.5 s is not integrated
    adapt.update(5.002, (0.0, 0.0))
    assert all(math.isfinite(k) for k in adapt.kp) and adapt.kp[0] < held[0]


def test_a_frozen_interval_or_a_host_stall_is_not_integrated():
    adapt = AssistAdaptation()
    adapt.update(0.0, (0.0, 0.0))
    adapt.freeze()
    adapt.update(30.0, (0.0, 0.0))  # after a freeze: a new time base, nothing integrated
    assert adapt.kp == DEFAULT.kp_max
    adapt.update(35.0, (0.0, 0.0))  # a 5 s stall credits at most MAX_ADAPT_STEP
    share = (adapt.kp[0] - DEFAULT.kp_min[0]) / (DEFAULT.kp_max[0] - DEFAULT.kp_min[0])
    assert share == pytest.approx(math.exp(-MAX_ADAPT_STEP / DEFAULT.forgetting_time))


def test_new_settings_clamp_k_into_the_new_bound():
    adapt = AssistAdaptation()
    adapt.set_settings(AssistSettings(kp_min=(5.0, 1.0), kp_max=(20.0, 5.0)))
    assert adapt.kp == (20.0, 5.0)
    adapt.set_settings(AssistSettings(kp_min=(30.0, 6.0), kp_max=(40.0, 10.0)))
    assert adapt.kp == (30.0, 6.0)


@pytest.mark.parametrize("field, value, needle", [
    ("kp_min", (50.0, 1.0), "assist.kp_min.knee 50 exceeds assist.kp_max.knee 40"),
    ("kp_max", (40.0, MAX_KP[1] + 1.0), "assist.kp_max.ankle 51.0 outside [0, 50]"),
    ("kp_min", (-1.0, 1.0), "assist.kp_min.knee -1.0 outside"),
    ("kp_max", (math.nan, 10.0), "assist.kp_max.knee nan outside"),
    ("forgetting_time", 0.0, "assist.forgetting_time 0.0 outside"),
    ("error_gain", math.inf, "assist.error_gain inf outside"),
    ("error_deadband", 0.5, "assist.error_deadband 0.5 outside"),
])
def test_settings_outside_the_safe_bounds_are_refused_with_a_clear_message(field, value,
                                                                           needle):
    with pytest.raises(ValueError) as info:
        AssistSettings(**{field: value})
    assert needle in str(info.value)


def test_the_controller_node_refuses_an_inverted_bound_with_one_clear_reason():
    """exo_controller builds its AssistSettings from its parameters with this function, at
    start (a ConfigError: exit 2) and for every `ros2 param set` touching an assist.* value."""
    from exo_ros.nodes.exo_controller import (
        ASSIST_PARAMS,
        assist_settings_from,
        controller_params,
    )

    values = {s.name: s.default for s in controller_params()}
    assert set(ASSIST_PARAMS) <= set(values)
    assert assist_settings_from(values) == DEFAULT
    with pytest.raises(ValueError) as info:
        assist_settings_from({**values, "assist.kp_min.ankle": 12.0})
    assert str(info.value) == ("assist.kp_min.ankle 12 exceeds assist.kp_max.ankle 10 N·m/rad: "
                               "the bound must have kp_min ≤ kp_max")
    with pytest.raises(ValueError) as info:
        assist_settings_from({**values, "assist.error_gain": "fast"})
    assert str(info.value) == "assist.error_gain 'fast' must be a number"
    integers = {**values, "assist.kp_max.knee": 60, "assist.kp_min.knee": 60}
    assert assist_settings_from(integers).kp_max[0] == 60.0  # ints are numbers: a zero-width bound


def test_damping_keeps_the_follow_gains_damping_ratio():
    kp_ref, kd_ref = ControlGains().kp[0], ControlGains().kd[0]
    for kp in (0.0, 5.0, 20.0, kp_ref, 100.0):
        kd = damping_for(kp, kp_ref, kd_ref, MAX_KD[0])
        assert kd == pytest.approx(kd_ref * math.sqrt(kp / kp_ref))  # ζ ∝ kd/√kp constant
    assert damping_for(kp_ref, kp_ref, kd_ref, MAX_KD[0]) == kd_ref  # exactly
    assert damping_for(MAX_KP[0], kp_ref, 6.0, MAX_KD[0]) == MAX_KD[0]  # 11.6 capped at 10
    assert damping_for(30.0, 0.0, 0.7, MAX_KD[1]) == 0.7  # no ratio to keep: as configured


# ----- sequencing in ControlCore ----------------------------------------------------------------

POSE = (math.radians(45.0), 0.0)
FAST = AssistSettings(forgetting_time=1.0)


def test_assist_is_frozen_at_kp_max_while_torque_ramps_in_then_forgets():
    """Entry at kp_max; held through the 1 s ramp; then zero error decays it with T."""
    core = make_core(assist=FAST)
    core.request_mode(Mode.ASSIST)
    feed = Feed(core)
    ramp = feed.run(1.0, POSE, POSE)
    assert all(r.mode == Mode.ASSIST for r in ramp)
    assert all(kp == FAST.kp_max for kp in feed.kp)
    full = [i for i, r in enumerate(ramp) if r.safety.ramp >= 1.0]
    feed.run(1.0, POSE, POSE)
    t_full = full[0] * feed.period if full else 1.0
    share = (feed.kp[-1][0] - FAST.kp_min[0]) / (FAST.kp_max[0] - FAST.kp_min[0])
    # one tick of delay (adapted K applies on the next tick) and the first tick's time base
    assert share == pytest.approx(math.exp(-(feed.t - t_full - 2 * feed.period) / 1.0),
                                  rel=0.01)
    assert share < 0.5


def test_assist_is_frozen_during_the_engagement_blend():
    """Slave 12° from the master: the blend takes 1.2 s after the ramp; K stays kp_max until
    the reference is the master's (a 12° error inside a 14.9° deadband adds nothing after)."""
    settings = AssistSettings(forgetting_time=1.0, error_deadband=0.26)
    core = make_core(assist=settings)
    core.request_mode(Mode.ASSIST)
    feed = Feed(core)
    slave = (POSE[0] + math.radians(12.0), 0.0)
    results = feed.run(3.5, slave, POSE)
    assert not any(r.safety.faults for r in results)
    blending = [i for i, r in enumerate(results)
                if r.safety.ramp < 1.0 or r.q_ref[0] != pytest.approx(POSE[0], abs=1e-12)]
    assert len(blending) > 1.0 / feed.period  # the ramp and the blend really took time
    assert all(feed.kp[i] == settings.kp_max for i in blending)
    assert feed.kp[-1][0] < 0.5 * settings.kp_max[0]  # forgetting once the blend is over


def test_stale_slave_data_holds_then_restarts_k_at_kp_max():
    core = make_core(assist=FAST)
    core.request_mode(Mode.ASSIST)
    feed = Feed(core)
    feed.run(3.0, POSE, POSE)
    low = feed.kp[-1]
    assert low[0] < 0.5 * FAST.kp_max[0]
    stale = feed.run(0.2, POSE, POSE, slave_fresh=False)  # > state_timeout, < state_lost_time
    assert any(not r.safety.torque_on for r in stale)
    back = feed.run(0.5, POSE, POSE)
    assert back[-1].safety.torque_on and not back[-1].safety.faults
    assert feed.kp[-1] == FAST.kp_max  # torque returned: re-entry at full guidance


def test_master_dropout_falls_back_like_follow_and_reenters_at_kp_max():
    core = make_core(assist=FAST)
    core.request_mode(Mode.ASSIST)
    feed = Feed(core)
    feed.run(3.0, POSE, POSE)
    assert feed.kp[-1][0] < 0.5 * FAST.kp_max[0]
    dropout = feed.run(0.5, POSE, POSE, master_fresh=False)
    assert dropout[-1].mode == Mode.HOLD and core.fallback_active
    assert feed.kp[-1] == ControlGains().kp  # HOLD holds with the configured gains
    back = feed.run(0.002, POSE, POSE)
    assert back[-1].mode == Mode.ASSIST and not core.fallback_active
    assert feed.kp[-1] == FAST.kp_max  # the first tick back: full guidance


def test_a_stop_freezes_it_and_reset_reenters_at_kp_max():
    core = make_core(assist=FAST)
    core.request_mode(Mode.ASSIST)
    feed = Feed(core)
    feed.run(3.0, POSE, POSE)
    stop = feed.run(0.3, POSE, POSE, estop=True)
    assert stop[0].stop == StopCategory.CONTROLLED and stop[-1].safety.faults & Fault.ESTOP
    assert all(r.torque == (0.0, 0.0) or r.stop != StopCategory.NONE for r in stop)
    feed.run(3.0, POSE, POSE)  # released, still latched: zero torque
    ok, _ = core.reset(False)
    assert ok
    feed.run(0.01, POSE, POSE)
    assert feed.kp[-1] == FAST.kp_max


def test_other_modes_keep_their_gains_after_assist():
    core = make_core(assist=FAST)
    core.request_mode(Mode.ASSIST)
    feed = Feed(core)
    feed.run(3.0, POSE, POSE)
    assert feed.kp[-1] != ControlGains().kp
    core.request_mode(Mode.FOLLOW)
    feed.run(0.01, POSE, POSE)
    assert core.controller.applied_kp == ControlGains().kp
    assert core.controller.applied_kd == ControlGains().kd


def test_assist_with_a_zero_width_bound_at_the_follow_gains_is_follow_tick_for_tick():
    """Same engagement from rest, master dropout and fallback, e-stop and controlled stop: with
    kp_min = kp_max = the follow kp the assist mode commands bit-identical torques."""
    def session(mode):
        gains = ControlGains()
        core = make_core(gains=gains, assist=AssistSettings(kp_min=gains.kp, kp_max=gains.kp))
        core.request_mode(mode)
        loop = ClosedLoop(core, plant_with_passive_stops(SUBJECT2), (math.radians(90.0), -0.6),
                          period=0.002, delay=2)
        target = (math.radians(45.0), 0.0)

        def master(t):
            return None if 4.0 <= t < 4.3 else (target, (0.0, 0.0))

        loop.run(7.0, master, estop=lambda t: t >= 6.0)
        return [r[3] for r in loop.trace]

    follow, assist = session(Mode.FOLLOW), session(Mode.ASSIST)
    assert follow == assist
    assert max(abs(t[0]) for t in follow) > 1.0  # the leg was really carried


# ----- closed loop, 60 s in simulated time -------------------------------------------------------

CENTRE, AMPLITUDE, W = math.radians(45.0), math.radians(20.0), 2.0 * math.pi * 0.5


def exercise(t):
    """The default exercise (knee_sine_20deg_0p5hz): knee 45° ± 20° at 0.5 Hz, ankle 0."""
    return ((CENTRE + AMPLITUDE * math.sin(W * t), 0.0), (AMPLITUDE * W * math.cos(W * t), 0.0))


class Recorder:
    """Wraps a core for ClosedLoop and records the applied kp of every tick."""

    def __init__(self, core):
        self.core, self.kp = core, []

    def step(self, *args):
        result = self.core.step(*args)
        self.kp.append(self.core.controller.applied_kp)
        return result


def assist_session(patient_settings, gains=None, rate=500.0):
    """ASSIST around the leg at the exercise's start pose, with a simulated patient."""
    core = make_core(rate=rate, gains=gains)
    core.request_mode(Mode.ASSIST)
    recorder = Recorder(core)
    plant = plant_with_passive_stops(SUBJECT2)
    patient = SimulatedPatient(plant.leg, patient_settings)
    loop = ClosedLoop(recorder, plant, exercise(0.0)[0], period=1.0 / rate, patient=patient)
    return loop, recorder, patient


class Session:
    """Per tick of a finished closed loop: applied kp, |assist torque| (τ − f·Ĝ) and error."""

    def __init__(self, loop, recorder, gravity_fraction):
        leg = SUBJECT2.joint_space_leg()
        self.rows = []
        for (t, q, _, torque, _), kp in zip(loop.trace, recorder.kp, strict=True):
            g = leg.gravity_torque(*q)
            ref = exercise(t)[0]
            self.rows.append((t, kp, tuple(abs(torque[j] - gravity_fraction * g[j])
                                           for j in range(2)),
                              (ref[0] - q[0], ref[1] - q[1])))

    def window(self, start, end, joint):
        """Mean kp, mean |assist torque|, mean |e|, RMS e and the mean error above the
        deadband over [start, end) (whole exercise cycles: 2 s)."""
        rows = [r for r in self.rows if start <= r[0] < end]
        n = len(rows)
        err = [r[3][joint] for r in rows]
        return {"kp": sum(r[1][joint] for r in rows) / n,
                "tau": sum(r[2][joint] for r in rows) / n,
                "mean": sum(map(abs, err)) / n, "rms": math.sqrt(sum(e * e for e in err) / n),
                "excess": sum(max(0.0, abs(e) - DEFAULT.error_deadband) for e in err) / n}


def test_a_patient_who_follows_on_their_own_earns_the_assistance_down():
    """The issue's active case: a patient carrying and moving their own leg (fraction 1 of the
    motion's torque, some own stiffness; weight support off, so gravity is not carried twice).
    Measured: knee kp 29.3 → 5.2 N·m/rad, ankle 7.3 → 1.0 (first vs last 10 s), tracking
    under 1° RMS throughout."""
    gains = ControlGains(gravity_fraction=0.0)
    loop, recorder, _ = assist_session(PatientSettings(
        kind="fraction", fraction=1.0, stiffness=(30.0, 8.0), damping=(1.0, 0.1)), gains)
    loop.run(60.0, exercise)
    assert not any(r[4].safety.faults for r in loop.trace)
    session = Session(loop, recorder, 0.0)
    for joint in range(2):
        first = session.window(0.0, 10.0, joint)
        last = session.window(50.0, 60.0, joint)
        assert last["kp"] <= 0.5 * first["kp"], (first, last)
        assert last["kp"] == pytest.approx(DEFAULT.kp_min[joint], rel=0.1)
        for start in range(0, 60, 10):  # tracking within the bound all along
            assert session.window(start, start + 10, joint)["rms"] <= DEFAULT.error_bound
    knee_first, knee_last = session.window(0.0, 10.0, 0), session.window(50.0, 60.0, 0)
    assert knee_last["tau"] <= 0.5 * knee_first["tau"]  # the guidance torque falls with it
    assert all(k[j] >= DEFAULT.kp_min[j] for k in recorder.kp for j in range(2))


def test_a_patient_who_stops_helping_gets_the_guidance_back_within_the_bound():
    """25 s of a patient who moves their weightless leg with their own stiffness (the device
    carries gravity): the assistance falls; then the patient turns passive: it rises again to
    the guidance that keeps the tracking within the documented bound, at the stated
    equilibrium. Measured: knee kp 9 → 24.6 N·m/rad, 2.8° mean |e|, 3.1° RMS (bound 4°)."""
    loop, recorder, patient = assist_session(PatientSettings(
        kind="fraction", fraction=0.0, stiffness=(60.0, 15.0), damping=(3.0, 0.3)))
    loop.run(25.0, exercise)
    tired = recorder.kp[-1]
    patient.settings = PatientSettings()  # passive from now on
    loop.run(60.0, exercise)
    assert not any(r[4].safety.faults for r in loop.trace)
    session = Session(loop, recorder, 1.0)
    for joint in range(2):
        active_first = session.window(0.0, 10.0, joint)
        active_last = session.window(15.0, 25.0, joint)
        passive = session.window(50.0, 60.0, joint)
        assert active_last["kp"] <= 0.5 * active_first["kp"]  # fell while the patient helped
        assert passive["kp"] >= 1.5 * tired[joint]  # and rose again once they stopped
        assert passive["kp"] <= DEFAULT.kp_max[joint]
        assert passive["mean"] <= DEFAULT.error_bound and passive["rms"] <= DEFAULT.error_bound
        # the documented equilibrium: mean (|e| − e_db)⁺ = (K − kp_min) / (g·T·(kp_max − kp_min))
        span = DEFAULT.kp_max[joint] - DEFAULT.kp_min[joint]
        predicted = (passive["kp"] - DEFAULT.kp_min[joint]) / (
            DEFAULT.error_gain * DEFAULT.forgetting_time * span)
        assert passive["excess"] == pytest.approx(predicted, rel=0.15)
    assert session.window(50.0, 60.0, 0)["tau"] > 2.0 * session.window(15.0, 25.0, 0)["tau"]


def test_the_assist_torque_never_leaves_the_safety_layers_limits():
    """A 50 Hz loop (its rate-aware stiffness cap lies below kp_max), kp_max at MAX_KP, and a
    patient who goes into spasm after 3 s (20 N·m at the knee: more than the device's 15 N·m):
    every tick the applied kp and kd stay within MAX_KP/MAX_KD and the loop's caps and the
    torque within the layer's limits, which the assist reaches; the layer then latches."""
    rate = 50.0
    slow = ControlGains(kp=(25.0, 3.0), kd=(2.5, 0.1))
    core = make_core(rate=rate, gains=slow, config=SafetyConfig(tracking_bound=(0.7, 0.7)),
                     assist=AssistSettings(kp_min=(5.0, 1.0), kp_max=MAX_KP))
    core.request_mode(Mode.ASSIST)
    recorder = Recorder(core)
    plant = plant_with_passive_stops(SUBJECT2)
    patient = SimulatedPatient(plant.leg, PatientSettings())
    loop = ClosedLoop(recorder, plant, exercise(0.0)[0], period=1.0 / rate, patient=patient)
    loop.run(3.0, exercise)
    patient.settings = PatientSettings(kind="sine", amplitude=(20.0, 1.5), frequency_hz=0.3)
    loop.run(8.0, exercise)
    limits = core.safety.torque_limits
    period = 1.0 / rate
    kp_cap = [MAX_SAMPLED_STIFFNESS * i / period ** 2 for i in core.inertia]
    kd_cap = [MAX_SAMPLED_DAMPING * i / period for i in core.inertia]
    assert kp_cap[1] < MAX_KP[1]  # the cap really binds at this rate
    saturated = [False, False]
    for (_, _, _, torque, result), kp in zip(loop.trace, recorder.kp, strict=True):
        for j in range(2):
            assert math.isfinite(torque[j]) and abs(torque[j]) <= limits[j] + 1e-9
            saturated[j] |= abs(torque[j]) >= limits[j] - 1e-9
            if result.mode == Mode.ASSIST:
                assert kp[j] <= min(MAX_KP[j], kp_cap[j]) + 1e-9
    assert all(kd <= min(MAX_KD[j], kd_cap[j]) + 1e-9
               for j, kd in enumerate(core.controller.applied_kd))
    assert saturated[0]  # the limit was reached, never passed
    assert max(k[1] for k in recorder.kp) == pytest.approx(kp_cap[1])
    assert loop.trace[-1][4].safety.faults  # the layer stopped a leg the device cannot hold
