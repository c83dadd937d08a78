"""GravityCheck: the model's gravity torque against what the motors carry at rest."""

import math

import pytest
from leg_sim import LegWithStops
from paths import PATIENTS

from exo_ros.control import ControlGains, Controller, Mode
from exo_ros.control.model_check import GravityCheck
from exo_ros.patient import load_patient_file
from exo_ros.safety import SafetyLayer

DT = 0.002
STILL = (0.0, 0.0)


def feed(check, seconds, measured, model, qd=STILL):
    for _ in range(round(seconds / DT)):
        check.update(DT, qd, measured, model)


def test_parameters_are_validated():
    for name in ("still_speed", "settle_s", "time_constant", "abs_tolerance", "rel_tolerance"):
        for bad in (0.0, -1.0, math.nan, math.inf):
            with pytest.raises(ValueError, match=name):
                GravityCheck(**{name: bad})


def test_no_verdict_while_moving_or_settling():
    check = GravityCheck()
    feed(check, 5.0, (8.0, 1.0), (8.0, 1.0), qd=(0.5, 0.0))
    assert check.verdict() is None
    feed(check, 1.4, (8.0, 1.0), (8.0, 1.0))  # settle 0.5 s + one time constant 1 s
    assert check.verdict() is None
    feed(check, 0.2, (8.0, 1.0), (8.0, 1.0))
    assert check.verdict() is not None


def test_matching_model_is_ok():
    check = GravityCheck()
    feed(check, 3.0, (8.3, 1.1), (8.0, 1.0))
    verdict = check.verdict()
    assert verdict.ok and verdict.within == (True, True)
    assert verdict.mismatch == pytest.approx((0.3, 0.1))
    assert "matches" in verdict.message()


def test_heavier_leg_than_the_model_is_reported_per_joint_with_its_share():
    check = GravityCheck()
    feed(check, 3.0, (-10.4, 1.05), (-8.0, 1.0))  # knee carries 30 % more than modelled
    verdict = check.verdict()
    assert not verdict.ok and verdict.within == (False, True)
    message = verdict.message()
    assert "knee measured -10.40 vs model -8.00 N·m (+30 %)" in message, message
    assert "ankle" not in message.split(":")[1]
    assert "mass" in message and "added masses" in message and "torque scale" in message


def test_tolerance_is_absolute_for_small_torques_relative_for_large():
    check = GravityCheck(abs_tolerance=1.0, rel_tolerance=0.2)
    feed(check, 3.0, (0.9, 0.0), (0.0, 0.0))  # hanging knee: 0.9 N·m of friction is fine
    assert check.verdict().ok
    check = GravityCheck(abs_tolerance=1.0, rel_tolerance=0.2)
    feed(check, 3.0, (11.5, 0.0), (10.0, 0.0))  # 15 % of 10 N·m
    assert check.verdict().ok
    check = GravityCheck(abs_tolerance=1.0, rel_tolerance=0.2)
    feed(check, 3.0, (12.5, 0.0), (10.0, 0.0))  # 25 %
    assert not check.verdict().ok


def test_the_average_ignores_the_settling_transient():
    check = GravityCheck(settle_s=0.5, time_constant=0.5)
    feed(check, 0.4, (20.0, 5.0), (8.0, 1.0))  # still, but not settled: not averaged
    feed(check, 3.0, (8.0, 1.0), (8.0, 1.0))
    assert check.verdict().mismatch == pytest.approx((0.0, 0.0), abs=1e-9)


def test_moving_again_keeps_the_last_verdict_and_nonfinite_data_restarts_settling():
    check = GravityCheck()
    feed(check, 3.0, (12.0, 1.0), (8.0, 1.0))
    before = check.verdict()
    feed(check, 1.0, (12.0, 1.0), (8.0, 1.0), qd=(1.0, 0.0))
    assert check.verdict() == before
    check.update(DT, STILL, (math.nan, 1.0), (8.0, 1.0))
    feed(check, 3.0, (8.1, 1.0), (8.0, 1.0))  # a new rest, a new average
    assert check.verdict().ok


@pytest.mark.parametrize("scale, expect_ok", [(1.0, True), (1.3, False)])
def test_closed_loop_hold_detects_a_model_lighter_than_the_leg(scale, expect_ok):
    """HOLD at 45° knee / 0° ankle on a leg whose masses are `scale` × the model's: the
    motors' torque is the true holding torque, so the check sees the model 30 % light."""
    patient = load_patient_file(PATIENTS / "subject2_65kg_170cm.yaml")
    model = patient.joint_space_leg()
    plant = LegWithStops(patient, scale)
    ctrl = Controller(model, ControlGains(), patient.limits)
    layer = SafetyLayer.for_patient(patient, (25.0, 15.0), period=DT)
    q, qd = (math.radians(45.0), 0.0), (0.0, 0.0)
    ctrl.set_mode(Mode.HOLD, q)
    check = GravityCheck()
    for k in range(round(5.0 / DT)):
        out = layer.step(k * DT, ctrl.compute(q, qd, q, STILL), q, qd, ctrl.hold_pose,
                         enable=True)
        # The motors measure what they output (the plant's motor law has no error here).
        check.update(DT, qd, out.torque, model.gravity_torque(*q))
        for _ in range(2):
            q, qd = plant.step(q, qd, out.torque, DT / 2)
    verdict = check.verdict()
    print(verdict.message())
    assert verdict is not None and verdict.ok == expect_ok
    true_g = plant.leg.gravity_torque(*q)
    assert verdict.measured[0] == pytest.approx(true_g[0], rel=0.02)
    if not expect_ok:
        assert verdict.mismatch[0] == pytest.approx(0.3 * verdict.model[0], rel=0.05)
