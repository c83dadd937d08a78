"""exo_ros.view: the leg's transforms from the generated URDF (checked against rotation
matrices built independently here), their CDR messages, the rate limit of /tf, the ghost."""

import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from paths import PATIENTS

from exo_ros.patient import load_patient_file
from exo_ros.schema import ConfigError
from exo_ros.urdf import leg_urdf
from exo_ros.view.kinematics import LegKinematics, parse_joints, prefixed_urdf
from exo_ros.view.leg_topics import (
    LEG_TOPICS,
    MASTER_PREFIX,
    LegTopics,
    decode,
    ghost_urdf,
    joint_sample,
)


@pytest.fixture(scope="module")
def patient():
    return load_patient_file(PATIENTS / "subject1_90kg_190cm.yaml")


@pytest.fixture(scope="module")
def urdf(patient):
    return leg_urdf(patient)


def rpy_matrix(r, p, y):
    cx, sx, cy, sy, cz, sz = (math.cos(r), math.sin(r), math.cos(p), math.sin(p),
                              math.cos(y), math.sin(y))
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rz @ ry @ rx


def axis_angle(axis, a):
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(a) * k + (1 - math.cos(a)) * k @ k


def matrix_of_quaternion(q):
    x, y, z, w = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def matrices_fk(urdf_text, positions, tip):
    """base_link → tip by 4x4 matrices, read from the XML here (not through the module)."""
    root = ET.fromstring(urdf_text)
    by_child = {j.find("child").get("link"): j for j in root.iter("joint")}
    chain = []
    link = tip
    while link in by_child:
        chain.append(by_child[link])
        link = by_child[link].find("parent").get("link")
    total = np.eye(4)
    for joint in reversed(chain):
        origin = joint.find("origin")
        t = np.eye(4)
        t[:3, :3] = rpy_matrix(*[float(v) for v in origin.get("rpy").split()])
        t[:3, 3] = [float(v) for v in origin.get("xyz").split()]
        if joint.get("type") != "fixed":
            axis = [float(v) for v in joint.find("axis").get("xyz").split()]
            r = np.eye(4)
            r[:3, :3] = axis_angle(axis, positions[joint.get("name")])
            t = t @ r
        total = total @ t
    return total


@pytest.mark.parametrize("knee, ankle", [(0.0, 0.0), (0.7, -0.3), (2.0, 0.34), (1.2, -0.69)])
def test_chain_matches_matrices(urdf, knee, ankle):
    legs = LegKinematics.from_urdf(urdf)
    for tip in ("thigh", "shank", "foot"):
        got = legs.chain({"knee": knee, "ankle": ankle}, tip)
        want = matrices_fk(urdf, {"knee": knee, "ankle": ankle}, tip)
        assert got is not None and got.parent == "base_link" and got.child == tip
        np.testing.assert_allclose(got.translation, want[:3, 3], atol=1e-9)
        np.testing.assert_allclose(matrix_of_quaternion(got.rotation), want[:3, :3], atol=1e-9)


def test_knee_flexion_moves_the_ankle_by_the_shank_length(patient, urdf):
    """The ankle (foot frame's origin) lies one shank length from the knee at any flexion,
    and flexing the knee of a seated patient (thigh horizontal) lowers it."""
    legs = LegKinematics.from_urdf(urdf)
    knee = np.array(legs.chain({"knee": 0.0, "ankle": 0.0}, "shank").translation)
    shank = patient.leg_model().length1
    heights = []
    for flexion in (0.0, 0.5, 1.0, 1.5):
        ankle = np.array(legs.chain({"knee": flexion, "ankle": 0.0}, "foot").translation)
        assert np.linalg.norm(ankle - knee) == pytest.approx(shank, abs=1e-9)
        heights.append(ankle[2])
    assert heights == sorted(heights, reverse=True) and heights[-1] < heights[0] - 0.3 * shank


def test_frames_split_fixed_and_moving(urdf):
    legs = LegKinematics.from_urdf(urdf)
    assert [(t.parent, t.child) for t in legs.static()] == [("base_link", "thigh")]
    assert legs.joint_names == ("knee", "ankle")
    assert [(t.parent, t.child) for t in legs.moving({"knee": 0.1, "ankle": 0.2})] == [
        ("thigh", "shank"), ("shank", "foot")]
    # A joint without a finite angle is left out, never drawn at a made-up angle.
    assert [t.child for t in legs.moving({"knee": 0.1, "ankle": math.nan})] == ["shank"]
    assert legs.chain({"knee": 0.1}, "foot") is None
    assert legs.chain({"knee": 0.1, "ankle": 0.0}, "toe") is None


@pytest.mark.parametrize("text, message", [
    ("<robot", "not XML"),
    ('<robot><joint name="j" type="prismatic"><parent link="a"/><child link="b"/></joint>'
     "</robot>", "type 'prismatic'"),
    ('<robot><joint name="j" type="fixed"><child link="b"/></joint></robot>', "parent"),
    ('<robot><joint name="j" type="revolute"><parent link="a"/><child link="b"/>'
     '<axis xyz="0 0 0"/></joint></robot>', "zero axis"),
    ('<robot><joint name="j" type="fixed"><parent link="a"/><child link="b"/>'
     '<origin xyz="0 nan 0"/></joint></robot>', "finite"),
])
def test_bad_urdf_is_refused_with_the_joint(text, message):
    with pytest.raises(ConfigError, match=message):
        parse_joints(text)


