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
    """SIGINT/SIGTERM end in safe_stop (exo_ros.nodes.run.run_node): a clean stop there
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


def call_zero(node):
    from std_srvs.srv import Trigger

    return node._on_zero(Trigger.Request(), Trigger.Response())


def test_activate_refuses_a_motor_that_lost_a_revolution_while_inactive(context, setup):
    """The homing check runs at every activate, not only at configure: a knee that reads one
    motor revolution off the pose recorded at the deactivate (a motor power-cycled while the
    node was inactive) is refused, and the motors are left out of motor mode."""
    device_file, channel, motors = setup
    node = driver_node(context, device_file, channel)
    try:
        node.trigger_configure()
        node.trigger_activate()
        assert node.lifecycle_state() == "active"
        spin(node, 0.2)
        node.trigger_deactivate()  # records knee 0.5
        motors.positions[1] = 0.5 + KNEE_REV  # the motor counted one rotor turn more
        sent = len(motors.received)
        node.trigger_activate()
        assert node.lifecycle_state() == "inactive"
        assert node.driver.state.value == "connected"
        time.sleep(0.1)  # the emulated motors' thread records what they received
        # the refusal exits motor mode again (an MIT exit frame ends in 0xFD)
        assert any(bytes(m.data)[-1] == 0xFD for m in motors.received[sent:])
        motors.positions[1] = 0.5  # back where it was: accepted
        node.trigger_activate()
        assert node.lifecycle_state() == "active"
    finally:
        node.safe_stop()
        node.destroy_node()


def test_zero_writes_the_calibration_record_that_exo_can_zero_writes(context, setup):
    """~/zero sets the zero and records it beside the device file through the same code as
    `exo_can zero --pose 0` (exo_ros.calibration.record_zero): the next start-up applies it.
    The running process still has the old offsets, so it refuses to activate."""
    from exo_ros.calibration import calibration_path_for, read_calibration

    device_file, channel, _motors = setup
    pose_file = pose_path_for(device_file)
    node = driver_node(context, device_file, channel)
    try:
        node.trigger_configure()
        node.trigger_activate()
        spin(node, 0.2)
        node.trigger_deactivate()
        assert read_shutdown_pose(pose_file)["knee"] == pytest.approx(0.5, abs=1e-3)
        response = call_zero(node)
        assert response.success, response.message
        records = read_calibration(calibration_path_for(device_file))
        assert set(records) == {"knee", "ankle"}
        assert records["knee"].can_id == 1 and records["knee"].method == "set_zero"
        assert records["knee"].zero_offset == 0.0 and records["knee"].zero_pose == 0.0
        assert not pose_file.exists()  # its poses were in the old zero
        assert "restart the node" in response.message
        node.trigger_activate()
        assert node.lifecycle_state() == "inactive"
    finally:
        node.safe_stop()
        node.destroy_node()


def test_zero_without_a_lab_device_file_is_refused_and_points_to_exo_can_zero(context):
    """With the shipped device file nothing could record the zero: refused, nothing sent."""
    from rclpy.parameter import Parameter

    from exo_ros.nodes.can_driver import CanDriverNode

    channel = f"homing-{uuid.uuid4().hex[:8]}"
    motors = EmulatedMotors(channel, {1: motor_spec("AK70-10"), 2: motor_spec("AK60-6")})
    node = CanDriverNode(context=context, parameter_overrides=[
        Parameter("patient_file", value=str(PATIENT)),
        Parameter("bus.interface", value="virtual"), Parameter("bus.channel", value=channel),
        Parameter("autostart", value=False)])
    try:
        node.trigger_configure()
        assert node.lifecycle_state() == "inactive"
        sent = len(motors.received)
        response = call_zero(node)
        assert not response.success
        assert "exo_can zero --exoskeleton" in response.message
        time.sleep(0.1)
        assert not any(bytes(m.data)[-1] == 0xFE for m in motors.received[sent:])  # no zero
    finally:
        node.safe_stop()
        node.destroy_node()
        motors.close()
