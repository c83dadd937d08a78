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
    effort_bounds,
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


def test_a_small_push_back_from_the_lower_soft_zone_is_slewed_in_not_jumped(clock):
    """The soft law demanding less than 1 N·m of push-back (lo > 0) still builds up at the
    slew rate: the cut only removes outward torque, it never adds inward torque at once."""
    from exo_ros.safety.limits import effort_bounds

    knee = PATIENT.limits["knee"]
    soft = clock.layer.joints[0].soft
    leg = PATIENT.joint_space_leg()
    step = clock.layer.config.slew_rate * DT
    candidates = [knee.min_position + i * 1e-4 for i in range(2000)]
    q = next(c for c in candidates if 2 * step < effort_bounds(
        knee, soft, c, 0.0, clock.layer.torque_limits[0], leg.gravity_torque(c, 0.0)[0])[0] < 1.0)
    ramped(clock, tau=(0.0, 0.0))
    assert clock.layer.last_torque[0] == pytest.approx(0.0, abs=1e-12)
    out = clock.tick(tau=(0.0, 0.0), q=(q, 0.0))
    assert out.torque[0] == pytest.approx(clock.layer.last_torque[0])
    assert out.torque[0] == pytest.approx(step) and out.joint_flags("knee") & Limited.SLEW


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


def test_last_torque_is_the_last_output_and_zero_after_a_stop(clock):
    out = ramped(clock, tau=(5.0, -1.0))
    assert clock.layer.last_torque == out.torque == (5.0, -1.0)
    clock.tick(enable=False)
    assert clock.layer.last_torque == (0.0, 0.0)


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
    with pytest.raises(ValueError, match=rf"^SafetyConfig\.{field}="):
        SafetyConfig(**{field: value})


def test_config_bounds_are_inclusive():
    hi = {name: bounds[1] for name, bounds in SafetyConfig.BOUNDS.items()}
    lo = {name: bounds[0] for name, bounds in SafetyConfig.BOUNDS.items()}
    SafetyConfig(**hi, tracking_bound=(SafetyConfig.TRACKING_BOUND[1],) * 2)
    SafetyConfig(**lo, tracking_bound=(SafetyConfig.TRACKING_BOUND[0],) * 2)


def test_joint_safety_validation():
    lim = PATIENT.limits["knee"]
    soft = SoftLimits.from_hard(lim)
    with pytest.raises(ValueError, match="motor_torque_limit"):
        JointSafety(lim, soft, 0.0)
    with pytest.raises(ValueError, match="soft"):
        JointSafety(lim, SoftLimits(5.0, 20.0, -0.1, 1.0), 25.0)
    with pytest.raises(ValueError,
                       match=r"^SafetyLayer\.joints must be \(knee, ankle\) JointSafety$"):
        SafetyLayer([JointSafety(lim, soft, 25.0)])
    assert JointSafety(lim, soft, 0.5).torque_limit == 0.5  # a weak motor is still a motor


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (dict(max_velocity=math.nan), r"JointSafety\.limits\.max_velocity=nan not finite"),
        (dict(min_position=-math.inf), r"JointSafety\.limits\.min_position=-inf not finite"),
        (dict(max_position=-0.5), r"JointSafety\.limits=.* inconsistent"),
        (dict(max_position=0.0), r"JointSafety\.limits=.* inconsistent"),  # == min
        (dict(max_velocity=0.0), r"JointSafety\.limits=.* inconsistent"),
        (dict(max_effort=0.0), r"JointSafety\.limits=.* inconsistent"),
    ],
)
def test_joint_safety_rejects_inconsistent_hard_limits(change, message):
    from dataclasses import replace

    lim = replace(PATIENT.limits["knee"], **change)
    soft = SoftLimits(5.0, 20.0, -1.0, 1.0)  # inside [-inf, ...]: only the limits are at fault
    with pytest.raises(ValueError, match=message):
        JointSafety(lim, soft, 25.0)


def test_joint_safety_accepts_small_limits_and_soft_limits_at_the_hard_ones():
    from exo_ros.patient import JointLimits

    lim = JointLimits(min_position=0.0, max_position=1.0, max_velocity=0.5, max_effort=0.5)
    JointSafety(lim, SoftLimits(5.0, 20.0, 0.0, 1.0), 25.0)  # soft == hard at both ends


def test_joint_safety_default_uses_the_smaller_of_patient_and_motor_effort():
    lim = PATIENT.limits["knee"]  # 15 N·m, 2 rad/s
    joint = JointSafety.default(lim, 10.0)
    assert joint.soft.k_velocity == pytest.approx(3 * 10.0 / 2.0)
    assert joint.inertia is None and joint.soft_for_period(0.02) is joint.soft
    joint = JointSafety.default(lim, 25.0, inertia=0.02, period=0.002)
    assert joint.inertia == 0.02
    assert joint.soft_for_period(0.02) == joint.soft.capped_for(0.02, 0.02)
    assert joint.soft_for_period(0.02).k_velocity == pytest.approx(0.5)


