"""SafetyLayer: every check removes torque, limits hold, faults latch, ramp-in never steps."""

import itertools
import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from paths import PATIENTS, ROOT

from exo_ros.patient import load_patient_file
from exo_ros.safety import (
    MAX_TICK,
    Fault,
    JointSafety,
    Limited,
    RampShape,
    SafetyConfig,
    SafetyLayer,
    SafetyWarning,
    SoftLimits,
)

DT = 0.002
PATIENT = load_patient_file(PATIENTS / "subject2_65kg_170cm.yaml")
MID = (0.8, 0.0)  # rad, well inside both ranges
REST = (0.0, 0.0)


def make(config=None, motors=(25.0, 15.0)):
    return SafetyLayer.for_patient(PATIENT, motors, config)


class Clock:
    """Drives a layer tick by tick with defaults for everything."""

    def __init__(self, layer, t=100.0):
        self.layer = layer
        self.t = t

    def tick(self, tau=(0.0, 0.0), q=MID, qd=REST, q_ref=None, dt=DT, **kw):
        self.t += dt
        kw.setdefault("enable", True)
        return self.layer.step(self.t, tau, q, qd, q_ref, **kw)

    def run(self, seconds, **kw):
        out = None
        for _ in range(round(seconds / kw.get("dt", DT))):
            out = self.tick(**kw)
        return out


@pytest.fixture
def clock():
    return Clock(make())


def ramped(clock, **kw):
    """Enable and run past the ramp-in."""
    out = clock.run(1.1, **kw)
    assert out.ramp == 1.0 and out.torque_on
    return out


# --- pass-through, saturation, limits ------------------------------------------------------

def test_mid_range_command_passes_unchanged_after_the_ramp(clock):
    out = ramped(clock, tau=(5.0, -1.0))
    assert out.torque == (5.0, -1.0)
    assert out.limited == (Limited.NONE, Limited.NONE)
    assert out.faults == Fault.NONE and out.warnings == SafetyWarning.NONE


def test_torque_limit_is_min_of_patient_and_motor():
    layer = make(motors=(10.0, 25.0))
    assert layer.torque_limits == (10.0, 15.0)
    layer = make(motors=(10.0, 8.0))
    assert layer.torque_limits == (10.0, 8.0)
    out = ramped(Clock(layer), tau=(100.0, -100.0))
    assert out.torque == (10.0, -8.0)
    assert all(f & Limited.SATURATED for f in out.limited)


def test_the_light_ankle_gets_at_most_k_velocity_times_v_max_around_gravity_at_rest(clock):
    # k_velocity is capped for the foot's inertia at 2 ms, so the soft law's bound at rest,
    # k_v·v_max, is below the 15 N·m limit: still far above the ~2 N·m the ankle needs. The
    # bounds are centred on the model's gravity torque (holding the foot costs none of it).
    ankle = clock.layer.joints[1]
    bound = ankle.soft.k_velocity * ankle.limits.max_velocity
    gravity = PATIENT.joint_space_leg().gravity_torque(*MID)[1]
    assert 2.5 < bound < ankle.torque_limit and gravity > 0.5
    out = ramped(clock, tau=(0.0, -100.0))
    assert out.torque[1] == pytest.approx(gravity - bound)
    assert out.limited[1] & Limited.SATURATED and out.limited[1] & Limited.VELOCITY
    out = ramped(clock, tau=(0.0, 100.0))
    assert out.torque[1] == pytest.approx(gravity + bound)


