"""can_driver's homing across power cycles: the pose at a clean stop is written beside the
device file, and a configure whose reading is whole motor revolutions away from it is refused.

Built in this process (rclpy) on a python-can virtual bus against emulated motors; rclpy needs
the isolated network namespace like the process tests.
"""

from __future__ import annotations

import math
import shutil
import time
import uuid

import pytest
from can_fixtures import EmulatedMotors
from paths import PATIENTS, ROOT
from rosproc import fresh_domain, needs_netns

from exo_ros.canbus.homing import pose_path_for, read_shutdown_pose, write_shutdown_pose
from exo_ros.canbus.specs import motor_spec

pytestmark = [pytest.mark.netns, pytest.mark.ros, needs_netns]

PATIENT = PATIENTS / "subject2_65kg_170cm.yaml"
KNEE_REV = 2 * math.pi / motor_spec("AK70-10").gear_ratio  # 36°: inside the knee's range


@pytest.fixture
def context():
    import rclpy
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(context=ctx, domain_id=fresh_domain())
    yield ctx
    ctx.try_shutdown()


@pytest.fixture
def setup(tmp_path):
    device_file = tmp_path / "exoskeleton.yaml"
    shutil.copy(ROOT / "config" / "exoskeleton.yaml", device_file)
    channel = f"homing-{uuid.uuid4().hex[:8]}"
    motors = EmulatedMotors(channel, {1: motor_spec("AK70-10"), 2: motor_spec("AK60-6")})
    motors.positions.update({1: 0.5, 2: -0.1})
    yield device_file, channel, motors
    motors.close()


def driver_node(context, device_file, channel):
    from rclpy.parameter import Parameter

    from exo_ros.nodes.can_driver import CanDriverNode

    return CanDriverNode(context=context, parameter_overrides=[
        Parameter("patient_file", value=str(PATIENT)),
        Parameter("exoskeleton_file", value=str(device_file)),
        Parameter("bus.interface", value="virtual"), Parameter("bus.channel", value=channel),
        Parameter("autostart", value=False)])


def spin(node, seconds):
    from rclpy.experimental import EventsExecutor

    executor = EventsExecutor(context=node.context)
    executor.add_node(node)
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.02)
    executor.remove_node(node)


@pytest.mark.parametrize("revolutions", [1, -1])
def test_configure_refuses_a_jump_by_a_motor_revolution(context, setup, revolutions):
    device_file, channel, _motors = setup
    write_shutdown_pose(pose_path_for(device_file),
                        {"knee": 0.5 - revolutions * KNEE_REV, "ankle": -0.1})
    node = driver_node(context, device_file, channel)
    try:
        node.trigger_configure()
        assert node.lifecycle_state() == "unconfigured"
        assert node.driver is None
    finally:
        node.safe_stop()
        node.destroy_node()


def test_clean_deactivate_writes_the_pose_and_the_next_configure_accepts_it(context, setup):
    device_file, channel, _motors = setup
    pose_file = pose_path_for(device_file)
    write_shutdown_pose(pose_file, {"knee": 0.5 + math.radians(15), "ankle": -0.1})  # moved
    node = driver_node(context, device_file, channel)
    try:
        node.trigger_configure()
        assert node.lifecycle_state() == "inactive"  # 15° is not a revolution: accepted
        node.trigger_activate()
        assert node.lifecycle_state() == "active"
        spin(node, 0.3)
        node.trigger_deactivate()
        stored = read_shutdown_pose(pose_file)
        assert stored["knee"] == pytest.approx(0.5, abs=1e-3)
        assert stored["ankle"] == pytest.approx(-0.1, abs=1e-3)
    finally:
        node.safe_stop()
        node.destroy_node()


def test_an_exit_by_signal_writes_the_pose_too(context, setup):
    """SIGINT/SIGTERM end in safe_stop (exo_ros.nodes.common.run_node): a clean stop there
    is a clean shutdown for the homing check, like a deactivate."""
    device_file, channel, motors = setup
    pose_file = pose_path_for(device_file)
    node = driver_node(context, device_file, channel)
    try:
        node.trigger_configure()
        node.trigger_activate()
        assert node.lifecycle_state() == "active"
        motors.positions.update({1: 0.7, 2: -0.2})  # the leg was moved while active
        spin(node, 0.3)
    finally:
        node.safe_stop()
        node.destroy_node()
    stored = read_shutdown_pose(pose_file)
    assert stored["knee"] == pytest.approx(0.7, abs=1e-3)
    assert stored["ankle"] == pytest.approx(-0.2, abs=1e-3)
