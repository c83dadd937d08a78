"""The controller's input checks (exo_ros.control.inputs), with no ROS: a master sample no leg
can produce is refused → the fallback, never a torque jump; a slave sample with a bad stamp is
dropped.
"""

import math

import pytest
from paths import PATIENTS

from exo_ros.control import ControlGains, Controller, Mode
from exo_ros.control.inputs import MasterBounds, MasterInput, stamp_problem
from exo_ros.control.tick import ControlCore, ControlSettings, LatestJointState
from exo_ros.model.joint_space import JOINT_NAMES
from exo_ros.patient import load_patient_file
from exo_ros.safety import SafetyConfig, SafetyLayer

SUBJECT2 = load_patient_file(PATIENTS / "subject2_65kg_170cm.yaml")
RANGES = tuple((SUBJECT2.limits[j].min_position, SUBJECT2.limits[j].max_position)
               for j in JOINT_NAMES)
POSE = (math.radians(45.0), 0.0)


def gate(hold_off=0.1, **bounds):
    sample = LatestJointState()
    return MasterInput(sample, MasterBounds(RANGES, **bounds), hold_off), sample


def test_bounds_are_validated():
    with pytest.raises(ValueError, match="max_velocity"):
        MasterBounds(RANGES, max_velocity=0.0)
    with pytest.raises(ValueError, match="stamp_tolerance"):
        MasterBounds(RANGES, stamp_tolerance=math.inf)


@pytest.mark.parametrize("position, velocity, why", [
    (POSE, (1e6, 0.0), "knee velocity 1e+06 rad/s above 20"),
    ((math.nan, 0.0), (0.0, 0.0), "not finite"),
    (POSE, (0.0, math.inf), "not finite"),
    ((math.radians(135.0), 0.0), (0.0, 0.0), "outside the patient's range"),
    ((POSE[0], math.radians(-55.0)), (0.0, 0.0), "ankle position -55.0°"),
])
def test_a_sample_no_leg_can_make_is_refused_and_the_sample_is_unusable(position, velocity,
                                                                          why):
    master, sample = gate()
    assert master.offer(0.0, 100.0, 100.0, POSE, (0.0, 0.0)) == ""
    assert sample.finite
    assert why in master.offer(0.002, 100.002, 100.002, position, velocity)
    assert not sample.finite and master.refused == 1


def test_a_position_just_past_the_range_within_the_margin_is_taken():
    master, _ = gate()
    assert master.offer(0.0, 10.0, 10.0, (RANGES[0][1] + math.radians(5.0), 0.0),
                        (0.0, 0.0)) == ""


@pytest.mark.parametrize("stamp, why", [
    (None, "no header stamp"), (90.0, "10.000 s old"), (101.0, "1.000 s in the future")])
def test_no_stamp_an_old_and_a_future_stamp_are_refused(stamp, why):
    master, _ = gate()
    assert why in master.offer(0.0, 100.0, stamp, POSE, (0.0, 0.0))
    assert stamp_problem(stamp, 100.0, 0.5)
    assert stamp_problem(99.8, 100.0, 0.5) == ""


def test_a_jump_in_position_or_velocity_between_samples_is_refused():
    master, _ = gate()
    master.offer(0.0, 1.0, 1.0, POSE, (0.0, 0.0))
    assert "position jumped +20.0° in 2.0 ms" in master.offer(
        0.002, 1.002, 1.002, (POSE[0] + math.radians(20.0), 0.0), (0.0, 0.0))
    master, _ = gate()
    master.offer(0.0, 1.0, 1.0, POSE, (0.0, 0.0))
    assert "velocity changed +10 rad/s in 2.0 ms" in master.offer(
        0.002, 1.002, 1.002, POSE, (10.0, 0.0))


def test_after_a_refusal_the_master_is_refused_for_the_hold_off_then_taken_again():
    master, sample = gate(hold_off=0.1)
    master.offer(0.0, 1.0, 1.0, POSE, (0.0, 0.0))
    master.offer(0.002, 1.002, 1.002, POSE, (1e6, 0.0))
    t = 0.004
    while t < 0.1:  # plausible again, but the hold-off holds
        assert master.offer(t, 1.0 + t, 1.0 + t, POSE, (0.0, 0.0)) == "hold-off"
        assert not sample.finite and master.refusing(t)
        t += 0.002
    t = 0.104
    assert master.offer(t, 1.0 + t, 1.0 + t, POSE, (0.0, 0.0)) == ""
    assert sample.finite and sample.position == POSE


def test_a_second_publisher_refuses_for_the_hold_off():
    master, _ = gate(hold_off=0.1)
    master.offer(0.0, 1.0, 1.0, POSE, (0.0, 0.0))
    assert master.refuse_for(0.01, "2 publishers") and not master.refuse_for(0.02, "2")
    assert master.offer(0.03, 1.03, 1.03, POSE, (0.0, 0.0)) == "hold-off"


@pytest.mark.parametrize("amplitude_deg, hz", [(20.0, 0.5), (60.0, 1.0), (30.0, 3.0)])
def test_a_fast_but_human_master_is_never_refused(amplitude_deg, hz):
    """A knee swinging ±60° at 1 Hz (6.6 rad/s, 41 rad/s²) or ±30° at 3 Hz sampled at 500 Hz
    with encoder quantisation: no sample refused."""
    master, _ = gate()
    a, w = math.radians(amplitude_deg), 2 * math.pi * hz
    for i in range(2500):
        t = i * 0.002
        q = round((math.radians(60.0) + a * math.sin(w * t)) / 1e-4) * 1e-4
        assert master.offer(t, 5.0 + t, 5.0 + t, (q, 0.0), (a * w * math.cos(w * t), 0.0)) == ""


def test_the_review_case_1e6_rad_s_at_the_same_pose_gives_no_torque_jump():
    """Following at knee 45°, the master then sends 1e6 rad/s at the same pose for 0.2 s: it
    is refused, the controller holds (fallback) and the knee torque stays at its holding
    torque (the review saw −12 → +8 N·m in 0.2 s)."""
    leg = SUBJECT2.joint_space_leg()
    layer = SafetyLayer.for_patient(SUBJECT2, (25.0, 15.0), SafetyConfig(), period=0.002)
    core = ControlCore(leg, Controller(leg, ControlGains(), SUBJECT2.limits), layer,
                       ControlSettings(period=0.002))
    core.request_mode(Mode.FOLLOW)
    master, sample = gate()
    slave = LatestJointState()
    torques, modes = [], []
    for i in range(2000):  # 3 s following, then 1 s of the bad master
        t = i * 0.002
        slave.set(t, POSE, (0.0, 0.0), (0.0, 0.0))
        master.offer(t, t, t, POSE, (1e6, 0.0) if i >= 1500 else (0.0, 0.0))
        result = core.step(t, sample, slave)
        torques.append(result.torque[0])
        modes.append(result.mode)
    holding = leg.gravity_torque(*POSE)[0]
    assert torques[1499] == pytest.approx(holding, abs=1e-6)
    assert all(m == Mode.HOLD for m in modes[1501:])
    assert max(abs(tau - holding) for tau in torques[1500:]) < 1e-6