@pytest.mark.parametrize("rate_hz", [50.0, 100.0, 500.0])
def test_soft_law_lifts_the_foot_back_into_range_at_any_rate(rate_hz):
    """The foot resting on its stop past the hard limit (a relaxed seated patient): even at a
    slow loop, where k_v is small, the push-back is inward and more than the foot's weight."""
    layer = SafetyLayer.for_patient(PATIENT, (25.0, 15.0), period=1.0 / rate_hz)
    clock = Clock(layer)
    ankle_lo = PATIENT.limits["ankle"].min_position
    q = (math.radians(45.0), ankle_lo - math.radians(6.0))
    gravity = PATIENT.joint_space_leg().gravity_torque(*q)[1]
    # Desired: the controller pulling the ankle to 0 with its PD (10 N·m/rad).
    out = clock.run(1.5, tau=(0.0, gravity + 10.0 * -q[1]), q=q, dt=1.0 / rate_hz)
    kv_vmax = layer.joints[1].soft.k_velocity * PATIENT.limits["ankle"].max_velocity
    print(f"{rate_hz:g} Hz: ankle torque {out.torque[1]:.2f} N·m, gravity {gravity:.2f}, "
          f"k_v·v_max {kv_vmax:.2f}")
    assert out.torque[1] == pytest.approx(gravity + kv_vmax)
    assert out.torque[1] > gravity


def test_soft_zone_pushes_back_and_hard_limit_cuts_outward_torque_at_once(clock):
    knee = PATIENT.limits["knee"]
    ramped(clock, tau=(8.0, 0.0))
    # the knee reaches its hard upper limit while the controller still pushes outward
    out = clock.tick(tau=(8.0, 0.0), q=(knee.max_position, 0.0))
    assert out.torque[0] == 0.0  # no slew delay for removing an outward push
    assert out.joint_flags("knee") & Limited.SOFT_LIMIT
    # with no command, the soft law pushes back (building up at the slew rate)
    out = clock.run(0.3, tau=(0.0, 0.0), q=(knee.max_position - 0.01, 0.0))
    assert out.torque[0] < -5.0
    soft_upper = clock.layer.joints[0].soft.soft_upper
    assert clock.tick(q=(soft_upper - 0.2, 0.0)).torque[0] == pytest.approx(
        out.torque[0] + clock.layer.config.slew_rate * DT)  # and relaxes at the slew rate


def test_velocity_limit_leaves_only_braking(clock):
    ramped(clock)
    vmax = PATIENT.limits["knee"].max_velocity
    out = clock.run(0.2, tau=(6.0, 0.0), qd=(vmax + 0.5, 0.0))
    assert out.torque[0] < 0.0 and out.joint_flags("knee") & Limited.VELOCITY
    # the law demands at least k_v·(q̇ − v_max) of braking beyond the holding torque G (the
    # joint falling with gravity is braked relative to free fall); more passes unchanged
    kv = clock.layer.joints[0].soft.k_velocity
    gravity = PATIENT.joint_space_leg().gravity_torque(*MID)[0]
    out = clock.run(0.2, tau=(-1.0, 0.0), qd=(vmax + 0.1, 0.0))
    assert out.torque[0] == pytest.approx(gravity - kv * 0.1)
    assert -14.0 < out.torque[0] < -1.0
    out = clock.run(0.2, tau=(-14.0, 0.0), qd=(vmax + 0.1, 0.0))
    assert out.torque[0] == pytest.approx(-14.0)


def test_slew_rate_limits_a_step(clock):
    ramped(clock)
    rate = clock.layer.config.slew_rate
    outs = [clock.tick(tau=(10.0, -3.0)) for _ in range(60)]
    assert outs[0].torque == pytest.approx((rate * DT, -rate * DT))
    assert outs[0].limited == (Limited.SLEW, Limited.SLEW)
    steps = [b.torque[0] - a.torque[0] for a, b in itertools.pairwise(outs)]
    assert max(steps) <= rate * DT + 1e-12
    assert outs[-1].torque == (10.0, -3.0)


def test_a_late_tick_does_not_license_a_big_step(clock):
    ramped(clock)
    out = clock.tick(tau=(10.0, 0.0), dt=5.0)
    assert out.torque[0] == pytest.approx(clock.layer.config.slew_rate * MAX_TICK)
    assert out.warnings & SafetyWarning.CLOCK


def test_time_going_backwards_changes_nothing(clock):
    ramped(clock, tau=(3.0, 0.0))
    out = clock.tick(tau=(9.0, 0.0), dt=-1.0)
    assert out.torque[0] == 3.0 and out.warnings & SafetyWarning.CLOCK


# --- ramp-in ---------------------------------------------------------------------------------

