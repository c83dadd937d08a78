"""Control law modes, gains validation, hold capture, feedforward and holding feasibility."""

import math

import pytest
from paths import PATIENTS

from exo_ros.control import MAX_KP, ControlGains, Controller, HoldingCheck, Mode, holding_feasible
from exo_ros.control.law import MAX_KD, MAX_SAMPLED_DAMPING, sampled_damping_warnings
from exo_ros.patient import load_patient_file

PATIENT = load_patient_file(PATIENTS / "subject2_65kg_170cm.yaml")
HEAVY = load_patient_file(PATIENTS / "subject1_90kg_190cm.yaml")
LEG = PATIENT.joint_space_leg()
Q = (0.7, -0.1)
QD = (0.3, -0.2)


def controller(**gains):
    return Controller(LEG, ControlGains(**gains), PATIENT.limits)


def test_default_gains_are_gentle():
    g = ControlGains()
    assert g.kp == (40.0, 10.0) and g.kd == (5.0, 0.7)
    assert g.gravity_fraction == 1.0 and g.feedforward is False


@pytest.mark.parametrize(
    ("field", "kwargs"),
    [
        ("kp", dict(kp=(-1.0, 10.0))),
        ("kp", dict(kp=(MAX_KP[0] + 1, 10.0))),
        ("kp", dict(kp=(40.0, math.nan))),
        ("kp", dict(kp=40.0)),
        ("kd", dict(kd=(2.0, math.inf))),
        ("kd", dict(kd=(2.0,))),
        ("gravity_fraction", dict(gravity_fraction=1.5)),
        ("gravity_fraction", dict(gravity_fraction=math.nan)),
        ("feedforward", dict(feedforward=1)),
    ],
)
def test_gains_validation_names_the_field(field, kwargs):
    with pytest.raises(ValueError, match=field):
        ControlGains(**kwargs)


def test_gains_exactly_at_their_maxima_and_zero_are_accepted():
    g = ControlGains(kp=MAX_KP, kd=MAX_KD, gravity_fraction=0.0)
    assert g.kp == MAX_KP and g.kd == MAX_KD
    assert ControlGains(kp=(0.0, 0.0), kd=(0.0, 0.0), gravity_fraction=1.0).kp == (0.0, 0.0)
    with pytest.raises(ValueError, match=r"ControlGains\.kd\[ankle\]=3\.01 outside \[0, 3\.0\]"):
        ControlGains(kd=(MAX_KD[0], 3.01))


def test_off_gives_zero_and_is_the_initial_mode():
    c = controller()
    assert c.mode == Mode.OFF
    assert c.compute(Q, QD, (1.0, 0.0), (0.0, 0.0)) == (0.0, 0.0)


@pytest.mark.parametrize("fraction", [0.0, 0.6, 1.0])
def test_gravity_mode_is_the_scaled_model_gravity(fraction):
    c = controller(gravity_fraction=fraction)
    c.set_mode(Mode.GRAVITY)
    g = LEG.gravity_torque(*Q)
    assert c.compute(Q, QD, (1.0, 0.0), (0.0, 0.0)) == pytest.approx(
        (fraction * g[0], fraction * g[1]))


def test_follow_is_gravity_plus_pd():
    c = controller()
    c.set_mode(Mode.FOLLOW)
    ref, vref = (0.8, 0.05), (0.5, 0.0)
    g = LEG.gravity_torque(*Q)
    expected = (g[0] + 40.0 * (ref[0] - Q[0]) + 5.0 * (vref[0] - QD[0]),
                g[1] + 10.0 * (ref[1] - Q[1]) + 0.7 * (vref[1] - QD[1]))
    assert c.compute(Q, QD, ref, vref) == pytest.approx(expected)


