"""The soft-limit law (ros2_control's, see exo_ros.safety.limits) and reference clipping."""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from paths import PATIENTS

from exo_ros.patient import JointLimits, load_patient_file
from exo_ros.safety import (
    DEFAULT_MARGIN,
    SoftLimits,
    compute_effort_limits,
    effort_bounds,
    references_clipped,
)
from exo_ros.safety.limits import REASON_SOFT, REASON_VELOCITY

KNEE = JointLimits(min_position=0.0, max_position=2.0944, max_velocity=2.0, max_effort=15.0)
ANKLE = JointLimits(min_position=-0.6981, max_position=0.3491, max_velocity=2.0, max_effort=15.0)
SOFT = SoftLimits.from_hard(KNEE)
E = 15.0


def test_defaults_are_derived_from_the_hard_limits():
    # built here, not taken from the module's SOFT: that one is made at import, before a
    # mutation run (scripts/mutants.py) switches a mutant of from_hard on
    soft = SoftLimits.from_hard(KNEE)
    assert soft.soft_lower == pytest.approx(KNEE.min_position + math.radians(5))
    assert soft.soft_upper == pytest.approx(KNEE.max_position - math.radians(5))
    assert soft.k_velocity == pytest.approx(3 * E / KNEE.max_velocity)
    # push-back stiffness k_v·k_p = E/margin: full effort exactly at the hard limit
    assert soft.k_velocity * soft.k_position == pytest.approx(E / DEFAULT_MARGIN)
    lo, hi = compute_effort_limits(KNEE, soft, KNEE.max_position - 1e-9, 0.0)
    assert lo == -E and hi == pytest.approx(-E, rel=1e-6)


def test_from_hard_max_effort_and_k_velocity_override_the_hard_limit_values():
    # E = 6 N·m instead of the limit's 15: k_v = 3·6/2 = 9, k_p = 6/(9·margin)
    soft = SoftLimits.from_hard(KNEE, max_effort=6.0)
    assert soft.k_velocity == pytest.approx(9.0)
    assert soft.k_velocity * soft.k_position == pytest.approx(6.0 / DEFAULT_MARGIN)
    # an effort below 1 N·m is still an effort: k_v = 3·0.5/2 = 0.75
    assert SoftLimits.from_hard(KNEE, max_effort=0.5).k_velocity == pytest.approx(0.75)
    # a given k_v is kept, and k_p still makes the push-back E/margin
    soft = SoftLimits.from_hard(KNEE, k_velocity=10.0)
    assert soft.k_velocity == 10.0
    assert soft.k_position == pytest.approx(E / (10.0 * DEFAULT_MARGIN))


@pytest.mark.parametrize("effort", [0.0, -1.0, math.inf, math.nan])
def test_from_hard_rejects_a_max_effort_that_is_not_positive_and_finite(effort):
    with pytest.raises(ValueError, match=r"max_effort=.* must be positive and finite"):
        SoftLimits.from_hard(KNEE, max_effort=effort)


def test_k_velocity_is_capped_for_a_light_joint_at_the_loop_rate():
    soft = SoftLimits.from_hard(ANKLE, inertia=0.02, period=0.002)
    # damper: k_v·dt/I ≤ 0.5 → k_v = 0.5 · 0.02 / 0.002 = 5 N·m·s/rad
    assert soft.k_velocity == pytest.approx(5.0)
    # spring: K·dt²/I ≤ 0.02 → K = 0.02 · 0.02 / 0.002² = 100 N·m/rad, below E/margin
    # (15 N·m / 5° = 171.9 N·m/rad), which it replaces
    assert soft.k_velocity * soft.k_position == pytest.approx(100.0)
    assert SoftLimits.from_hard(KNEE, inertia=1.0, period=0.002).k_velocity == SOFT.k_velocity


@pytest.mark.parametrize("kwargs", [dict(inertia=0.02), dict(period=0.002)])
def test_from_hard_caps_only_with_both_inertia_and_period(kwargs):
    assert SoftLimits.from_hard(ANKLE, **kwargs) == SoftLimits.from_hard(ANKLE)


