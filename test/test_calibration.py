"""Homing that survives a power cycle: `exo_can zero` writes the calibration file beside the
device file (never the device file), and the device loader and the nodes apply it."""

from __future__ import annotations

import math
import shutil
import time
import uuid

import pytest
from can_fixtures import EmulatedMotors
from paths import ROOT
from rosproc import fresh_domain, needs_netns

from exo_ros.calibration import (
    ZeroRecord,
    apply_calibration,
    calibration_path_for,
    load_device_file,
    read_calibration,
    write_zero_record,
)
from exo_ros.canbus.ak_mit import SpecialFrame, special_frame_data
from exo_ros.canbus.joint_map import motor_to_joint_state
from exo_ros.canbus.protocol import Feedback
from exo_ros.canbus.specs import motor_spec
from exo_ros.cli import exo_can
from exo_ros.schema import ConfigError, read_parameters_file

SHIPPED = ROOT / "config" / "exoskeleton.yaml"
ZERO = special_frame_data(SpecialFrame.SET_ZERO)


@pytest.fixture
def device_file(tmp_path):
    path = tmp_path / "lab" / "exoskeleton.yaml"
    path.parent.mkdir()
    shutil.copy(SHIPPED, path)
    return path


@pytest.fixture
def channel():
    return f"calib-{uuid.uuid4().hex[:8]}"


@pytest.fixture
def motors(channel):
    m = EmulatedMotors(channel, {1: motor_spec("AK70-10"), 2: motor_spec("AK60-6")})
    yield m
    m.close()


def zero(channel, *extra):
    return exo_can.main(["zero", "--yes", "--interface", "virtual", "--channel", channel, *extra])


def test_zero_records_beside_the_device_file_and_leaves_it_alone(
        motors, channel, device_file, capsys):
    before = device_file.read_bytes()
    assert zero(channel, "--id", "1", "--exoskeleton", str(device_file), "--pose", "10",
                "--firmware", "V2.1") == 0
    out = capsys.readouterr().out
    cal = device_file.with_name("exoskeleton.calibration.yaml")
    assert cal == calibration_path_for(device_file) and f"recorded in {cal}" in out
    assert device_file.read_bytes() == before  # the device file is never edited
    (rec,) = read_calibration(cal).values()
    assert (rec.joint, rec.can_id, rec.model, rec.method, rec.firmware, rec.protocol) == (
        "knee", 1, "AK70-10", "set_zero", "V2.1", "ak_mit")
    assert rec.zero_pose == pytest.approx(math.radians(10))
    # after SET_ZERO the motor reads 0 at the pose: joint = d (0 - offset) / g = pose
    assert rec.zero_offset == pytest.approx(-math.radians(10))
    assert rec.date.startswith("20")
    device = load_device_file(device_file)
    assert device.calibration == str(cal)
    knee = device.motors["knee"]
    assert knee.zero_offset == pytest.approx(-math.radians(10))
    assert motor_to_joint_state(knee, Feedback(1, 0.0, 0.0, 0.0))[0] == pytest.approx(
        math.radians(10))
    assert device.motors["ankle"].zero_offset == 0.0  # not homed: the device file's value
    time.sleep(0.05)
    assert motors.frames_to(1) == [ZERO]


def test_host_offset_survives_a_power_cycle_without_touching_the_motor(
        motors, channel, device_file, capsys):
    """--no-set-zero: the reading at the pose is recorded; a motor that forgets its zero at
    power-off (RAM-only zero) still gives the right joint angle from the file afterwards."""
    motors.positions[2] = 0.3  # motor rad at the ankle's reference pose (0°)
    assert zero(channel, "--id", "2", "--exoskeleton", str(device_file), "--no-set-zero") == 0
    assert "its own zero is unchanged" in capsys.readouterr().out
    time.sleep(0.05)
    assert ZERO not in motors.frames_to(2)
    ankle = load_device_file(device_file).motors["ankle"]
    assert ankle.zero_offset == pytest.approx(0.3, abs=motor_spec("AK60-6").p_lsb)
    # power cycle: the motor still reads 0.3 rad at that pose, the joint reads 0
    assert motor_to_joint_state(ankle, Feedback(2, 0.3, 0.0, 0.0))[0] == pytest.approx(
        0.0, abs=1e-3)
    assert read_calibration(calibration_path_for(device_file))["ankle"].method == "host"


def test_records_of_both_motors_are_kept(motors, channel, device_file):
    assert zero(channel, "--id", "1", "--exoskeleton", str(device_file)) == 0
    assert zero(channel, "--id", "2", "--exoskeleton", str(device_file), "--pose", "-5") == 0
    records = read_calibration(calibration_path_for(device_file))
    assert sorted(records) == ["ankle", "knee"]
    assert records["ankle"].zero_pose == pytest.approx(math.radians(-5))


