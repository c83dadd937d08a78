"""exo_controller reports the master sample's age at the moment a tick uses it.

The node is built in this process (rclpy, not spun): the test hands it master samples with
known header stamps, runs ticks, and reads the "exo_controller: control" diagnostics it would
publish. The bounds come from the wall clock read around the ticks, never from a fixed time.
rclpy needs the isolated network namespace like the process tests.
"""

from __future__ import annotations

import time

import pytest
from paths import PATIENTS
from rosproc import fresh_domain, needs_netns

pytestmark = [pytest.mark.netns, pytest.mark.ros, needs_netns]

PATIENT = PATIENTS / "subject2_65kg_170cm.yaml"
KEYS = ("master_age_at_use_p50_ms", "master_age_at_use_p99_ms", "master_age_at_use_max_ms")


@pytest.fixture
def controller():
    import rclpy
    from rclpy.context import Context
    from rclpy.parameter import Parameter

    from exo_ros.nodes.exo_controller import ExoControllerNode

    context = Context()
    rclpy.init(context=context, domain_id=fresh_domain())
    node = ExoControllerNode(context=context, parameter_overrides=[
        Parameter("patient_file", value=str(PATIENT))])
    # The ticks and the diagnostics below are milliseconds apart; a host stall of a second
    # between them must not empty the window (its span is tested in test_control_window.py).
    node.runtime.age_window_s = 60.0
    published = []
    node.diag_pub = type("Capture", (), {"publish": staticmethod(published.append)})()
    node.published_diagnostics = published
    yield node
    node.destroy_node()
    context.try_shutdown()


def master_message(stamp: float | None):
    from sensor_msgs.msg import JointState

    msg = JointState()
    if stamp is not None:
        msg.header.stamp.sec = int(stamp)
        msg.header.stamp.nanosec = int((stamp - int(stamp)) * 1e9)
    msg.name = ["knee", "ankle"]
    msg.position = [0.7, 0.0]
    msg.velocity = [0.0, 0.0]
    return msg


def control_values(node) -> dict[str, str]:
    node._publish_diag()
    array = node.published_diagnostics[-1]
    status = next(s for s in array.status if s.name == "exo_controller: control")
    return {kv.key: kv.value for kv in status.values}


def test_the_age_at_use_has_the_percentiles_of_the_samples_the_ticks_used(controller):
    """100 ticks, each using a fresh sample stamped (i + 1) ms before it arrives: p50 is the
    50th of those ages (50 ms) plus at most the time the ticks took, p99 the 99th, max the
    100th."""
    started = time.time()
    for i in range(100):
        controller._on_master(master_message(time.time() - 1e-3 * (i + 1)))
        controller._tick()
    slack_ms = (time.time() - started) * 1e3
    values = control_values(controller)
    p50, p99, largest = (float(values[k]) for k in KEYS)
    assert values["master_age_at_use_ticks"] == "100"
    assert 50.0 <= p50 <= 50.0 + slack_ms
    assert 99.0 <= p99 <= 99.0 + slack_ms
    assert 100.0 <= largest <= 100.0 + slack_ms
    assert p50 < p99 < largest


def test_a_sample_used_by_several_ticks_ages_from_its_stamp(controller):
    """One sample stamped 300 ms ago, used by 20 ticks: every age is at least 300 ms and at
    most 300 ms plus the time since it was stamped."""
    stamp = time.time() - 0.3
    controller._on_master(master_message(stamp))
    for _ in range(20):
        controller._tick()
    bound_ms = (time.time() - stamp) * 1e3
    values = control_values(controller)
    assert values["master_age_at_use_ticks"] == "20"
    for key in KEYS:
        assert 300.0 <= float(values[key]) <= bound_ms, (key, values)


def test_no_age_without_a_stamped_master_sample(controller):
    controller._tick()
    values = control_values(controller)
    assert [values[k] for k in KEYS] == ["n/a"] * 3 and values["master_age_at_use_ticks"] == "0"
    controller._on_master(master_message(None))  # no header stamp: its age is unknown
    controller._tick()
    assert [control_values(controller)[k] for k in KEYS] == ["n/a"] * 3


def test_a_sample_the_master_watchdog_refuses_is_no_age_at_use(controller):
    """Arrived longer than master_timeout ago (a lost link): the tick falls back instead of
    using it, so it adds no age; a fresh arrival does again."""
    from exo_ros.nodes.exo_controller import take_joints

    runtime = controller.runtime
    timeout = controller.params["master_timeout"]
    take_joints(runtime.master, master_message(time.time()), time.monotonic() - 2 * timeout)
    runtime.master_stamped = True
    for _ in range(5):
        controller._tick()
    assert runtime.core.fallback_active
    values = control_values(controller)
    assert [values[k] for k in KEYS] == ["n/a"] * 3 and values["master_age_at_use_ticks"] == "0"
    controller._on_master(master_message(time.time()))
    controller._tick()
    assert control_values(controller)["master_age_at_use_ticks"] == "1"


def test_the_master_subscription_does_not_wait_for_a_lost_sample(controller):
    """Best effort: over a lossy link a reliable reader holds later samples back until a lost
    one is resent, long enough to trip the master watchdog (bench/bench_two_hosts.py: 20
    fallbacks a minute at 20 ± 5 ms and 1 % loss, none best effort)."""
    from rclpy.qos import ReliabilityPolicy

    (sub,) = [s for s in controller.subscriptions if s.topic_name == "/master/joint_states"]
    assert sub.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
