"""exo_view's tables and bookkeeping without a running graph: the channels and their schemas,
which ROS topics the clients' subscriptions need, the parameters."""

from types import SimpleNamespace

from exo_ros.nodes.exo_view import _Listener, channel_table, ros_topics_for, view_params
from exo_ros.recording.schemas import SESSION_TOPICS
from exo_ros.view.leg_topics import LEG_TOPICS


def test_channels_are_the_session_and_the_leg_with_ros2msg_text():
    table = channel_table(with_leg=True)
    assert set(table) == set(SESSION_TOPICS) | set(LEG_TOPICS)
    assert table["/slave/joint_states"][0] == "sensor_msgs/msg/JointState"
    assert table["/slave/joint_states"][1].startswith("std_msgs/Header header")
    assert "MSG: geometry_msgs/TransformStamped" in table["/tf"][1]
    assert all(text for _, text in table.values())
    assert set(channel_table(with_leg=False)) == set(SESSION_TOPICS)


def test_ros_topics_follow_what_clients_watch():
    sources = frozenset({"/slave/joint_states", "/master/joint_states"})
    assert ros_topics_for(set(), sources) == set()
    assert ros_topics_for({"/diagnostics", "/robot_description"}, sources) == {"/diagnostics"}
    assert ros_topics_for({"/tf"}, sources) == set(sources)
    assert ros_topics_for({"/tf", "/estop"}, frozenset()) == {"/estop"}


def test_listener_counts_clients_per_channel():
    listener = _Listener()
    a, b = SimpleNamespace(id=1), SimpleNamespace(id=2)
    slave = SimpleNamespace(id=10, topic="/slave/joint_states")
    urdf = SimpleNamespace(id=11, topic="/robot_description")
    listener.on_subscribe(a, slave)
    listener.on_subscribe(b, slave)
    assert listener.changed.is_set() and not listener.resend.is_set()
    listener.on_unsubscribe(a, slave)
    assert listener.watched() == {"/slave/joint_states"}
    listener.on_unsubscribe(b, slave)
    assert listener.watched() == set()
    listener.on_subscribe(a, urdf)  # a latched topic: sent again for the newcomer
    assert listener.resend.is_set() and listener.watched() == {"/robot_description"}


def test_parameters_default_to_loopback_and_read_only():
    specs = {s.name: s for s in view_params()}
    assert specs["host"].default == "127.0.0.1" and specs["port"].default == 8765
    assert specs["allow_remote"].default is False
    assert all(s.read_only for s in specs.values())
    assert specs["port"].reason(70000) and not specs["port"].reason(0)