def test_ramp_in_starts_at_zero_and_is_smooth(clock):
    outs = [clock.tick(tau=(10.0, 2.0)) for _ in range(600)]
    assert outs[0].torque == (0.0, 0.0) and outs[0].ramp == 0.0
    assert outs[0].warnings & SafetyWarning.RAMPING
    ramps = [o.ramp for o in outs]
    assert ramps == sorted(ramps) and ramps[-1] == 1.0
    assert outs[250].ramp == pytest.approx(0.5, abs=0.01)  # cosine: half-way at 0.5 s
    assert outs[5].ramp < 1e-3  # flat start
    knee = [o.torque[0] for o in outs]
    assert max(b - a for a, b in itertools.pairwise(knee)) < 0.05  # no step


def test_linear_ramp_option():
    clock = Clock(make(SafetyConfig(ramp_shape=RampShape.LINEAR, ramp_time=0.5)))
    outs = [clock.tick(tau=(4.0, 0.0)) for _ in range(300)]
    assert outs[0].torque[0] == 0.0
    assert outs[125].ramp == pytest.approx(0.5, abs=0.01)
    assert outs[-1].torque[0] == 4.0


def test_ramp_restarts_after_disable(clock):
    ramped(clock, tau=(5.0, 0.0))
    out = clock.tick(tau=(5.0, 0.0), enable=False)
    assert out.torque == (0.0, 0.0) and not out.torque_on
    assert out.warnings & SafetyWarning.DISABLED
    out = clock.tick(tau=(5.0, 0.0))
    assert out.torque == (0.0, 0.0) and out.ramp == 0.0 and out.torque_on


# --- faults: non-finite, e-stop, tracking, range -------------------------------------------

NAN = math.nan


@pytest.mark.parametrize(
    "bad",
    [
        dict(tau=(NAN, 0.0)),
        dict(tau=(0.0, math.inf)),
        dict(q=(NAN, 0.0)),
        dict(q=(0.8, -math.inf)),
        dict(qd=(math.inf, 0.0)),
        dict(qd=(0.0, NAN)),
        dict(q_ref=(NAN, 0.0)),
        dict(q_ref=(0.8, math.inf)),
    ],
)
def test_non_finite_input_gives_zero_torque_and_a_latched_fault(clock, bad):
    ramped(clock, tau=(5.0, 1.0), q_ref=MID)
    out = clock.tick(**({"tau": (5.0, 1.0), "q_ref": MID} | bad))
    assert out.torque == (0.0, 0.0) and out.faults & Fault.NONFINITE and not out.torque_on
    out = clock.run(0.5, tau=(5.0, 1.0), q_ref=MID)  # good data again: still latched
    assert out.torque == (0.0, 0.0) and out.faults == Fault.NONFINITE
    assert out.warnings & SafetyWarning.REARM


def test_non_finite_time_is_a_fault():
    layer = make()
    ramped(Clock(layer), tau=(2.0, 0.0))
    out = layer.step(NAN, (2.0, 0.0), MID, REST, enable=True)
    assert out.torque == (0.0, 0.0) and out.faults & Fault.NONFINITE


def test_reset_needs_a_fresh_enable_and_then_ramps(clock):
    ramped(clock, tau=(5.0, 0.0))
    clock.tick(tau=(NAN, 0.0))
    clock.layer.reset()
    assert clock.layer.faults == Fault.NONE
    out = clock.run(0.2, tau=(5.0, 0.0))
    assert out.torque == (0.0, 0.0) and out.warnings & SafetyWarning.REARM
    assert out.faults == Fault.NONE
    clock.tick(enable=False)
    out = clock.tick(tau=(5.0, 0.0))
    assert out.torque_on and out.ramp == 0.0 and out.torque == (0.0, 0.0)
    assert ramped(clock, tau=(5.0, 0.0)).torque == (5.0, 0.0)


