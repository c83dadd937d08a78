"""`exo_model urdf --ros2-control`: the topic-based system's tag (effort commands bounded to
each joint's max_effort, position/velocity/effort states, the device's topics, a trigger
threshold that never leaves an effort-only joint near 0 rad unpublished) and the controllers
YAML beside it."""

import xml.etree.ElementTree as ET

import pytest
import yaml
from paths import PATIENTS, ROOT

from exo_ros.cli import exo_model
from exo_ros.model.joint_space import JOINT_NAMES
from exo_ros.patient import load_patient_file
from exo_ros.urdf import leg_urdf
from exo_ros.view.kinematics import LegKinematics

PATIENT = PATIENTS / "subject1_90kg_190cm.yaml"


@pytest.fixture(scope="module")
def patient():
    return load_patient_file(PATIENT)


@pytest.fixture(scope="module")
def tag(patient):
    (element,) = ET.fromstring(leg_urdf(patient, (12.0, 40.0), ros2_control=True)).findall(
        "ros2_control")
    return element


def params(element):
    return {p.get("name"): p.text for p in element.findall("param")}


def would_publish(threshold, positions, position_commands):
    """JointStateTopicSystem::write's test: publish only if the summed |state − command| of
    the position interfaces exceeds the threshold (the C++ transcribed)."""
    diff = sum(abs(s - c) for s, c in zip(positions, position_commands, strict=True))
    return not diff <= threshold


def test_hardware_is_the_topic_based_system_on_the_device_topics(tag):
    assert tag.get("type") == "system"
    hardware = tag.find("hardware")
    assert hardware.find("plugin").text == (
        "joint_state_topic_hardware_interface/JointStateTopicSystem")
    p = params(hardware)
    assert p["joint_commands_topic"] == "/slave/joint_commands"
    assert p["joint_states_topic"] == "/slave/joint_states"
    threshold = float(p["trigger_joint_command_threshold"])
    # Effort-only joints: the position commands stay 0; at the straight leg (0 rad) and at any
    # pose the torques are published every cycle. The default (1e-5) would not at 0 rad.
    for positions in ((0.0, 0.0), (1e-7, -1e-7), (1.2, -0.3)):
        assert would_publish(threshold, positions, (0.0, 0.0))
    assert not would_publish(1e-5, (0.0, 0.0), (0.0, 0.0))


def test_joints_have_bounded_effort_commands_and_three_states(patient, tag):
    joints = tag.findall("joint")
    assert tuple(j.get("name") for j in joints) == JOINT_NAMES
    motor = {"knee": 12.0, "ankle": 40.0}
    for joint in joints:
        (command,) = joint.findall("command_interface")
        assert command.get("name") == "effort"
        bound = min(patient.limits[joint.get("name")].max_effort, motor[joint.get("name")])
        assert float(params(command)["min"]) == pytest.approx(-bound, abs=1e-4)
        assert float(params(command)["max"]) == pytest.approx(bound, abs=1e-4)
        assert [s.get("name") for s in joint.findall("state_interface")] == [
            "position", "velocity", "effort"]


def test_tag_leaves_the_kinematics_and_plain_urdf_alone(patient):
    plain = leg_urdf(patient)
    assert "ros2_control" not in plain
    with_tag = leg_urdf(patient, ros2_control=True)
    assert LegKinematics.from_urdf(with_tag) == LegKinematics.from_urdf(plain)


def test_cli_flag(tmp_path, capsys):
    out = tmp_path / "leg.urdf"
    assert exo_model.main(["urdf", "--patient", str(PATIENT), "--ros2-control",
                           "--out", str(out)]) == 0
    assert ET.fromstring(out.read_text()).find("ros2_control") is not None
    assert exo_model.main(["urdf", "--patient", str(PATIENT)]) == 0
    assert "ros2_control" not in capsys.readouterr().out


def test_controllers_yaml_drives_the_urdfs_joints():
    doc = yaml.safe_load((ROOT / "config" / "ros2_control" / "exo_controllers.yaml").read_text())
    manager = doc["controller_manager"]["ros__parameters"]
    assert manager["effort_controller"]["type"] == "effort_controllers/JointGroupEffortController"
    assert manager["joint_state_broadcaster"]["type"] == (
        "joint_state_broadcaster/JointStateBroadcaster")
    # The driver's command watchdog (50 ms) needs torques far more often than that.
    assert manager["update_rate"] >= 100
    assert tuple(doc["effort_controller"]["ros__parameters"]["joints"]) == JOINT_NAMES