def test_follow_feedforward_adds_inverse_dynamics_minus_gravity():
    c = controller(feedforward=True, kp=(0.0, 0.0), kd=(0.0, 0.0))
    c.set_mode(Mode.FOLLOW)
    ref, vref, aref = Q, (0.5, -0.3), (2.0, 1.0)
    # with zero gains and full gravity: τ = M(q) q̈_m + V(q, q̇_m) + G(q) = inverse dynamics
    assert c.compute(Q, QD, ref, vref, aref) == pytest.approx(LEG.inverse(Q, vref, aref))
    # without an acceleration estimate: velocity terms only
    assert c.compute(Q, QD, ref, vref) == pytest.approx(LEG.inverse(Q, vref, (0.0, 0.0)))


def test_assist_scales_the_feedforward_by_its_share_of_the_follow_stiffness():
    """ASSIST with kp at a quarter of the follow kp (knee) and at it (ankle): the inertial
    feedforward is a quarter (knee) and whole (ankle); FOLLOW always applies all of it."""
    c = controller(feedforward=True, kp=(40.0, 10.0), kd=(0.0, 0.0), gravity_fraction=0.0)
    ref, vref, aref = Q, (0.5, -0.3), (2.0, 1.0)
    ff = [i - g for i, g in zip(LEG.inverse(Q, vref, aref), LEG.gravity_torque(*Q), strict=True)]
    c.set_mode(Mode.ASSIST)
    c.set_assist_gains((10.0, 10.0), (0.0, 0.0))
    assert c.assist_share == (0.25, 1.0)
    knee, ankle = c.compute(Q, (0.0, 0.0), ref, vref, aref)
    assert knee == pytest.approx(0.25 * ff[0] + 10.0 * (ref[0] - Q[0]))
    assert ankle == pytest.approx(ff[1] + 10.0 * (ref[1] - Q[1]))
    c.set_assist_gains((80.0, 0.0), (0.0, 0.0))  # above the follow kp: still all of it, once
    assert c.assist_share == (1.0, 0.0)
    c.set_mode(Mode.FOLLOW)
    assert c.compute(Q, (0.0, 0.0), ref, vref, aref) == pytest.approx(
        (ff[0] + 40.0 * (ref[0] - Q[0]), ff[1] + 10.0 * (ref[1] - Q[1])))


def test_assist_share_is_whole_where_the_follow_stiffness_is_zero():
    c = controller(feedforward=True, kp=(0.0, 10.0))
    c.set_mode(Mode.ASSIST)
    c.set_assist_gains((5.0, 5.0), (0.0, 0.0))
    assert c.assist_share == (1.0, 0.5)


def test_follow_clips_references_and_drops_their_rates():
    c = controller(gravity_fraction=0.0)
    c.set_mode(Mode.FOLLOW)
    knee_max = PATIENT.limits["knee"].max_position
    tau = c.compute((knee_max, 0.0), (0.0, 0.0), (knee_max + 0.5, 0.0), (3.0, 0.0), (9.0, 0.0))
    assert tau == pytest.approx((0.0, 0.0))


def test_hold_captures_the_pose_and_damps_motion():
    c = controller()
    c.set_mode(Mode.HOLD, (0.9, 0.05))
    assert c.hold_pose == (0.9, 0.05)
    g = LEG.gravity_torque(*Q)
    tau = c.compute(Q, QD, (5.0, 5.0), (9.0, 9.0))  # master ignored while holding
    assert tau == pytest.approx((g[0] + 40.0 * (0.9 - Q[0]) - 5.0 * QD[0],
                                 g[1] + 10.0 * (0.05 - Q[1]) - 0.7 * QD[1]))
    c.set_mode(Mode.HOLD, (-1.0, 2.0))  # captured pose clipped into range
    assert c.hold_pose == (0.0, PATIENT.limits["ankle"].max_position)


def test_hold_at_the_measured_pose_holds_the_leg_still():
    c = controller()
    c.set_mode(Mode.HOLD, Q)
    tau = c.compute(Q, (0.0, 0.0), None, None)
    assert LEG.forward(Q, (0.0, 0.0), tau) == pytest.approx((0.0, 0.0), abs=1e-9)