def test_the_push_back_stiffness_is_e_over_margin_where_the_loop_is_fast_enough():
    # at 1 kHz the spring cap is 0.02 · 0.02 / 0.001² = 400 N·m/rad > 171.9: not binding
    soft = SoftLimits.from_hard(ANKLE, inertia=0.02, period=0.001)
    assert soft.k_velocity * soft.k_position == pytest.approx(E / DEFAULT_MARGIN)
    assert soft.k_velocity * soft.k_position == pytest.approx(15.0 / math.radians(5.0))
    # while the damper cap still binds: k_v = 0.5 · 0.02 / 0.001 = 10 < 3·15/2 = 22.5
    assert soft.k_velocity == pytest.approx(10.0)


def test_capped_for_caps_the_spring_alone_where_only_the_spring_is_too_stiff():
    # I = 0.5, dt = 10 ms: damper cap 0.5·0.5/0.01 = 25 ≥ k_v = 22.5 (kept), spring cap
    # 0.02·0.5/0.01² = 100 N·m/rad < E/margin = 171.9 (replaced)
    soft = SoftLimits.from_hard(ANKLE).capped_for(0.5, 0.01)
    assert soft.k_velocity == pytest.approx(22.5)
    assert soft.k_velocity * soft.k_position == pytest.approx(100.0)


@pytest.mark.parametrize(
    ("inertia", "period", "message"),
    [
        (-0.02, 0.002, r"inertia=-0\.02"),
        (0.0, 0.002, r"inertia=0\.0,"),
        (0.02, -0.002, r"period=-0\.002"),
        (0.02, 0.0, r"period=0\.0 "),
        (math.nan, 0.002, r"inertia=nan"),
    ],
)
def test_capped_for_rejects_an_inertia_or_period_that_is_not_positive(inertia, period, message):
    with pytest.raises(ValueError, match=message + ".*must be positive"):
        SoftLimits.from_hard(ANKLE).capped_for(inertia, period)


def test_capped_for_a_slower_period_softens_and_never_stiffens():
    soft = SoftLimits.from_hard(ANKLE, inertia=0.02, period=0.002)
    slow = soft.capped_for(0.02, 0.02)  # 50 Hz: k_v 0.5, K 0.02·0.02/0.02² = 1 N·m/rad
    assert slow.k_velocity == pytest.approx(0.5)
    assert slow.k_velocity * slow.k_position == pytest.approx(1.0)
    assert soft.capped_for(0.02, 0.001) is soft  # a faster loop keeps the limits as they are
    assert (slow.soft_lower, slow.soft_upper) == (soft.soft_lower, soft.soft_upper)


@pytest.mark.parametrize(
    ("field", "kwargs"),
    [
        ("k_position", dict(k_position=0.0)),
        ("k_position", dict(k_position=math.nan)),
        ("k_velocity", dict(k_velocity=-1.0)),
        ("k_velocity", dict(k_velocity=math.inf)),
        ("soft_lower", dict(soft_lower=math.nan)),
        ("soft_upper", dict(soft_upper=math.inf)),
        ("soft_lower", dict(soft_lower=1.0, soft_upper=0.5)),
        ("soft_lower", dict(soft_lower=1.0, soft_upper=1.0)),
    ],
)
def test_soft_limits_validation_names_the_field(field, kwargs):
    args = dict(k_position=5.0, k_velocity=20.0, soft_lower=0.1, soft_upper=2.0) | kwargs
    with pytest.raises(ValueError, match=field):
        SoftLimits(**args)