def test_a_layer_takes_its_joints_by_name():
    joints = make().joints
    layer = SafetyLayer({"ankle": joints[1], "knee": joints[0]})
    assert layer.joints == joints


def test_without_a_gravity_model_the_bounds_are_centred_on_zero():
    joints = make().joints
    clock = Clock(SafetyLayer(joints))
    bound = joints[1].soft.k_velocity * joints[1].limits.max_velocity
    out = ramped(clock, tau=(0.0, -100.0))
    assert out.torque[1] == pytest.approx(-bound)
    out = ramped(clock, tau=(0.0, 100.0))
    assert out.torque[1] == pytest.approx(bound)
    assert ramped(clock, tau=(3.0, 0.0)).torque == (3.0, 0.0)
    # the knee half-way into its upper soft zone: the spring alone, −E/2 (no gravity term)
    knee = joints[0]
    q = (knee.soft.soft_upper + 0.5 * (knee.limits.max_position - knee.soft.soft_upper), 0.0)
    out = ramped(clock, q=q)
    assert out.torque[0] == pytest.approx(-0.5 * knee.torque_limit)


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


# --- boundaries and combinations of the step's checks -------------------------------------

#: An exact binary time step (1/64 s), so that sums of ticks hit a bound exactly.
EXACT_DT = 0.015625


def test_a_repeated_timestamp_is_a_clock_warning_and_a_tick_of_exactly_max_tick_is_not():
    layer = make()
    layer.step(0.0, (0.0, 0.0), MID, REST, enable=True)
    assert layer.step(0.0, (0.0, 0.0), MID, REST, enable=True).warnings & SafetyWarning.CLOCK
    out = layer.step(MAX_TICK, (0.0, 0.0), MID, REST, enable=True)  # 0.02 − 0.0: exact
    assert not out.warnings & SafetyWarning.CLOCK


def test_warnings_of_one_tick_are_all_reported_together():
    clock = Clock(make())
    ramped(clock)
    out = clock.tick(dt=0.0, master_age=1.0, state_age=1.0, enable=False)
    assert out.warnings == (SafetyWarning.CLOCK | SafetyWarning.MASTER_TIMEOUT
                            | SafetyWarning.STATE_TIMEOUT | SafetyWarning.DISABLED)
    assert out.fallback is True and out.torque_on is False
    out = clock.tick(dt=0.0, master_age=1.0)  # enabled again: ramping, master still stale
    assert out.warnings == (SafetyWarning.CLOCK | SafetyWarning.MASTER_TIMEOUT
                            | SafetyWarning.RAMPING)
    out = clock.tick(dt=0.0, master_age=1.0, estop=True)
    assert out.warnings == (SafetyWarning.CLOCK | SafetyWarning.MASTER_TIMEOUT
                            | SafetyWarning.REARM)


def test_a_zero_output_says_so_in_every_field(clock):
    ramped(clock, tau=(5.0, 1.0))
    out = clock.tick(tau=(5.0, 1.0), enable=False)
    assert out.torque == (0.0, 0.0) and out.limited == (Limited.NONE, Limited.NONE)
    assert out.ramp == 0.0 and out.fallback is False and out.torque_on is False


def test_ages_exactly_at_their_timeouts_are_still_fresh(clock):
    cfg = clock.layer.config
    ramped(clock, tau=(3.0, 0.0))
    out = clock.tick(tau=(3.0, 0.0), state_age=cfg.state_timeout, master_age=cfg.master_timeout)
    assert out.torque == (3.0, 0.0) and not out.fallback and out.warnings == SafetyWarning.NONE


def test_state_lost_latches_beside_the_other_faults(clock):
    ramped(clock, tau=(3.0, 0.0))
    out = clock.tick(tau=(3.0, 0.0), state_lost=True)
    assert out.faults == Fault.STATE_LOST and out.torque == (0.0, 0.0)
    assert out.warnings & SafetyWarning.REARM  # just latched: enable must go false first
    out = clock.tick(tau=(3.0, 0.0), state_lost=True, estop=True)
    assert out.faults == Fault.STATE_LOST | Fault.ESTOP


def test_positions_exactly_at_the_range_fault_margin_are_no_fault(clock):
    m = clock.layer.config.range_fault_margin
    for name, i in (("knee", 0), ("ankle", 1)):
        lim = PATIENT.limits[name]
        for value in (lim.min_position - m, lim.max_position + m):
            q = list(MID)
            q[i] = value
            assert clock.tick(q=tuple(q)).faults == Fault.NONE