@pytest.mark.parametrize("pose", [None, (math.nan, 0.0), (0.5, math.inf)])
def test_hold_refuses_an_unknown_pose(pose):
    c = controller()
    with pytest.raises(ValueError, match="HOLD"):
        c.set_mode(Mode.HOLD, pose)
    assert c.mode == Mode.OFF


def test_set_gains_and_mode_values():
    c = controller()
    c.set_gains(ControlGains(kp=(20.0, 5.0)))
    assert c.gains.kp == (20.0, 5.0)
    with pytest.raises(TypeError, match="gains must be ControlGains, got dict"):
        c.set_gains({"kp": (1.0, 1.0)})
    c.set_mode(2)
    assert c.mode is Mode.FOLLOW
    with pytest.raises(ValueError):
        c.set_mode(7)


def test_nan_input_propagates_for_the_safety_layer_to_reject():
    c = controller()
    c.set_mode(Mode.FOLLOW)
    tau = c.compute(Q, QD, (math.nan, 0.0), (0.0, 0.0))
    assert math.isnan(tau[0])


def test_no_gravity_fraction_never_consults_the_model():
    """With gravity_fraction 0, GRAVITY is exactly zero torque, even at a pose the model
    cannot evaluate (the safety layer, not the law, refuses that pose)."""
    c = controller(gravity_fraction=0.0)
    c.set_mode(Mode.GRAVITY)
    assert c.compute((math.nan, 0.0), (0.0, 0.0), None, None) == (0.0, 0.0)


def test_holding_feasible_reports_the_straight_knee_of_a_heavy_patient():
    leg = HEAVY.joint_space_leg()
    knee, ankle = holding_feasible(leg, (0.0, 0.0), HEAVY.limits)
    assert isinstance(knee, HoldingCheck)
    assert not knee.ok and abs(knee.required) == pytest.approx(19.07, abs=0.01)
    assert knee.message() == "knee cannot be held at 0.0° with 15.0 N·m (needs 19.1 N·m)"
    assert ankle.ok and "ankle holds" in ankle.message()
    knee, _ = holding_feasible(leg, (math.radians(90), 0.0), HEAVY.limits)
    assert knee.ok
    knee, _ = holding_feasible(leg, (math.radians(60), 0.0), HEAVY.limits, torque_limits=(5, 15))
    assert not knee.ok and knee.limit == 5


def test_holding_feasible_with_a_nan_reference_is_not_ok():
    knee, ankle = holding_feasible(LEG, (math.nan, 0.0), PATIENT.limits)
    assert not knee.ok and not ankle.ok


def test_damping_too_high_for_the_loop_period_is_explained():
    """Defaults at 500 Hz: silent. At 50 Hz the light foot's kd·dt/I is past 0.5 (the guest
    VM session oscillated exactly there); the warning names the joint and both ways out."""
    patient = load_patient_file(PATIENTS / "subject2_65kg_170cm.yaml")
    ankle = patient.limits["ankle"]
    inertia = patient.joint_space_leg().min_effective_inertia(
        (ankle.min_position, ankle.max_position))
    kd = ControlGains().kd
    assert sampled_damping_warnings(kd, inertia, 1 / 500) == []
    warnings = sampled_damping_warnings(kd, inertia, 1 / 50)
    assert len(warnings) == 1 and warnings[0].startswith("gains.ankle.kd 0.7 N·m·s/rad at 50 Hz")
    rate = float(warnings[0].split("rate_hz to ≥ ")[1].split(" Hz")[0])
    kd_max = float(warnings[0].split("kd to ≤ ")[1])
    # Both suggestions are exactly at the threshold.
    assert kd[1] / rate / inertia[1] == pytest.approx(MAX_SAMPLED_DAMPING, rel=0.01)
    assert sampled_damping_warnings((kd[0], kd_max * 0.999), inertia, 1 / 50) == []
    assert sampled_damping_warnings(kd, inertia, 1 / (rate * 1.01)) == []
    # the kd remedy by hand: 0.5 · I / dt
    assert kd_max == pytest.approx(float(f"{MAX_SAMPLED_DAMPING * inertia[1] * 50:.3g}"))