def test_estop_cuts_torque_at_once_and_latches_until_reset(clock):
    ramped(clock, tau=(12.0, 3.0))
    out = clock.tick(tau=(12.0, 3.0), estop=True)
    assert out.torque == (0.0, 0.0) and out.faults & Fault.ESTOP
    out = clock.run(0.5, tau=(12.0, 3.0))  # released, still latched
    assert out.torque == (0.0, 0.0) and out.faults == Fault.ESTOP
    clock.tick(enable=False)
    assert clock.run(0.5, tau=(12.0, 3.0)).faults == Fault.ESTOP  # re-enable alone is no reset
    clock.layer.reset()
    assert clock.tick(estop=True, enable=False).faults == Fault.ESTOP  # still pressed: latches
    clock.layer.reset()
    clock.tick(enable=False)
    out = clock.tick(tau=(12.0, 3.0))
    assert out.faults == Fault.NONE and out.torque == (0.0, 0.0) and out.ramp == 0.0
    assert ramped(clock, tau=(12.0, 3.0)).torque == (12.0, 3.0)


def test_estop_latches_while_disabled_too(clock):
    assert clock.tick(enable=False, estop=True).faults == Fault.ESTOP
    assert clock.tick(enable=True).torque == (0.0, 0.0)


def test_tracking_fault_only_after_the_configured_time():
    cfg = SafetyConfig(tracking_bound=(0.2, 0.1), tracking_time=0.3)
    clock = Clock(make(cfg))
    ramped(clock, tau=(4.0, 0.0), q_ref=MID)
    far = (MID[0] + 0.25, MID[1])
    out = clock.run(0.28, tau=(4.0, 0.0), q_ref=far)
    assert out.faults == Fault.NONE and out.torque == (4.0, 0.0)
    clock.tick(tau=(4.0, 0.0), q_ref=MID)  # back within the bound: timer restarts
    out = clock.run(0.28, tau=(4.0, 0.0), q_ref=far)
    assert out.faults == Fault.NONE
    out = clock.run(0.04, tau=(4.0, 0.0), q_ref=far)
    assert out.faults == Fault.TRACKING and out.torque == (0.0, 0.0)
    assert clock.run(0.2, tau=(4.0, 0.0), q_ref=MID).faults == Fault.TRACKING  # latched


def test_tracking_uses_per_joint_bounds_and_clipped_references():
    cfg = SafetyConfig(tracking_bound=(0.3, 0.1), tracking_time=0.1)
    clock = Clock(make(cfg))
    ramped(clock, q_ref=MID)
    assert clock.run(0.3, q_ref=(MID[0], 0.15)).faults == Fault.TRACKING
    clock = Clock(make(cfg))
    # the master's knee beyond the patient's range is judged against the clipped reference
    near_limit = (PATIENT.limits["knee"].max_position - 0.05, 0.0)
    ramped(clock, q=near_limit, q_ref=near_limit)
    assert clock.run(0.3, q=near_limit, q_ref=(3.0, 0.0)).faults == Fault.NONE


def test_no_tracking_check_during_ramp_or_without_reference():
    cfg = SafetyConfig(tracking_time=0.1)
    clock = Clock(make(cfg))
    far = (MID[0] + 0.5, MID[1])
    assert clock.run(0.9, q_ref=far).faults == Fault.NONE  # ramping
    assert clock.run(1.0).faults == Fault.NONE  # no reference (GRAVITY mode)
    assert clock.run(0.2, q_ref=far).faults == Fault.TRACKING


def test_implausible_position_is_a_range_fault(clock):
    knee = PATIENT.limits["knee"]
    ramped(clock)
    out = clock.tick(tau=(1.0, 0.0), q=(knee.max_position + math.radians(40), 0.0))
    assert out.faults == Fault.RANGE and out.torque == (0.0, 0.0)
    clock2 = Clock(make())
    ok = clock2.tick(q=(knee.max_position + math.radians(5), 0.0))
    assert ok.faults == Fault.NONE


# --- watchdogs -------------------------------------------------------------------------------

def test_master_timeout_reports_fallback_and_keeps_torque(clock):
    ramped(clock, tau=(3.0, 0.0))
    out = clock.tick(tau=(3.0, 0.0), master_age=0.5)
    assert out.fallback and out.warnings & SafetyWarning.MASTER_TIMEOUT
    assert out.torque == (3.0, 0.0) and out.faults == Fault.NONE
    assert not clock.tick(tau=(3.0, 0.0), master_age=0.01).fallback