def test_from_hard_rejects_a_margin_that_leaves_no_range():
    with pytest.raises(ValueError, match="margin"):
        SoftLimits.from_hard(ANKLE, margin=0.6)
    with pytest.raises(ValueError, match="margin"):
        SoftLimits.from_hard(ANKLE, margin=-0.1)
    with pytest.raises(ValueError, match=r"margin=0\.0 must be positive"):
        SoftLimits.from_hard(ANKLE, margin=0.0)
    # exactly half the range leaves a soft zone of zero width: rejected as the margin's fault
    unit = JointLimits(min_position=0.0, max_position=1.0, max_velocity=2.0, max_effort=15.0)
    with pytest.raises(ValueError, match=r"margin=0\.5 rad leaves no range inside"):
        SoftLimits.from_hard(unit, margin=0.5)
    # just under half leaves a narrow range between the soft limits
    soft = SoftLimits.from_hard(unit, margin=0.45)
    assert (soft.soft_lower, soft.soft_upper) == pytest.approx((0.45, 0.55))


def test_mid_range_at_rest_allows_full_effort():
    assert compute_effort_limits(KNEE, SOFT, 1.0, 0.0) == (-E, E)
    # and up to ⅔ of the velocity limit
    assert compute_effort_limits(KNEE, SOFT, 1.0, 1.3) == (-E, E)


def test_soft_zone_pushes_back_and_the_hard_limit_gives_no_outward_effort():
    inside = SOFT.soft_upper + 0.5 * DEFAULT_MARGIN
    lo, hi = compute_effort_limits(KNEE, SOFT, inside, 0.0)
    assert hi < 0.0 and hi == pytest.approx(-0.5 * E)  # spring E/margin, half-way in
    for q in (KNEE.max_position, KNEE.max_position + 0.3):
        for qd in (-3.0, -0.5, 0.0, 0.5, 3.0):
            lo, hi = compute_effort_limits(KNEE, SOFT, q, qd)
            assert hi <= 0.0 and lo <= hi
    for q in (KNEE.min_position, KNEE.min_position - 0.3):
        for qd in (-3.0, 0.0, 3.0):
            lo, hi = compute_effort_limits(KNEE, SOFT, q, qd)
            assert lo >= 0.0 and lo <= hi


def test_lower_soft_zone_pushes_back_with_the_soft_law_as_the_reason():
    # mirror of the upper zone: half-way into it at rest, lo = +E/2 (spring E/margin); called
    # without `bias`: no gravity term
    inside = SOFT.soft_lower - 0.5 * DEFAULT_MARGIN
    lo, hi, why_lo, why_hi = effort_bounds(KNEE, SOFT, inside, 0.0, E)
    assert lo == pytest.approx(0.5 * E) and hi == E
    assert why_lo == REASON_SOFT and why_hi == REASON_VELOCITY


def test_gravity_bias_shifts_the_bounds_by_g():
    inside = SOFT.soft_upper + 0.5 * DEFAULT_MARGIN
    assert compute_effort_limits(KNEE, SOFT, inside, 0.0, bias=2.0) == pytest.approx(
        (-E, 2.0 - 0.5 * E))
    assert compute_effort_limits(KNEE, SOFT, inside, 0.0, bias=2.0) == pytest.approx(
        effort_bounds(KNEE, SOFT, inside, 0.0, E, 2.0)[:2])


#: Round numbers, so that the soft law's allowed speed is exactly ±v_max at q = 2 and q = 0.
EXACT = JointLimits(min_position=-1.0, max_position=3.0, max_velocity=2.0, max_effort=10.0)
EXACT_SOFT = SoftLimits(k_position=1.0, k_velocity=5.0, soft_lower=0.0, soft_upper=2.0)


def test_where_the_allowed_speed_reaches_v_max_exactly_the_velocity_limit_is_the_reason():
    # q = 2: the lower bound's allowed speed −k_p·(q − s_lo) = −2 = −v_max
    assert effort_bounds(EXACT, EXACT_SOFT, 2.0, 0.0, 10.0)[2] == REASON_VELOCITY
    assert effort_bounds(EXACT, EXACT_SOFT, 1.99, 0.0, 10.0)[2] == REASON_SOFT
    # q = 0: the upper bound's allowed speed −k_p·(q − s_hi) = +2 = v_max
    assert effort_bounds(EXACT, EXACT_SOFT, 0.0, 0.0, 10.0)[3] == REASON_VELOCITY
    assert effort_bounds(EXACT, EXACT_SOFT, 0.01, 0.0, 10.0)[3] == REASON_SOFT