def test_latch_adds_a_fault_that_stops_torque_and_needs_a_re_arm(clock):
    ramped(clock, tau=(3.0, 0.0))
    clock.layer.latch(Fault.NONE)  # nothing to latch: torque goes on
    assert clock.tick(tau=(3.0, 0.0)).torque == (3.0, 0.0)
    clock.layer.latch(Fault.STATE_SOURCE)
    out = clock.tick(tau=(3.0, 0.0))
    assert out.faults == Fault.STATE_SOURCE and out.torque == (0.0, 0.0)
    assert out.warnings & SafetyWarning.REARM
    clock.layer.latch(Fault.STATE_LOST)
    out = clock.tick(tau=(3.0, 0.0))
    assert out.faults == Fault.STATE_SOURCE | Fault.STATE_LOST and out.torque == (0.0, 0.0)
    assert out.warnings & SafetyWarning.REARM


def test_the_ramp_ends_exactly_at_ramp_time():
    clock = Clock(make(SafetyConfig(ramp_time=0.125, ramp_shape=RampShape.LINEAR)), t=0.0)
    outs = [clock.tick(tau=(4.0, 0.0), dt=EXACT_DT) for _ in range(9)]
    assert [o.ramp for o in outs[:3]] == [0.0, 0.125, 0.25]  # linear, not the cosine's 0.146
    assert outs[8].ramp == 1.0 and not outs[8].warnings & SafetyWarning.RAMPING
    assert outs[7].warnings & SafetyWarning.RAMPING


def test_tracking_error_exactly_at_the_bound_and_for_exactly_the_time_is_no_fault():
    cfg = SafetyConfig(tracking_bound=(0.25, 0.25), tracking_time=0.125, ramp_time=0.1)
    clock = Clock(make(cfg), t=0.0)
    q = (0.5, 0.0)
    clock.run(0.2, q=q, q_ref=q, dt=EXACT_DT)
    out = clock.run(1.0, q=q, q_ref=(0.75, 0.0), dt=EXACT_DT)  # 0.75 − 0.5 = 0.25 exactly
    assert out.faults == Fault.NONE
    outs = [clock.tick(q=q, q_ref=(0.8, 0.0), dt=EXACT_DT) for _ in range(9)]
    assert [o.faults for o in outs[:8]] == [Fault.NONE] * 8  # 8/64 s = tracking_time: not yet
    assert outs[8].faults == Fault.TRACKING and outs[8].torque == (0.0, 0.0)
    assert outs[8].warnings == SafetyWarning.NONE and outs[8].fallback is False
    assert clock.tick(q=q, q_ref=q, dt=EXACT_DT).warnings & SafetyWarning.REARM  # latched


def test_the_tracking_timer_restarts_when_the_reference_goes_away():
    cfg = SafetyConfig(tracking_bound=(0.2, 0.1), tracking_time=0.3)
    clock = Clock(make(cfg))
    ramped(clock, q_ref=MID)
    far = (MID[0] + 0.25, MID[1])
    assert clock.run(0.28, q_ref=far).faults == Fault.NONE
    clock.run(0.1)  # no reference (GRAVITY mode): no tracking, the timer restarts
    assert clock.run(0.1, q_ref=far).faults == Fault.NONE


def test_a_command_exactly_at_a_limit_is_not_flagged():
    clock = Clock(make(SafetyConfig(slew_rate=64.0)), t=0.0)
    limit = clock.layer.torque_limits[0]
    ramped(clock, dt=EXACT_DT)
    out = clock.tick(tau=(1.0, -1.0), dt=EXACT_DT)  # exactly one slew step: 64 · 1/64
    assert out.torque == (1.0, -1.0) and out.limited == (Limited.NONE, Limited.NONE)
    out = clock.run(1.0, tau=(limit, 0.0), dt=EXACT_DT)
    assert out.torque[0] == limit and out.limited[0] == Limited.NONE
    out = clock.run(1.0, tau=(-limit, 0.0), dt=EXACT_DT)
    assert out.torque[0] == -limit and out.limited[0] == Limited.NONE


def test_a_command_exactly_at_the_soft_law_bound_is_not_flagged(clock):
    ankle = clock.layer.joints[1]
    gravity = PATIENT.joint_space_leg().gravity_torque(*MID)[1]
    lo, hi, _, _ = effort_bounds(ankle.limits, ankle.soft, MID[1], 0.0, ankle.torque_limit,
                                 gravity)
    assert ramped(clock, tau=(0.0, hi)).limited[1] == Limited.NONE
    assert ramped(clock, tau=(0.0, lo)).limited[1] == Limited.NONE


