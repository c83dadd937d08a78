"""The leg in a session bag (exo_ros.recording.leg_bag), without ROS: the bag a recorder
writes holds /robot_description, /tf_static and /tf at its modest rate, readable by rosbags
with latched QoS, and `recover_bag` of a cut file keeps them."""

import numpy as np
import pytest
import yaml
from paths import PATIENTS
from rosbags.highlevel import AnyReader

from exo_ros.patient import load_patient_file
from exo_ros.recording.bag import BackgroundWriter, BagWriter
from exo_ros.recording.leg_bag import BAG_TF_RATE_HZ, patient_bag_leg
from exo_ros.recording.metadata import TopicInfo, qos_dict
from exo_ros.recording.recover import recover_bag
from exo_ros.recording.schemas import definition
from exo_ros.urdf import leg_urdf
from exo_ros.view.leg_topics import typestore

T0 = 1_700_000_000 * 10**9
JS = "sensor_msgs/msg/JointState"


@pytest.fixture(scope="module")
def patient():
    return load_patient_file(PATIENTS / "subject2_65kg_170cm.yaml")


def joint_state(stamp_ns, knee, ankle):
    store = typestore()
    t = store.types
    msg = t[JS](header=t["std_msgs/msg/Header"](
        stamp=t["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9),
        frame_id=""), name=["knee", "ankle"], position=np.array([knee, ankle]),
        velocity=np.zeros(2), effort=np.zeros(2))
    return bytes(store.serialize_cdr(msg, JS))


def record(bag, patient, seconds=2.0):
    """What the recorder does: the leg started, then 500 Hz slave and master joint states."""
    background = BackgroundWriter(BagWriter(bag, chunk_interval=0.05))
    leg = patient_bag_leg(patient, background)
    leg.start(T0)
    for topic in ("/slave/joint_states", "/master/joint_states"):
        msgdef, type_hash = definition(JS)
        background.add_topic(TopicInfo(topic, JS, msgdef, type_hash, [qos_dict()]))
    for i in range(int(seconds * 500)):
        log_ns = T0 + i * 2_000_000
        for topic, knee in (("/slave/joint_states", 0.5), ("/master/joint_states", 0.6)):
            data = joint_state(log_ns, knee + 1e-3 * i, -0.1)
            background.write(topic, log_ns, data)
            leg.on_message(topic, log_ns, data)
    background.close()
    return leg


def read(bag):
    out = {}
    with AnyReader([bag]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        for connection, _, raw in reader.messages():
            if connection.msgtype != JS:
                out.setdefault(connection.topic, []).append(
                    reader.deserialize(raw, connection.msgtype))
    return counts, out


def test_bag_holds_description_and_transforms(tmp_path, patient):
    bag = tmp_path / "session"
    leg = record(bag, patient)
    counts, messages = read(bag)
    assert counts["/robot_description"] == counts["/tf_static"] == 1
    assert counts["/master/robot_description"] == 1
    assert messages["/robot_description"][0].data == leg_urdf(patient)
    # 2 s of each source at BAG_TF_RATE_HZ.
    assert counts["/tf"] == pytest.approx(2 * 2.0 * BAG_TF_RATE_HZ, abs=2)
    assert leg.written["/tf"] == counts["/tf"]
    children = {t.child_frame_id for m in messages["/tf"] for t in m.transforms}
    assert children == {"shank", "foot", "master/shank", "master/foot"}
    static = {(t.header.frame_id, t.child_frame_id)
              for t in messages["/tf_static"][0].transforms}
    assert ("base_link", "thigh") in static
    # Latched in the bag's QoS, so `ros2 bag play` offers them to late joiners too.
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    qos = {t["topic_metadata"]["name"]: t["topic_metadata"]["offered_qos_profiles"]
           for t in info["topics_with_message_count"]}
    for topic in ("/robot_description", "/master/robot_description", "/tf_static"):
        assert [q["durability"] for q in qos[topic]] == ["transient_local"]
    assert [q["durability"] for q in qos["/tf"]] == ["volatile"]


def test_recover_keeps_the_leg(tmp_path, patient):
    bag = tmp_path / "cut"
    record(bag, patient, seconds=1.0)
    mcap = bag / "cut_0.mcap"
    data = mcap.read_bytes()
    mcap.write_bytes(data[: len(data) - 30])  # the summary cut off, as a kill leaves it
    (bag / "metadata.yaml").unlink()
    report = recover_bag(bag)
    assert not report.files[0].was_complete
    counts, messages = read(bag)
    assert counts["/robot_description"] == counts["/tf_static"] == 1
    assert counts["/tf"] >= 2 * 1.0 * BAG_TF_RATE_HZ - 2
    assert "<robot" in messages["/robot_description"][0].data