def test_damping_exactly_at_the_threshold_is_fine_and_just_past_it_is_not():
    # kd·dt/I = 2 · 0.0625 / 0.25 = 0.5 exactly (binary fractions)
    assert sampled_damping_warnings((2.0, 0.0), (0.25, 1.0), 0.0625) == []
    [warning] = sampled_damping_warnings((2.0000001, 0.0), (0.25, 1.0), 0.0625)
    assert warning.startswith("gains.knee.kd 2 N·m·s/rad at 16 Hz: kd·dt/I = 0.50")
    assert warning.endswith("lower the kd to ≤ 2")


def test_damping_warnings_refuse_gains_and_inertias_of_different_joints_counts():
    with pytest.raises(ValueError):
        sampled_damping_warnings((5.0, 0.7, 9.0), (0.1, 0.01), 0.002)
    with pytest.raises(ValueError):
        sampled_damping_warnings((5.0, 0.7), (0.1,), 0.002)


# ----- reference range, gain caps, ASSIST's gains, MIRROR_GAIT ------------------------------------

def test_the_reference_range_clips_references_the_hold_pose_and_clip_reference():
    c = controller(gravity_fraction=0.0, kd=(0.0, 0.0))
    c.set_reference_range([(0.2, 1.5), (-0.4, 0.3)])
    assert c.clip_reference((0.1, 0.5)) == (0.2, 0.3)
    assert c.clip_reference((1.6, -0.5)) == (1.5, -0.4)
    assert c.clip_reference((0.7, 0.0)) == (0.7, 0.0)
    c.set_mode(Mode.HOLD, (2.0, -1.0))
    assert c.hold_pose == (1.5, -0.4)
    c.set_mode(Mode.FOLLOW)
    # the ankle's reference clipped: its velocity and acceleration dropped, the knee's kept
    tau = c.compute((0.7, 0.3), (0.0, 0.0), (0.8, 0.9), (1.0, 2.0), (0.0, 0.0))
    assert tau == pytest.approx((40.0 * 0.1, 0.0), abs=1e-12)


@pytest.mark.parametrize("ranges", [[(1.5, 0.2), (-0.4, 0.3)], [(0.2, 1.5), (0.3, 0.3)],
                                    [(0.7, 0.7), (-0.4, 0.3)]])
def test_a_reference_range_must_be_increasing(ranges):
    c = controller()
    with pytest.raises(ValueError, match=r"reference ranges .* must be increasing"):
        c.set_reference_range(ranges)


@pytest.mark.parametrize("joint", [0, 1])
def test_a_clipped_reference_tracks_the_bound_at_rest_with_feedforward(joint):
    """A joint whose reference is clipped tracks the bound with zero reference velocity and
    acceleration, the other joint keeps its own (by hand: the same law on the clipped
    reference)."""
    c = controller(feedforward=True)
    c.set_reference_range([(0.2, 1.5), (-0.4, 0.3)])
    c.set_mode(Mode.FOLLOW)
    q, qd = (0.7, 0.1), (0.2, -0.1)
    ref, vref, aref = [0.8, 0.0], [1.0, 2.0], [3.0, -4.0]
    ref[joint] = (2.0, 0.9)[joint]
    tau = c.compute(q, qd, ref, vref, aref)
    ref[joint], vref[joint], aref[joint] = (1.5, 0.3)[joint], 0.0, 0.0
    g, inv = LEG.gravity_torque(*q), LEG.inverse(q, vref, aref)
    expected = [g[i] + (40.0, 10.0)[i] * (ref[i] - q[i]) + (5.0, 0.7)[i] * (vref[i] - qd[i])
                + inv[i] - g[i] for i in (0, 1)]
    assert tau == pytest.approx(expected, rel=1e-12)