def test_a_small_outward_allowance_in_the_soft_zone_is_kept(clock):
    knee = clock.layer.joints[0]
    gravity_at = PATIENT.joint_space_leg().gravity_torque
    stiffness = knee.soft.k_velocity * knee.soft.k_position
    # past the soft limit, where the spring's push-back leaves hi = G − K·(q − s) ≈ 0.5 N·m
    q = (knee.soft.soft_upper + (gravity_at(knee.soft.soft_upper, 0.0)[0] - 0.5) / stiffness,
         0.0)
    gravity = gravity_at(*q)[0]
    _, hi, _, _ = effort_bounds(knee.limits, knee.soft, q[0], 0.0, knee.torque_limit, gravity)
    assert 0.0 < hi < 1.0
    out = clock.run(1.1, tau=(5.0, 0.0), q=q)
    assert out.torque[0] == pytest.approx(hi) and out.limited[0] & Limited.SOFT_LIMIT


def test_set_period_caps_the_soft_law_for_the_loop_achieved():
    layer = make()
    ankle = layer.joints[1]
    gravity = PATIENT.joint_space_leg().gravity_torque(*MID)[1]

    def floor():
        return ramped(Clock(layer), tau=(0.0, -100.0)).torque[1]

    def expected(period):  # the soft law's lower bound at rest with the soft limits capped
        soft = ankle.soft if period is None else ankle.soft.capped_for(ankle.inertia, period)
        return effort_bounds(ankle.limits, soft, MID[1], 0.0, ankle.torque_limit, gravity)[0]

    assert floor() == pytest.approx(gravity - ankle.soft.k_velocity * ankle.limits.max_velocity)
    assert floor() == pytest.approx(expected(None))
    for bad in (math.nan, math.inf, 0.0, -0.02):
        layer.set_period(bad)  # ignored
        assert floor() == pytest.approx(expected(None))
    layer.set_period(0.02)  # 50 Hz: k_v = 0.5·I/0.02, K = 0.02·I/0.02²
    assert floor() == pytest.approx(expected(0.02))
    for bad in (math.nan, math.inf, 0.0, -0.02):
        layer.set_period(bad)  # ignored after a good one too
        assert floor() == pytest.approx(expected(0.02), rel=1e-9)
    assert expected(0.02) - gravity > 0.5 * (expected(None) - gravity)  # much softer
    layer.set_period(0.0203)  # within 2 %: not recomputed
    assert floor() == pytest.approx(expected(0.02), rel=1e-9)
    assert expected(0.0203) != pytest.approx(expected(0.02), rel=1e-9)
    layer.set_period(0.0205)  # beyond 2 %
    assert floor() == pytest.approx(expected(0.0205), rel=1e-9)
    layer.set_period(0.017)
    layer.set_period(0.01734)  # 0.01734 − 0.017 is exactly 2 % of 0.017 (in floats too): kept
    assert floor() == pytest.approx(expected(0.017), rel=1e-9)


def test_the_first_set_period_applies_whatever_its_value():
    layer = make()
    ankle = layer.joints[1]
    gravity = PATIENT.joint_space_leg().gravity_torque(*MID)[1]
    layer.set_period(1.0)  # a loop of 1 s: a very soft soft zone
    out = ramped(Clock(layer), tau=(0.0, -100.0))
    soft = ankle.soft.capped_for(ankle.inertia, 1.0)
    assert out.torque[1] == pytest.approx(effort_bounds(
        ankle.limits, soft, MID[1], 0.0, ankle.torque_limit, gravity)[0], rel=1e-9)
    assert out.torque[1] - gravity > -0.1


def test_layer_estop_on_a_latched_fault_is_recorded_and_outlives_its_reset():
    layer = SafetyLayer.for_patient(PATIENT, (25.0, 15.0))
    t = 100.0
    for _ in range(600):
        t += DT
        out = layer.step(t, (5.0, 1.0), MID, (0.0, 0.0), enable=True)
    assert out.torque == (5.0, 1.0)
    t += DT
    assert layer.step(t, (math.nan, 1.0), MID, (0.0, 0.0), enable=True).faults == Fault.NONFINITE
    t += DT
    out = layer.step(t, (5.0, 1.0), MID, (0.0, 0.0), enable=True, estop=True)
    assert out.faults == Fault.NONFINITE | Fault.ESTOP and out.torque == (0.0, 0.0)
    layer.reset()  # the e-stop is still pressed: NONFINITE clears, ESTOP latches again
    t += DT
    out = layer.step(t, (5.0, 1.0), MID, (0.0, 0.0), enable=False, estop=True)
    assert out.faults == Fault.ESTOP and out.torque == (0.0, 0.0)
    for _ in range(10):  # released, enabled: still latched
        t += DT
        out = layer.step(t, (5.0, 1.0), MID, (0.0, 0.0), enable=True)
    assert out.faults == Fault.ESTOP and out.torque == (0.0, 0.0)