def test_explicit_calibration_path(motors, channel, device_file, tmp_path):
    target = tmp_path / "elsewhere.yaml"
    assert zero(channel, "--id", "1", "--calibration", str(target)) == 0
    assert target.exists() and not calibration_path_for(device_file).exists()
    assert load_device_file(device_file, calibration=target).calibration == str(target)
    with pytest.raises(ConfigError, match="not found"):
        load_device_file(device_file, calibration=tmp_path / "missing.yaml")


def test_shipped_device_file_gets_no_record(motors, channel, capsys):
    assert zero(channel, "--id", "1") == 0
    assert "not recorded" in capsys.readouterr().out
    assert not calibration_path_for(SHIPPED).exists()


def test_a_record_of_another_motor_is_refused(device_file):
    cal = calibration_path_for(device_file)
    write_zero_record(cal, ZeroRecord("knee", 3, "AK70-10", 0.1))
    with pytest.raises(ConfigError, match=r"recorded on motor id 3.*swapped"):
        load_device_file(device_file)
    write_zero_record(cal, ZeroRecord("knee", 1, "AK80-9", 0.1))
    with pytest.raises(ConfigError, match="AK80-9"):
        load_device_file(device_file)


def _require_calibration(device_file):
    text = device_file.read_text().replace("    protocol: \"ak_mit\"",
                                           "    protocol: \"ak_mit\"\n    calibration: required")
    assert "calibration: required" in text
    device_file.write_text(text)


def test_a_device_file_that_says_it_was_homed_needs_its_record(device_file):
    """`calibration: required` and no record beside it: an error naming both, not the file's
    own zero_offsets (issue 17); with the record, it is applied."""
    _require_calibration(device_file)
    cal = calibration_path_for(device_file)
    with pytest.raises(ConfigError) as info:
        load_device_file(device_file)
    assert str(info.value) == (
        f"{device_file}: calibration: required, but {cal} is missing: home the motors "
        "(exo_can zero --exoskeleton FILE) or restore the record")
    write_zero_record(cal, ZeroRecord("knee", 1, "AK70-10", 0.1))
    device = load_device_file(device_file)
    assert device.calibration_required and device.motors["knee"].zero_offset == 0.1
    assert device.to_parameters()["calibration"] == "required"


def test_a_record_whose_zero_puts_the_range_outside_the_position_field_is_refused(device_file):
    """`exo_can zero --no-set-zero` records the motor's reading, anywhere in ±12.5 rad: near
    the field's end the frame's range (here up to 160°) cannot be commanded (issue 17)."""
    write_zero_record(calibration_path_for(device_file),
                      ZeroRecord("knee", 1, "AK70-10", 11.0, method="host"))
    with pytest.raises(ConfigError) as info:
        load_device_file(device_file)
    assert "calibration.knee.zero_offset: 11 rad puts knee's range -10.0°..160.0°" in str(
        info.value)
    assert "outside the MIT frame's position field -12.5..12.5 rad" in str(info.value)


@pytest.mark.netns
@pytest.mark.ros
@needs_netns
def test_can_driver_refuses_a_homed_device_file_without_its_record(device_file, tmp_path):
    """From outside: can_driver started on a lab device file that says it was homed, with the
    record gone, stops at start with one line (exit 2) before it opens the bus."""
    from rosproc import NodeProcess

    _require_calibration(device_file)
    proc = NodeProcess("exo_ros.nodes.can_driver", [
        "-p", f"exoskeleton_file:={device_file}", "-p", "bus.interface:=virtual"],
        fresh_domain(), tmp_path)
    assert proc.proc.wait(60) == 2
    log = proc.log()
    assert f"calibration: required, but {calibration_path_for(device_file)} is missing" in log
    assert "Traceback" not in log


@pytest.mark.netns
@pytest.mark.ros
@needs_netns
def test_can_driver_refuses_a_zero_that_puts_the_range_outside_the_position_field(
        device_file, tmp_path):
    """From outside: a record written with --no-set-zero near the field's end (11 rad of
    ±12.5): can_driver stops at start with one line naming the joint, the offset and the
    ranges (exit 2), before any frame could carry a clamped impedance target."""
    from rosproc import NodeProcess

    write_zero_record(calibration_path_for(device_file),
                      ZeroRecord("knee", 1, "AK70-10", 11.0, method="host"))
    proc = NodeProcess("exo_ros.nodes.can_driver", [
        "-p", f"exoskeleton_file:={device_file}", "-p", "bus.interface:=virtual"],
        fresh_domain(), tmp_path)
    assert proc.proc.wait(60) == 2
    log = proc.log()
    assert ("calibration.knee.zero_offset: 11 rad puts knee's range -10.0°..160.0° at motor "
            "positions 10.825..13.793 rad, outside the MIT frame's position field -12.5..12.5 "
            "rad (AK70-10)") in log
    assert "Traceback" not in log


