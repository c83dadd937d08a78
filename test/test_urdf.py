"""The generated URDF describes the same leg: masses, limits and, via its kinematics, the same
gravity torques as the model."""

import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from paths import PATIENTS

from exo_ros.patient import load_patient_file
from exo_ros.urdf import leg_urdf


@pytest.fixture(scope="module")
def patient():
    return load_patient_file(PATIENTS / "subject1_90kg_190cm.yaml")


@pytest.fixture(scope="module")
def robot(patient):
    return ET.fromstring(leg_urdf(patient))


def rot_y(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def axis_angle(axis, a):
    axis = np.asarray(axis, float)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(a) * k + (1 - math.cos(a)) * k @ k


def parse_xyz(text):
    return np.array([float(v) for v in text.split()])


def com_positions(robot, knee, ankle):
    """Forward kinematics of base → thigh → shank → foot from the URDF's own numbers."""
    joints = {j.get("name"): j for j in robot.findall("joint")}
    links = {link.get("name"): link for link in robot.findall("link")}
    pos, rot = np.zeros(3), np.eye(3)
    out = {}
    for name, angle in (("thigh_mount", 0.0), ("knee", knee), ("ankle", ankle)):
        j = joints[name]
        origin = j.find("origin")
        pos = pos + rot @ parse_xyz(origin.get("xyz"))
        r, p, y = parse_xyz(origin.get("rpy"))
        assert r == 0 and y == 0
        rot = rot @ rot_y(p)
        if j.get("type") == "revolute":
            rot = rot @ axis_angle(parse_xyz(j.find("axis").get("xyz")), angle)
        child = links[j.find("child").get("link")]
        inertial = child.find("inertial")
        if inertial is not None:
            com = pos + rot @ parse_xyz(inertial.find("origin").get("xyz"))
            out[child.get("name")] = (float(inertial.find("mass").get("value")), com)
    return out


def urdf_gravity_torque(robot, knee, ankle, g, eps=1e-6):
    def potential(k, a):
        return sum(m * g * com[2] for m, com in com_positions(robot, k, a).values())

    return (
        (potential(knee + eps, ankle) - potential(knee - eps, ankle)) / (2 * eps),
        (potential(knee, ankle + eps) - potential(knee, ankle - eps)) / (2 * eps),
    )


def test_urdf_structure(robot, patient):
    joints = {j.get("name"): j for j in robot.findall("joint")}
    assert joints["knee"].get("type") == "revolute"
    assert joints["ankle"].get("type") == "revolute"
    assert joints["thigh_mount"].get("type") == "fixed"
    lim = joints["knee"].find("limit")
    assert float(lim.get("upper")) == pytest.approx(patient.limits["knee"].max_position)
    assert float(lim.get("effort")) == pytest.approx(patient.limits["knee"].max_effort)
    model = patient.leg_model()
    masses = {link.get("name"): float(link.find("inertial/mass").get("value"))
              for link in robot.findall("link") if link.find("inertial") is not None}
    assert masses == pytest.approx({"shank": model.mass1, "foot": model.mass2}, abs=1e-6)


@pytest.mark.parametrize("knee,ankle", [(0.0, 0.0), (0.5, 0.2), (1.5, -0.6), (2.0, 0.3)])
def test_urdf_gravity_matches_model(robot, patient, knee, ankle):
    """Holding torque = ∂U/∂q in the URDF's frames equals the model's in anatomical joints."""
    leg = patient.joint_space_leg()
    expected = leg.gravity_torque(knee, ankle)
    got = urdf_gravity_torque(robot, knee, ankle, leg.model.gravity)
    assert got == pytest.approx(expected, abs=1e-5)


def test_urdf_motor_limit_caps_effort(patient):
    robot = ET.fromstring(leg_urdf(patient, motor_torque=(12.0, 20.0)))
    efforts = {j.get("name"): float(j.find("limit").get("effort"))
               for j in robot.findall("joint") if j.find("limit") is not None}
    assert efforts == {"knee": 12.0, "ankle": patient.limits["ankle"].max_effort}


def test_urdf_puts_the_leg_on_the_patients_side(patient):
    """patient.side is the slave leg: REP-103 +y is left, so a left leg's hip sits at
    +0.0955·H beside base_link and a right one at −0.0955·H (half of Drillis & Contini's hip
    width 0.191 H); the dynamics do not change with the side."""
    import dataclasses

    for side, sign in (("left", 1.0), ("right", -1.0)):
        text = leg_urdf(dataclasses.replace(patient, side=side))
        root = ET.fromstring(text)
        assert root.get("name").endswith(f"_{side}")
        mount = next(j for j in root.findall("joint") if j.get("name") == "thigh_mount")
        y = float(mount.find("origin").get("xyz").split()[1])
        assert y == pytest.approx(sign * 0.0955 * patient.height_m, abs=1e-6)