@pytest.mark.parametrize("age", [0.5, math.inf, math.nan, -1.0])
def test_stale_slave_state_gives_zero_torque_unlatched_then_ramps(clock, age):
    ramped(clock, tau=(6.0, 1.0))
    out = clock.tick(tau=(6.0, 1.0), state_age=age, q=(NAN, NAN))  # stale values not judged
    assert out.torque == (0.0, 0.0) and out.warnings & SafetyWarning.STATE_TIMEOUT
    assert out.faults == Fault.NONE
    out = clock.tick(tau=(6.0, 1.0), state_age=0.001)
    assert out.torque == (0.0, 0.0) and out.ramp == 0.0 and out.torque_on
    assert ramped(clock, tau=(6.0, 1.0)).torque == (6.0, 1.0)


# --- configuration ---------------------------------------------------------------------------

@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("slew_rate", 0.0),
        ("slew_rate", 1e6),
        ("slew_rate", math.nan),
        ("ramp_time", 0.0),
        ("ramp_time", math.inf),
        ("tracking_time", 100.0),
        ("master_timeout", 0.0),
        ("master_timeout", math.inf),
        ("state_timeout", 10.0),
        ("range_fault_margin", 5.0),
        ("tracking_bound", (0.2, math.inf)),
        ("tracking_bound", (10.0, 0.2)),
        ("tracking_bound", 0.2),
        ("ramp_shape", "cosine"),
    ],
)
def test_config_cannot_switch_a_check_off(field, value):
    with pytest.raises(ValueError, match=field):
        SafetyConfig(**{field: value})


def test_joint_safety_validation():
    lim = PATIENT.limits["knee"]
    soft = SoftLimits.from_hard(lim)
    with pytest.raises(ValueError, match="motor_torque_limit"):
        JointSafety(lim, soft, 0.0)
    with pytest.raises(ValueError, match="soft"):
        JointSafety(lim, SoftLimits(5.0, 20.0, -0.1, 1.0), 25.0)
    with pytest.raises(ValueError, match="joints"):
        SafetyLayer([JointSafety(lim, soft, 25.0)])


def test_tick_path_uses_no_numpy():
    for path in (ROOT / "exo_ros" / "safety").glob("*.py"):
        assert "numpy" not in path.read_text(), path
    assert "numpy" not in (ROOT / "exo_ros" / "control" / "law.py").read_text()


# --- properties for any inputs ---------------------------------------------------------------

WILD = st.floats(allow_nan=True, allow_infinity=True)
HUGE = st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, 1e-300])
ANY = st.one_of(WILD, HUGE)
# Plausible values reach past the hard limits (not past the range-fault margin).
KNEE_Q = st.floats(-0.15, 2.25)
ANKLE_Q = st.floats(-0.85, 0.5)
RATE = st.floats(-3.0, 3.0)
TORQUE = st.floats(-40.0, 40.0)
GOOD_DT = st.floats(0.0005, 0.005)


def _tick(q, qd, tau, ref, dt, age, estop):
    return st.fixed_dictionaries(
        {
            "dt": dt,
            "tau": st.tuples(tau, tau),
            "q": st.tuples(q[0], q[1]),
            "qd": st.tuples(qd, qd),
            "q_ref": st.one_of(st.none(), st.tuples(ref[0], ref[1])),
            "enable": st.sampled_from([True] * 7 + [False]),
            "estop": estop,
            "master_age": st.one_of(st.floats(0.0, 0.05), age),
            "state_age": st.one_of(st.floats(0.0, 0.01), age),
            "reset": st.sampled_from([False] * 7 + [True]),
            "repeat": st.integers(1, 40),
        }
    )


CLEAN = _tick((KNEE_Q, ANKLE_Q), RATE, TORQUE, (KNEE_Q, ANKLE_Q), GOOD_DT,
              st.floats(0.0, 0.01), st.sampled_from([False] * 40 + [True]))


def _dirty(strategy):
    return st.one_of(strategy, strategy, ANY)