@pytest.mark.parametrize(("text", "match"), [
    ("calibration: [1]\n", "calibration:"),
    ("calibration:\n  knee: {can_id: 1, model: AK70-10}\n", "zero_offset: missing"),
    ("calibration:\n  knee: {can_id: 1, model: AK70-10, zero_offset: x}\n", "finite number"),
    ("calibration:\n  knee: {can_id: 1, model: AK70-10, zero_offset: 0, colour: red}\n",
     "unknown key"),
    ("calibration:\n  hip: {can_id: 1, model: AK70-10, zero_offset: 0}\n", "no such joint"),
    ("calibration:\n  knee: {can_id: 1, model: AK70-10, zero_offset: 20}\n", "outside"),
])
def test_bad_calibration_files_fail_with_the_key(device_file, text, match):
    calibration_path_for(device_file).write_text(text)
    with pytest.raises(ConfigError, match=match):
        load_device_file(device_file)


def test_apply_keeps_everything_but_the_zero(device_file):
    device = load_device_file(device_file)
    out = apply_calibration(device, {"knee": ZeroRecord("knee", 1, "AK70-10", 0.25)}, "x")
    assert out.motors["knee"].zero_offset == 0.25
    assert out.motors["knee"].position_range == device.motors["knee"].position_range
    assert out.to_parameters()["motors.knee.zero_offset"] == 0.25


@pytest.mark.netns
@pytest.mark.ros
@needs_netns
def test_nodes_apply_the_record_over_the_device_parameters(device_file):
    """hardware.launch.py passes the device file as parameters and as exoskeleton_file: the
    record beside it must win over the file's own zero_offset parameters."""
    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    from exo_ros.nodes.patient_device import declare_device

    write_zero_record(calibration_path_for(device_file), ZeroRecord("knee", 1, "AK70-10", 0.2))
    params = [Parameter(k, value=v) for k, v in read_parameters_file(device_file).items()]
    ctx = Context()
    rclpy.init(context=ctx, domain_id=fresh_domain())
    try:
        node = Node("calib_probe", context=ctx, parameter_overrides=[
            *params, Parameter("exoskeleton_file", value=str(device_file))])
        device = declare_device(node)
        assert device.motors["knee"].zero_offset == 0.2
        assert device.motors["ankle"].zero_offset == 0.0
        node.destroy_node()
        bare = Node("calib_probe2", context=ctx, parameter_overrides=params)
        assert declare_device(bare).motors["knee"].zero_offset == 0.0  # no file known
        bare.destroy_node()
    finally:
        ctx.try_shutdown()


@pytest.mark.netns
@pytest.mark.ros
@needs_netns
def test_nodes_look_the_record_up_once_as_the_core_does(device_file, tmp_path):
    """`calibration_file:=` replaces the record beside the device file (exo_ros.calibration.
    calibrate's rule, the same as `exo_can --calibration`), and is enough for a device file that
    says `calibration: required` with no record beside it: the node looks the record up once."""
    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    from exo_ros.calibration import load_device_file
    from exo_ros.nodes.patient_device import declare_device

    explicit = tmp_path / "elsewhere.calibration.yaml"
    write_zero_record(explicit, ZeroRecord("ankle", 2, "AK60-6", 0.3))
    required = device_file.with_name("required.yaml")
    shutil.copy(device_file, required)
    _require_calibration(required)
    ctx = Context()
    rclpy.init(context=ctx, domain_id=fresh_domain())
    try:
        node = Node("calib_required", context=ctx, parameter_overrides=[
            Parameter("exoskeleton_file", value=str(required)),
            Parameter("calibration_file", value=str(explicit))])
        device = declare_device(node)
        assert device.calibration == str(explicit)
        assert (device.motors["knee"].zero_offset, device.motors["ankle"].zero_offset) == (
            0.0, 0.3)
        assert device == load_device_file(required, calibration=explicit)
        node.destroy_node()
        write_zero_record(calibration_path_for(device_file),
                          ZeroRecord("knee", 1, "AK70-10", 0.2))
        both = Node("calib_both", context=ctx, parameter_overrides=[
            Parameter("exoskeleton_file", value=str(device_file)),
            Parameter("calibration_file", value=str(explicit))])
        device = declare_device(both)
        assert (device.motors["knee"].zero_offset, device.motors["ankle"].zero_offset) == (
            0.0, 0.3)
        assert device == load_device_file(device_file, calibration=explicit)
        both.destroy_node()
    finally:
        ctx.try_shutdown()


def test_re_homing_drops_the_joint_from_the_shutdown_pose(motors, channel, device_file, capsys):
    """The stored pose was in the old zero's units: kept, it would look like a jump."""
    from exo_ros.canbus.homing import pose_path_for, read_shutdown_pose, write_shutdown_pose

    pose = pose_path_for(device_file)
    write_shutdown_pose(pose, {"knee": 0.6, "ankle": 0.1})
    assert zero(channel, "--id", "1", "--exoskeleton", str(device_file)) == 0
    assert "dropped knee" in capsys.readouterr().out
    assert read_shutdown_pose(pose) == {"ankle": 0.1}
