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
    assert SOFT.soft_lower == pytest.approx(KNEE.min_position + math.radians(5))
    assert SOFT.soft_upper == pytest.approx(KNEE.max_position - math.radians(5))
    assert SOFT.k_velocity == pytest.approx(3 * E / KNEE.max_velocity)
    # push-back stiffness k_v·k_p = E/margin: full effort exactly at the hard limit
    assert SOFT.k_velocity * SOFT.k_position == pytest.approx(E / DEFAULT_MARGIN)
    lo, hi = compute_effort_limits(KNEE, SOFT, KNEE.max_position - 1e-9, 0.0)
    assert lo == -E and hi == pytest.approx(-E, rel=1e-6)


def test_k_velocity_is_capped_for_a_light_joint_at_the_loop_rate():
    soft = SoftLimits.from_hard(ANKLE, inertia=0.02, period=0.002)
    # damper: k_v·dt/I ≤ 0.5 → k_v = 0.5 · 0.02 / 0.002 = 5 N·m·s/rad
    assert soft.k_velocity == pytest.approx(5.0)
    # spring: K·dt²/I ≤ 0.02 → K = 0.02 · 0.02 / 0.002² = 100 N·m/rad, below E/margin
    # (15 N·m / 5° = 171.9 N·m/rad), which it replaces
    assert soft.k_velocity * soft.k_position == pytest.approx(100.0)
    assert SoftLimits.from_hard(KNEE, inertia=1.0, period=0.002).k_velocity == SOFT.k_velocity


def test_the_push_back_stiffness_is_e_over_margin_where_the_loop_is_fast_enough():
    # at 1 kHz the spring cap is 0.02 · 0.02 / 0.001² = 400 N·m/rad > 171.9: not binding
    soft = SoftLimits.from_hard(ANKLE, inertia=0.02, period=0.001)
    assert soft.k_velocity * soft.k_position == pytest.approx(E / DEFAULT_MARGIN)
    assert soft.k_velocity * soft.k_position == pytest.approx(15.0 / math.radians(5.0))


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