def test_a_slow_loop_still_pushes_back_at_the_hard_limits():
    # ankle at 50 Hz: k_v = 0.5, K = 1 N·m/rad (k_p = 2): at a hard limit, at rest, the
    # push-back is only K·margin = 0.087 N·m, and the hard rule must not take it away
    soft = SoftLimits.from_hard(ANKLE, inertia=0.02, period=0.02)
    lo, hi, why_lo, _ = effort_bounds(ANKLE, soft, ANKLE.min_position, 0.0, E)
    assert lo == pytest.approx(DEFAULT_MARGIN) and why_lo == REASON_SOFT
    lo, hi, _, why_hi = effort_bounds(ANKLE, soft, ANKLE.max_position, 0.0, E)
    assert hi == pytest.approx(-DEFAULT_MARGIN) and why_hi == REASON_SOFT


def test_at_a_hard_limit_gravity_pulling_out_leaves_exactly_zero_outward():
    # at the lower limit the law gives lo = −30 + k_v·k_p·margin = −15 < 0: the hard rule
    # makes it 0 (no outward effort, no push-back demanded), hi = −30 + k_v·v_max = 15
    assert effort_bounds(KNEE, SOFT, KNEE.min_position, 0.0, E, -30.0) == (
        0.0, E, REASON_SOFT, REASON_VELOCITY)
    assert effort_bounds(KNEE, SOFT, KNEE.max_position, 0.0, E, 30.0) == (
        -E, 0.0, REASON_VELOCITY, REASON_SOFT)


def test_beyond_v_max_gravity_along_the_motion_is_not_held():
    # mid-range at 2.5 rad/s with G = 12: the law gives hi = 12 − 22.5·(2.5 − 2) = 0.75 > 0;
    # beyond v_max only braking: hi = 0, reason the velocity limit
    assert effort_bounds(KNEE, SOFT, 1.0, 2.5, E, 12.0) == (
        -E, 0.0, REASON_VELOCITY, REASON_VELOCITY)
    assert effort_bounds(KNEE, SOFT, 1.0, -2.5, E, -12.0) == (
        0.0, E, REASON_VELOCITY, REASON_VELOCITY)


def test_at_exactly_v_max_the_hard_velocity_rule_does_not_act():
    # q̇ = v_max: the law's bound is G itself (hold gravity, add nothing along the motion)
    lo, hi = compute_effort_limits(KNEE, SOFT, 1.0, KNEE.max_velocity, bias=5.0)
    assert (lo, hi) == (-E, 5.0)
    lo, hi = compute_effort_limits(KNEE, SOFT, 1.0, -KNEE.max_velocity, bias=-5.0)
    assert (lo, hi) == (-5.0, E)


def test_at_a_hard_limit_beyond_v_max_the_range_of_motion_is_the_reason():
    # slow-loop ankle (k_v = 0.5) at its upper limit moving out at 2.5 rad/s with G = 3: the
    # law gives hi = 3 − 0.5·(2.5 + 2·margin) = 1.66 > 0; both hard rules want hi = 0, the
    # position rule acts first and is the reason reported
    soft = SoftLimits.from_hard(ANKLE, inertia=0.02, period=0.02)
    _, hi, _, why_hi = effort_bounds(ANKLE, soft, ANKLE.max_position, 2.5, E, 3.0)
    assert hi == 0.0 and why_hi == REASON_SOFT
    lo, _, why_lo, _ = effort_bounds(ANKLE, soft, ANKLE.min_position, -2.5, E, -3.0)
    assert lo == 0.0 and why_lo == REASON_SOFT