def test_without_limits_references_are_not_clipped():
    c = Controller(LEG, ControlGains(gravity_fraction=0.0, kd=(0.0, 0.0)))
    assert c.clip_reference((9.0, -9.0)) == (9.0, -9.0)
    c.set_mode(Mode.FOLLOW)
    assert c.compute((0.0, 0.0), (0.0, 0.0), (3.0, -2.0), (0.0, 0.0)) == pytest.approx(
        (40.0 * 3.0, 10.0 * -2.0))


def test_gain_caps_bound_the_applied_gains_per_joint():
    c = controller()
    assert c.applied_kp == (40.0, 10.0) and c.applied_kd == (5.0, 0.7)
    c.set_stiffness_cap((30.0, 20.0))
    c.set_damping_cap((6.0, 0.5))
    assert c.applied_kp == (30.0, 10.0) and c.applied_kd == (5.0, 0.5)
    c.set_stiffness_cap((50.0, 4.0))
    c.set_damping_cap((2.0, 1.0))
    assert c.applied_kp == (40.0, 4.0) and c.applied_kd == (2.0, 0.7)
    c.set_mode(Mode.HOLD, (0.0, 0.0))
    g = LEG.gravity_torque(*Q)
    assert c.compute(Q, QD, None, None) == pytest.approx(
        (g[0] - 40.0 * Q[0] - 2.0 * QD[0], g[1] - 4.0 * Q[1] - 0.7 * QD[1]))


def test_assist_before_any_adaptation_applies_the_configured_gains():
    c = controller(kp=(30.0, 6.0), kd=(4.0, 0.5))
    c.set_mode(Mode.ASSIST)
    assert c.applied_kp == (30.0, 6.0) and c.applied_kd == (4.0, 0.5)


def test_assist_uses_its_own_gains_capped_and_the_follow_law():
    c = controller(gravity_fraction=0.0)
    c.set_assist_gains((20.0, 8.0), (3.0, 0.4))
    assert c.applied_kp == (40.0, 10.0)  # not in ASSIST: the configured gains
    c.set_mode(Mode.ASSIST)
    assert c.applied_kp == (20.0, 8.0) and c.applied_kd == (3.0, 0.4)
    ref, vref = (0.8, 0.05), (0.5, 0.1)
    assert c.compute(Q, QD, ref, vref) == pytest.approx(
        (20.0 * (ref[0] - Q[0]) + 3.0 * (vref[0] - QD[0]),
         8.0 * (ref[1] - Q[1]) + 0.4 * (vref[1] - QD[1])))
    c.set_stiffness_cap((10.0, 100.0))
    c.set_damping_cap((100.0, 0.2))
    assert c.applied_kp == (10.0, 8.0) and c.applied_kd == (3.0, 0.2)


def test_mirror_gait_is_the_follow_law_on_the_reference_it_is_given():
    follow, mirror = controller(feedforward=True), controller(feedforward=True)
    follow.set_mode(Mode.FOLLOW)
    mirror.set_mode(Mode.MIRROR_GAIT)
    args = (Q, QD, (0.8, 0.05), (0.5, -0.2), (1.0, 2.0))
    assert mirror.compute(*args) == follow.compute(*args)


def test_feedforward_with_partial_gravity_removes_the_models_full_gravity():
    """The inverse dynamics carry the full Ĝ; the law's own gravity term is f·Ĝ: the sum is
    f·Ĝ + M q̈ + V, never (1 + f)·Ĝ."""
    c = controller(feedforward=True, kp=(0.0, 0.0), kd=(0.0, 0.0), gravity_fraction=0.5)
    c.set_mode(Mode.FOLLOW)
    vref, aref = (0.5, -0.3), (2.0, 1.0)
    inv, g = LEG.inverse(Q, vref, aref), LEG.gravity_torque(*Q)
    assert c.compute(Q, QD, Q, vref, aref) == pytest.approx(
        (inv[0] - 0.5 * g[0], inv[1] - 0.5 * g[1]), rel=1e-12)
