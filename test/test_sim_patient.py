"""The simulated patient's voluntary torque, alone and inside the CAN-speaking plant."""

import math

import pytest

from exo_ros.canbus.joint_map import JointMotorMap
from exo_ros.model import JointSpaceLeg, LegModel
from exo_ros.sim.patient import (
    INTENT_TIMEOUT,
    MAX_PATIENT_TORQUE,
    PatientKind,
    PatientSettings,
    SimulatedPatient,
)
from exo_ros.sim.plant import SimulatedPlant

LEG = JointSpaceLeg(LegModel.from_anthropometrics(65.0, 1.70))


def motors():
    return {j: JointMotorMap.from_model("AK70-10", joint=j, can_id=i, torque_limit=20.0)
            for i, j in ((1, "knee"), (2, "ankle"))}


def test_passive_patient_gives_nothing():
    p = SimulatedPatient(LEG)
    p.set_intent(0.0, (1.0, 0.0), (0.0, 0.0))
    assert p.torque(0.01, (0.5, 0.0), (0.0, 0.0)) == (0.0, 0.0)
    assert not p.settings.active


def test_fraction_patient_gives_that_share_of_what_the_motion_needs():
    p = SimulatedPatient(LEG, PatientSettings(kind="fraction", fraction=0.4))
    q, qd, qdd = (1.0, -0.2), (0.5, 0.1), (2.0, -1.0)
    p.set_intent(1.0, q, qd, qdd)
    need = LEG.inverse(q, qd, qdd)
    got = p.torque(1.001, q, qd)
    assert got == pytest.approx((0.4 * need[0], 0.4 * need[1]))
    assert p.last_torque == got


def test_patient_stiffness_pulls_towards_the_intended_pose():
    p = SimulatedPatient(LEG, PatientSettings(kind="fraction", stiffness=(20.0, 5.0),
                                              damping=(1.0, 0.5)))
    p.set_intent(0.0, (1.0, 0.1), (0.0, 0.0))
    t0, t1 = p.torque(0.0, (0.9, 0.0), (0.2, -0.2))
    assert t0 == pytest.approx(20.0 * 0.1 - 1.0 * 0.2)
    assert t1 == pytest.approx(5.0 * 0.1 + 0.5 * 0.2)


def test_delayed_patient_copies_the_motion_of_delay_earlier():
    p = SimulatedPatient(LEG, PatientSettings(kind="delayed", fraction=1.0, delay_s=0.3))
    for k in range(100):
        t = 0.01 * k
        p.set_intent(t, (0.5 + t, 0.0), (1.0, 0.0))
    now = 0.995  # 0.695 s: the sample taken at 0.69 s is the latest one before it
    expected = LEG.inverse((0.5 + 0.69, 0.0), (1.0, 0.0), (0.0, 0.0))
    assert p.torque(now, (0.0, 0.0), (0.0, 0.0)) == pytest.approx(expected)


def test_patient_relaxes_without_a_recent_intent():
    p = SimulatedPatient(LEG, PatientSettings(kind="fraction", fraction=1.0))
    assert p.torque(0.0, (1.0, 0.0), (0.0, 0.0)) == (0.0, 0.0)  # nothing to copy yet
    p.set_intent(0.0, (1.0, 0.0), (0.0, 0.0))
    assert p.torque(0.1, (1.0, 0.0), (0.0, 0.0)) != (0.0, 0.0)
    assert p.torque(INTENT_TIMEOUT + 0.01, (1.0, 0.0), (0.0, 0.0)) == (0.0, 0.0)


def test_bad_intent_samples_are_ignored():
    p = SimulatedPatient(LEG, PatientSettings(kind="fraction", fraction=1.0))
    p.set_intent(0.0, (1.0, 0.0), (0.0, 0.0))
    good = p.torque(0.01, (1.0, 0.0), (0.0, 0.0))
    p.set_intent(0.005, (math.nan, 0.0), (0.0, 0.0))
    p.set_intent(-1.0, (0.2, 0.0), (0.0, 0.0))  # out of order
    assert p.torque(0.01, (1.0, 0.0), (0.0, 0.0)) == good


def test_sine_patient_and_its_bound():
    p = SimulatedPatient(LEG, PatientSettings(kind="sine", amplitude=(8.0, 2.0),
                                              frequency_hz=0.5))
    assert p.torque(0.5, (0.0, 0.0), (0.0, 0.0)) == pytest.approx((8.0, 2.0))
    assert p.torque(1.5, (0.0, 0.0), (0.0, 0.0)) == pytest.approx((-8.0, -2.0))
    huge = SimulatedPatient(LEG, PatientSettings(kind="fraction", stiffness=(200.0, 100.0)))
    huge.set_intent(0.0, (3.0, 3.0), (0.0, 0.0))
    assert huge.torque(0.0, (-3.0, -3.0), (0.0, 0.0)) == MAX_PATIENT_TORQUE


@pytest.mark.parametrize("field, value", [("fraction", -0.1), ("fraction", math.nan),
                                          ("delay_s", 3.0), ("frequency_hz", 0.0),
                                          ("stiffness", (500.0, 0.0)), ("amplitude", (1.0,)),
                                          ("kind", "bored")])
def test_settings_out_of_range_are_refused(field, value):
    with pytest.raises(ValueError):
        PatientSettings(**{field: value})


def test_plant_adds_the_patients_torque_to_the_motors():
    """A patient who holds exactly what gravity needs keeps the unpowered leg where it is."""
    pose = (math.radians(60.0), math.radians(-10.0))
    holding = SimulatedPatient(LEG, PatientSettings(kind="fraction", fraction=1.0))
    with SimulatedPlant(LEG, motors(), initial_position=pose, patient=holding) as plant, \
            SimulatedPlant(LEG, motors(), initial_position=pose) as passive:
        for _ in range(500):
            holding.set_intent(plant.state.time, pose, (0.0, 0.0))
            plant.integrate(1)
            passive.integrate(1)
        assert plant.state.position == pytest.approx(pose, abs=1e-6)
        assert abs(passive.state.position[0] - pose[0]) > math.radians(5.0)
        assert holding.last_torque == pytest.approx(LEG.gravity_torque(*pose), rel=1e-6)


def test_kind_names_are_the_parameter_values():
    assert [k.value for k in PatientKind] == ["passive", "fraction", "delayed", "sine"]