def test_approaching_a_soft_limit_shrinks_the_allowed_speed():
    # 2° before the soft upper limit, moving out at 1 rad/s: outward effort is cut, braking not
    q = SOFT.soft_upper - math.radians(2)
    lo, hi, _, why_hi = effort_bounds(KNEE, SOFT, q, 1.0, E)
    assert hi < 0.0 and lo == -E and why_hi == REASON_SOFT
    # at rest there, some outward effort remains
    assert 0.0 < compute_effort_limits(KNEE, SOFT, q, 0.0)[1] < E


def test_beyond_the_velocity_limit_only_braking():
    lo, hi, why_lo, why_hi = effort_bounds(KNEE, SOFT, 1.0, 2.5, E)
    assert hi < 0.0 and lo == -E and why_hi == REASON_VELOCITY
    lo, hi, why_lo, _ = effort_bounds(KNEE, SOFT, 1.0, -2.5, E)
    assert lo > 0.0 and hi == E and why_lo == REASON_VELOCITY


def test_conflicting_rules_give_the_torque_nearest_zero():
    # at the upper hard limit moving inward faster than v_max: braking would push outward
    lo, hi = compute_effort_limits(KNEE, SOFT, KNEE.max_position + 0.01, -3.0)
    assert lo == hi == 0.0


def test_max_effort_argument_narrows_the_bounds():
    assert compute_effort_limits(KNEE, SOFT, 1.0, 0.0, max_effort=4.0) == (-4.0, 4.0)
    assert compute_effort_limits(KNEE, SOFT, 1.0, 0.0, max_effort=0.5) == (-0.5, 0.5)


@pytest.mark.parametrize("effort", [0.0, -1.0])
def test_no_effort_available_gives_zero_bounds_like_a_non_finite_state(effort):
    assert effort_bounds(KNEE, SOFT, 1.0, 0.0, effort) == effort_bounds(
        KNEE, SOFT, math.nan, 0.0, E) == (0.0, 0.0, REASON_SOFT, REASON_SOFT)


@pytest.mark.parametrize(("q", "qd"), [(math.nan, 0.0), (1.0, math.inf), (-math.inf, math.nan)])
def test_non_finite_state_gives_no_effort(q, qd):
    assert compute_effort_limits(KNEE, SOFT, q, qd) == (0.0, 0.0)


@settings(max_examples=400, deadline=None)
@given(
    q=st.floats(allow_nan=True, allow_infinity=True),
    qd=st.floats(allow_nan=True, allow_infinity=True),
    effort=st.floats(0.01, 50.0),
)
def test_bounds_are_always_ordered_finite_and_within_effort(q, qd, effort):
    lo, hi = compute_effort_limits(KNEE, SOFT, q, qd, max_effort=effort)
    assert math.isfinite(lo) and math.isfinite(hi)
    assert -effort <= lo <= hi <= effort
    if math.isfinite(q) and math.isfinite(qd):
        if q >= KNEE.max_position or qd > KNEE.max_velocity:
            assert hi <= 0.0
        if q <= KNEE.min_position or qd < -KNEE.max_velocity:
            assert lo >= 0.0


def test_references_clipped_into_the_range_of_motion():
    patient = load_patient_file(PATIENTS / "subject2_65kg_170cm.yaml")
    assert references_clipped((-0.5, 1.0), patient.limits) == (0.0, 0.3491)
    assert references_clipped((3.0, -2.0), [KNEE, ANKLE]) == (2.0944, -0.6981)
    assert references_clipped((0.5, 0.1), patient.limits) == (0.5, 0.1)
    knee, ankle = references_clipped((math.nan, math.inf), patient.limits)
    assert math.isnan(knee) and ankle == math.inf  # left for the safety layer to reject


@pytest.mark.parametrize("q_ref", [(0.5, 0.1, 0.2), (0.5,)])
def test_references_clipped_rejects_a_reference_that_is_not_knee_and_ankle(q_ref):
    with pytest.raises(ValueError):
        references_clipped(q_ref, [KNEE, ANKLE])