def test_prefixed_urdf_renames_every_link(urdf):
    text = prefixed_urdf(urdf, "master/")
    links = {e.get("name") for e in ET.fromstring(text).iter("link")}
    assert links == {"master/base_link", "master/thigh", "master/shank", "master/foot"}
    legs = LegKinematics.from_urdf(text)
    assert legs.joint_names == ("master/knee", "master/ankle")


def test_ghost_is_translucent_and_prefixed(urdf):
    root = ET.fromstring(ghost_urdf(urdf))
    visuals = list(root.iter("visual"))
    assert len(visuals) == 3
    for visual in visuals:
        rgba = [float(v) for v in visual.find("material/color").get("rgba").split()]
        assert 0.0 < rgba[3] < 1.0
    assert {e.get("name") for e in root.iter("link")} >= {"master/shank", "master/foot"}


def joint_state_cdr(knee, ankle, stamp_ns=0):
    from exo_ros.view.leg_topics import typestore

    store = typestore()
    t = store.types
    msg = t["sensor_msgs/msg/JointState"](
        header=t["std_msgs/msg/Header"](
            stamp=t["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9,
                                                   nanosec=stamp_ns % 10**9), frame_id=""),
        name=["knee", "ankle"], position=np.array([knee, ankle]),
        velocity=np.zeros(2), effort=np.zeros(2))
    return bytes(store.serialize_cdr(msg, "sensor_msgs/msg/JointState"))


def test_latched_messages_decode(urdf):
    legs = LegTopics(urdf)
    out = dict(legs.latched(stamp_ns=123))
    assert set(out) == set(LEG_TOPICS) - {"/tf"}
    assert decode(out["/robot_description"], "std_msgs/msg/String").data == urdf
    ghost = decode(out["/master/robot_description"], "std_msgs/msg/String").data
    assert "master/foot" in ghost
    static = decode(out["/tf_static"], "tf2_msgs/msg/TFMessage").transforms
    pairs = [(t.header.frame_id, t.child_frame_id) for t in static]
    assert pairs == [("base_link", "thigh"), ("base_link", "master/base_link"),
                     ("master/base_link", "master/thigh")]
    assert static[0].header.stamp.nanosec == 123


def test_tf_from_joint_states_rate_limited(urdf):
    legs = LegTopics(urdf, tf_rate_hz=50.0)
    sent = []
    for i in range(100):  # 500 Hz for 0.2 s
        log_ns = 10**9 + i * 2_000_000
        data = legs.on_joint_states("/slave/joint_states", log_ns,
                                    joint_state_cdr(0.5, -0.1, stamp_ns=log_ns - 1000))
        if data is not None:
            sent.append((log_ns, data))
    assert len(sent) == 10  # 50 Hz of 0.2 s
    msg = decode(sent[0][1], "tf2_msgs/msg/TFMessage")
    assert [(t.header.frame_id, t.child_frame_id) for t in msg.transforms] == [
        ("thigh", "shank"), ("shank", "foot")]
    assert msg.transforms[0].header.stamp.nanosec == (10**9 - 1000) % 10**9
    want = LegKinematics.from_urdf(urdf).moving({"knee": 0.5, "ankle": -0.1})[0]
    q = msg.transforms[0].transform.rotation
    assert (q.x, q.y, q.z, q.w) == pytest.approx(want.rotation)
    # The master's joint states drive the ghost's frames, on a rate budget of their own.
    ghost = decode(legs.on_joint_states("/master/joint_states", 10**9,
                                        joint_state_cdr(0.2, 0.0)), "tf2_msgs/msg/TFMessage")
    assert ghost.transforms[0].child_frame_id == MASTER_PREFIX + "shank"
    assert ghost.transforms[0].header.stamp.sec == 1  # unstamped: the log time
    assert legs.on_joint_states("/sim/joint_states", 10**9, joint_state_cdr(0, 0)) is None
    assert legs.on_joint_states("/master/joint_states", 2 * 10**9, b"\x00\x01") is None


def test_joint_sample_reads_names_and_stamp():
    sample = joint_sample(joint_state_cdr(0.25, -0.5, stamp_ns=3 * 10**9 + 7))
    assert sample.stamp_ns == 3 * 10**9 + 7
    assert sample.positions == {"knee": 0.25, "ankle": -0.5}


def test_no_ghost_means_no_master_topics(urdf):
    legs = LegTopics(urdf, ghost=False)
    assert "/master/robot_description" not in legs.topics
    assert [t for t, _ in legs.latched(0)] == ["/robot_description", "/tf_static"]
    assert legs.on_joint_states("/master/joint_states", 0, joint_state_cdr(0, 0)) is None
    with pytest.raises(ValueError):
        LegTopics(urdf, tf_rate_hz=0.0)