DIRTY = _tick((_dirty(KNEE_Q), _dirty(ANKLE_Q)), _dirty(RATE), _dirty(TORQUE),
              (_dirty(KNEE_Q), _dirty(ANKLE_Q)),
              st.one_of(GOOD_DT, st.floats(-1.0, 1.0), st.just(0.0), st.just(1e6), WILD),
              ANY, st.booleans())
TICK = st.one_of(CLEAN, CLEAN, CLEAN, CLEAN, DIRTY)


def _expand(ticks):
    for t in ticks:
        for _ in range(t["repeat"]):
            yield t


@settings(max_examples=250, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(ticks=st.lists(TICK, min_size=1, max_size=40),
       slew=st.floats(1.0, 500.0), ramp=st.floats(0.1, 2.0))
def test_any_input_sequence_keeps_every_guarantee(ticks, slew, ramp):
    layer = make(SafetyConfig(slew_rate=slew, ramp_time=ramp))
    limits = layer.torque_limits
    now = 0.0
    last_now = None
    prev_out = None
    prev_on = False
    prev_faults = Fault.NONE
    for t in _expand(ticks):
        reset = t["reset"]
        if reset:
            layer.reset()
            prev_faults = Fault.NONE
        dt = t["dt"]
        now = now + dt if math.isfinite(dt) else dt
        out = layer.step(now, t["tau"], t["q"], t["qd"], t["q_ref"], enable=t["enable"],
                         estop=t["estop"], master_age=t["master_age"],
                         state_age=t["state_age"])
        # finite and within the torque limit, always
        for i in range(2):
            assert math.isfinite(out.torque[i]) and abs(out.torque[i]) <= limits[i]
        assert 0.0 <= out.ramp <= 1.0
        # faults latch until reset; every fault and the e-stop remove torque
        assert out.faults & prev_faults == prev_faults
        if out.faults or t["estop"] or not t["enable"]:
            assert out.torque == (0.0, 0.0) and not out.torque_on
        if t["estop"]:
            assert out.faults & Fault.ESTOP
        fresh = abs(t["state_age"]) <= 0.02
        values = [now, *t["tau"]] + ([*t["q"], *t["qd"]] if fresh else [])
        values += list(t["q_ref"] or [])
        if not all(math.isfinite(v) for v in values):
            assert out.faults & Fault.NONFINITE and out.torque == (0.0, 0.0)
        if not fresh:
            assert out.torque == (0.0, 0.0)
        # slew: any increase or sign change is rate-limited; only cuts towards zero are free
        dt_eff = 0.0
        if math.isfinite(now):
            if last_now is not None:
                dt_eff = min(max(now - last_now, 0.0), MAX_TICK)
            last_now = now
        before = prev_out if prev_out is not None else (0.0, 0.0)
        for i in range(2):
            a, b = before[i], out.torque[i]
            towards_zero = a * b >= 0.0 and abs(b) <= abs(a)
            assert towards_zero or abs(b - a) <= slew * dt_eff * (1 + 1e-9) + 1e-12
        # ramp-in never steps: the first torque-on tick after a stop sends zero
        if out.torque_on and not prev_on:
            assert out.torque == (0.0, 0.0) and out.ramp == 0.0
        # never push out at a hard limit or beyond the velocity limit
        if out.torque_on:
            for i, joint in enumerate(layer.joints):
                lim, q, qd = joint.limits, t["q"][i], t["qd"][i]
                if q >= lim.max_position or qd > lim.max_velocity:
                    assert out.torque[i] <= 0.0
                if q <= lim.min_position or qd < -lim.max_velocity:
                    assert out.torque[i] >= 0.0
                if abs(t["tau"][i]) > limits[i]:
                    assert out.limited[i] & Limited.SATURATED
        prev_out = out.torque
        prev_on = out.torque_on
        prev_faults = out.faults


def test_tick_cost_is_small():
    import time

    clock = Clock(make())
    ramped(clock, tau=(3.0, 0.5), q_ref=MID)
    t0 = time.perf_counter()
    for _ in range(2000):
        clock.tick(tau=(3.0, 0.5), q_ref=MID)
    per_tick = (time.perf_counter() - t0) / 2000
    assert per_tick < 300e-6  # budget 1 ms at 1 kHz; measured ~10 µs
