"""The anatomical ↔ model frame mapping, pinned by the issue's example."""

import math
import random

import pytest

from exo_ros.model import JointFrame, JointSpaceLeg


def test_seated_straight_leg_holding_torque(paper_leg):
    """90 kg, 1.90 m, seated, knee 0, ankle 0 → about −19.07 N·m (extension) and 0 at the ankle."""
    tau_knee, tau_ankle = JointSpaceLeg(paper_leg).gravity_torque(0.0, 0.0)
    assert tau_knee == pytest.approx(-19.0664, abs=1e-4)
    assert tau_ankle == pytest.approx(0.0, abs=1e-12)


def test_seated_hanging_leg_needs_no_torque(paper_leg):
    leg = JointSpaceLeg(paper_leg)
    # Knee flexed 90° with the thigh horizontal: shank vertical; foot in line = ankle −90°.
    assert leg.gravity_torque(math.pi / 2, -math.pi / 2) == pytest.approx((0, 0), abs=1e-12)


def test_standing_posture(paper_leg):
    leg = JointSpaceLeg(paper_leg, JointFrame(thigh_pitch=-math.pi / 2))
    # Standing straight with the foot at a right angle: only the foot's weight loads the ankle,
    # pulling the toes down (plantarflexion), so holding needs a positive (dorsiflexing) torque.
    knee, ankle = leg.gravity_torque(0.0, 0.0)
    assert ankle == pytest.approx(paper_leg.coefficients.G2_cos_th12)
    assert knee == pytest.approx(-ankle)  # the foot's moment about the knee, through the shank


def test_knee_flexion_lowers_the_shank():
    frame = JointFrame(0.0)
    q1, _ = frame.to_model(math.radians(30), 0.0)
    assert q1 == pytest.approx(math.radians(-30))  # shank 30° below horizontal
    _, q2 = frame.to_model(0.0, math.radians(10))
    assert q2 == pytest.approx(math.radians(100))  # toes up: foot turns towards the shin


def test_round_trips_and_power_invariance():
    rng = random.Random(5)
    for _ in range(100):
        frame = JointFrame(rng.uniform(-1.5, 1.5))
        k, a = rng.uniform(-1, 2.5), rng.uniform(-1, 1)
        assert frame.from_model(*frame.to_model(k, a)) == pytest.approx((k, a))
        w = (rng.uniform(-3, 3), rng.uniform(-3, 3))
        t = (rng.uniform(-20, 20), rng.uniform(-5, 5))
        wm, tm = frame.velocity_to_model(*w), frame.torque_to_model(*t)
        assert frame.velocity_from_model(*wm) == pytest.approx(w)
        assert frame.torque_from_model(*tm) == pytest.approx(t)
        assert t[0] * w[0] + t[1] * w[1] == pytest.approx(tm[0] * wm[0] + tm[1] * wm[1])


def test_positive_torque_accelerates_positive_motion(paper_leg):
    leg = JointSpaceLeg(paper_leg)
    pose = (math.radians(45), 0.0)
    g = leg.gravity_torque(*pose)
    acc_knee = leg.forward(pose, (0, 0), (g[0] + 1.0, g[1]))
    acc_ankle = leg.forward(pose, (0, 0), (g[0], g[1] + 0.2))
    assert acc_knee[0] > 0
    assert acc_ankle[1] > 0


def test_joint_space_inverse_matches_forward(paper_leg):
    leg = JointSpaceLeg(paper_leg, JointFrame(0.3))
    pos, vel, tau = (0.7, -0.2), (1.0, -2.0), (-5.0, 1.0)
    acc = leg.forward(pos, vel, tau)
    assert leg.inverse(pos, vel, acc) == pytest.approx(tau, abs=1e-9)


def test_thigh_pitch_validated():
    with pytest.raises(ValueError):
        JointFrame(4.0)
